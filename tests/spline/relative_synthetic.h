#pragma once
/// Synthetic relative trajectories for the filter and spline tests: a known, slowly
/// drifting T_ref_target(t), noisy measurements of it at anchors along a target path, and
/// gross outliers. Deterministic per seed. Header-only.

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "align/relative_filter.h"
#include "core/se3.h"

namespace vlma::testing {

constexpr double kDeg = M_PI / 180.0;

struct DriftModel {
  Pose base = MakePose(Eigen::Vector3d(12.0, -11.0, 0.3), 0.0, 0.0, 20.0 * kDeg);  // map offset
  double span_s = 60.0;
  double yaw_drift_deg = 3.0;                         ///< reached at span_s
  Eigen::Vector3d translation_drift{0.4, 0.3, 0.0};   ///< 0.5 m, reached at span_s
  double path_radius_m = 40.0;                        ///< target path: a circle
  double path_period_s = 240.0;

  /// True T_ref_target at time t (s): the drift ramps smoothly (cosine ease) from 0 to full.
  Pose At(double t) const {
    const double x = std::clamp(t / span_s, 0.0, 1.0);
    const double ease = 0.5 * (1.0 - std::cos(M_PI * x));
    return base * MakePose(ease * translation_drift, 0.0, 0.0, ease * yaw_drift_deg * kDeg);
  }
  /// Target sensor position at time t (s), target world, metres.
  Eigen::Vector3d Anchor(double t) const {
    const double a = 2.0 * M_PI * t / path_period_s;
    return {path_radius_m * std::cos(a), path_radius_m * std::sin(a), 1.5};
  }
};

inline Pose Translation(const Eigen::Vector3d& p) {
  Pose T = Pose::Identity();
  T.translation() = p;
  return T;
}

/// T * A_p * G * A_p^{-1}: a perturbation G applied at the anchor point p.
inline Pose PerturbAt(const Pose& T, const Eigen::Vector3d& p, const Pose& G) {
  return T * Translation(p) * G * Translation(-p);
}

struct SampleOptions {
  int count = 60;
  double rot_sigma_deg = 0.2;   ///< per axis
  double trans_sigma_m = 0.05;  ///< per axis
  double outlier_fraction = 0.0;
  bool jitter_times = true;
};

struct Samples {
  std::vector<RelativePoseMeasurement> m;
  std::vector<bool> is_outlier;
};

inline Samples MakeSamples(const DriftModel& model, const SampleOptions& o, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> gauss(0.0, 1.0);
  std::uniform_real_distribution<double> uni(0.0, 1.0);
  Samples s;
  const int num_outliers = static_cast<int>(std::lround(o.outlier_fraction * o.count));
  std::vector<bool> outlier(o.count, false);
  for (int i = 0; i < num_outliers; ++i) outlier[i] = true;
  std::shuffle(outlier.begin(), outlier.end(), rng);
  for (int i = 0; i < o.count; ++i) {
    double t = model.span_s * (i + 0.5) / o.count;
    if (o.jitter_times) t += (uni(rng) - 0.5) * 0.5 * model.span_s / o.count;
    RelativePoseMeasurement m;
    m.target_time = FromSeconds(t);
    m.anchor_target = model.Anchor(t);
    Vector6d xi;
    xi << gauss(rng) * o.trans_sigma_m, gauss(rng) * o.trans_sigma_m, gauss(rng) * o.trans_sigma_m,
        gauss(rng) * o.rot_sigma_deg * kDeg, gauss(rng) * o.rot_sigma_deg * kDeg,
        gauss(rng) * o.rot_sigma_deg * kDeg;
    Pose G = ExpSE3(xi);
    if (outlier[i]) {
      // Gross: rotation >= 15 deg, translation >= 5 m, or both.
      const Eigen::Vector3d axis = Eigen::Vector3d(0.3 * gauss(rng), 0.3 * gauss(rng), 1.0).normalized();
      const Eigen::Vector3d dir = Eigen::Vector3d(gauss(rng), gauss(rng), 0.2 * gauss(rng)).normalized();
      const double angle = (15.0 + 165.0 * uni(rng)) * kDeg * (uni(rng) < 0.5 ? -1 : 1);
      const double dist = 5.0 + 25.0 * uni(rng);
      const int kind = static_cast<int>(uni(rng) * 3);
      Pose gross = Pose::Identity();
      if (kind != 1) gross.linear() = ExpSO3(angle * axis);
      if (kind != 0) gross.translation() = dist * dir;
      G = gross * G;
    }
    m.T_ref_target = PerturbAt(model.At(t), m.anchor_target, G);
    s.m.push_back(m);
    s.is_outlier.push_back(outlier[i]);
  }
  return s;
}

/// Rotation error (deg) and translation error at p (m) between two relative poses.
inline double RotErrDeg(const Pose& a, const Pose& b) {
  return LogSO3(a.linear().transpose() * b.linear()).norm() / kDeg;
}
inline double TransErrAt(const Pose& a, const Pose& b, const Eigen::Vector3d& p) {
  return (a * p - b * p).norm();
}

}  // namespace vlma::testing
