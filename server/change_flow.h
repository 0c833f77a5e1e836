#pragma once
/// Change detection and timelines over the archive (no gRPC types): the glue between the
/// engine (align/changes/detect.h, timeline.h) and the stored sessions and alignments.
///
/// Frames: every session is placed in its asset's frame by its stored alignment
/// (T_asset_lidar(t) = T_asset_session(t) * T_world_lidar(t); identity for the root); every
/// stored change and timeline is in the asset frame, metres.
///
/// Reference choice (the "latest earlier session covering the place", kept simple): the
/// session's changes are computed against ONE reference: the explicit one when given,
/// otherwise the latest session of the same asset that is placed (ROOT or ALIGNED) and
/// earlier in the API's session order (capture time, then id) whose asset-frame lidar path
/// passes within overlap_m of the session's. A session with no such earlier session gets no
/// report (not an error). Places that the chosen reference did not see are not compared
/// (the engine's visibility test): an earlier session covering only those is not consulted.
///
/// The registration term of the LoD comes from the alignment's pose covariance when the
/// archive stores one; this build's archive has none, so ChangeSessionInput::covariance
/// stays empty (the hook: ReferenceInput / TargetInput in change_flow.cpp).
///
/// Thread safety: the functions may run concurrently (Archive is thread-safe).

#include <atomic>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "align/changes/detect.h"
#include "align/changes/timeline.h"
#include "core/status.h"
#include "io/trajectory.h"
#include "storage/archive.h"

namespace vlma::server {

struct ArchiveChangeOptions {
  changes::ChangeOptions engine;  ///< the detector's options (its cancel is set here)
  double overlap_m = 5.0;         ///< a reference's lidar path must pass this close to the target's, metres
  double max_seconds = 600.0;     ///< detection stops (RESOURCE_EXHAUSTED) after this long, seconds
  Status Validate() const;        ///< INVALID_ARGUMENT naming the field
};

struct ArchiveChangeResult {
  std::int64_t reference_session_id = 0;  ///< 0: no earlier overlapping session (nothing stored)
  std::int64_t report_id = 0;
  size_t changes = 0, cores = 0;
  double median_lod_m = 0.0;
  double seconds = 0.0;                   ///< wall time of detection + storing
  std::string message;                    ///< one line for the job's message
};

/// The session's lidar poses in the asset frame at its trajectory stamps. FAILED_PRECONDITION
/// when the session is not placed (not ROOT or ALIGNED).
Result<Trajectory> AssetLidarTrajectory(Archive& archive, const SessionRecord& session);

/// The reference the automatic choice above picks for `session` (0: none).
Result<std::int64_t> ChooseChangeReference(Archive& archive, const SessionRecord& session, double overlap_m);

/// Computes the changes of `session_id` against `reference_id` (0: ChooseChangeReference)
/// and stores them (Archive::StoreChangeReport, with the before/after keyframe thumbnails).
/// INVALID_ARGUMENT for a reference that is the session, of another asset or not placed;
/// FAILED_PRECONDITION when the session is not placed; CANCELLED when `cancel` is set;
/// RESOURCE_EXHAUSTED after options.max_seconds; the engine's errors.
Result<ArchiveChangeResult> DetectChangesInArchive(Archive& archive, std::int64_t session_id,
                                                   std::int64_t reference_id, const ArchiveChangeOptions& options,
                                                   std::int64_t job_id = 0,
                                                   const changes::ChangeProgress& progress = {},
                                                   const std::atomic<bool>* cancel = nullptr);

/// The timeline of a point of the asset over every placed session (align/changes/timeline.h).
/// `sessions` receives the sessions in input order (Timeline entries index into it).
/// NOT_FOUND for an unknown asset; the engine's INVALID_ARGUMENT for bad points / radii.
Result<changes::Timeline> TimelineInArchive(Archive& archive, std::int64_t asset_id, const Eigen::Vector3d& point,
                                            const changes::TimelineOptions& options,
                                            std::vector<SessionRecord>* sessions);

}  // namespace vlma::server
