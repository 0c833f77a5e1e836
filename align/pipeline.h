#pragma once
/// The VLMA pipeline: aligns a target session's trajectory into a reference session's world
/// frame. Stages (each reports counts, scores and timings):
///   1. keyframes     reference keyframes every 2 m / 45 deg; target images at <= 5 Hz
///   2. vpr           ORB + vocabulary trained on the reference + inverted-index query
///   3. verify        essential-matrix RANSAC on the calibrated, undistorted keypoints
///   4. lpr           ScanContext on 2R+1-scan aggregates (distance <= psi); gives yaw
///   5. register      GICP of the aggregates in their world frames from an initial guess
///                    built from eq. 4.5 and the best rotation known (E-matrix, ScanContext
///                    yaw); fitness check on larger aggregates
///   6. filter        robust consensus over the relative poses T_ref_target(t)
///   7. trajectory    B-spline over T_ref_target(t) (vlma) or one transform (rigid modes)
/// Methods: vlma (default), vlma-rigid, vma (visual only, best single transform), lma
/// (ScanContext retrieval only, best single transform; works without images), gicp
/// (whole-map GICP from the identity, the naive baseline).
/// Frames: T_ref_target maps target-world points into the reference world frame; the
/// aligned trajectory is T_refworld_lidar(t) = T_ref_target(t) * T_targetworld_lidar(t).
/// Two entry points: AlignSessions (a reference and a target session, e.g. two folders) and
/// AlignToReferences (a target against many indexed references that already share one frame,
/// e.g. an archive; each reference brings T_frame_ref(t), the matches to any of them place
/// the target in that frame). AlignSessions = IndexSession on both + a vocabulary trained on
/// the reference + AlignToReferences with one reference whose frame is its own world.
/// Thread safety: both are reentrant; they use options.num_threads internally.

#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "align/pipeline_options.h"
#include "align/session_index.h"
#include "core/status.h"
#include "io/session.h"

