#pragma once
/// Feature matching and geometric verification of a candidate image pair.
///
/// Matching: brute-force Hamming nearest neighbours from a to b with Lowe's ratio test and
/// an optional cross-check (mutual nearest neighbours).
/// Verification: matched pixels -> undistorted normalised coordinates through each camera's
/// model (pinhole radtan or fisheye equidistant, core/camera.h) -> essential matrix by
/// RANSAC (OpenCV's five-point solver, capped at `ransac_iterations` hypotheses) -> relative
/// pose (cheirality decides among the four decompositions) -> inliers re-classified by the
/// angular epipolar error on unit bearings (valid for wide-angle lenses too) -> optional
/// robust least-squares refinement of rotation and translation direction on the inliers.
/// The pose is estimated with a tight threshold (pose_threshold_px); the accept test counts
/// inliers of that pose at the paper's looser threshold_px.
///
/// Frames: camera frames as in core/camera.h (x right, y down, z forward). The result's
/// T_a_b maps points of camera b into camera a, x_a = R_a_b x_b + s * t_a_b, with t_a_b a
/// unit vector (the position of camera b's centre seen from camera a, up to the unknown
/// scale s > 0). E_a_b satisfies x_a^T E_a_b x_b = 0 for normalised coordinates x = (x, y, 1).
/// Degenerate case: with (near) zero baseline the rotation and the inlier set stay
/// meaningful but the translation direction does not.
///
/// All functions are pure and may be called concurrently.

#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "align/features.h"
#include "core/camera.h"
#include "core/status.h"
#include "core/types.h"

namespace vlma {

/// features_a index -> features_b index.
struct FeatureMatch {
  std::uint32_t index_a = 0;
  std::uint32_t index_b = 0;
  int distance = 0;  ///< Hamming distance, bits
};

struct MatchOptions {
  double ratio = 0.8;       ///< keep if best < ratio * second best (a -> b), in (0, 1]; 1 = off
  bool cross_check = true;  ///< keep only if a's best in b also has a as its best in a
  int max_distance = 256;   ///< bits, in [0, 256]; farther matches are dropped (256 = no limit)

  Status Validate() const;
};

/// Matches descriptors of `a` against `b` by brute force (O(|a| |b|) Hamming distances).
/// Ties go to the lower index. Result sorted by index_a. Options are used as given (call
/// Validate() first; VerifyPair does).
std::vector<FeatureMatch> MatchFeatures(const Features& a, const Features& b,
                                        const MatchOptions& options = {});

struct VerifyOptions {
  MatchOptions match;              ///< used by VerifyPair only
  size_t min_matches = 7;          ///< fewer matches: not verified (the paper's 7)
  int ransac_iterations = 100;     ///< cap on RANSAC hypotheses, >= 1 (stops earlier once
                                   ///< `confidence` is reached)
  double confidence = 0.999;       ///< RANSAC success probability, in (0, 1)
  double threshold_px = 10.0;      ///< pixels; epipolar inlier threshold of the accept test
                                   ///< (the paper's), converted to radians as
                                   ///< threshold_px / mean focal length
  /// Pixels, in (0, threshold_px]; the RANSAC and refinement threshold the pose is estimated
  /// with. Not in the paper: at 10 px a wrong model can explain a few dozen matches, which
  /// still verifies the pair correctly but leaves the pose degrees off (Leuven with 500
  /// ORB: 8 deg at 10 px, 0.5 deg at 2 px). Set it to threshold_px for the paper's estimator.
  double pose_threshold_px = 2.0;
  double min_inlier_ratio = 0.5;   ///< inliers / matches needed to verify (the paper's phi)
  /// Not in the paper: with 9 matches or fewer any five of them fit an essential matrix,
  /// so the ratio test alone would accept noise. 0 restores the paper's behaviour.
  size_t min_inliers = 15;
  bool refine = true;              ///< robust least-squares polish of R, t on the inliers
  double max_ray_angle_deg = 80;   ///< degrees from the optical axis; wider rays (fisheye
                                   ///< periphery) are left out of the estimate, in (0, 89]

  Status Validate() const;
};

enum class VerifyOutcome {
  kVerified,
  kTooFewMatches,   ///< num_matches < min_matches
  kNoModel,         ///< fewer than 5 usable matches, or RANSAC found no essential matrix
  kTooFewInliers,   ///< num_inliers < min_inliers
  kLowInlierRatio,  ///< inlier_ratio < min_inlier_ratio
};
const char* VerifyOutcomeName(VerifyOutcome outcome);  ///< "verified", "too_few_matches", ...

struct VerificationResult {
  bool verified = false;
  VerifyOutcome outcome = VerifyOutcome::kNoModel;
  size_t num_matches = 0;   ///< matches given (VerifyPair: after ratio test + cross-check)
  size_t num_usable = 0;    ///< matches whose both pixels undistort to rays within range
  size_t num_inliers = 0;   ///< usable matches within threshold_px of the final model
  size_t num_pose_inliers = 0;  ///< usable matches within pose_threshold_px (pose support)
  double inlier_ratio = 0;  ///< num_inliers / num_matches (0 without matches)
  Pose T_a_b = Pose::Identity();                     ///< R_a_b and unit t_a_b (see above)
  Eigen::Matrix3d E_a_b = Eigen::Matrix3d::Zero();  ///< essential matrix, |t| = 1
  double mean_inlier_error_px = 0;  ///< mean angular epipolar error of inliers x focal, px
  std::vector<FeatureMatch> inliers;
  double match_time_ms = 0;  ///< matching (VerifyPair only)
  double model_time_ms = 0;  ///< undistortion + RANSAC + pose + refinement
  double time_ms = 0;        ///< total wall time
};

/// Verifies precomputed matches. INVALID_ARGUMENT for bad options or intrinsics, features
/// whose keypoint and descriptor counts differ, or match indices out of range. A pair that
/// fails the geometric test is an ok Result with verified == false and the reason in outcome.
Result<VerificationResult> VerifyMatches(const Features& features_a,
                                         const CameraIntrinsics& intrinsics_a,
                                         const Features& features_b,
                                         const CameraIntrinsics& intrinsics_b,
                                         const std::vector<FeatureMatch>& matches,
                                         const VerifyOptions& options = {});

/// MatchFeatures(a, b, options.match) followed by VerifyMatches.
Result<VerificationResult> VerifyPair(const Features& features_a,
                                      const CameraIntrinsics& intrinsics_a,
                                      const Features& features_b,
                                      const CameraIntrinsics& intrinsics_b,
                                      const VerifyOptions& options = {});

}  // namespace vlma
