name: clutter-5-a
description: Move the mustard bottle next to the potted meat can, between the can and the mug.
table: {center: [0.60, 0.0], size: [0.80, 1.10], height: 0.0}
objects:
  - {id: mustard1, preset: mustard_bottle, pose: [0.62, -0.28, 0.3]}
  - {id: can1, preset: tomato_soup_can, pose: [0.75, 0.12, 0.0]}
  - {id: meat1, preset: potted_meat_can, pose: [0.50, 0.15, 1.5708]}
  - {id: mug1, preset: mug, pose: [0.72, 0.36, 3.1416]}
  - {id: gelatin1, preset: gelatin_box, pose: [0.48, -0.05, 0.0]}
pick: mustard1
place_region: {min: [0.42, 0.05], max: [0.82, 0.48]}
target: [0.62, 0.24, 0.0]
camera: {model: d455, position: [1.3, 0.0, 0.75], look_at: [0.6, 0.0, 0.0]}
