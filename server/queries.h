#pragma once
/// The read side of vlma-server: alignment results, exports, asset history and
/// observation queries, computed from the Archive (storage/archive.h) into vlma.v1
/// messages. Errors: NOT_FOUND unknown ids / asset names, INVALID_ARGUMENT bad fields
/// (named), FAILED_PRECONDITION when a session lacks the alignment a frame needs.
///
/// Frames (ExportTrajectory, ExportMap): every pose is T_frame_lidar(t) at a trajectory
/// stamp t of the session, from its own T_world_lidar(t):
///   "session"       T_world_lidar(t) as uploaded;
///   "asset"         T_asset_session(t) * T_world_lidar(t) (T_asset_session = identity for
///                   the root session, the stored spline for an aligned one);
///   "session:<id>"  another session O of the same asset (both placed in the asset frame):
///                   inv(T_asset_O(t_O)) * T_asset_lidar(t), where t_O is the stamp of O's
///                   trajectory sample nearest *in position* (asset frame) to the pose:
///                   O's alignment is taken at the place, not the time, since the two
///                   clocks are unrelated. For O = the session itself: its own world.
/// Thread safety: reentrant (the Archive is thread-safe).

#include <cstdint>
#include <functional>
#include <string>

#include "core/status.h"
#include "storage/archive.h"
#include "vlma/v1/vlma.pb.h"

namespace vlma::server {

/// The session's stored alignment (a ROOT answer is synthesised for the root session,
/// which has none stored). NOT_FOUND when the session has no alignment yet.
Result<v1::Alignment> BuildAlignment(Archive& archive, std::int64_t session_id);

/// The session id of an export frame "session:<id>" (decimal, 1..2^63-1); 0 for "asset",
/// "session" and "". INVALID_ARGUMENT naming the frame otherwise (unknown names, ids that
/// are not numbers or out of range).
Result<std::int64_t> FrameSessionId(const std::string& frame);

Result<v1::ExportTrajectoryResponse> ExportTrajectory(Archive& archive, const v1::ExportTrajectoryRequest& request);

/// A binary little-endian PLY (x y z float32) of every scan of the session placed with
/// T_frame_lidar at its stamp, voxel-downsampled (align/voxel.h) to voxel_m (<= 0: the
/// given default). `cancelled` is polled between scans (CANCELLED when true).
struct PlyMap {
  std::string bytes;
  std::uint64_t points = 0;
  std::string frame;  ///< resolved frame name
};
Result<PlyMap> BuildMapPly(Archive& archive, const v1::ExportMapRequest& request, double default_voxel_m,
                           const std::function<bool()>& cancelled);

/// Sessions of the asset by capture time; for ROOT / ALIGNED ones T_asset_session at the
/// middle of the session's span and the largest displacement of the trajectory between
/// the time-varying T_asset_session(t) and that summary: max_t |T(t) p(t) - T_mid p(t)|
/// for the lidar positions p(t) in the session world, metres.
Result<v1::AssetHistory> BuildHistory(Archive& archive, const std::string& asset);

/// Per placed session its best view of the query point among the (image) keyframes whose
/// camera centre lies within radius_m of it: the nearest keyframe that sees the point
/// (in_camera_view: it projects inside the image, in front of the camera, with
/// T_asset_camera = T_asset_lidar * T_lidar_camera), else the nearest one. Lidar-only
/// sessions report the lidar pose and in_camera_view = false. max_sessions keeps the
/// nearest sessions; the answer is ordered by capture time.
Result<v1::FindObservationsResponse> FindObservations(Archive& archive, const v1::FindObservationsRequest& request);

/// Sessions of an asset ordered as the API lists them: capture time, then id.
Result<std::vector<SessionRecord>> SessionsByCaptureTime(Archive& archive, std::int64_t asset_id);

/// The job id stored with an alignment (quality.figures["job_id"]), 0 if none.
std::int64_t AlignmentJobId(const AlignmentRecord& record);

}  // namespace vlma::server
