image_width: 848
image_height: 800
camera_name: t265_fisheye1
camera_matrix:
  rows: 3
  cols: 3
  data: [286.1813, 0.0, 421.2186, 0.0, 286.3147, 400.2071, 0.0, 0.0, 1.0]
distortion_model: equidistant
distortion_coefficients:
  rows: 1
  cols: 4
  data: [-0.00903, 0.04563, -0.04311, 0.00815]
