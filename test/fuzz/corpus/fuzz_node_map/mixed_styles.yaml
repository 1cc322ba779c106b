frame_id: map
floor_height: 0.25
node_model:
  sticker_size: 0.12
  id_digits: 5
nodes:
  - {id: 101, x: 1.500, y: 3.000, yaw: 0.0}
  - {id: 102, x: 3.000, y: 3.000, yaw: 1.5708}
  - id: 7
    x: -2
    y: 0.5
    yaw: -3.1
