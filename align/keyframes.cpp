#include "align/keyframes.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "core/se3.h"

namespace vlma {
namespace {

bool InSpan(const Trajectory& trajectory, TimeNs t) {
  return !trajectory.empty() && t >= trajectory.begin_time() && t <= trajectory.end_time();
}

/// Poses T_world_sensor = T_world_lidar(t) * T_lidar_sensor at the given files' stamps;
/// every index must lie in the trajectory span.
std::vector<Pose> PosesAt(const Trajectory& trajectory, const std::vector<StampedFile>& files,
                          const std::vector<size_t>& indices, const Pose& T_lidar_sensor) {
  std::vector<Pose> poses;
  poses.reserve(indices.size());
  for (const size_t i : indices) {
    Result<Pose> T_world_lidar = trajectory.At(files[i].stamp);
    // Callers pass in-span indices only, so At cannot fail here.
    poses.push_back(T_world_lidar.ok() ? *T_world_lidar * T_lidar_sensor : Pose::Identity());
  }
  return poses;
}

std::vector<size_t> Pick(const std::vector<size_t>& indices, const std::vector<size_t>& which) {
  std::vector<size_t> out;
  out.reserve(which.size());
  for (const size_t k : which) out.push_back(indices[k]);
  return out;
}

}  // namespace

Status KeyframeOptions::Validate() const {
  if (std::isnan(max_image_rate_hz) || max_image_rate_hz <= 0.0) {
    return InvalidArgument("KeyframeOptions.max_image_rate_hz must be > 0 Hz (infinity allowed), got " +
                           std::to_string(max_image_rate_hz));
  }
  if (!std::isfinite(min_distance) || min_distance < 0.0) {
    return InvalidArgument("KeyframeOptions.min_distance must be finite and >= 0 m, got " +
                           std::to_string(min_distance));
  }
  if (!std::isfinite(min_angle_deg) || min_angle_deg < 0.0 || min_angle_deg > 180.0) {
    return InvalidArgument("KeyframeOptions.min_angle_deg must be in [0, 180] deg, got " +
                           std::to_string(min_angle_deg));
  }
  return Status::Ok();
}

std::vector<size_t> SelectImagesByRate(const Session& session, double max_rate_hz) {
  std::vector<size_t> kept;
  if (std::isnan(max_rate_hz) || max_rate_hz <= 0.0) return kept;
  const bool unlimited = std::isinf(max_rate_hz);
  // Integer nanoseconds: absolute stamps (~1.7e18) do not fit a double's mantissa.
  const double period_s = unlimited ? 0.0 : 1.0 / max_rate_hz;
  constexpr double kMaxPeriodNs = 1e18;  // slower than one image per ~30 years: first only
  const TimeNs period = static_cast<TimeNs>(std::llround(std::min(period_s * 1e9, kMaxPeriodNs)));
  const TimeNs tolerance = period / 10;

  TimeNs slot = 0;  // nominal time of the last kept image
  for (size_t i = 0; i < session.images.size(); ++i) {
    const TimeNs t = session.images[i].stamp;
    if (!InSpan(session.trajectory, t)) continue;
    if (!kept.empty() && !unlimited) {
      if (t - slot < period - tolerance) continue;
      slot = std::max(slot + period, t - tolerance);
    } else {
      slot = t;
    }
    kept.push_back(i);
  }
  return kept;
}

std::vector<size_t> SelectByMotion(const std::vector<Pose>& poses, double min_distance,
                                   double min_angle_deg) {
  std::vector<size_t> keyframes;
  if (poses.empty()) return keyframes;
  keyframes.push_back(0);
  for (size_t i = 1; i < poses.size(); ++i) {
    const Pose T_last_current = poses[keyframes.back()].inverse() * poses[i];
    if (TranslationNorm(T_last_current) > min_distance ||
        RotationAngleDeg(T_last_current) > min_angle_deg) {
      keyframes.push_back(i);
    }
  }
  return keyframes;
}

std::vector<size_t> SelectKeyframes(const Session& session, const KeyframeOptions& options) {
  if (!options.Validate().ok()) return {};
  const std::vector<size_t> candidates = SelectImagesByRate(session, options.max_image_rate_hz);
  const Pose T_lidar_camera =
      session.calibration ? session.calibration->T_lidar_camera : Pose::Identity();
  const std::vector<Pose> poses =
      PosesAt(session.trajectory, session.images, candidates, T_lidar_camera);
  return Pick(candidates, SelectByMotion(poses, options.min_distance, options.min_angle_deg));
}

std::vector<size_t> SelectScanKeyframes(const Session& session, const KeyframeOptions& options) {
  if (!options.Validate().ok()) return {};
  std::vector<size_t> candidates;
  for (size_t i = 0; i < session.scans.size(); ++i) {
    if (InSpan(session.trajectory, session.scans[i].stamp)) candidates.push_back(i);
  }
  const std::vector<Pose> poses =
      PosesAt(session.trajectory, session.scans, candidates, Pose::Identity());
  return Pick(candidates, SelectByMotion(poses, options.min_distance, options.min_angle_deg));
}

}  // namespace vlma
