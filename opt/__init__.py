"""opt: ergodic trajectory optimisation (pure numerics: numpy and casadi; imports nothing of ours).

- `opt.metrics`: the Fourier ergodic metric and the sample-based KL measure (numpy), the
  benchmark's figures (`evaluate`).
- `opt.planner`: the CasADi/IPOPT planner (`Planner`, `PlannerConfig`, `PlanResult`, `Coverage`);
  casadi is imported when a planner is built.
- `opt.baselines`: random walk and raster of a requested path length under the same limits.
- `opt.timing`: time-parameterise any polyline under per-axis speed/acceleration limits.
- `opt.grid`, `opt.limits`, `opt.trajectory`, `opt.errors`: targets, limits, results, errors.
"""

from opt.baselines import random_walk, raster
from opt.errors import InfeasibleError, LimitsError, OptError, TargetError
from opt.grid import TOKEN_RECT, TargetGrid
from opt.limits import Limits, check_path
from opt.planner import Coverage, Planner, PlannerConfig, PlanResult
from opt.timing import time_parameterize
from opt.trajectory import Trajectory

__all__ = [
    "TOKEN_RECT",
    "Coverage",
    "InfeasibleError",
    "Limits",
    "LimitsError",
    "OptError",
    "PlanResult",
    "Planner",
    "PlannerConfig",
    "TargetError",
    "TargetGrid",
    "Trajectory",
    "check_path",
    "random_walk",
    "raster",
    "time_parameterize",
]
