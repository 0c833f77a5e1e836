#pragma once
/// Sensor calibration of a session: one camera's intrinsics and the fixed extrinsic
/// T_lidar_camera (maps points in the camera frame into the lidar frame).
///
/// vlma's own file, `calibration.yaml` (OpenCV FileStorage compatible YAML):
///   %YAML:1.0
///   camera_name: cam0
///   camera_model: pinhole          # pinhole | fisheye
///   distortion_model: radtan       # radtan (k1 k2 p1 p2 [k3]) | equidistant (k1..k4) | none
///   image_width: 640
///   image_height: 480
///   camera_matrix: !!opencv-matrix {rows: 3, cols: 3, dt: d, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
///   distortion_coefficients: !!opencv-matrix {rows: 1, cols: 5, dt: d, data: [...]}
///   T_lidar_camera: !!opencv-matrix {rows: 4, cols: 4, dt: d, data: [16 numbers, row-major]}
/// Readers for other people's files: OpenCV calibration YAML (camera_matrix +
/// distortion_coefficients, fisheye if distortion_model says so), ROS camera_info YAML
/// (camera_matrix/K, distortion_model plumb_bob|rational_polynomial|equidistant, D), and
/// Kalibr camchain (camera_model pinhole, distortion_model radtan|equidistant, intrinsics
/// [fu fv pu pv], distortion_coeffs, resolution, T_cam_imu which is used as T_cam_lidar when
/// the lidar is the rig's reference).

#include <filesystem>
#include <string>

#include "core/camera.h"
#include "core/status.h"
#include "core/types.h"

namespace vlma {

struct Calibration {
  std::string camera_name = "cam0";
  CameraIntrinsics camera;
  Pose T_lidar_camera = Pose::Identity();

  Status Validate() const;
};

Result<Calibration> ReadCalibration(const std::filesystem::path& path);
Status WriteCalibration(const std::filesystem::path& path, const Calibration& calibration);

/// Intrinsics only (T_lidar_camera left identity).
Result<CameraIntrinsics> ReadOpenCvIntrinsics(const std::filesystem::path& path);
Result<CameraIntrinsics> ReadRosCameraInfo(const std::filesystem::path& path);
/// Kalibr camchain: the camera named `camera` (e.g. "cam0"); T_lidar_camera =
/// inv(T_cam_imu) when present.
Result<Calibration> ReadKalibrCamchain(const std::filesystem::path& path,
                                       const std::string& camera = "cam0");

}  // namespace vlma
