name: clutter-7-a
description: Seven objects; move the soup can into the pocket between the cracker box and the mug.
table: {center: [0.60, 0.0], size: [0.80, 1.10], height: 0.0}
objects:
  - {id: can1, preset: tomato_soup_can, pose: [0.60, -0.32, 0.0]}
  - {id: cracker1, preset: cracker_box, pose: [0.45, 0.30, 0.0]}
  - {id: bleach1, preset: bleach_bottle, pose: [0.45, -0.05, 1.5708]}
  - {id: mug1, preset: mug, pose: [0.78, 0.32, 3.1416]}
  - {id: meat1, preset: potted_meat_can, pose: [0.62, 0.12, 0.0]}
  - {id: gelatin1, preset: gelatin_box, pose: [0.78, -0.10, 0.3]}
  - {id: duplo1, preset: duplo_2x2, pose: [0.77, 0.12, 0.0]}
pick: can1
place_region: {min: [0.42, 0.05], max: [0.85, 0.48]}
target: [0.62, 0.31, 0.0]
camera: {model: d455, position: [1.3, 0.0, 0.75], look_at: [0.6, 0.0, 0.0]}
