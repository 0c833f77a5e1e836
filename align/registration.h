#pragma once
/// Internal to the pipeline: the registration stage (the paper's map registration, eq.
/// 4.5 / 4.6). Each candidate's two aggregates are registered by GICP in their middle-scan
/// frames from the best initial guess known (the essential matrix's rotation with the
/// lidar-depth translation, or the ScanContext yaw), coarse then fine, and checked by the
/// fitness of larger aggregates. Fills the candidates' registration fields
/// (depth_*, registered, T_ref_target, T_frame_target, gicp_iterations, fitness_*).
/// Thread safety: options.num_threads OpenMP threads over the candidates, one GICP thread
/// each; one call at a time per AlignmentResult.

#include <cstddef>
#include <functional>
#include <vector>

#include "align/aggregate_store.h"
#include "align/pipeline.h"
#include "align/pipeline_internal.h"

namespace vlma::stages {

/// Registers the candidates `todo` of reference `ref` (all in its context ref_ctx) and runs
/// the fitness check; stricter for candidates without visual support. Calls on_done(1) per
/// candidate registered; skips the rest once options.cancel reads true.
void RegisterCandidates(const ReferenceSession& ref, SessionContext& ref_ctx, SessionContext& tgt_ctx,
                        const std::vector<size_t>& todo, const PipelineOptions& o, AlignmentResult& res,
                        StageClock& reg_clock, const std::function<void(size_t)>& on_done);

}  // namespace vlma::stages
