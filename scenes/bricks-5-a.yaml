name: bricks-5-a
description: Duplo bricks; lay the 2x4 brick crosswise between the 2x2 and the 1x2 brick.
table: {center: [0.60, 0.0], size: [0.80, 1.10], height: 0.0}
objects:
  - {id: duplo_a, preset: duplo_2x4, pose: [0.62, -0.25, 0.4]}
  - {id: duplo_b, preset: duplo_2x2, pose: [0.54, 0.20, 0.0]}
  - {id: duplo_c, preset: duplo_1x2, pose: [0.70, 0.20, 0.0]}
  - {id: gelatin1, preset: gelatin_box, pose: [0.62, 0.35, 0.0]}
  - {id: can1, preset: tomato_soup_can, pose: [0.50, -0.05, 0.0]}
pick: duplo_a
place_region: {min: [0.45, 0.10], max: [0.80, 0.45]}
target: [0.625, 0.20, 1.5708]
camera: {model: d455, position: [1.2, 0.0, 0.70], look_at: [0.6, 0.05, 0.0]}
