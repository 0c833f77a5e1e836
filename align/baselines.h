#pragma once
/// Internal to the pipeline: the paper's baselines beside VLMA.
///   gicp     WholeMapGicp: both whole maps registered from the identity (the naive one)
///   vma/lma  KeepBestSingleTransform: the best-fitness relative pose as one rigid
///            transform, in place of the consensus filter and the spline
/// Each pays only for what it uses: WholeMapGicp reads every scan once into two maps and
/// needs no index.

#include <cstddef>
#include <vector>

#include "align/pipeline.h"
#include "align/relative_filter.h"

namespace vlma::stages {

/// The naive baseline: GICP of the two whole maps (0.3 m voxels) from the identity, then the
/// fitness check of the whole target map. No false alignments here either: a GICP that
/// finds no correspondences under the identity, or a fit that fails the check, is
/// no_overlap (the candidate row keeps the rejected transform and its figures).
Result<AlignmentResult> WholeMapGicp(const Session& ref, const Session& tgt, const PipelineOptions& o);

/// vma / lma: of the registered candidates `chosen` (measurement meas[k] of chosen[k]),
/// keeps the one with the lowest fitness mean as res.relative (marked filter_inlier).
void KeepBestSingleTransform(const std::vector<size_t>& chosen, const std::vector<RelativePoseMeasurement>& meas,
                             AlignmentResult& res);

}  // namespace vlma::stages
