# Built-in scene after the paper: raised shapes laser-cut from 3 mm acrylic, glued on the token.
name: acrylic_shapes
description: raised 3 mm acrylic circle, square, triangle and cross on the acrylic token
workspace_mm: [7.5, 7.5, 137.5, 137.5]
features:
  - name: circle
    shape: circle
    center_mm: [40.0, 104.0]
    radius_mm: 18.0
    height_mm: 3.0
    material: acrylic
  - name: square
    shape: rectangle
    center_mm: [104.0, 104.0]
    size_mm: [32.0, 32.0]
    angle_deg: 15.0
    height_mm: 3.0
    material: acrylic
  - name: triangle
    shape: polygon
    points_mm: [[20.0, 22.0], [64.0, 22.0], [42.0, 60.0]]
    height_mm: 3.0
    material: acrylic
  - name: cross_bar
    shape: rectangle
    center_mm: [104.0, 40.0]
    size_mm: [36.0, 10.0]
    height_mm: 3.0
    material: acrylic
  - name: cross_post
    shape: rectangle
    center_mm: [104.0, 40.0]
    size_mm: [10.0, 36.0]
    height_mm: 3.0
    material: acrylic
