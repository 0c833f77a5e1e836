#pragma once
/// Files written by `vlma align`: matches.csv, report.json, relative_trajectory.tum,
/// pose_support.csv, aligned_covariance.csv, merged_map.ply and alignment.png (top-down figure). All in the
/// reference world frame.

#include <filesystem>
#include <string>
#include <vector>

#include "align/pipeline.h"
#include "core/status.h"
#include "io/pointcloud.h"
#include "io/session.h"

namespace vlma::cli {

Status WriteMatchesCsv(const std::filesystem::path& path, const AlignmentResult& r);
Status WriteReportJson(const std::filesystem::path& path, const AlignmentResult& r,
                       const std::string& reference, const std::string& target);
Status WriteRelativeTrajectory(const std::filesystem::path& path, const AlignmentResult& r);
/// One row per aligned pose: target_time_s, status (supported | extrapolated | unsupported),
/// gap_s (to the nearest accepted relative pose; -1 = none), sigma_m (empty = unknown).
Status WritePoseSupportCsv(const std::filesystem::path& path, const AlignmentResult& r);
/// aligned_covariance.csv (io/covariance.h): one row per aligned pose. INTERNAL when the
/// result has no covariance per aligned pose (check r.uncertainty.valid first).
Status WriteCovarianceCsv(const std::filesystem::path& path, const AlignmentResult& r);
/// Reference map (grey-green) + aligned target map (blue), PLY with colours.
Status WriteMergedMap(const std::filesystem::path& path, const PointCloud& reference_map,
                      const PointCloud& target_map);
/// Top-down view: reference map and trajectory, target before (raw) and after alignment,
/// accepted matches.
struct LabelledTrajectory {
  std::string label;
  Trajectory trajectory;
};
/// Top-down figure of several trajectories in one frame (e.g. an asset's sessions), with an
/// optional map underneath (grey) and a caption.
Status WriteTrajectoriesFigure(const std::filesystem::path& path, const std::vector<LabelledTrajectory>& trajectories,
                               const PointCloud* map, const std::string& caption);

Status WriteAlignmentFigure(const std::filesystem::path& path, const PointCloud& reference_map,
                            const Trajectory& reference, const Trajectory& target_before,
                            const AlignmentResult& r);

}  // namespace vlma::cli
