name: clutter-6-b
description: Slot the potted meat can between the mustard bottle and the sugar box (about 3 cm each side).
table: {center: [0.60, 0.0], size: [0.80, 1.10], height: 0.0}
objects:
  - {id: meat1, preset: potted_meat_can, pose: [0.72, -0.25, 0.0]}
  - {id: mustard1, preset: mustard_bottle, pose: [0.497, 0.22, 0.0]}
  - {id: sugar1, preset: sugar_box, pose: [0.755, 0.22, 0.0]}
  - {id: can1, preset: tomato_soup_can, pose: [0.62, 0.40, 0.0]}
  - {id: duplo1, preset: duplo_2x4, pose: [0.62, 0.08, 0.0]}
  - {id: gelatin1, preset: gelatin_box, pose: [0.48, -0.22, 0.4]}
pick: meat1
place_region: {min: [0.42, 0.10], max: [0.82, 0.48]}
target: [0.625, 0.235, 0.0]
camera: {model: d455, position: [1.25, -0.25, 0.80], look_at: [0.6, 0.05, 0.0]}
