#pragma once
/// Change detection between two aligned sessions: where the surfaces of the target differ
/// from the reference's, by how much, and whether the difference exceeds what the
/// alignment's uncertainty and the sensor noise can explain.
///
/// Frames: both sessions come with their lidar poses in one common frame ("frame": the
/// reference session's world for two session folders, the asset frame in the archive);
/// every output is in that frame, metres.
///
/// Method (align/changes/m3c2.h for the distance itself):
///  1. Load: every scan, cropped to [min_range, max_range], in the frame (T_frame_lidar at its
///     stamp); its returns also fill a range image (align/changes/visibility.h).
///  2. Places and passes: SLAM maps drift, so a session that passes a place twice holds two
///     slightly different copies of it. A place is compared as seen by the reference pass
///     nearest to it: a core point's "foot" is the reference scan whose sensor is nearest;
///     reference points count when their scan lies within +-window_s of the foot, target
///     points when their scan was aligned against that stretch of the reference (its sensor's
///     nearest reference scan lies within +-window_s of the foot; the same pairing as the
///     reference-local ATE, align/metrics.h).
///  3. Core points: the reference points on a core_spacing grid (one per cell, from the
///     foot's pass). At each: normal at scale D, M3C2 distance and LoD95 with the
///     registration sigma along the normal (from the target's pose covariance, plus the
///     reference's when given). Where the target has no surface in the cylinder, its rays
///     decide: passed through the point -> an "open" loss (material gone); otherwise unseen
///     (not compared: unseen is not removed).
///  4. Open gains: target points with no reference surface near them that the reference's
///     rays passed through (an object added where there was air).
///  5. Changes: significant cores of one sign, connected within cluster_link_m, with at least
///     min_cluster_cores cores and min_cluster_area_m2 of surface; a loss and a gain of similar
///     shape within
///     moved_max_distance_m become one "moved" change.
/// Method kCloudToCloud is the plain baseline: for every core point of either cloud the
/// nearest-neighbour distance to the other whole cloud (no normals, passes or visibility),
/// significant above c2c_threshold_m, clustered the same way.
///
/// Thread safety: reentrant; runs options.num_threads OpenMP threads. Results do not depend
/// on the thread count.

#include <atomic>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "align/changes/m3c2.h"
#include "core/status.h"
#include "core/types.h"
#include "io/session.h"
#include "io/trajectory.h"

