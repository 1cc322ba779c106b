frame_id: map
nodes:
  - {id: 1, x: 1e300, y: 0, yaw: 0}
