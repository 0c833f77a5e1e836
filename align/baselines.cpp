#include "align/baselines.h"

#include <cstdio>
#include <numeric>
#include <string>

#include "align/aggregate_store.h"
#include "align/kdtree.h"
#include "align/pipeline_internal.h"

namespace vlma::stages {

Result<AlignmentResult> WholeMapGicp(const Session& ref, const Session& tgt, const PipelineOptions& o) {
  const auto t_start = Clock::now();
  AlignmentResult res;
  res.method = o.method;
  SessionContext rc(ref, o), tc(tgt, o);
  std::vector<size_t> all_r(ref.scans.size()), all_t(tgt.scans.size());
  std::iota(all_r.begin(), all_r.end(), size_t{0});
  std::iota(all_t.begin(), all_t.end(), size_t{0});
  auto map_r = BuildMap(rc.cache, all_r, 0.3);
  auto map_t = BuildMap(tc.cache, all_t, 0.3);
  if (!map_r.ok()) return map_r.status();
  if (!map_t.ok()) return map_t.status();
  GicpOptions g = o.gicp;
  g.num_threads = o.num_threads;
  MatchCandidate c;
  auto fit = AlignGicp(*map_r, *map_t, Pose::Identity(), g);
  if (fit.ok()) {
    const KdTree tree(map_r->points);
    auto fr = EvaluateFitness(tree, *map_t, fit->T_target_source, o.fitness_max_distance, o.num_threads);
    c.registered = true;
    c.T_ref_target = c.T_frame_target = fit->T_target_source;
    c.gicp_iterations = fit->iterations;
    if (fr.ok()) {
      c.fitness_mean = fr->mean_distance;
      c.fitness_inlier_ratio = fr->inlier_ratio;
    }
    c.fitness_pass = fr.ok() && fr->mean_distance <= o.fitness_max_mean && fr->inlier_ratio >= o.fitness_min_inlier_ratio;
    c.verdict = c.fitness_pass ? "accepted" : "fitness";
  } else if (fit.status().code() == StatusCode::kFailedPrecondition) {
    c.verdict = "register";  // no correspondences under the identity: the maps do not overlap
  } else {
    return fit.status();
  }
  res.candidates.push_back(c);
  res.stages.push_back({"register", 1, c.fitness_pass ? 1u : 0u, MsSince(t_start)});
  char figures[160];
  std::snprintf(figures, sizeof figures, "mean %.3f m, %.1f %% of points within %.2f m", c.fitness_mean,
                100.0 * c.fitness_inlier_ratio, o.fitness_max_distance);
  if (c.fitness_pass) {
    res.spline = SE3Spline::Constant(c.T_ref_target, tgt.trajectory.begin_time(), tgt.trajectory.end_time());
    res.status = AlignmentResult::Status::kAligned;
    res.message = std::string("whole-map GICP (") + figures + ")";
    res.aligned = ApplyAlignment(res.spline, tgt.trajectory);
    SetSupport(tgt.trajectory.stamps, o, res);  // the whole map is one measurement of every pose
  } else {
    res.status = AlignmentResult::Status::kNoOverlap;
    res.message = c.registered ? std::string("whole-map GICP failed the fitness check (") + figures + ")"
                               : "whole-map GICP: " + std::string(fit.status().message());
  }
  res.total_ms = MsSince(t_start);
  return res;
}

void KeepBestSingleTransform(const std::vector<size_t>& chosen, const std::vector<RelativePoseMeasurement>& meas,
                             AlignmentResult& res) {
  if (meas.empty()) return;
  size_t b = 0;
  for (size_t k = 1; k < chosen.size(); ++k) {
    if (res.candidates[chosen[k]].fitness_mean < res.candidates[chosen[b]].fitness_mean) b = k;
  }
  res.candidates[chosen[b]].filter_inlier = true;
  res.relative = {meas[b]};
}

}  // namespace vlma::stages
