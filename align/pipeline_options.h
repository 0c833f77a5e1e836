#pragma once
/// What the pipeline (align/pipeline.h) is asked to do: the method, every stage's options
/// (one aggregate struct, validated into a status), and the per-stage report every stage
/// returns. Plain values; no behaviour beyond Validate().

#include <atomic>
#include <cstddef>
#include <functional>
#include <string>

#include "align/aggregate.h"
#include "align/depth_guess.h"
#include "align/features.h"
#include "align/gaussian_voxels.h"
#include "align/gicp.h"
#include "align/keyframes.h"
#include "align/relative_filter.h"
#include "align/scancontext.h"
#include "align/spline.h"
#include "align/support.h"
#include "align/verify.h"
#include "align/vocabulary.h"
#include "core/status.h"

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
  /// vlma modes with the ScanContext filter: in registration-stride slots left without a
  /// relative pose, register the visually verified candidate ScanContext rejected (the most
  /// inliers), at the lidar-only fitness thresholds above. ScanContext is egocentric: on
  /// laterally shifted routes it rejects true places and leaves holes in the support.
  bool lpr_fallback = true;
  /// vlma modes: registrations that fail only the lidar-only thresholds (lidar-only and
  /// fallback candidates; they pass fitness_max_mean / fitness_min_inlier_ratio) are
  /// admitted where they agree with the spline of the accepted relative poses within
  /// consistency_max_m at their anchor and consistency_max_deg, each plus the filter's drift
  /// allowance (filter.*_drift_*_per_s) per second to the nearest accepted relative pose.
  /// Off by default: on the one sweep case where it acted (bridge, reverse route) it filled
  /// the support (70 -> 100 %) but the admitted lidar-only registrations carried ~0.5 deg of
  /// yaw error and rotation rmse rose from 0.15 to 0.35 deg (BENCHMARKS, accuracy sweep).
  bool consistency_admission = false;
  double consistency_max_m = 0.25;   ///< m, > 0
  double consistency_max_deg = 1.0;  ///< degrees, > 0
  /// R of the aggregates of the fitness check; the paper uses 2R (36), equal to
  /// aggregate.radius reuses the registration's aggregates (much cheaper).
  int fitness_radius = 18;
  /// The fitness check uses every fitness_stride-th point of the target aggregate, >= 1.
  int fitness_stride = 4;
  /// Fine registration pairs the target aggregate's coarse (0.4 m voxel) points with the
  /// reference aggregate at full resolution (far fewer correspondence searches, same
  /// accuracy on the benchmark pairs); false = both at full resolution.
  bool coarse_registration_source = true;
  /// Fine registration against per-voxel Gaussians of the reference aggregate (VGICP: one
  /// hash lookup per pair, voxel shapes from their own points, no k-NN covariances) instead
  /// of its points (GICP: KD-tree pairing, k-NN covariances).
  bool voxelized_registration = true;
  GaussianVoxelOptions registration_voxels{.voxel = 0.45, .min_points = 5, .covariance_epsilon = 1e-3};
  /// Every scan is downsampled to this voxel as it is loaded (before aggregation), m; 0 = no.
  double scan_voxel = 0.05;
  /// Memory for the aggregates kept per session (~2.4 MB per 37-scan bridge aggregate at
  /// 0.15 m), MiB, >= 1: places beyond it are rebuilt when needed again.
  size_t aggregate_memory_mb = 320;
  /// A candidate's aggregate is that of the session's indexed place (scan keyframe or lidar
  /// query) nearest to its time when one lies within this, s: the index, the LPR check and
  /// registration then share it. 0 = always the scan nearest to the candidate's time.
  double place_snap_s = 1.0;
  RelativeFilterOptions filter;
  SplineFitOptions spline;
  SupportOptions support;               ///< which placed poses count as supported
  /// Per aligned pose a 6x6 covariance (AlignmentResult::covariance; spline.compute_covariance
  /// for the final fit, whatever spline.compute_covariance says). A few ms on a 30 s pair.
  bool pose_covariance = true;
  int min_relative_poses = 2;           ///< fewer consistent poses: no_overlap
  double lma_stride_s = 1.0;            ///< lma: one target query aggregate per this many s
  /// At most one visual and one lidar candidate registered per this many s of target time:
  /// one relative pose per 2 s knot interval fixes the spline; denser costs registrations.
  double registration_stride_s = 2.0;
  /// Register a slot's lidar-retrieved candidate only when its visual one is missing or
  /// fails; false = both. Off by default: on the 30 s bridge pair it halves the
  /// registrations (31 -> 16 relative poses) but ATE rmse rises 0.024 -> 0.030 m
  /// (BENCHMARKS.md): the second relative pose per slot does help the spline.
  bool lidar_only_where_needed = false;
  int num_threads = 2;
  /// Optional stop flag, not owned (must outlive the call): once it reads true the call
  /// skips the remaining registrations and returns CANCELLED.
  const std::atomic<bool>* cancel = nullptr;

  Status Validate() const;
};

struct StageReport {
  std::string name;
  size_t in = 0, out = 0;   ///< candidates entering / passing the stage
  double time_ms = 0;
};

/// stage name, fraction of the whole job done [0, 1].
using PipelineProgress = std::function<void(const std::string& stage, double fraction)>;

}  // namespace vlma
