nodes:
  - {id: 1, x: 0, y: 0, yaw: 0}
frame_id: odd_order
