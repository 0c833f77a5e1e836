#pragma once
/// Per-pose support of an alignment: how well T_frame_target(t) is constrained at each
/// placed target pose, so a pose beyond what the relative poses pin down is reported as
/// such instead of silently as aligned.
///
/// A pose at target time t is
///   supported     an accepted relative pose lies within max_gap_s of t (and, where the
///                 spline's uncertainty is known, its position sigma is <= max_sigma_m);
///   extrapolated  not supported, and t lies before the first or after the last accepted
///                 relative pose (the spline holds its end value there);
///   unsupported   not supported, inside the span of the relative poses (a hole).
/// Units: seconds, metres; times in ns (core/types.h). Pure functions, thread-safe.

#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <string>
#include <vector>

#include "core/status.h"
#include "core/types.h"

namespace vlma {

enum class SupportStatus : std::uint8_t { kSupported = 0, kExtrapolated = 1, kUnsupported = 2 };

/// "supported", "extrapolated", "unsupported".
const char* SupportStatusName(SupportStatus s);
/// The inverse of SupportStatusName; INVALID_ARGUMENT naming the word otherwise.
Result<SupportStatus> ParseSupportStatus(const std::string& name);

struct SupportOptions {
  /// s, > 0. Drift moves T_frame_target by ~1-3 cm/s at walking speed, and registration
  /// runs every 2 s: within 3 s of a relative pose the spline is pinned down.
  double max_gap_s = 3.0;
  /// m, > 0. Upper bound of the spline's 1-sigma position uncertainty at a supported pose
  /// (applies only where the uncertainty is known).
  double max_sigma_m = 0.1;

  /// OK, or INVALID_ARGUMENT naming the offending field.
  Status Validate() const;
};

struct PoseSupport {
  SupportStatus status = SupportStatus::kUnsupported;
  double gap_s = std::numeric_limits<double>::infinity();  ///< to the nearest accepted relative pose, s
  double sigma_m = std::numeric_limits<double>::quiet_NaN();  ///< spline position sigma, m; NaN = unknown
};

struct SupportSummary {
  size_t supported = 0, extrapolated = 0, unsupported = 0;
  double max_gap_s = 0;  ///< largest gap over all poses (inf when there are no relative poses)
  size_t total() const { return supported + extrapolated + unsupported; }
  double supported_fraction() const { return total() ? static_cast<double>(supported) / static_cast<double>(total()) : 0.0; }
};

/// Support of the poses at `stamps` (any order) given the target times of the accepted
/// relative poses (any order, may repeat) and, optionally, the spline's position sigma at
/// each stamp (empty = unknown; else one per stamp, NaN entries unknown). No relative pose:
/// every pose is extrapolated with an infinite gap.
std::vector<PoseSupport> ComputeSupport(std::span<const TimeNs> relative_times, std::span<const TimeNs> stamps,
                                        const SupportOptions& options, std::span<const double> sigma_m = {});

SupportSummary Summarize(std::span<const PoseSupport> support);

}  // namespace vlma
