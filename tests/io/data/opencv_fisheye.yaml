%YAML:1.0
---
image_width: 1024
image_height: 768
distortion_model: fisheye
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 3.4521e+02, 0., 5.1175e+02, 0., 3.4498e+02, 3.8412e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 4
   dt: d
   data: [ -1.2e-02, 4.1e-03, -2.9e-03, 6.0e-04 ]
