image_width: 1280
image_height: 1024
camera_name: "x: y #z"
camera_matrix:
  rows: 3
  cols: 3
  data: [2400.0, 0, 641.2, 0, 2400.0, 509.8, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.08, 0.06, 0.0004, -0.0003, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [2400.0, 0, 641.2, 0, 0, 2400.0, 509.8, 0, 0, 0, 1, 0]
