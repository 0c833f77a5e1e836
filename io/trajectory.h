#pragma once
/// Timestamped trajectories (T_world_lidar poses in one session's world frame) and
/// readers/writers for TUM, KITTI and EuRoC files.
/// Quaternion orders: TUM is xyzw, EuRoC is wxyz. KITTI has no timestamps and gives cam0
/// poses; lidar poses are inv(Tr) * P * Tr with Tr = T_cam0_lidar.
/// Value type; const methods are thread-safe.

#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "core/status.h"
#include "core/types.h"

namespace vlma {

struct Trajectory {
  std::vector<TimeNs> stamps;  ///< strictly increasing
  std::vector<Pose> poses;     ///< T_world_lidar, same length as stamps

  size_t size() const { return stamps.size(); }
  bool empty() const { return stamps.empty(); }
  TimeNs begin_time() const { return stamps.front(); }
  TimeNs end_time() const { return stamps.back(); }

  /// Pose at time t: linear interpolation of translation + SLERP between the neighbouring
  /// poses; exact at samples. OUT_OF_RANGE naming t and the span when t lies outside
  /// [begin_time, end_time]; FAILED_PRECONDITION on an empty trajectory.
  Result<Pose> At(TimeNs t) const;
  /// Index of the sample nearest to t (trajectory must be non-empty).
  size_t NearestIndex(TimeNs t) const;
  /// Distance travelled along the positions, metres.
  double PathLength() const;
  /// Checks sizes, strictly increasing stamps and valid (finite, orthonormal) poses.
  Status Validate() const;
};

/// TUM: one pose per line "t tx ty tz qx qy qz qw" (t in seconds, decimal; parsed exactly
/// to ns). '#' comments and blank lines are skipped. Errors name file:line and the field.
/// Quaternions must be unit within 1e-3 (then renormalised): a clearly non-unit one is an error.
Result<Trajectory> ReadTum(const std::filesystem::path& path);
Result<Trajectory> ParseTum(const std::string& text, const std::string& source_name);

/// One problem on one line of a trajectory file (for loaders that report every problem).
struct TrajectoryIssue {
  int line = 0;        ///< 1-based
  std::string field;   ///< e.g. "qw", "timestamp", "quaternion"; empty for whole-line problems
  std::string message; ///< without the "file:line: field" prefix
};
/// Like ParseTum but does not stop at the first problem: every bad line is listed in
/// `issues` and left out; a line whose stamp does not increase is listed and left out, so
/// the result is always strictly increasing (and may be empty).
Trajectory ParseTumLenient(const std::string& text, std::vector<TrajectoryIssue>* issues);
Status WriteTum(const std::filesystem::path& path, const Trajectory& trajectory);

/// KITTI poses: 12 numbers per line (3x4 row-major, cam0 poses). Timestamps come from
/// `times_path` (one value in seconds per line) if given, otherwise i * 0.1 s.
/// If T_cam0_lidar is given, poses are converted to lidar poses: inv(Tr) * P * Tr.
Result<Trajectory> ReadKitti(const std::filesystem::path& path,
                             const std::optional<std::filesystem::path>& times_path = {},
                             const std::optional<Pose>& T_cam0_lidar = {});
Status WriteKitti(const std::filesystem::path& path, const Trajectory& trajectory);
/// KITTI calibration "Tr: 12 numbers" (or "Tr_velo_to_cam: ...") -> T_cam0_lidar.
Result<Pose> ReadKittiVeloToCam(const std::filesystem::path& path);

/// EuRoC CSV: "ts[ns], px, py, pz, qw, qx, qy, qz[, ...]" (wxyz!), header line starting '#'.
Result<Trajectory> ReadEuroc(const std::filesystem::path& path);
Status WriteEuroc(const std::filesystem::path& path, const Trajectory& trajectory);

/// Dispatch on extension / content: .tum/.txt with 8 columns -> TUM, 12 columns -> KITTI,
/// .csv -> EuRoC.
Result<Trajectory> ReadTrajectory(const std::filesystem::path& path);

}  // namespace vlma
