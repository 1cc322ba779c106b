frame_id: 'x #y'
nodes:
  - {id: 1, x: 0, y: 0, yaw: 0}
