#pragma once
/// Internal to the pipeline's stage files (align/{session_index,aggregate_store,candidates,
/// registration,baselines,pipeline}.cpp): clocks, progress and cancellation helpers shared
/// by the stages. Not part of the engine's API; nothing outside align/ includes it.

#include <algorithm>
#include <chrono>
#include <cstddef>
#include <span>
#include <string>

#include "align/pipeline.h"
#include "align/pipeline_options.h"
#include "align/session_index.h"
#include "io/session.h"

namespace vlma::stages {

using Clock = std::chrono::steady_clock;

inline double MsSince(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

inline bool IsCancelled(const PipelineOptions& o) { return o.cancel && o.cancel->load(); }

inline bool UsesImages(Method m) { return m == Method::kVlma || m == Method::kVlmaRigid || m == Method::kVma; }

/// Whether the method proposes ScanContext retrievals (lma; vlma modes unless switched off),
/// i.e. needs the sessions' ScanContext index.
inline bool UsesLidarRetrieval(const PipelineOptions& o) {
  return o.method == Method::kLma ||
         ((o.method == Method::kVlma || o.method == Method::kVlmaRigid) && o.lidar_retrieval);
}

inline void Report(const PipelineProgress& p, const std::string& stage, double f) {
  if (p) p(stage, f);
}

/// Maps [0, 1] of a sub-task onto [lo, hi] of the caller's progress.
struct ProgressSpan {
  const PipelineProgress& progress;
  double lo = 0, hi = 1;
  void operator()(const std::string& stage, double f) const { Report(progress, stage, lo + (hi - lo) * f); }
};

/// Stage timings accumulated over the references.
struct StageClock {
  size_t in = 0, out = 0;
  double ms = 0;
};

/// Per-pose support of res.aligned from the target times of the measurements that
/// constrain it (align/support.h).
inline void SetSupport(std::span<const TimeNs> measurement_times, const PipelineOptions& o, AlignmentResult& res) {
  res.support = ComputeSupport(measurement_times, res.aligned.stamps, o.support);
  res.support_summary = Summarize(res.support);
}

/// "N of M poses supported, E extrapolated, U unsupported".
inline std::string SupportText(const AlignmentResult& res) {
  const SupportSummary& s = res.support_summary;
  return std::to_string(s.supported) + " of " + std::to_string(s.total()) + " poses supported, " +
         std::to_string(s.extrapolated) + " extrapolated, " + std::to_string(s.unsupported) + " unsupported";
}

struct SessionContext;

/// IndexSession with the session's context of the call (align/session_index.h), so the
/// aggregates described for retrieval are the ones registration later uses.
Result<SessionIndex> IndexWith(const Session& s, SessionContext& ctx, const PipelineOptions& o, const IndexOptions& what,
                               const PipelineProgress& progress);

}  // namespace vlma::stages
