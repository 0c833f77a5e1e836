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

#include <atomic>
#include <cstdint>
#include <functional>
#include <span>
#include <string>
#include <vector>

#include "align/aggregate.h"
#include "align/depth_guess.h"
#include "align/features.h"
#include "align/gicp.h"
#include "align/keyframes.h"
#include "align/relative_filter.h"
#include "align/scancontext.h"
#include "align/spline.h"
#include "align/verify.h"
#include "align/vocabulary.h"
#include "core/status.h"
#include "io/session.h"

namespace vlma {

enum class Method { kVlma, kVlmaRigid, kVma, kLma, kGicp };
const char* MethodName(Method m);  ///< "vlma", "vlma-rigid", "vma", "lma", "gicp"
Result<Method> ParseMethod(const std::string& name);

/// The paper's registration resolution: aggregates at 0.15 m voxels.
inline AggregateOptions PipelineAggregateDefaults() {
  AggregateOptions a;
  a.voxel = 0.15;
  return a;
}

struct PipelineOptions {
  Method method = Method::kVlma;
  bool scancontext_filter = true;       ///< ablation switch (vlma modes)
  bool geometric_verification = true;   ///< ablation switch (vlma and vma)
  /// vlma modes: also propose ScanContext ring-key retrievals (rotation invariant), so
  /// places revisited in the opposite direction, which cameras cannot match, still get
  /// candidates; they are checked by registration fitness and the consensus filter.
  bool lidar_retrieval = true;
  KeyframeOptions keyframes;
  OrbOptions orb;
  VocabularyOptions vocabulary;
  size_t vpr_candidates = 1;            ///< top-k database results per target image
  double vpr_min_score = 0.0;           ///< alpha; raw L1 scores depend on the vocabulary
  VerifyOptions verify;
  AggregateOptions aggregate = PipelineAggregateDefaults();  ///< R = 18, +-1 m crop, 0.15 m voxel
  ScanContextOptions scancontext;
  double scancontext_max_distance = 0.15;  ///< psi
  /// Translation of the initial guess of visually verified candidates from lidar depth at
  /// their inlier features (with the essential matrix's rotation); off = zero translation
  /// (the paper's eq. 4.5), left to the coarse GICP.
  bool depth_guess = true;
  DepthGuessOptions depth;
  /// With an agreeing depth guess, skip the coarse (4 m) GICP stage and start the fine one
  /// from the guess.
  bool depth_guess_skips_coarse = true;
  GicpOptions gicp;
  double fitness_max_distance = 1.0;    ///< m, pairs farther are outliers in the fitness check
  /// Fitness check (the paper's xi, tightened: at 0.15 m voxels a true overlap gives
  /// ~0.10 m mean distance with ~99 % of points within fitness_max_distance).
  double fitness_max_mean = 0.15;       ///< m, mean inlier distance accepted
  double fitness_min_inlier_ratio = 0.9;
  /// Stricter check for candidates with no visual support (lidar retrieval only):
  /// repetitive structure (girders, piers) fits "well" on the wrong bridge too.
  double lidar_only_max_mean = 0.125;   ///< m
  double lidar_only_min_inlier_ratio = 0.95;
  /// R of the aggregates of the fitness check; the paper uses 2R (36), equal to
  /// aggregate.radius reuses the registration's aggregates (much cheaper).
  int fitness_radius = 18;
  /// The fitness check uses every fitness_stride-th point of the target aggregate, >= 1.
  int fitness_stride = 4;
  /// Fine registration pairs the target aggregate's coarse (0.4 m voxel) points with the
  /// reference aggregate at full resolution (far fewer correspondence searches, same
  /// accuracy on the benchmark pairs); false = both at full resolution.
  bool coarse_registration_source = true;
  /// Every scan is downsampled to this voxel as it is loaded (before aggregation), m; 0 = no.
  double scan_voxel = 0.05;
  /// Aggregates (with their GICP data, a few MB each) kept per session, >= 1.
  size_t aggregate_capacity = 32;
  RelativeFilterOptions filter;
  SplineFitOptions spline;
  int min_relative_poses = 2;           ///< fewer consistent poses: no_overlap
  double lma_stride_s = 1.0;            ///< lma: one target query aggregate per this many s
  /// At most one visual and one lidar candidate registered per this many s of target time:
  /// one relative pose per 2 s knot interval fixes the spline; denser costs registrations.
  double registration_stride_s = 2.0;
  int num_threads = 2;
  /// Optional stop flag, not owned (must outlive the call): once it reads true the call
  /// skips the remaining registrations and returns CANCELLED.
  const std::atomic<bool>* cancel = nullptr;

  Status Validate() const;
};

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

struct StageReport {
  std::string name;
  size_t in = 0, out = 0;   ///< candidates entering / passing the stage
  double time_ms = 0;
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
  std::vector<StageReport> stages;
  size_t reference_keyframes = 0, target_queries = 0, vocabulary_words = 0;
  double total_ms = 0;
};

/// stage name, fraction of the whole job done [0, 1].
using PipelineProgress = std::function<void(const std::string& stage, double fraction)>;

// ------------------------------------------------------------------ session indexes

/// One image of a session's index: ORB features and (once a vocabulary is applied) BoW.
struct IndexedImage {
  size_t image = 0;        ///< index into session.images
  TimeNs stamp = 0;
  bool reference = false;  ///< a place-recognition keyframe (2 m / 45 deg): database entry
  bool query = false;      ///< a rate-limited (<= 5 Hz) query image
  Features features;
  BowVector bow;           ///< empty until ApplyVocabulary
};

/// One ScanContext of a session's index, of the 2R+1 aggregate around `scan`.
struct IndexedScan {
  size_t scan = 0;         ///< index into session.scans (the aggregate's middle scan)
  TimeNs stamp = 0;        ///< session.scans[scan].stamp
  bool reference = false;  ///< a scan keyframe (motion rule): ScanContext index entry
  bool query = false;      ///< a lidar query (one per lma_stride_s)
  ScanContext descriptor;
};

/// What place recognition needs of a session, computed once (the archive stores it, so a
/// session never needs its images again). Plain value.
struct SessionIndex {
  std::vector<IndexedImage> images;  ///< by increasing stamp
  std::vector<IndexedScan> scans;    ///< by increasing stamp
  std::vector<StageReport> stages;   ///< how it was built ("features", "scancontext")
};

struct IndexOptions {
  bool reference = true;  ///< entries for when the session is a reference
  bool query = true;      ///< entries for when it is a target
  bool images = true;     ///< image features (skipped when the session has no images)
  bool scans = true;      ///< ScanContext descriptors
};

/// Builds the index of a session with options.keyframes, .orb, .aggregate, .scancontext,
/// .lma_stride_s. Images that fail to load are skipped (counted in stages). Errors: invalid
/// options, an empty trajectory.
Result<SessionIndex> IndexSession(const Session& session, const PipelineOptions& options,
                                  const IndexOptions& what = {},
                                  const PipelineProgress& progress = {});

/// Trains a vocabulary on the descriptors of the index's reference images.
Result<Vocabulary> TrainVocabulary(const SessionIndex& index, const VocabularyOptions& options);
/// Fills every image's BoW vector.
void ApplyVocabulary(const Vocabulary& vocabulary, SessionIndex& index);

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
