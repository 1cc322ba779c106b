frame_id: warehouse
floor_height: -0.5
node_model:
  sticker_size: 0.100
  cell_pitch: 0.030
  cell_size: 0.015
  code_modules: 12
  id_digits: 9
nodes:
  - {id: 123456789, x: 1.5, y: 3.0, yaw: 0.0}  # a comment
  - {yaw: 1e-3,x: 2 , id: 0, y: -4}
