# Built-in scene after the paper: strips of painter's tape (crepe paper, 0.15 mm) and duct tape
# (PE over a cloth scrim, 0.3 mm) across the token; the duct tape lies on top where they cross.
name: tape
description: painter's tape strips (0.15 mm) crossed by a duct tape strip (0.3 mm)
workspace_mm: [7.5, 7.5, 137.5, 137.5]
features:
  - name: painters_low
    shape: polyline
    points_mm: [[0.0, 40.0], [145.0, 40.0]]
    width_mm: 24.0
    caps: butt
    height_mm: 0.15
    material: painters_tape
  - name: painters_high
    shape: polyline
    points_mm: [[0.0, 104.0], [145.0, 112.0]]
    width_mm: 18.0
    caps: butt
    height_mm: 0.15
    material: painters_tape
  - name: duct
    shape: polyline
    points_mm: [[92.0, 0.0], [92.0, 145.0]]
    width_mm: 24.0
    caps: butt
    height_mm: 0.3
    mode: add
    material: duct_tape