namespace vlma::changes {

using Matrix6d = Eigen::Matrix<double, 6, 6>;

/// One session as change detection needs it. Non-owning: `session` outlives the call.
struct ChangeSessionInput {
  const Session* session = nullptr;  ///< scans (files or scan_source) and stamps
  /// Lidar poses in the common frame at (at least) the scan stamps; scans outside its span
  /// are skipped.
  Trajectory T_frame_lidar;
  /// Optional, one per T_frame_lidar pose: covariance of that pose over
  /// [position (m, frame axes); rotation (rad, frame axes, left perturbation)] (the
  /// alignment's uncertainty; align/spline.h). Empty: no registration term from this session.
  std::vector<Matrix6d> covariance;
  /// Target only, optional: (target time, reference time) of the alignment's accepted
  /// matches. Where the reference passes a place twice (a drifting map holds two copies of
  /// it), a target scan is paired with the reference pass its alignment followed: the
  /// nearest reference scan within +-pass_window_s of the reference time matched nearest in
  /// time. Empty: the nearest reference scan overall.
  std::vector<std::pair<TimeNs, TimeNs>> matched_times;
};

enum class ChangeMethod { kM3c2, kCloudToCloud };
const char* ChangeMethodName(ChangeMethod m);  ///< "m3c2", "c2c"

struct ChangeOptions {
  ChangeMethod method = ChangeMethod::kM3c2;
  M3c2Params m3c2;
  double core_spacing_m = 0.08;       ///< core point grid, metres
  double min_range_m = 1.0;           ///< scan points nearer the sensor are dropped (rig, operator)
  double max_range_m = 15.0;          ///< ... and farther ones (sparse, noisy), metres
  double window_s = 2.0;              ///< half-width of a pass around a place's foot, seconds
  double pair_max_distance_m = 5.0;   ///< target scans farther from the reference path are unpaired
  double pass_window_s = 8.0;         ///< see ChangeSessionInput::matched_times
  double visibility_margin_m = 0.1;   ///< range agreement of the free-space test, metres
  /// Radius of the disc the rays must pierce where a gain's surface now is (smaller than the
  /// cylinder: a thin object such as a pipe must not be "seen through" beside it), metres.
  double gain_disc_radius_m = 0.03;
  int min_free_rays = 3;              ///< rays through a point needed to call it empty
  double cluster_link_m = 0.2;        ///< significant cores within this are one change, metres
  int min_cluster_cores = 4;          ///< clusters of fewer cores are dropped (too few to describe)
  /// Clusters whose changed surface (cores x core_spacing^2) is smaller are dropped, m^2: a
  /// gate in area, not in cores, so it does not move with core_spacing_m. Default: a disc
  /// 15 cm across.
  double min_cluster_area_m2 = 0.0175;
  /// Unchanged measured cores within this of a change's cores are the surface it sits on, the
  /// zero of its magnitude (Change::magnitude_m), metres.
  double base_radius_m = 0.4;
  /// Clusters whose median |distance| over their measured cores is below this are dropped,
  /// metres: the LoD holds the standard errors of the means, not the systematic error of
  /// two samplings of one edge or curved surface (about 1-2 cm for a 10 cm cylinder).
  /// All-open clusters (no opposite surface at all) are kept. 0 keeps every cluster.
  double min_change_m = 0.02;
  double moved_max_distance_m = 3.0;  ///< loss-gain pairs up to this far apart can be "moved"
  double moved_shape_tolerance = 0.5; ///< relative extent / area difference of a moved pair
  double c2c_threshold_m = 0.05;      ///< kCloudToCloud: significance threshold, metres
  int num_threads = 2;
  /// Optional stop flag, not owned: once true the call returns CANCELLED.
  const std::atomic<bool>* cancel = nullptr;

