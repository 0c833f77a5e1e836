image_width: 640
image_height: 480
camera_name: narrow_stereo_left
camera_matrix:
  rows: 3
  cols: 3
  data: [431.2, 0.0, 310.4, 0.0, 431.9, 236.7, 0.000000, 0.000000, 1.000000]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.3312, 0.1094, -0.00041, 0.00022, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.000000, 0.000000, 0.000000, 0.000000, 1.000000, 0.000000, 0.000000, 0.000000, 1.000000]
projection_matrix:
  rows: 3
  cols: 4
  data: [301.5, 0.0, 309.2, 0.0, 0.0, 388.1, 228.4, 0.000000, 0.000000, 0.000000, 1.000000, 0.000000]
