name: clutter-5-b
description: Stand the sugar box between the bleach bottle and the soup can.
table: {center: [0.60, 0.0], size: [0.80, 1.10], height: 0.0}
objects:
  - {id: sugar1, preset: sugar_box, pose: [0.70, -0.30, 1.2]}
  - {id: bleach1, preset: bleach_bottle, pose: [0.50, 0.30, 0.0]}
  - {id: can1, preset: tomato_soup_can, pose: [0.72, 0.30, 0.0]}
  - {id: meat1, preset: potted_meat_can, pose: [0.62, 0.12, 0.0]}
  - {id: duplo1, preset: duplo_2x4, pose: [0.55, -0.10, 0.5]}
pick: sugar1
place_region: {min: [0.45, 0.05], max: [0.85, 0.48]}
target: [0.62, 0.30, 1.5708]
camera: {model: d455, position: [1.3, 0.0, 0.75], look_at: [0.6, 0.0, 0.0]}
