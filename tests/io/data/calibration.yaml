%YAML:1.0
camera_name: front_left
camera_model: pinhole
distortion_model: radtan
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix {rows: 3, cols: 3, dt: d, data: [525.5, 0, 319.75, 0, 524.25, 239.5, 0, 0, 1]}
distortion_coefficients: !!opencv-matrix {rows: 1, cols: 5, dt: d, data: [-0.281, 0.0742, 0.00019, -0.00018, -0.0091]}
T_lidar_camera: !!opencv-matrix {rows: 4, cols: 4, dt: d, data: [0, 0, 1, 0.12, -1, 0, 0, 0.05, 0, -1, 0, -0.08, 0, 0, 0, 1]}
