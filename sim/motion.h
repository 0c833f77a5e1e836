#pragma once
/// Ground-truth motion of the sensor rig along a scene's route and the SLAM-like estimate
/// of it. Frames: T_asset_lidar (truth, asset frame); T_world_lidar (estimate, the
/// session's own world frame). Lidar frame: x forward, y left, z up.

#include <cstdint>
#include <vector>

#include "core/types.h"
#include "sim/scene.h"

namespace vlma::sim {

enum class RouteMode {
  kSame,     ///< the base route, with a person's natural wander
  kReverse,  ///< the same stretch walked in the opposite direction
  kShifted,  ///< laterally offset by `lateral_shift` metres
  kPartial,  ///< only the middle ~45 % of the base coverage
};
const char* RouteModeName(RouteMode m);

/// Chain sessions start ChainStride() windows apart: neighbours share 40 % of their route,
/// sessions two apart are separated by a gap of 20 % of a window (no shared route).
constexpr double ChainStride() { return 0.6; }
/// Route length a chain of `sessions` windows of `window` metres needs.
inline double ChainLength(int sessions, double window) {
  return (ChainStride() * (sessions - 1) + 1.0) * window;
}

struct MotionOptions {
  double speed = 1.25;         ///< m/s, mean walking speed
  double duration = 60.0;      ///< s, of a full session (partial sessions walk less)
  RouteMode mode = RouteMode::kSame;
  double lateral_shift = 1.2;  ///< m, for kShifted
  double sensor_height = 1.7;  ///< m above ground
  int chain_index = -1;        ///< >= 0: chain window k (start at k * ChainStride() windows)
  std::uint64_t seed = 1;
};

/// Continuous truth T_asset_lidar(t), t in seconds from the session start.
class GroundTruthMotion {
 public:
  GroundTruthMotion(const Scene& scene, const MotionOptions& options);
  Pose At(double t) const;
  double duration() const { return duration_; }

 private:
  Eigen::Vector2d RoutePoint(double s) const;  // s: arc length on the smoothed route
  Eigen::Vector2d PathPoint(double t) const;   // route point + lateral offset at time t
  std::vector<Eigen::Vector2d> pts_;
  std::vector<double> arc_;
  bool closed_ = true;
  double length_ = 0;
  double s0_ = 0, dir_ = 1, speed_ = 1.25, duration_ = 60, shift_ = 0, height_ = 1.7;
  double phase_[8] = {};
};

struct DriftOptions {
  double percent = 1.0;      ///< max |position error| / path length x 100
  double offset_min = 10.0;  ///< m, |translation| of T_world_asset
  double offset_max = 100.0;
  std::uint64_t seed = 1;
};

struct DriftResult {
  std::vector<Pose> T_world_lidar;  ///< estimate per input pose
  Pose T_world_asset = Pose::Identity();  ///< the session's world frame offset
  double path_length = 0;           ///< m
  double max_error = 0;             ///< m, max |p_est - p_true| before the offset
  double end_error = 0;             ///< m
};

/// Odometry-like drift: yaw-rate bias, scale error, vertical drift and a yaw random walk
/// integrated along the path, scaled so the max position error is `percent` of the path
/// length, then expressed in a random world frame (any yaw, offset in [min, max]).
DriftResult ApplyDrift(const std::vector<Pose>& T_asset_lidar, const DriftOptions& options);

}  // namespace vlma::sim
