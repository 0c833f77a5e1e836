#pragma once
/// The archive's change reports (Archive::StoreChangeReport and friends, storage/archive.h):
/// per (target session, reference session) the changes found in the target against the
/// reference (align/changes/detect.h), in the asset frame, with their before/after
/// thumbnails, and the compared core points (the change map).

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Geometry>

#include "align/changes/detect.h"
#include "core/types.h"

namespace vlma {

/// JPEG thumbnails of the keyframes nearest a change's reference_time (before) and
/// target_time (after); either may be empty (a lidar-only session).
struct ChangeThumbnails {
  std::vector<std::uint8_t> before_jpeg, after_jpeg;
};

struct NewChangeReport {
  std::int64_t reference_session_id = 0;  ///< same asset, not the target itself
  std::int64_t job_id = 0;                ///< the job that computed it; 0 = none
  /// changes and cores in the asset frame; change ids must be 0..n-1 in order and every
  /// core's change_id in [-1, n).
  changes::ChangeReport report;
  std::vector<ChangeThumbnails> thumbnails;  ///< empty, or one per change
};

struct ChangeReportRecord {
  std::int64_t id = 0;
  std::int64_t session_id = 0;            ///< the target
  std::int64_t reference_session_id = 0;
  std::int64_t job_id = 0;
  TimeNs created_at = 0;
  std::string method;                     ///< changes::ChangeMethodName
  std::int64_t changes = 0;               ///< changes in it
  std::int64_t map_points = 0;            ///< core points of its change map
  std::int64_t measured_cores = 0, open_loss_cores = 0, open_gain_cores = 0, unseen_cores = 0;
  double median_lod_m = 0.0, median_registration_sigma_m = 0.0, total_ms = 0.0;
};

struct ChangeRecord {
  std::int64_t id = 0;                    ///< archive-wide change id (never reused)
  std::int64_t report_id = 0;
  std::int64_t session_id = 0;            ///< the target of its report
  std::int64_t reference_session_id = 0;
  TimeNs created_at = 0;                  ///< of its report
  changes::Change change;                 ///< change.id = its index in the report
  ChangeThumbnails thumbnails;            ///< GetChange only (ListChanges leaves them empty)
};

/// ListChanges: asset_id is required; the other fields narrow it (unset / 0 = any).
struct ChangeFilter {
  std::int64_t asset_id = 0;
  std::int64_t session_id = 0;            ///< the target
  std::int64_t reference_session_id = 0;
  /// Changes whose bounding box intersects this box (asset frame, metres; min <= max, finite).
  std::optional<Eigen::AlignedBox3d> region;
  double min_area_m2 = 0.0;
  double min_magnitude_m = 0.0;           ///< Change::magnitude_m (open changes have 0)
  std::optional<changes::ChangeKind> kind;
  std::int64_t after_id = 0;              ///< ids > after_id only (pagination)
  std::int64_t limit = 0;                 ///< > 0: at most this many; 0: all
};

}  // namespace vlma
