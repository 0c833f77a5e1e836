%YAML:1.0
---
calibration_time: "Thu 02 May 2024 10:41:17 AM CEST"
nr_of_frames: 17
image_width: 1280
image_height: 720
board_width: 9
board_height: 6
square_size: 2.5000000000000000e+01
# flags:  +fix_principal_point +zero_tangent_dist
flags: 12
fisheye_model: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 9.1237731903567153e+02, 0., 6.3950000000000000e+02, 0.,
       9.1112893150113927e+02, 3.5950000000000000e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ 1.0823174531519340e-01, -2.3912773101251623e-01, 0., 0.,
       1.1734502284812212e-01 ]
avg_reprojection_error: 2.7310456254021357e-01
per_view_reprojection_errors: !!opencv-matrix
   rows: 3
   cols: 1
   dt: f
   data: [ 2.62910336e-01, 2.84401894e-01, 2.71027803e-01 ]
