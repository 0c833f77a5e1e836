#pragma once
/// Robust filtering of relative poses between two sessions' world frames.
///
/// Input: N measurements of T_ref_target (maps target-world points into the reference
/// world), each taken at a target time. The true relative trajectory is not rigid: SLAM
/// drift in both sessions makes it vary slowly with time. Registration failures (wrong
/// place, wrong local minimum) add gross outliers, possibly many of them.
///
/// Method (documented choice: drift-tolerant global consensus, then windowed refinement):
///  1. Hypotheses. Every measurement i is a hypothesis. Measurement j supports it when
///       rotation:    angle(R_i^T R_j)                      <= tol_rot(|t_i - t_j|)
///       translation: |T_i * p_j - T_j * p_j|  (metres)      <= tol_trans(|t_i - t_j|)
///     where p_j is the target-world point the measurement was observed at (anchor) and the
///     tolerances grow linearly with the time gap (drift rate), capped. Measuring the
///     translation at the anchor makes it independent of where the world origins are (a
///     small rotation error does not turn into metres far from the data). Support = sum of
///     weights of the supporting measurements; the hypothesis with the largest support wins
///     (ties: more members, then smaller summed deviation).
///  2. Refinement. For each measurement j a local consensus is computed from the current
///     inliers within +- window_s of t_j (at least min_window_members of the nearest ones
///     when the window holds fewer): weighted chordal mean of the rotations and weighted
///     mean of the predicted anchor positions T_k * p_j. j is an inlier when its deviation
///     from that local consensus is within the base tolerances (plus the drift allowance for
///     the time gap when the window had to be widened). Repeated until the mask is stable.
/// Because step 2 compares every measurement with its temporal neighbours, slow drift over
/// the session is accepted while a gross outlier stays an outlier wherever it is.
///
/// The filter never pads or drops inliers: the mask has exactly one entry per input, and
/// every input that is consistent with the consensus is kept (the research code padded to 4
/// poses before filtering, so it could return fewer than it was given).
///
/// Pure functions; thread-safe.

#include <span>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "core/status.h"
#include "core/types.h"

namespace vlma {

/// One relative pose measurement (shared with align/spline.h).
struct RelativePoseMeasurement {
  TimeNs target_time = 0;  ///< target-session time the measurement belongs to, ns
  Pose T_ref_target = Pose::Identity();  ///< maps target-world points into the reference world
  /// Target-world point where the relative pose was observed (e.g. the target sensor position
  /// at target_time), metres. Rotation/translation deviations are measured there. Zero means
  /// "the target world origin" (fine when the data lie near the origin).
  Eigen::Vector3d anchor_target = Eigen::Vector3d::Zero();
  /// Relative trust, > 0 (e.g. derived from registration fitness: higher = better).
  double weight = 1.0;
};

struct RelativeFilterOptions {
  double rotation_tolerance_deg = 5.0;      ///< base rotation tolerance, degrees
  double translation_tolerance_m = 2.0;     ///< base translation tolerance at the anchor, metres
  double rotation_drift_deg_per_s = 0.05;   ///< tolerance growth with |dt|, degrees per second
  double translation_drift_m_per_s = 0.05;  ///< tolerance growth with |dt|, metres per second
  double max_rotation_tolerance_deg = 15.0;   ///< cap of the grown rotation tolerance, degrees
  double max_translation_tolerance_m = 10.0;  ///< cap of the grown translation tolerance, metres
  double window_s = 30.0;        ///< half-width of the local consensus window, seconds
  int min_window_members = 3;    ///< widen the window to this many nearest inliers
  int max_refinement_iterations = 10;
  /// Consensus needs at least max(min_inliers, ceil(min_inlier_fraction * N)) inliers.
  int min_inliers = 2;
  double min_inlier_fraction = 0.0;  ///< [0, 1]

  /// OK, or INVALID_ARGUMENT naming the offending field.
  Status Validate() const;
};

struct RelativeFilterResult {
  /// False when no set of mutually consistent measurements reaches the required size;
  /// then every mask entry is false and `reason` says why.
  bool has_consensus = false;
  std::string reason;
  std::vector<bool> inlier;  ///< one per input measurement
  int num_inliers = 0;
  /// Rigid summary of the inliers: chordal mean rotation, mean translation (weighted).
  Pose consensus = Pose::Identity();
  /// Per input: deviation from its local consensus at the end (degrees / metres at the
  /// anchor). Meaningful for every input when has_consensus.
  std::vector<double> rotation_deviation_deg;
  std::vector<double> translation_deviation_m;
  // Diagnostics.
  int seed_index = -1;          ///< winning hypothesis (index into the input)
  int seed_support_count = 0;   ///< measurements supporting it in step 1
  double seed_support_weight = 0.0;
  int refinement_iterations = 0;  ///< mask updates by step 2 (0: the seed's set was stable)
  double inlier_rms_rotation_deg = 0.0;     ///< over the final inliers
  double inlier_rms_translation_m = 0.0;
};

/// Runs the filter. INVALID_ARGUMENT for invalid options, a non-finite/invalid pose or a
/// non-positive weight (naming the index). An empty input gives has_consensus = false.
Result<RelativeFilterResult> FilterRelativePoses(std::span<const RelativePoseMeasurement> input,
                                                 const RelativeFilterOptions& options = {});

/// The measurements whose mask entry is true, in input order.
std::vector<RelativePoseMeasurement> SelectInliers(std::span<const RelativePoseMeasurement> input,
                                                   const std::vector<bool>& inlier);

/// Weighted chordal mean of rotations (SVD projection of the weighted sum onto SO(3)).
/// Identity for an empty input or zero total weight.
Eigen::Matrix3d ChordalMeanRotation(std::span<const Eigen::Matrix3d> rotations,
                                    std::span<const double> weights);

}  // namespace vlma
