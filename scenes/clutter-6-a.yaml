name: clutter-6-a
description: Put the mug between the pitcher and the cracker box.
table: {center: [0.60, 0.0], size: [0.80, 1.10], height: 0.0}
objects:
  - {id: mug1, preset: mug, pose: [0.55, -0.30, 0.5]}
  - {id: pitcher1, preset: pitcher, pose: [0.45, 0.25, 0.0]}
  - {id: cracker1, preset: cracker_box, pose: [0.78, 0.30, 1.5708]}
  - {id: can1, preset: tomato_soup_can, pose: [0.65, 0.05, 0.0]}
  - {id: gelatin1, preset: gelatin_box, pose: [0.75, -0.15, 0.7]}
  - {id: duplo1, preset: duplo_2x2, pose: [0.45, -0.05, 0.0]}
pick: mug1
place_region: {min: [0.40, 0.05], max: [0.85, 0.48]}
target: [0.65, 0.30, 0.0]
camera: {model: d455, position: [1.3, 0.0, 0.75], look_at: [0.6, 0.0, 0.0]}
