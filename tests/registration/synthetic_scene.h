#pragma once
/// A random structured outdoor-like scene for registration tests and the bench: a ground
/// plane, two walls, a ramp and a handful of yawed boxes, sampled area-uniformly with
/// Gaussian noise. The geometry depends only on the scene seed; each Sample() call with its
/// own seed draws independent points on it (so two samples never share exact points).
/// Header-only, deterministic for a given standard library; not thread-safe per instance.

#include <cmath>
#include <cstdint>
#include <random>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "core/types.h"

namespace vlma::testing {

class SyntheticScene {
 public:
  explicit SyntheticScene(std::uint32_t seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> uni(0.0, 1.0);
    const auto range = [&](double lo, double hi) { return lo + (hi - lo) * uni(rng); };
    AddFace({-15, -15, 0}, {30, 0, 0}, {0, 30, 0});   // ground
    AddFace({-15, 15, 0}, {30, 0, 0}, {0, 0, 4});     // north wall
    AddFace({15, -15, 0}, {0, 30, 0}, {0, 0, 3});     // east wall
    AddFace({-12, -12, 0}, {6, 0, 1.5}, {0, 5, 0});   // ramp
    for (int b = 0; b < 8; ++b) {
      const Eigen::Vector3d size(range(0.8, 4.0), range(0.8, 4.0), range(0.8, 3.0));
      const Eigen::Vector3d centre(range(-10, 10), range(-10, 10), 0.0);
      AddBox(centre, size, range(-M_PI, M_PI));
    }
  }

  /// n points on the surfaces, each displaced by N(0, noise_sigma^2) per axis (metres),
  /// expressed in the scene frame.
  std::vector<Eigen::Vector3f> Sample(size_t n, double noise_sigma, std::uint32_t seed) const {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> uni(0.0, 1.0);
    std::normal_distribution<double> noise(0.0, noise_sigma);
    std::vector<Eigen::Vector3f> points;
    points.reserve(n);
    for (size_t i = 0; i < n; ++i) {
      const double a = uni(rng) * total_area_;
      size_t f = 0;
      while (f + 1 < faces_.size() && cumulative_[f] < a) ++f;
      const Face& face = faces_[f];
      Eigen::Vector3d p = face.origin + uni(rng) * face.u + uni(rng) * face.v;
      p += Eigen::Vector3d(noise(rng), noise(rng), noise(rng));
      points.push_back(p.cast<float>());
    }
    return points;
  }

  /// Sample() mapped into another frame: returns T_frame_scene * p for each point.
  std::vector<Eigen::Vector3f> SampleInFrame(size_t n, double noise_sigma, std::uint32_t seed,
                                             const Pose& T_frame_scene) const {
    std::vector<Eigen::Vector3f> points = Sample(n, noise_sigma, seed);
    for (auto& p : points) p = (T_frame_scene * p.cast<double>()).cast<float>();
    return points;
  }

 private:
  struct Face {
    Eigen::Vector3d origin, u, v;  // parallelogram origin + a u + b v, a, b in [0, 1]
  };

  void AddFace(const Eigen::Vector3d& origin, const Eigen::Vector3d& u, const Eigen::Vector3d& v) {
    faces_.push_back({origin, u, v});
    total_area_ += u.cross(v).norm();
    cumulative_.push_back(total_area_);
  }

  void AddBox(const Eigen::Vector3d& centre, const Eigen::Vector3d& size, double yaw) {
    const Eigen::Matrix3d R = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    const Eigen::Vector3d ex = R * Eigen::Vector3d(size.x(), 0, 0);
    const Eigen::Vector3d ey = R * Eigen::Vector3d(0, size.y(), 0);
    const Eigen::Vector3d ez(0, 0, size.z());
    const Eigen::Vector3d c = centre - 0.5 * ex - 0.5 * ey;  // bottom corner
    AddFace(c, ex, ez);
    AddFace(c, ey, ez);
    AddFace(c + ey, ex, ez);
    AddFace(c + ex, ey, ez);
    AddFace(c + ez, ex, ey);  // top
  }

  std::vector<Face> faces_;
  std::vector<double> cumulative_;
  double total_area_ = 0.0;
};

}  // namespace vlma::testing
