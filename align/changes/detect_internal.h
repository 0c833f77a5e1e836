#pragma once
/// Internals of DetectChanges (align/changes/detect.h), shared by its stages; not a public
/// API. One concern per file:
///   passes.cpp    loading the sessions' scans into the frame, pass windows and pairing,
///   cores.cpp     core points and the M3C2 distance (or open-loss test) at a reference core,
///   gains.cpp     open gains at target points,
///   assemble.cpp  clustering significant cores into changes and describing them.
/// Everything here is read-only once built and safe to share between threads.

#include <cstdint>
#include <functional>
#include <limits>
#include <utility>
#include <vector>

#include <Eigen/Core>

#include "align/changes/detect.h"
#include "align/changes/grid.h"
#include "align/changes/visibility.h"
#include "align/kdtree.h"

namespace vlma::changes::detail {

inline bool Stopped(const ChangeOptions& o) { return o.cancel && o.cancel->load(); }

/// A session's scans in the common frame, points in scan order.
struct Cloud {
  std::vector<Eigen::Vector3f> points;
  std::vector<std::uint32_t> scan_of;     ///< per point: index into the per-scan arrays
  std::vector<std::uint32_t> scan_begin;  ///< per loaded scan (+1 sentinel): its first point
  std::vector<TimeNs> stamps;             ///< per loaded scan
  std::vector<Pose> poses;                ///< T_frame_lidar per loaded scan
  std::vector<Pose> inverse;              ///< T_lidar_frame
  std::vector<Eigen::Vector3f> origins;
  std::vector<RangeImage> ranges;
  std::vector<Matrix6d> covariance;       ///< per loaded scan, or empty
  SpatialGrid grid;
};

/// A contiguous run of scans [first, last] (inclusive) of one cloud.
struct ScanRun {
  std::uint32_t first = 0, last = 0;
};

/// The scans whose points a query may use: a few runs (a pass; the target scans paired with
/// it, which a re-visit of the place can split).
using ScanRuns = std::vector<ScanRun>;

/// `in`'s scans (cropped to the options' ranges) placed in the frame; `who` names it in errors.
Result<Cloud> LoadCloud(const ChangeSessionInput& in, const ChangeOptions& o, const char* who);

/// Everything the per-core work reads (shared, read-only).
struct Context {
  const ChangeOptions* o = nullptr;
  const Cloud* ref = nullptr;
  const Cloud* tgt = nullptr;
  KdTree ref_origins;                 ///< reference sensor positions, by scan
  std::vector<std::uint32_t> lo, hi;  ///< reference window per foot scan
  std::vector<std::int32_t> pair;     ///< per target scan: its nearest reference scan, -1 unpaired
  /// Target scans sorted by their paired reference scan (for window lookups).
  std::vector<std::pair<std::int32_t, std::uint32_t>> by_pair;

