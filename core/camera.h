#pragma once
/// Camera models: pinhole with radial-tangential (radtan) distortion and fisheye with the
/// equidistant (Kannala-Brandt, OpenCV "fisheye") model. Camera frame: x right, y down,
/// z forward (optical axis). Pixels: (u, v), origin at the top-left pixel's centre.
/// Plain value type; all methods const and thread-safe.

#include <array>
#include <optional>
#include <string>

#include <Eigen/Core>

#include "core/status.h"

namespace vlma {

enum class CameraModel {
  kPinhole,  ///< distortion = radtan: k1, k2, p1, p2, k3
  kFisheye,  ///< distortion = equidistant: k1, k2, k3, k4 (5th entry unused)
};

const char* CameraModelName(CameraModel m);  ///< "pinhole" | "fisheye"

struct CameraIntrinsics {
  CameraModel model = CameraModel::kPinhole;
  int width = 0;   ///< image width, pixels
  int height = 0;  ///< image height, pixels
  double fx = 0, fy = 0, cx = 0, cy = 0;  ///< pixels
  std::array<double, 5> distortion{};     ///< see CameraModel; zeros = none

  /// Positive focal lengths and size, principal point inside the image, finite numbers.
  Status Validate() const;
  bool HasDistortion() const;

  /// Normalised undistorted coordinates (x/z, y/z) -> distorted normalised coordinates.
  Eigen::Vector2d Distort(const Eigen::Vector2d& xy) const;
  /// Inverse of Distort (iterative; accurate to ~1e-10 inside the valid field of view).
  Eigen::Vector2d Undistort(const Eigen::Vector2d& xy_distorted) const;

  /// Point in the camera frame -> pixel. nullopt if behind the camera (z <= 1e-6) or,
  /// for fisheye, beyond 90 deg is allowed but z must stay positive.
  std::optional<Eigen::Vector2d> Project(const Eigen::Vector3d& p_camera) const;
  /// Pixel -> unit bearing vector in the camera frame.
  Eigen::Vector3d Unproject(const Eigen::Vector2d& pixel) const;
  /// Pixel -> normalised undistorted coordinates (x/z, y/z), what essential-matrix code wants.
  Eigen::Vector2d PixelToNormalized(const Eigen::Vector2d& pixel) const;
  bool InImage(const Eigen::Vector2d& pixel, double border = 0.0) const;
};

}  // namespace vlma
