# Built-in scene after the paper: three triangles cut from 1.5 mm grain leather.
name: leather_triangles
description: three leather triangles (1.5 mm grain leather) on the acrylic token
workspace_mm: [7.5, 7.5, 137.5, 137.5]
features:
  - name: triangle_large
    shape: polygon
    points_mm: [[18.0, 20.0], [72.0, 20.0], [45.0, 68.0]]
    height_mm: 1.5
    material: leather
  - name: triangle_tilted
    shape: polygon
    points_mm: [[88.0, 26.0], [128.0, 40.0], [98.0, 74.0]]
    height_mm: 1.5
    material: leather
  - name: triangle_small
    shape: polygon
    points_mm: [[34.0, 88.0], [82.0, 122.0], [28.0, 126.0]]
    height_mm: 1.5
    material: leather