  /// The reference scan whose sensor is nearest p.
  std::uint32_t Foot(const Eigen::Vector3f& p) const;
  /// The reference pass of a foot: its scans within +-window_s.
  ScanRun ReferencePass(std::uint32_t foot) const { return {lo[foot], hi[foot]}; }
  /// Where a core compares: the foot's reference pass and the target scans paired with it.
  struct Site {
    ScanRun pass;
    ScanRuns ref_runs, tgt_runs;
  };
  Site SiteOf(std::uint32_t foot) const { return {ReferencePass(foot), {ReferencePass(foot)}, TargetRuns(ReferencePass(foot))}; }
  /// Target scans paired with a reference scan in `pass`, in by_pair order (appended to `out`).
  void TargetScans(ScanRun pass, std::vector<std::uint32_t>* out) const;
  /// The same as runs of consecutive target scans (sorted).
  ScanRuns TargetRuns(ScanRun pass) const;
  /// The target scan paired with `pass` whose sensor is nearest p; false if there is none.
  bool NearestTarget(ScanRun pass, const Eigen::Vector3f& p, std::uint32_t* scan) const;
};

/// Pass windows of the reference and the pairing of every target scan with a reference scan
/// (counted into report->paired_target_scans).
Context BuildContext(const ChangeOptions& o, const Cloud& ref, const Cloud& tgt,
                     std::vector<std::pair<TimeNs, TimeNs>> matched_times, ChangeReport* report);

/// Points of `cloud` inside the box [lo, hi] from the scans of `runs`, into `out` (cleared).
void Gather(const Cloud& cloud, const Eigen::Vector3f& lo, const Eigen::Vector3f& hi, const ScanRuns& runs,
            std::vector<Eigen::Vector3f>* out);
/// Whether `cloud` has a point of `runs` within `radius` of p.
bool AnyWithin(const Cloud& cloud, const Eigen::Vector3f& p, float radius, const ScanRuns& runs,
               std::vector<Eigen::Vector3f>* scratch);
/// Normal at scale D of the surface at p (FitSurfaceNormal of `cloud`'s points of `runs` within
/// normal_radius of p); false when there are too few or they are no surface patch. `pts` is
/// scratch.
bool NormalAt(const Cloud& cloud, const Eigen::Vector3f& p, const ScanRuns& runs, const M3c2Params& m,
              std::vector<Eigen::Vector3f>* pts, Eigen::Vector3f* n);
/// The M3C2 cylinder at p: `cloud`'s normal there (NormalAt) oriented towards the sensor at
/// `sensor`, and the half extents of the cylinder's axis-aligned box; false without a normal.
bool CylinderAt(const Cloud& cloud, const Eigen::Vector3f& p, const ScanRuns& runs, const M3c2Params& m,
                const Eigen::Vector3f& sensor, std::vector<Eigen::Vector3f>* pts, Eigen::Vector3f* n,
                Eigen::Vector3f* half_extent);
/// Axis-aligned half extents of the cylinder (radius r, half-length L along unit n).
Eigen::Vector3f CylinderHalfExtent(const Eigen::Vector3f& n, float r, float L);

/// Per-scan verdicts of the scans of `runs` on the disc (p, n, radius).
RayVotes Votes(const Cloud& c, const Eigen::Vector3f& p, const Eigen::Vector3f& n, const ScanRuns& runs,
               const ChangeOptions& o, float radius);

enum class CoreOutcome : std::uint8_t { kNone, kSparse, kObstructed, kUnseen, kMeasured, kOpen };

struct CoreResult {
  CoreOutcome outcome = CoreOutcome::kNone;
  CorePoint core;
  int free_votes = 0, votes = 0;
  std::uint32_t foot = 0;
};

/// Per-thread scratch of the per-core work.
struct Scratch {
  std::vector<Eigen::Vector3f> ref_pts, tgt_pts;
};

/// Records the votes in `r`; whether they say the disc is empty (enough rays went through it
/// and clearly more than saw a surface there).
bool TallyEmpty(const RayVotes& v, const ChangeOptions& o, CoreResult* r);
/// The verdict of ray votes on a core with no opposite surface: kOpen (the rays say the
/// place is empty: an open loss or gain, significant, distance NaN) or kUnseen.
void OpenOrUnseen(const RayVotes& v, const ChangeOptions& o, CoreResult* r);

/// One candidate core per cell of the core grid: the point captured nearest in time to the
/// pass that owns the cell (its foot).
struct Candidate {
  std::uint32_t point;
  std::uint32_t foot;
};

/// A scan whose points give no candidates (CoreCandidates' time_of_scan).
inline constexpr TimeNs kUnusedScan = std::numeric_limits<TimeNs>::min();

/// Candidates from the points of the scans whose `time_of_scan` (the reference-clock time
/// each scan stands for) is not kUnusedScan. `owned`: drop cells whose best point is farther
/// than window_s from the foot's time.
std::vector<Candidate> CoreCandidates(const Context& ctx, const Cloud& cloud, const std::vector<TimeNs>& time_of_scan,
                                      bool owned);

/// M3C2 (or its open-loss fallback) at one reference core.
CoreResult EvaluateReferenceCore(const Context& ctx, const Eigen::Vector3f& p, std::uint32_t foot, Scratch& s);
/// An open gain at a target point (the reference's rays passed where it is), if it is one.
CoreResult EvaluateTargetCore(const Context& ctx, const Eigen::Vector3f& q, std::uint32_t tgt_scan, std::uint32_t foot,
                              Scratch& s);

/// Runs eval(k, scratch) for k in [0, n) on options.num_threads threads, in chunks between
/// which it checks the cancel flag and calls progress(fraction done); false if cancelled.
bool ForEachCore(const ChangeOptions& o, size_t n, const std::function<void(size_t, Scratch&)>& eval,
                 const std::function<void(double)>& progress);

double Median(std::vector<double> v);

/// Clusters the significant cores of `results` into out->changes (also fills out->cores,
/// their change ids and out->dropped_small_changes).
void AssembleChanges(const Context& ctx, const std::vector<CoreResult>& results, ChangeReport* out);

}  // namespace vlma::changes::detail
