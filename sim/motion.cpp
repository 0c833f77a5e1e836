#include "sim/motion.h"

#include <algorithm>
#include <cmath>

#include "core/se3.h"
#include "sim/random.h"

namespace vlma::sim {
namespace {

constexpr double kDeg = M_PI / 180.0;
constexpr double kChainStride = ChainStride();

/// Chaikin corner cutting, then resampling every ~0.1 m.
std::vector<Eigen::Vector2d> Smooth(std::vector<Eigen::Vector2d> pts, bool closed) {
  for (int iter = 0; iter < 3; ++iter) {
    std::vector<Eigen::Vector2d> out;
    const size_t n = pts.size();
    const size_t segs = closed ? n : n - 1;
    if (!closed) out.push_back(pts.front());
    for (size_t i = 0; i < segs; ++i) {
      const Eigen::Vector2d& a = pts[i];
      const Eigen::Vector2d& b = pts[(i + 1) % n];
      out.push_back(0.75 * a + 0.25 * b);
      out.push_back(0.25 * a + 0.75 * b);
    }
    if (!closed) out.push_back(pts.back());
    pts.swap(out);
  }
  std::vector<Eigen::Vector2d> dense;
  const size_t n = pts.size();
  const size_t segs = closed ? n : n - 1;
  for (size_t i = 0; i < segs; ++i) {
    const Eigen::Vector2d& a = pts[i];
    const Eigen::Vector2d& b = pts[(i + 1) % n];
    const int k = std::max(1, static_cast<int>(std::ceil((b - a).norm() / 0.1)));
    for (int j = 0; j < k; ++j) dense.push_back(a + (b - a) * (static_cast<double>(j) / k));
  }
  if (!closed) dense.push_back(pts.back());
  return dense;
}

}  // namespace

const char* RouteModeName(RouteMode m) {
  switch (m) {
    case RouteMode::kSame: return "same";
    case RouteMode::kReverse: return "reverse";
    case RouteMode::kShifted: return "shifted";
    case RouteMode::kPartial: return "partial";
  }
  return "?";
}

GroundTruthMotion::GroundTruthMotion(const Scene& scene, const MotionOptions& o) {
  closed_ = scene.route_closed;
  pts_ = Smooth(scene.route, closed_);
  arc_.resize(pts_.size() + 1, 0.0);
  for (size_t i = 0; i < pts_.size(); ++i) {
    const Eigen::Vector2d& b = closed_ ? pts_[(i + 1) % pts_.size()] : pts_[std::min(i + 1, pts_.size() - 1)];
    arc_[i + 1] = arc_[i] + (b - pts_[i]).norm();
  }
  length_ = arc_.back();
  speed_ = o.speed;
  height_ = o.sensor_height;
  Rng rng(Hash(o.seed, 0x4D07u));
  for (double& p : phase_) p = rng.Uniform(0, 2 * M_PI);
  const double coverage = o.speed * o.duration;
  duration_ = o.duration;
  const double base_start = rng.Uniform(0.0, 2.0);
  switch (o.mode) {
    case RouteMode::kSame: s0_ = base_start; dir_ = 1; break;
    case RouteMode::kShifted: s0_ = base_start; dir_ = 1; shift_ = o.lateral_shift; break;
    case RouteMode::kReverse: s0_ = base_start + coverage; dir_ = -1; break;
    case RouteMode::kPartial:
      s0_ = base_start + 0.3 * coverage;
      duration_ = 0.45 * o.duration;
      dir_ = 1;
      break;
  }
  if (o.chain_index >= 0) {
    s0_ = kChainStride * coverage * o.chain_index + 0.5;
    dir_ = 1;
  }
  if (!closed_) {  // keep open routes inside their length
    const double walk = o.speed * duration_ * 1.1;
    if (dir_ > 0) s0_ = std::clamp(s0_, 0.0, std::max(0.0, length_ - walk));
    else s0_ = std::clamp(s0_, std::min(length_, walk), length_);
  }
}

Eigen::Vector2d GroundTruthMotion::RoutePoint(double s) const {
  if (closed_) {
    s = std::fmod(s, length_);
    if (s < 0) s += length_;
  } else {
    s = std::clamp(s, 0.0, length_);
  }
  const auto it = std::upper_bound(arc_.begin(), arc_.end(), s);
  const size_t i = std::min(static_cast<size_t>(std::max<std::ptrdiff_t>(it - arc_.begin() - 1, 0)), pts_.size() - 1);
  const Eigen::Vector2d& a = pts_[i];
  const Eigen::Vector2d& b = closed_ ? pts_[(i + 1) % pts_.size()] : pts_[std::min(i + 1, pts_.size() - 1)];
  const double seg = arc_[i + 1] - arc_[i];
  const double f = seg > 1e-9 ? (s - arc_[i]) / seg : 0.0;
  return a + f * (b - a);
}

Eigen::Vector2d GroundTruthMotion::PathPoint(double t) const {
  // Arc length with a gentle speed variation (people slow down and speed up).
  const double w = 2 * M_PI / 9.0;
  const double s = s0_ + dir_ * speed_ * (t - 0.1 / w * (std::cos(w * t + phase_[0]) - std::cos(phase_[0])));
  const double ds = 0.05;
  const Eigen::Vector2d p = RoutePoint(s);
  const Eigen::Vector2d tangent = (RoutePoint(s + ds) - RoutePoint(s - ds)).normalized();
  const Eigen::Vector2d left(-tangent.y(), tangent.x());
  // Lateral wander of a walking person + the mode's shift (to the right of the route's
  // canonical direction, i.e. outwards on a counter-clockwise loop).
  const double wander = 0.2 * std::sin(2 * M_PI * t / 13.0 + phase_[1]) + 0.1 * std::sin(2 * M_PI * t / 5.0 + phase_[2]);
  return p - left * (shift_ + wander);
}

Pose GroundTruthMotion::At(double t) const {
  const double dt = 0.05;
  const Eigen::Vector2d p = PathPoint(t);
  const Eigen::Vector2d v = PathPoint(t + dt) - PathPoint(t - dt);
  const double heading = std::atan2(v.y(), v.x());
  const double yaw = heading + 6 * kDeg * std::sin(2 * M_PI * 0.2 * t + phase_[3]) +
                     2 * kDeg * std::sin(2 * M_PI * 0.9 * t + phase_[4]);
  const double pitch = 2.5 * kDeg * std::sin(2 * M_PI * 0.15 * t + phase_[5]) + 1.0 * kDeg * std::sin(2 * M_PI * 1.8 * t);
  const double roll = 1.5 * kDeg * std::sin(2 * M_PI * 0.9 * t + phase_[6]);
  const double z = height_ + 0.025 * std::sin(2 * M_PI * 1.8 * t + phase_[7]);
  return MakePose(Eigen::Vector3d(p.x(), p.y(), z), roll, pitch, yaw);
}

namespace {

struct DriftParams {
  double yaw_rate, scale, z_rate, walk_sigma;
};

struct Integrated {
  std::vector<Pose> poses;
  double max_error = 0, end_error = 0;
};

Integrated Integrate(const std::vector<Pose>& gt, const DriftParams& p, const std::vector<double>& walk,
                     const std::vector<double>& tilt, double lambda) {
  Integrated out;
  out.poses.resize(gt.size());
  if (gt.empty()) return out;
  out.poses[0] = gt[0];
  Eigen::Vector3d pos = gt[0].translation();
  double s = 0, yaw_err = 0, walk_acc = 0;
  for (size_t k = 1; k < gt.size(); ++k) {
    const Eigen::Vector3d d = gt[k].translation() - gt[k - 1].translation();
    const double step = d.norm();
    s += step;
    walk_acc += lambda * p.walk_sigma * std::sqrt(step) * walk[k];
    yaw_err = lambda * p.yaw_rate * s + walk_acc;
    const Eigen::Matrix3d Rz = Eigen::AngleAxisd(yaw_err, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    pos += Rz * d * (1.0 + lambda * p.scale) + Eigen::Vector3d(0, 0, lambda * p.z_rate * step);
    Pose e = Pose::Identity();
    const Eigen::Matrix3d tilt_R =
        (Eigen::AngleAxisd(lambda * tilt[k], Eigen::Vector3d::UnitX()) *
         Eigen::AngleAxisd(lambda * tilt[gt.size() - 1 - k], Eigen::Vector3d::UnitY()))
            .toRotationMatrix();
    e.linear() = Rz * gt[k].linear() * tilt_R;
    e.translation() = pos;
    out.poses[k] = e;
    const double err = (pos - gt[k].translation()).norm();
    out.max_error = std::max(out.max_error, err);
    out.end_error = err;
  }
  return out;
}

}  // namespace

DriftResult ApplyDrift(const std::vector<Pose>& gt, const DriftOptions& o) {
  DriftResult r;
  Rng rng(Hash(o.seed, 0xD81F7u));
  for (size_t k = 1; k < gt.size(); ++k) r.path_length += (gt[k].translation() - gt[k - 1].translation()).norm();
  DriftParams p{rng.Sign() * rng.Uniform(0.5, 1.0) * 1e-3, rng.Sign() * rng.Uniform(0.5, 1.0) * 5e-3,
                rng.Sign() * rng.Uniform(0.3, 0.7) * 3e-3, 4e-4};
  std::vector<double> walk(gt.size()), tilt(gt.size());
  for (auto& w : walk) w = rng.Normal();
  // Bounded, smooth roll/pitch error (gravity keeps them observable): ~0.1 deg.
  const double ph1 = rng.Uniform(0, 2 * M_PI), ph2 = rng.Uniform(0, 2 * M_PI);
  for (size_t k = 0; k < tilt.size(); ++k) tilt[k] = 0.1 * kDeg * std::sin(0.013 * static_cast<double>(k) + ph1) * std::cos(0.007 * static_cast<double>(k) + ph2);
  const double target = o.percent / 100.0 * r.path_length;
  double lambda = 0.0;
  Integrated est = Integrate(gt, p, walk, tilt, 0.0);
  if (target > 0 && r.path_length > 0) {
    // The error is close to linear in lambda for small drift: a few secant steps.
    double l0 = 0.0, e0 = 0.0, l1 = 1.0;
    double e1 = Integrate(gt, p, walk, tilt, l1).max_error;
    for (int it = 0; it < 8 && std::abs(e1 - target) > 1e-4 * target; ++it) {
      const double l2 = e1 - e0 > 1e-12 ? l1 + (target - e1) * (l1 - l0) / (e1 - e0) : l1 * 2.0;
      l0 = l1;
      e0 = e1;
      l1 = std::max(l2, 1e-6);
      e1 = Integrate(gt, p, walk, tilt, l1).max_error;
    }
    lambda = l1;
    est = Integrate(gt, p, walk, tilt, lambda);
  }
  r.max_error = est.max_error;
  r.end_error = est.end_error;
  const double yaw = rng.Uniform(-M_PI, M_PI);
  const double dir = rng.Uniform(-M_PI, M_PI);
  const double dist = rng.Uniform(o.offset_min, o.offset_max);
  r.T_world_asset = MakePose(Eigen::Vector3d(dist * std::cos(dir), dist * std::sin(dir), rng.Uniform(-2.0, 2.0)),
                             0.0, 0.0, yaw);
  r.T_world_lidar.resize(gt.size());
  for (size_t k = 0; k < gt.size(); ++k) r.T_world_lidar[k] = r.T_world_asset * est.poses[k];
  return r;
}

}  // namespace vlma::sim
