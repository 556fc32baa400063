# Built-in scene after the paper: one Zanzibar-gem-like (Zamioculcas) leaflet, pressed flat and
# glued on the token: a waxy 0.4 mm blade with an organic outline, a raised midrib and lateral
# veins, and the cut petiole. Generated once by a small script (ovate outline u^0.75 (1-u)^1.05,
# slight asymmetry and curvature); the points are the scene's definition.
name: leaf
description: a Zanzibar-gem-like leaflet (0.4 mm, waxy) with midrib and veins
workspace_mm: [7.5, 7.5, 137.5, 137.5]
features:
  - name: blade
    shape: polygon
    points_mm: [[40.0, 33.0], [37.7, 39.1], [37.0, 43.9], [36.7, 48.3], [36.9, 52.4], [37.4, 56.2], [38.1, 59.7], [39.0, 63.2], [40.2, 66.4], [41.5, 69.5], [43.0, 72.4], [44.7, 75.2], [46.4, 77.9], [48.4, 80.5], [50.4, 83.0], [52.5, 85.4], [54.8, 87.7], [57.2, 89.9], [59.7, 92.0], [62.3, 94.0], [65.0, 95.9], [67.9, 97.7], [70.9, 99.4], [74.0, 101.0], [77.2, 102.5], [80.5, 103.9], [84.0, 105.2], [87.5, 106.5], [91.1, 107.7], [94.8, 108.8], [98.5, 109.9], [102.3, 110.9], [106.0, 112.0], [105.1, 108.5], [104.3, 105.1], [103.4, 101.6], [102.4, 98.2], [101.4, 94.9], [100.3, 91.6], [99.2, 88.3], [98.0, 85.2], [96.7, 82.0], [95.4, 79.0], [94.0, 75.9], [92.5, 73.0], [91.0, 70.0], [89.5, 67.1], [87.8, 64.3], [86.1, 61.5], [84.4, 58.8], [82.5, 56.1], [80.6, 53.6], [78.6, 51.1], [76.4, 48.7], [74.1, 46.4], [71.7, 44.2], [69.1, 42.2], [66.4, 40.3], [63.5, 38.5], [60.4, 36.9], [57.2, 35.4], [53.7, 34.2], [49.9, 33.1], [45.6, 32.5]]
    height_mm: 0.4
    material: leaf
  - name: petiole
    shape: polyline
    points_mm: [[31.0, 22.3], [41.9, 35.3]]
    width_mm: 3.0
    caps: round
    height_mm: 1.2
    material: leaf
  - name: midrib
    shape: polyline
    points_mm: [[41.2, 34.7], [46.3, 41.8], [51.4, 48.8], [56.6, 55.8], [61.9, 62.7], [67.3, 69.6], [72.9, 76.3], [78.6, 82.8], [84.4, 89.3], [90.3, 95.7], [96.3, 102.0], [102.4, 108.3]]
    width_mm: 1.5
    height_mm: 0.15
    mode: add
    material: leaf
  - name: vein_0l
    shape: polyline
    points_mm: [[50.9, 48.1], [49.6, 51.2], [48.5, 55.1], [47.5, 59.4], [46.4, 64.2], [45.4, 69.2]]
    width_mm: 0.8
    height_mm: 0.08
    mode: add
    material: leaf
  - name: vein_0r
    shape: polyline
    points_mm: [[50.9, 48.1], [53.8, 47.6], [57.5, 47.6], [61.6, 47.7], [66.0, 47.8], [70.8, 48.0]]
    width_mm: 0.8
    height_mm: 0.08
    mode: add
    material: leaf
  - name: vein_1l
    shape: polyline
    points_mm: [[58.2, 58.0], [56.6, 61.4], [55.3, 65.5], [54.1, 70.0], [53.2, 74.6], [52.5, 79.4]]
    width_mm: 0.8
    height_mm: 0.08
    mode: add
    material: leaf
  - name: vein_1r
    shape: polyline
    points_mm: [[58.2, 58.0], [61.7, 57.2], [65.6, 56.9], [69.9, 56.8], [74.3, 57.0], [78.9, 57.3]]
    width_mm: 0.8
    height_mm: 0.08
    mode: add
    material: leaf
  - name: vein_2l
    shape: polyline
    points_mm: [[65.9, 67.7], [64.1, 71.2], [62.9, 75.3], [61.9, 79.6], [61.3, 84.0], [61.0, 88.4]]
    width_mm: 0.8
    height_mm: 0.08
    mode: add
    material: leaf
  - name: vein_2r
    shape: polyline
    points_mm: [[65.9, 67.7], [69.4, 66.8], [73.4, 66.5], [77.5, 66.5], [81.7, 66.9], [85.9, 67.6]]
    width_mm: 0.8
    height_mm: 0.08
    mode: add
    material: leaf
  - name: vein_3l
    shape: polyline
    points_mm: [[73.7, 77.3], [72.2, 80.6], [71.2, 84.4], [70.7, 88.3], [70.6, 92.3], [71.0, 96.1]]
    width_mm: 0.8
    height_mm: 0.08
    mode: add
    material: leaf
  - name: vein_3r
    shape: polyline
    points_mm: [[73.7, 77.3], [77.1, 76.5], [80.8, 76.4], [84.7, 76.7], [88.4, 77.4], [92.1, 78.5]]
    width_mm: 0.8
    height_mm: 0.08
    mode: add
    material: leaf
  - name: vein_4l
    shape: polyline
    points_mm: [[81.9, 86.5], [80.8, 89.5], [80.3, 92.9], [80.5, 96.2], [81.2, 99.5], [82.5, 102.6]]
    width_mm: 0.8
    height_mm: 0.08
    mode: add
    material: leaf
  - name: vein_4r
    shape: polyline
    points_mm: [[81.9, 86.5], [84.9, 86.1], [88.2, 86.3], [91.5, 87.0], [94.7, 88.2], [97.7, 89.9]]
    width_mm: 0.8
    height_mm: 0.08
    mode: add
    material: leaf
  - name: vein_5l
    shape: polyline
    points_mm: [[90.3, 95.6], [89.8, 98.1], [90.2, 100.7], [91.2, 103.4], [92.9, 105.8], [95.3, 108.0]]
    width_mm: 0.8
    height_mm: 0.08
    mode: add
    material: leaf
  - name: vein_5r
    shape: polyline
    points_mm: [[90.3, 95.6], [92.7, 95.6], [95.4, 96.4], [98.0, 97.7], [100.5, 99.5], [102.5, 102.0]]
    width_mm: 0.8
    height_mm: 0.08
    mode: add
    material: leaf
