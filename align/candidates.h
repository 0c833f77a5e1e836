#pragma once
/// Internal to the pipeline: the candidate stages of the paper's Figure 1, before
/// registration. Each appends its StageReport to res.stages and its verdicts to the
/// candidates (MatchCandidate fields of align/pipeline.h).
///   VisualCandidates   vpr (inverted-index query per target query image) + verify
///   LidarCandidates    lpr_retrieval (ScanContext ring-key index over the references)
///   Thin               one visual + one lidar candidate per registration_stride_s
///   CheckScanContext   lpr: ScanContext distance of the two aggregates (vlma modes)
/// Thread safety: each call uses options.num_threads OpenMP threads; one call at a time per
/// AlignmentResult.

#include <cstddef>
#include <functional>
#include <span>
#include <vector>

#include "align/aggregate_store.h"
#include "align/pipeline.h"
#include "align/pipeline_internal.h"

namespace vlma::stages {

/// Visual candidates (vlma, vma): one inverted-index query per target query image over the
/// reference images of every reference, then geometric verification.
Status VisualCandidates(std::span<const ReferenceSession> refs, const Session& tgt, const SessionIndex& tgt_index,
                        const PipelineOptions& o, AlignmentResult& res);

/// Lidar candidates (lma; vlma's lidar retrieval): a ScanContext ring-key index over the
/// reference scans of every reference, one query per target query scan.
Status LidarCandidates(std::span<const ReferenceSession> refs, const SessionIndex& tgt_index, const PipelineOptions& o,
                       AlignmentResult& res);

/// Per registration_stride_s of target time, one visual candidate (the most inliers, then
/// the best score) and one lidar-retrieved candidate: the relative trajectory is smooth at
/// that scale and registrations are not cheap. The two kinds do not displace each other (a
/// verified view across the route must not hide a lidar match at the same time). The rest
/// are marked "thinned". Returns the kept candidate indices.
std::vector<size_t> Thin(AlignmentResult& res, TimeNs t_begin, const PipelineOptions& o);

/// The LPR filter over the candidates `todo` (all of one reference, in its context):
/// ScanContext of both middle-frame aggregates for every candidate not lidar-retrieved
/// (those passed it at retrieval). Returns the candidates that pass; calls on_done with the
/// number rejected.
std::vector<size_t> CheckScanContext(SessionContext& ref_ctx, SessionContext& tgt_ctx, std::vector<size_t> todo,
                                     const PipelineOptions& o, AlignmentResult& res, StageClock& lpr_clock,
                                     const std::function<void(size_t)>& on_done);

}  // namespace vlma::stages
