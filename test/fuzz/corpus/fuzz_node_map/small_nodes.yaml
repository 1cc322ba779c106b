# A small node map for the rostests: 6 nodes, non-sequential ids, one heading off the 90 degree grid.
frame_id: map
floor_height: 0.0
nodes:
  - {id: 101, x: 0.000, y: 0.000, yaw: 0.0}
  - {id: 2045, x: 1.200, y: 0.010, yaw: 1.5708}
  - {id: 377, x: 2.400, y: -0.005, yaw: 3.1416}
  - {id: 99999, x: 0.003, y: 1.200, yaw: -1.5708}
  - {id: 0, x: 1.198, y: 1.204, yaw: 0.1}
  - {id: 58, x: 2.400, y: 1.200, yaw: 0.0}
