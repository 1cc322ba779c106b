{image_width: 320, image_height: 256, camera_matrix: {data: [600, 0, 160, 0, 601, 127, 0, 0, 1]}, distortion_coefficients: {data: [0, 0, 0, 0, 0]}}
