#pragma once
/// Per-pose uncertainty of a trajectory as a CSV file (`vlma align` writes
/// aligned_covariance.csv beside aligned_trajectory.tum; the server exports it with
/// --with-covariance). One row per pose:
///   stamp_ns, sigma_x_m, sigma_y_m, sigma_z_m, sigma_rx_deg, sigma_ry_deg, sigma_rz_deg,
///   c00, c01, ..., c05, c11, ..., c55   (the 21 upper-triangle entries, row-major)
/// The covariance is over [position (m, frame axes); rotation (rad, frame axes, left
/// perturbation: R_true = Exp(dtheta) R)] of the pose T_frame_lidar; the sigmas are the
/// square roots of its diagonal (rotation in degrees) for people and spreadsheets.
/// Errors name file:line and the column. Pure functions.

#include <filesystem>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "core/status.h"
#include "core/types.h"

namespace vlma {

struct PoseCovariances {
  std::vector<TimeNs> stamps;  ///< strictly increasing
  std::vector<Eigen::Matrix<double, 6, 6>> covariance;  ///< symmetric, one per stamp
};

/// sqrt(trace / 3) of the position block, m, and of the rotation block, degrees: one figure
/// per pose for tables and summaries.
double PositionSigmaM(const Eigen::Matrix<double, 6, 6>& covariance);
double RotationSigmaDeg(const Eigen::Matrix<double, 6, 6>& covariance);

/// Median and largest PositionSigmaM, median RotationSigmaDeg over poses (0 when empty).
struct CovarianceSummary {
  double median_sigma_m = 0, max_sigma_m = 0, median_sigma_deg = 0;
};
CovarianceSummary SummarizeCovariances(const std::vector<Eigen::Matrix<double, 6, 6>>& covariance);

std::string FormatCovarianceCsv(const PoseCovariances& c);
Status WriteCovarianceCsv(const std::filesystem::path& path, const PoseCovariances& c);
/// INVALID_ARGUMENT (file:line, column) for a bad header, wrong column count, a non-number,
/// non-increasing stamps or a matrix with a negative diagonal.
Result<PoseCovariances> ParseCovarianceCsv(const std::string& text, const std::string& source_name);
Result<PoseCovariances> ReadCovarianceCsv(const std::filesystem::path& path);

}  // namespace vlma
