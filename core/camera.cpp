#include "core/camera.h"

#include <cmath>

#include <Eigen/LU>

namespace vlma {

const char* CameraModelName(CameraModel m) {
  return m == CameraModel::kFisheye ? "fisheye" : "pinhole";
}

Status CameraIntrinsics::Validate() const {
  if (width <= 0 || height <= 0) {
    return InvalidArgument("camera image size must be positive, got " + std::to_string(width) +
                           "x" + std::to_string(height));
  }
  for (double v : {fx, fy, cx, cy}) {
    if (!std::isfinite(v)) return InvalidArgument("camera intrinsics contain a non-finite value");
  }
  for (double v : distortion) {
    if (!std::isfinite(v)) return InvalidArgument("camera distortion contains a non-finite value");
  }
  if (fx <= 0 || fy <= 0) return InvalidArgument("camera focal lengths fx, fy must be positive");
  if (cx < 0 || cx > width || cy < 0 || cy > height) {
    return InvalidArgument("camera principal point (cx, cy) lies outside the image");
  }
  return Status::Ok();
}

bool CameraIntrinsics::HasDistortion() const {
  for (double v : distortion) {
    if (v != 0.0) return true;
  }
  return false;
}

Eigen::Vector2d CameraIntrinsics::Distort(const Eigen::Vector2d& xy) const {
  const auto& d = distortion;
  const double x = xy.x(), y = xy.y();
  if (model == CameraModel::kFisheye) {
    const double r = std::hypot(x, y);
    if (r < 1e-12) return xy;
    const double th = std::atan(r);
    const double th2 = th * th;
    const double thd = th * (1 + th2 * (d[0] + th2 * (d[1] + th2 * (d[2] + th2 * d[3]))));
    return xy * (thd / r);
  }
  const double r2 = x * x + y * y;
  const double radial = 1 + r2 * (d[0] + r2 * (d[1] + r2 * d[4]));
  return {x * radial + 2 * d[2] * x * y + d[3] * (r2 + 2 * x * x),
          y * radial + d[2] * (r2 + 2 * y * y) + 2 * d[3] * x * y};
}

Eigen::Vector2d CameraIntrinsics::Undistort(const Eigen::Vector2d& xy_distorted) const {
  if (!HasDistortion()) return xy_distorted;
  if (model == CameraModel::kFisheye) {
    const double thd = xy_distorted.norm();
    if (thd < 1e-12) return xy_distorted;
    const auto& d = distortion;
    double th = thd;
    for (int i = 0; i < 30; ++i) {  // Newton on f(th) = th*(1+k1 th^2+...) - thd
      const double t2 = th * th;
      const double f = th * (1 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3])))) - thd;
      const double df = 1 + t2 * (3 * d[0] + t2 * (5 * d[1] + t2 * (7 * d[2] + t2 * 9 * d[3])));
      const double step = f / df;
      th -= step;
      if (std::abs(step) < 1e-14) break;
    }
    return xy_distorted * (std::tan(th) / thd);
  }
  // Gauss-Newton with a numeric Jacobian: robust for the moderate radtan of real lenses.
  Eigen::Vector2d xy = xy_distorted;
  for (int i = 0; i < 30; ++i) {
    const Eigen::Vector2d r = Distort(xy) - xy_distorted;
    if (r.squaredNorm() < 1e-24) break;
    constexpr double h = 1e-7;
    Eigen::Matrix2d J;
    J.col(0) = (Distort(xy + Eigen::Vector2d(h, 0)) - Distort(xy)) / h;
    J.col(1) = (Distort(xy + Eigen::Vector2d(0, h)) - Distort(xy)) / h;
    xy -= J.lu().solve(r);
  }
  return xy;
}

std::optional<Eigen::Vector2d> CameraIntrinsics::Project(const Eigen::Vector3d& p) const {
  if (p.z() <= 1e-6) return std::nullopt;
  const Eigen::Vector2d d = Distort(p.head<2>() / p.z());
  return Eigen::Vector2d(fx * d.x() + cx, fy * d.y() + cy);
}

Eigen::Vector2d CameraIntrinsics::PixelToNormalized(const Eigen::Vector2d& px) const {
  return Undistort(Eigen::Vector2d((px.x() - cx) / fx, (px.y() - cy) / fy));
}

Eigen::Vector3d CameraIntrinsics::Unproject(const Eigen::Vector2d& pixel) const {
  const Eigen::Vector2d xy = PixelToNormalized(pixel);
  return Eigen::Vector3d(xy.x(), xy.y(), 1.0).normalized();
}

bool CameraIntrinsics::InImage(const Eigen::Vector2d& px, double border) const {
  return px.x() >= -0.5 + border && px.y() >= -0.5 + border && px.x() < width - 0.5 - border &&
         px.y() < height - 0.5 - border;
}

}  // namespace vlma
