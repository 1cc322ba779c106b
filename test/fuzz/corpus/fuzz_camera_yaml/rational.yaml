image_width: 640
image_height: 512
camera_name: down_camera
camera_matrix:
  rows: 3
  cols: 3
  data: [500.0, 0, 320.5, 0, 500.0, 256.5, 0, 0, 1]
distortion_model: rational_polynomial
distortion_coefficients:
  rows: 1
  cols: 8
  data: [-0.1, 0.08, 0.0004, -0.0003, 0.01, 0.02, -0.01, 0.005]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [500.0, 0, 320.5, 0, 0, 500.0, 256.5, 0, 0, 0, 1, 0]
