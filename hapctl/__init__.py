"""hapctl: active haptic exploration on a gantry.

The application package: configuration, the CVAE tactile model, time alignment, the closed loop,
the run store, studies, reports and the CLI. It composes the pure-numerics planner (`opt`), the
PyBullet simulator (`sim`) and the rig drivers (`rig`); see CONVENTIONS.md for the layout.
"""

__version__ = "0.1.0"
