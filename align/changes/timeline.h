#pragma once
/// The timeline of one place: for every session that saw it, how far its surface lies from
/// where the first session saw it, and the rate of a fitted trend.
///
/// Frames: every session's lidar poses are given in one common frame (the asset frame in the
/// archive); the place `point` is in that frame; metres.
///
/// Method:
///  1. Each session's pass over the place: the scan whose sensor is nearest the point
///     ("foot"; none within max_range: the session did not see it), and the scans within
///     +-window_s of it. Only their points within load_radius of the point are kept, so the
///     cost is a few dozen scans per session whatever its length.
///  2. The first session (earliest capture_time) whose points give at least min_cores core
///     points is the reference: its points within radius_m of `point` on a core_spacing_m grid,
///     each with a normal at scale D (M3c2Params::normal_radius) oriented towards its sensor.
///  3. Every session (the reference included, as 0 by definition) is measured at those cores by
///     M3C2 (align/changes/m3c2.h) against the reference; the registration sigma along each
///     normal comes from the sessions' pose covariances when given (reference and session
///     added in quadrature). Its entry: the mean signed distance of the measured cores and
///     the mean of their LoD95 (per core, not shrunk by averaging: neighbouring cylinders
///     share points and the registration error is common to all of them). "significant" when
///     |mean| > LoD95. Fewer than min_cores measured cores: "not observed".
///  4. Trend: weighted least squares distance = a + rate * (t - t_first) over the observed
///     entries, weights 1 / sigma^2 with sigma = LoD95 / 1.96 (the reference's own entry,
///     exactly 0, gets the smallest sigma of the others: its noise is part of every other
///     measurement). The rate's standard error is scaled by sqrt(reduced chi^2) when that
///     exceeds 1 (scatter beyond the LoD); "significant" when |rate| > 1.96 sigma.
/// Thread safety: reentrant; cores are measured on options.num_threads OpenMP threads, the
/// result does not depend on their number.

#include <atomic>
#include <span>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "align/changes/detect.h"
#include "core/status.h"
#include "core/types.h"
#include "io/session.h"
#include "io/trajectory.h"

namespace vlma::changes {

/// One session of the place's history. Non-owning: `session` outlives the call.
struct TimelineSessionInput {
  const Session* session = nullptr;
  Trajectory T_frame_lidar;          ///< lidar poses in the common frame
  std::vector<Matrix6d> covariance;  ///< optional, one per pose (see ChangeSessionInput)
  TimeNs capture_time = 0;           ///< when it was recorded, ns since the Unix epoch
};

struct TimelineOptions {
  double radius_m = 0.2;        ///< cores within this of the point, metres
  double core_spacing_m = 0.05; ///< core grid, metres
  M3c2Params m3c2;
  double min_range_m = 1.0;     ///< scan points nearer their sensor are dropped, metres
  double max_range_m = 15.0;    ///< ... and farther ones; a session farther than this did not see the place
  double window_s = 2.0;        ///< half-width of a session's pass around its foot, seconds
  int min_cores = 3;            ///< measured cores a session needs to count as observing the place
  int num_threads = 2;
  const std::atomic<bool>* cancel = nullptr;  ///< optional, not owned: true -> CANCELLED

  Status Validate() const;  ///< INVALID_ARGUMENT naming the field
};

struct TimelineEntry {
  size_t session = 0;         ///< index into the input sessions
  TimeNs capture_time = 0;
  bool observed = false;      ///< at least min_cores cores measured
  bool reference = false;     ///< the first observing session (distance 0 by definition)
  int cores = 0;              ///< measured cores
  double distance_m = 0.0;    ///< mean signed distance from the reference, along the normal (> 0: gain)
  double lod_m = 0.0;         ///< mean per-core LoD95, metres
  double registration_sigma_m = 0.0;  ///< mean registration share (1 sigma along the normal)
  bool significant = false;   ///< |distance_m| > lod_m
  double sensor_distance_m = 0.0;  ///< from the point to the session's nearest sensor position; < 0: none
  std::string note;           ///< why not observed (empty when observed)
};

struct TimelineTrend {
  bool fitted = false;        ///< >= 2 observed entries spanning a non-zero time
  int sessions = 0;           ///< entries in the fit
  double offset_m = 0.0;      ///< the fitted distance at the reference's capture time
  double rate_m_per_year = 0.0;
  double rate_sigma_m_per_year = 0.0;  ///< 1 sigma
  double reduced_chi2 = 0.0;  ///< of the fit (0 with 2 entries)
  bool significant = false;   ///< |rate| > 1.96 sigma
};

struct Timeline {
  Eigen::Vector3d point = Eigen::Vector3d::Zero();
  Eigen::Vector3d normal = Eigen::Vector3d::Zero();  ///< mean core normal (zero when no reference)
  int cores = 0;                   ///< core points of the reference
  std::vector<TimelineEntry> entries;  ///< one per input session, by capture time
  TimelineTrend trend;
  double total_ms = 0.0;
};

/// INVALID_ARGUMENT for bad options, a non-finite point, a missing session or covariances
/// that do not match their trajectory; CANCELLED when options.cancel is set. A place that no
/// session saw is not an error: every entry is "not observed" and the trend is not fitted.
Result<Timeline> ComputeTimeline(std::span<const TimelineSessionInput> sessions, const Eigen::Vector3d& point,
                                 const TimelineOptions& options);

/// The weighted least-squares line of step 4 (times in years from the first, values and
/// 1-sigma uncertainties in metres, all the same size; sigmas > 0).
TimelineTrend FitTrend(std::span<const double> years, std::span<const double> values, std::span<const double> sigmas);

}  // namespace vlma::changes
