# Built-in scene after the paper: a letter N cut from 1.5 mm grain leather, glued on the token.
name: leather_n
description: a leather letter N (1.5 mm grain leather) on the acrylic token
workspace_mm: [7.5, 7.5, 137.5, 137.5]
features:
  - name: letter_n
    shape: polygon
    points_mm: [[32.5, 22.5], [50.5, 22.5], [50.5, 90.0], [94.5, 22.5], [112.5, 22.5],
                [112.5, 122.5], [94.5, 122.5], [94.5, 55.0], [50.5, 122.5], [32.5, 122.5]]
    height_mm: 1.5
    material: leather