namespace vlma {

/// One candidate match and every stage's verdict on it (a row of matches.csv).
struct MatchCandidate {
  size_t reference = 0;          ///< index into the references of the call
  std::int64_t reference_id = 0; ///< ReferenceSession::id of that reference
  TimeNs target_time = 0;
  TimeNs reference_time = 0;
  double bow_score = 0;          ///< vpr score (lidar retrieval: 1 - ScanContext distance)
  bool lidar_retrieved = false;  ///< proposed by ScanContext retrieval, not by vpr
  bool verify_run = false;
  bool verified = false;
  size_t matches = 0, inliers = 0;
  double inlier_ratio = 0;
  /// Normalised undistorted coordinates (x/z, y/z) of the verified inlier matches in the
  /// reference and target image, for the lidar-depth translation guess; emptied once the
  /// candidate is registered.
  std::vector<Eigen::Vector2d> inliers_ref_xy, inliers_target_xy;
  bool lpr_run = false;
  double sc_distance = 1.0;
  double sc_yaw_deg = 0;
  bool lpr_pass = false;
  /// Lidar-depth guess (align/depth_guess.h): inliers with depth in both images, how many of
  /// them agreed, and whether their translation seeded the registration (false also when
  /// that registration failed the fitness check and was redone from zero translation).
  size_t depth_votes = 0, depth_agreeing = 0;
  bool depth_guess = false;
  bool registered = false;
  double guess_correction_m = 0;  ///< m: how far registration moved the guess's translation
  Pose T_ref_target = Pose::Identity();   ///< target world -> this reference's world
  Pose T_frame_target = Pose::Identity(); ///< target world -> the common frame (registered)
  int gicp_iterations = 0;
  double fitness_mean = 0;       ///< m
  double fitness_inlier_ratio = 0;
  bool fitness_pass = false;
  bool best_for_target = false;  ///< kept as the best-fitness match of its target time
  bool filter_inlier = false;
  std::string verdict;           ///< the first stage that rejected it, "thinned", or "accepted"
};

/// How the per-pose covariances of an alignment were obtained (align/spline.h
/// SplineCovariance); maps onto report.json's "uncertainty".
struct PoseUncertaintySummary {
  bool valid = false;      ///< covariances computed (options.pose_covariance and a fit that allows it)
  bool estimated = false;  ///< the registration noise came from the residuals (else the options' sigmas)
  /// One registration's estimated accuracy (global variance factor x the options' sigma), m / deg.
  double registration_sigma_m = 0, registration_sigma_deg = 0;
  double translation_inflation = 1, rotation_inflation = 1;  ///< serial-correlation factors
  double median_sigma_m = 0, max_sigma_m = 0;  ///< over the aligned poses: sqrt(trace(position cov) / 3)
  double time_ms = 0;  ///< covariance of the control poses + every pose's covariance
};

struct AlignmentResult {
  enum class Status { kAligned, kNoOverlap };
  Status status = Status::kNoOverlap;
  std::string message;                 ///< why no_overlap, or a summary
  Method method = Method::kVlma;
  std::vector<MatchCandidate> candidates;
  /// Accepted, filtered T_frame_target(t) (for one reference: T_ref_target(t)).
  std::vector<RelativePoseMeasurement> relative;
  SE3Spline spline;                    ///< T_frame_target(t); constant in rigid modes
  SplineFitSummary spline_summary;
  Trajectory aligned;                  ///< target T_refworld_lidar at the target's stamps
  /// One per aligned pose: how well the relative poses constrain it (align/support.h).
  std::vector<PoseSupport> support;
  SupportSummary support_summary;
  /// One per aligned pose when uncertainty.valid, else empty: the 6x6 covariance of the
  /// aligned pose T_frame_lidar over [position (m, frame axes); rotation (rad, frame axes,
  /// left perturbation R_true = Exp(dtheta) R)] (align/spline.h PoseCovariance). Row-major
  /// symmetric; io/covariance.h writes it.
  std::vector<Eigen::Matrix<double, 6, 6>> covariance;
  PoseUncertaintySummary uncertainty;
  std::vector<StageReport> stages;
  size_t reference_keyframes = 0, target_queries = 0, vocabulary_words = 0;
  double total_ms = 0;
};

/// One reference of AlignToReferences. Non-owning: session and index outlive the call.
struct ReferenceSession {
  std::int64_t id = 0;                ///< the caller's id, copied into MatchCandidate
  const Session* session = nullptr;   ///< trajectory, calibration, scans (scan_source ok)
  const SessionIndex* index = nullptr;  ///< with BoW vectors from the shared vocabulary
  /// This reference's world -> the common frame, as a function of the reference's own time
  /// (e.g. the archive's T_asset_session(t)); identity for the session defining the frame.
  SE3Spline T_frame_ref;
};

/// Aligns a target (its session + index, BoW from the same vocabulary as the references')
/// into the common frame of the references. Candidates from every reference compete (a
/// stretch matched to any of them is placed), the consensus and the spline run on
/// T_frame_target = T_frame_ref(t_ref) * T_ref_target. Scans of a reference are only read
/// when it has candidates. Method gicp needs exactly one reference.
Result<AlignmentResult> AlignToReferences(std::span<const ReferenceSession> references,
                                          const Session& target, const SessionIndex& target_index,
                                          const PipelineOptions& options,
                                          const PipelineProgress& progress = {});

/// Aligns target into reference. Errors (bad options, missing data for the method, e.g.
/// images for vlma/vma) are a non-ok status; "no overlap" is an ok result with
/// status kNoOverlap.
Result<AlignmentResult> AlignSessions(const Session& reference, const Session& target,
                                      const PipelineOptions& options,
                                      const PipelineProgress& progress = {});

/// Applies T_ref_target(t) to every pose of the target trajectory.
Trajectory ApplyAlignment(const SE3Spline& spline, const Trajectory& target);

}  // namespace vlma
