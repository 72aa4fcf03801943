name: clutter-4-a
description: Move the soup can into the gap between the cracker box and the sugar box.
table: {center: [0.60, 0.0], size: [0.80, 1.10], height: 0.0}
objects:
  - {id: can1, preset: tomato_soup_can, pose: [0.60, -0.25, 0.0]}
  - {id: cracker1, preset: cracker_box, pose: [0.48, 0.28, 0.0]}
  - {id: sugar1, preset: sugar_box, pose: [0.75, 0.28, 0.0]}
  - {id: gelatin1, preset: gelatin_box, pose: [0.62, 0.0, 0.3]}
pick: can1
place_region: {min: [0.45, 0.10], max: [0.80, 0.45]}
target: [0.63, 0.28, 0.0]
camera: {model: d455, position: [1.3, 0.0, 0.75], look_at: [0.6, 0.0, 0.0]}