  Status Validate() const;  ///< INVALID_ARGUMENT naming the field
};

/// One compared core point (a row of change_map.ply).
struct CorePoint {
  Eigen::Vector3f position = Eigen::Vector3f::Zero();  ///< frame, metres
  Eigen::Vector3f normal = Eigen::Vector3f::UnitZ();   ///< unit, towards the sensors
  float distance = 0.0f;  ///< metres along the normal, target - reference; NaN for open cores
  float lod = 0.0f;       ///< LoD95, metres; NaN for open cores
  float registration_sigma = 0.0f;  ///< metres, the alignment's share of the LoD (along n)
  bool open = false;      ///< no opposite surface: the other session's rays passed through
  bool from_target = false;  ///< a target point (open gains); else a reference point
  bool significant = false;
  std::int32_t change_id = -1;  ///< index into ChangeReport::changes, -1 = none
};

enum class ChangeKind { kLoss, kGain, kMoved };
const char* ChangeKindName(ChangeKind k);  ///< "loss", "gain", "moved"

struct Change {
  int id = 0;                 ///< index in ChangeReport::changes
  ChangeKind kind = ChangeKind::kLoss;
  Eigen::Vector3d center = Eigen::Vector3d::Zero();  ///< mean of its cores (moved: where it is now)
  Eigen::Vector3d from_center = Eigen::Vector3d::Zero();  ///< moved: where it was; else = center
  Eigen::AlignedBox3d box;    ///< its cores and the opposite surfaces they measured
  double area_m2 = 0.0;       ///< changed surface: cores x core_spacing^2
  double volume_m3 = 0.0;     ///< sum of |distance| x core_spacing^2 over measured cores
  /// Depth (loss) or height (gain) of the change, metres: how far the lost or gained surface
  /// lies from the surface the change sits on (the unchanged cores within base_radius_m: the
  /// floor under a removed crate, the wall around a spall), along that surface's normal — the
  /// 95th percentile over its cores of the distance to that base plane of the farther of the
  /// core and the opposite surface it measured (an open core: the core itself). So a removed
  /// 0.7 m crate is 0.7 m high though its cores are open, and a spall is as deep as its
  /// deepest part, not as its mean. Without such a base surface (an isolated change): the
  /// 95th percentile of |distance| of its measured cores; 0 if every core is open.
  double magnitude_m = 0.0;
  double max_magnitude_m = 0.0;  ///< largest |distance| of a measured core, metres
  double median_magnitude_m = 0.0;  ///< median |distance| of its measured cores, metres
  double mean_distance_m = 0.0;  ///< mean signed distance of its measured cores
  double mean_lod_m = 0.0;       ///< mean LoD95 of its measured cores
  /// In [0, 1]: 2 Phi(z) - 1 with z = |mean distance| / (mean LoD95 / 1.96) for measured
  /// changes; the fraction of ray evidence that says "empty" for all-open ones.
  double confidence = 0.0;
  int cores = 0, open_cores = 0;
  int loss_cores = 0, gain_cores = 0;  ///< moved: the two halves
  TimeNs reference_time = 0;  ///< the reference scan nearest the change (before image)
  TimeNs target_time = 0;     ///< the paired target scan nearest the change (after image)
};

struct ChangeStage {
  std::string name;
  double time_ms = 0.0;  ///< wall clock
  double cpu_ms = 0.0;   ///< CPU time of the whole process over the stage (all threads)
};

struct ChangeReport {
  ChangeMethod method = ChangeMethod::kM3c2;
  std::vector<Change> changes;
  std::vector<CorePoint> cores;  ///< every compared core (measured or open)
  // Diagnostics.
  size_t reference_points = 0, target_points = 0;  ///< after cropping
  size_t reference_scans = 0, target_scans = 0, paired_target_scans = 0;
  size_t candidate_cores = 0;    ///< reference cores considered
  size_t measured_cores = 0, open_loss_cores = 0, open_gain_cores = 0;
  size_t unseen_cores = 0;       ///< the target has no surface and no ray evidence
  size_t obstructed_cores = 0, sparse_cores = 0;
  size_t dropped_small_changes = 0;  ///< clusters under min_change_m or min_cluster_area_m2
  double median_lod_m = 0.0;     ///< over measured cores
  double median_registration_sigma_m = 0.0;
  std::vector<ChangeStage> stages;
  double total_ms = 0.0;
};

/// stage name, fraction done [0, 1].
using ChangeProgress = std::function<void(const std::string& stage, double fraction)>;

/// Per-pose covariances known at `stamps` (strictly increasing, one per `covariance`)
/// resampled to the poses of `at`: each pose takes the covariance of the nearest stamp
/// (ChangeSessionInput::covariance from an alignment sampled at other times). Empty when
/// `covariance` is empty or its size differs from `stamps`'.
std::vector<Matrix6d> CovariancesAt(const std::vector<TimeNs>& stamps, const std::vector<Matrix6d>& covariance,
                                    const Trajectory& at);

/// INVALID_ARGUMENT for bad options, a missing session, covariance sizes that do not match
/// the trajectory, or sessions without usable scans; CANCELLED when options.cancel is set.
Result<ChangeReport> DetectChanges(const ChangeSessionInput& reference, const ChangeSessionInput& target,
                                   const ChangeOptions& options, const ChangeProgress& progress = {});

/// Registration sigma along unit normal n at point p (frame) of a pose with covariance `cov`
/// over [position; rotation] whose origin (sensor) is at `origin`: sqrt(n^T J cov J^T n)
/// with J = [I, -[p - origin]x].
double SigmaAlongNormal(const Matrix6d& cov, const Eigen::Vector3d& origin, const Eigen::Vector3d& p,
                        const Eigen::Vector3d& n);

}  // namespace vlma::changes
