#pragma once
/// Evaluation metrics for an alignment: map density (CloudCompare), point-to-point cloud
/// error, absolute pose error (APE, as evo computes it) and the ATE of an aligned target
/// trajectory against where the drifting reference frame truly puts it.
///
/// Units: metres, seconds (options), nanoseconds (trajectory stamps). Densities are in
/// points / m^2 (surface) and points / m^3 (volume).
/// Frames follow core/types.h: T_a_b maps points in frame b into frame a.
/// Thread safety: every function is pure (inputs are const, nothing is cached) and safe to
/// call concurrently. Density and point-to-point errors run in parallel (OpenMP) internally;
/// their results do not depend on the number of threads.
/// Errors: invalid input (empty clouds/trajectories, bad options, nothing to evaluate) is
/// INVALID_ARGUMENT with a message naming the problem; nothing is asserted.

#include <array>
#include <cstddef>
#include <limits>
#include <string>

#include "core/status.h"
#include "core/types.h"
#include "io/covariance.h"
#include "io/pointcloud.h"
#include "io/trajectory.h"

namespace vlma {

// ------------------------------------------------------------------------------- density

/// CloudCompare-style local density of a (merged reference + aligned target) map.
struct DensityStats {
  double asd = 0.0;     ///< average surface density, points / m^2: mean of N / (pi R^2)
  double avd = 0.0;     ///< average volume density, points / m^3: mean of N / (4/3 pi R^3)
  double radius = 0.0;  ///< R, metres (as requested)
  size_t points = 0;    ///< points averaged over (finite points of the input)
  double mean_neighbors = 0.0;     ///< mean N (each point counts itself, so >= 1)
  size_t skipped_non_finite = 0;   ///< input points ignored because a coordinate is NaN/inf
};

/// For every finite point p counts N(p) = #{q : |q - p| <= R}, INCLUDING p itself (as
/// CloudCompare does), and averages N / (pi R^2) (ASD) and N / (4/3 pi R^3) (AVD) over all
/// points. Hence AVD / ASD = 3 / (4 R) exactly (3.75 at R = 0.2 m).
/// Density depends on the sampling: to compare maps, downsample them the same way first
/// (e.g. VoxelDownsample with the same voxel size) and use the same radius.
/// Distances are evaluated in float (KdTree), relative to the cloud's centroid.
/// INVALID_ARGUMENT if radius is not finite and > 0, if the cloud has no finite point, or if
/// it has more than KdTree::kMaxPoints points.
Result<DensityStats> ComputeDensity(const PointCloud& merged, double radius = 0.2);

// ------------------------------------------------------------------- point-to-point error

/// Diagnostics of PointToPointError.
struct PointToPointInfo {
  size_t used = 0;                ///< target points whose nearest reference point counted
  size_t skipped_far = 0;         ///< target points with no reference point within max_distance
  size_t skipped_non_finite = 0;  ///< non-finite points (target or reference) ignored
  double mean = 0.0;              ///< metres, the returned value
  double rmse = 0.0;              ///< metres
  double median = 0.0;            ///< metres
  double max = 0.0;               ///< metres
};

/// Mean over aligned target points (already in the reference frame) of the distance to the
/// nearest reference point, metres. Target points whose nearest reference point is farther
/// than max_distance (metres; infinity = keep all) are left out of the mean and counted in
/// info->skipped_far. `info` (optional) receives counts and further statistics.
/// INVALID_ARGUMENT if either cloud has no finite point, the reference has more than
/// KdTree::kMaxPoints points, max_distance is NaN or <= 0, or no target point is within
/// max_distance.
Result<double> PointToPointError(const PointCloud& aligned_target, const PointCloud& reference,
                                 double max_distance = std::numeric_limits<double>::infinity(),
                                 PointToPointInfo* info = nullptr);

// --------------------------------------------------------------------------------- APE

struct ApeOptions {
  /// Poses are paired when their stamps differ by at most this, seconds (inclusive, like
  /// evo's max_diff). Must be finite and >= 0.
  double max_time_difference_s = 0.01;
  enum class Alignment {
    kNone,  ///< compare positions as given
    kSE3,   ///< first align the estimate to the reference: Umeyama on paired positions,
            ///< rotation + translation, no scale (evo's --align)
  };
  Alignment alignment = Alignment::kNone;
};

/// Translation-part APE statistics, metres (evo's "APE w.r.t. translation part").
struct ApeStats {
  double rmse = 0.0;
  double mean = 0.0;
  double median = 0.0;  ///< mean of the two middle values for an even count (numpy)
  double std = 0.0;     ///< population standard deviation (numpy ddof = 0)
  double min = 0.0;
  double max = 0.0;
  size_t pairs = 0;     ///< number of evaluated pose pairs (= number of errors)
  /// Alignment mode used: "none", "se3_umeyama" (ComputeApe) or "reference_local"
  /// (ComputeAlignedAte).
  std::string alignment;
  /// Transform applied to the estimate before comparing (T_ref_est from Umeyama for kSE3;
  /// identity otherwise).
  Pose alignment_transform = Pose::Identity();
};

/// Name of an alignment mode as reported in ApeStats::alignment.
const char* AlignmentName(ApeOptions::Alignment alignment);

/// APE as evo computes it. Every estimate pose is paired with the reference pose of nearest
/// stamp if |dt| <= max_time_difference_s (a reference pose may pair with several estimate
/// poses; unpaired estimate poses are ignored). evo iterates over the shorter of the two
/// trajectories; the result is the same whenever the estimate is not longer than the
/// reference. For kSE3 the Umeyama transform is estimated from the paired positions and
/// applied to the estimate. Error of a pair = |p_est - p_ref|.
/// INVALID_ARGUMENT if a trajectory is empty or invalid (Trajectory::Validate), the options
/// are invalid, no pose pairs, or (kSE3) the paired positions are degenerate (fewer than 3
/// pairs or all collinear).
Result<ApeStats> ComputeApe(const Trajectory& estimate, const Trajectory& reference,
                            const ApeOptions& options = {});

// ------------------------------------------------------------------- aligned-target ATE

struct AlignedAteOptions {
  /// Metres. Only target poses whose TRUE position lies within this of the reference's true
  /// path (its nearest paired reference sample) are evaluated. Must be > 0 (inf allowed).
  double max_distance = 5.0;
  /// Seconds, inclusive. Tolerance for pairing by nearest stamp: aligned target with target
  /// truth, and reference estimate with reference truth. Finite and >= 0.
  double max_time_difference_s = 0.01;
  /// Metres, >= 0. A reference pass counts for a target pose when its nearest sample is
  /// within (distance to the nearest reference sample + pass_margin_m) of the pose.
  double pass_margin_m = 1.0;
  /// Seconds, > 0. Reference samples near a pose that are more than this apart in time
  /// belong to different passes (a loop's start and end, an aisle walked twice).
  double pass_min_gap_s = 10.0;
  /// Metres, > 0. A pose is ambiguous when the truths of its passes differ by more (the
  /// reference's own map disagrees with itself there by its drift).
  double ambiguity_tolerance_m = 0.05;
};

/// One evaluated target pose.
struct AtePose {
  TimeNs stamp = 0;                 ///< target stamp
  double error_m = 0;               ///< position error against the pass that agrees best
  double rotation_error_deg = 0;    ///< rotation error against that pass, degrees
  /// The same errors as vectors in the reference world frame: p_aligned - p_truth (m) and
  /// Log(R_aligned R_truth^T) (rad; the left perturbation of io/covariance.h, so a pose
  /// covariance can be checked against them).
  Eigen::Vector3d position_error = Eigen::Vector3d::Zero();
  Eigen::Vector3d rotation_error = Eigen::Vector3d::Zero();
  double nearest_pass_error_m = 0;  ///< against the pass of the nearest reference sample
  double reference_distance_m = 0;  ///< true distance to the nearest reference sample
  int passes = 1;                   ///< reference passes near the pose
  double pass_spread_m = 0;         ///< largest distance between two passes' truths
  bool ambiguous = false;           ///< pass_spread_m > ambiguity_tolerance_m
};

/// ApeStats of the evaluated target poses (pairs = evaluated poses, alignment =
/// "reference_local"; every pose against the pass that agrees best) plus what was left out,
/// the same statistics over the unambiguous and the ambiguous poses only, and rotation.
struct AlignedAteStats : ApeStats {
  size_t skipped_far = 0;       ///< target poses farther than max_distance from the reference path
  size_t skipped_unpaired = 0;  ///< aligned target poses with no target truth within tolerance
  size_t reference_pairs = 0;   ///< reference estimate samples paired with reference truth
  size_t ambiguous_poses = 0;   ///< evaluated poses whose reference passes disagree
  ApeStats unambiguous;         ///< over poses with one pass or agreeing passes (pairs 0: none)
  ApeStats ambiguous;           ///< over the ambiguous poses, each against its best pass
  ApeStats nearest_pass;        ///< every pose against its nearest reference sample's pass
  double rotation_rmse_deg = 0, rotation_max_deg = 0;
  std::vector<AtePose> poses;   ///< every evaluated pose, in aligned-target order
};

/// ATE of an aligned target trajectory in the reference session's world frame, measured
/// against where the (itself drifting) reference estimate puts the target:
///   aligned_target      T_refworld_target (the alignment's output), stamps t
///   target_truth        T_asset_target (ground truth, any world frame "asset")
///   reference_estimate  T_refworld_ref (the reference session's own SLAM estimate)
///   reference_truth     T_asset_ref (ground truth in the same asset frame as target_truth;
///                       may have more samples than reference_estimate)
/// Reference estimate samples are paired with reference truth by nearest stamp within
/// tolerance. For each aligned target pose (target truth by nearest stamp within tolerance),
/// d = the true distance to the nearest paired reference sample; if d > max_distance the
/// pose is skipped. The reference samples within d + pass_margin_m, split into passes where
/// their stamps jump by more than pass_min_gap_s, each give a truth from their sample j
/// nearest the pose:
///   C_j = T_refworld_ref_est(j) * inv(T_asset_ref_true(j))   (local estimate-vs-truth)
///   truth_j = C_j * T_asset_target(t),   error_j = |p_aligned - p_truth_j|.
/// A reference that passes a place twice disagrees with itself by its drift between the
/// passes; an alignment to either pass is right, so the pose's error is the smallest
/// error_j, and the pose is flagged ambiguous when the passes' truths differ by more than
/// ambiguity_tolerance_m. With one pass this is the nearest sample's truth.
/// INVALID_ARGUMENT if a trajectory is empty or invalid, the options are invalid, no
/// reference estimate sample pairs with reference truth, or no target pose gets evaluated
/// (the message gives the skip counts).
Result<AlignedAteStats> ComputeAlignedAte(const Trajectory& aligned_target,
                                          const Trajectory& target_truth,
                                          const Trajectory& reference_estimate,
                                          const Trajectory& reference_truth,
                                          const AlignedAteOptions& options = {});

// ------------------------------------------------------------------ covariance coverage

/// How well per-pose covariances (io/covariance.h: over [position (m); rotation (rad, left
/// perturbation)] in the aligned frame) describe the true errors of ComputeAlignedAte: the
/// fraction of poses inside the 95 % bound. Calibrated: all near 0.95, NEES near 1.
struct CovarianceCoverage {
  size_t poses = 0;       ///< evaluated poses that have a covariance (nearest stamp within tolerance)
  double position = 0;    ///< fraction with e^T P^-1 e <= chi2_3(0.95) = 7.815 (P: 3x3 position block)
  double rotation = 0;    ///< the same with the rotation error and block
  std::array<double, 3> position_axis{};  ///< fraction with |e_i| <= 1.96 sigma_i, x y z
  std::array<double, 3> rotation_axis{};  ///< the same about x y z
  double position_nees = 0, rotation_nees = 0;  ///< mean e^T P^-1 e / 3 (1 when calibrated)
  /// Per AtePose of the input, in its order: the squared Mahalanobis distances (NaN: no
  /// covariance; inf: a covariance that is not positive definite).
  std::vector<double> position_d2, rotation_d2;
  std::vector<double> sigma_m;  ///< sqrt(trace(P) / 3) of each pose counted, m
};

/// INVALID_ARGUMENT for a bad tolerance, mismatched sizes, or no evaluated pose with a
/// covariance. Covariance stamps must be increasing (as ReadCovarianceCsv checks).
Result<CovarianceCoverage> ComputeCovarianceCoverage(const AlignedAteStats& ate, const PoseCovariances& covariances,
                                                     double max_time_difference_s = 0.01);

}  // namespace vlma
