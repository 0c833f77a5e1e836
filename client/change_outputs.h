#pragma once
/// Files written by `vlma changes` (all in the reference session's world frame, like
/// aligned_trajectory.tum): changes.json, change_map.ply, changes.png and the before/after
/// image pair of every change.

#include <filesystem>
#include <string>
#include <vector>

#include "align/changes/detect.h"
#include "core/status.h"
#include "io/session.h"

namespace vlma::cli {

/// Where the before/after images of each change were written (file names, empty if none).
struct ChangeImages {
  std::string before, after;
};

/// changes.json: {"frame", "method", "reference", "target", "summary", "stages",
/// "changes": [{id, kind, center [x,y,z], from_center, bbox {min, max}, area_m2, volume_m3,
/// max_depth_m | max_height_m, magnitude_m, mean_distance_m, lod_m, confidence, cores,
/// open_cores, reference_time_ns, target_time_ns, before_image, after_image}]}.
Status WriteChangesJson(const std::filesystem::path& path, const changes::ChangeReport& report,
                        const std::string& reference, const std::string& target, const std::string& frame,
                        const std::vector<ChangeImages>& images);
/// changes::ChangeMapPlyBytes (align/changes/change_map_ply.h) written to `path`: x y z nx ny nz (float), distance_m,
/// lod_m (float; NaN for open cores), change_id (int; -1 none), significant, open (uchar).
Status WriteChangeMapPly(const std::filesystem::path& path, const std::vector<changes::CorePoint>& cores);
/// Top-down heat map: compared cores grey, significant ones blue (loss) to red (gain) by
/// magnitude, open ones hatched darker, each change circled and numbered.
Status WriteChangesFigure(const std::filesystem::path& path, const changes::ChangeReport& report,
                          const std::string& caption);
/// For each change, the session image that shows it best (align/changes/views.h), marked,
/// written as DIR/change_<id>_<suffix>.jpg. `T_frame_lidar` places the session's images.
/// Sessions without images or calibration write nothing (empty names).
std::vector<std::string> WriteChangeViews(const std::filesystem::path& dir, const changes::ChangeReport& report,
                                          const Session& session, const Trajectory& T_frame_lidar, bool before);

}  // namespace vlma::cli
