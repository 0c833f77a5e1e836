#include "align/changes/detect.h"

#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <ctime>

#include "align/changes/detect_internal.h"

namespace vlma::changes {
namespace {

using namespace detail;
using Clock = std::chrono::steady_clock;

double MsSince(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

double ProcessCpuMs() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return 1e3 * static_cast<double>(ts.tv_sec) + 1e-6 * static_cast<double>(ts.tv_nsec);
}

/// Wall and process CPU time since construction, as a ChangeStage.
struct Stopwatch {
  Clock::time_point wall = Clock::now();
  double cpu = ProcessCpuMs();
  ChangeStage Stage(const char* name) const { return {name, MsSince(wall), ProcessCpuMs() - cpu}; }
};

Eigen::Matrix3d Skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d S;
  S << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return S;
}

Status ValidateInput(const ChangeSessionInput& in, const char* who) {
  if (!in.session) return InvalidArgument(std::string(who) + ": no session");
  if (in.T_frame_lidar.empty()) return InvalidArgument(std::string(who) + ": no poses in the frame");
  if (!in.covariance.empty() && in.covariance.size() != in.T_frame_lidar.size()) {
    return InvalidArgument(std::string(who) + ": " + std::to_string(in.covariance.size()) + " covariances for " +
                           std::to_string(in.T_frame_lidar.size()) + " poses");
  }
  for (size_t i = 0; i < in.covariance.size(); ++i) {
    if (!in.covariance[i].allFinite()) return InvalidArgument(std::string(who) + ": covariance " + std::to_string(i) + " is not finite");
  }
  if (in.session->scans.empty()) return InvalidArgument(std::string(who) + ": the session has no scans");
  return Status::Ok();
}

/// M3C2 at reference cores and open gains at target points (steps 3-4), into `results`;
/// false when cancelled.
bool RunM3c2(const Context& ctx, const ChangeProgress& progress, std::vector<CoreResult>* results, ChangeReport* out) {
  const ChangeOptions& o = *ctx.o;
  const Cloud& ref = *ctx.ref;
  const Cloud& tgt = *ctx.tgt;
  const auto report = [&](const char* stage, double f) {
    if (progress) progress(stage, f);
  };
  Stopwatch t0;
  const std::vector<Candidate> cand = CoreCandidates(ctx, ref, ref.stamps, /*owned=*/true);
  out->candidate_cores = cand.size();
  out->stages.push_back(t0.Stage("core_points"));
  t0 = Stopwatch{};
  std::vector<CoreResult> ref_results(cand.size());
  if (!ForEachCore(
          o, cand.size(),
          [&](size_t k, Scratch& s) { ref_results[k] = EvaluateReferenceCore(ctx, ref.points[cand[k].point], cand[k].foot, s); },
          [&](double f) { report("m3c2", 0.4 + 0.4 * f); })) {
    return false;
  }
  out->stages.push_back(t0.Stage("m3c2"));

  // Open gains from target points of paired scans, at the time of the reference scan each stands for.
  t0 = Stopwatch{};
  std::vector<TimeNs> time_of(tgt.stamps.size(), kUnusedScan);
  for (size_t s = 0; s < time_of.size(); ++s) {
    if (ctx.pair[s] >= 0) time_of[s] = ref.stamps[static_cast<size_t>(ctx.pair[s])];
  }
  const std::vector<Candidate> tcand = CoreCandidates(ctx, tgt, time_of, /*owned=*/true);
  std::vector<CoreResult> tgt_results(tcand.size());
  if (!ForEachCore(
          o, tcand.size(),
          [&](size_t k, Scratch& s) {
            const std::uint32_t i = tcand[k].point;
            tgt_results[k] = EvaluateTargetCore(ctx, tgt.points[i], tgt.scan_of[i], tcand[k].foot, s);
          },
          [&](double f) { report("gains", 0.8 + 0.1 * f); })) {
    return false;
  }
  out->stages.push_back(t0.Stage("open_gains"));
  std::vector<double> lods, sigmas;
  for (auto& r : ref_results) {
    switch (r.outcome) {
      case CoreOutcome::kMeasured:
        ++out->measured_cores;
        lods.push_back(r.core.lod);
        sigmas.push_back(r.core.registration_sigma);
        break;
      case CoreOutcome::kOpen: ++out->open_loss_cores; break;
      case CoreOutcome::kUnseen: ++out->unseen_cores; break;
      case CoreOutcome::kObstructed: ++out->obstructed_cores; break;
      case CoreOutcome::kSparse: ++out->sparse_cores; break;
      case CoreOutcome::kNone: break;
    }
    if (r.outcome == CoreOutcome::kMeasured || r.outcome == CoreOutcome::kOpen) results->push_back(r);
  }
  for (auto& r : tgt_results) {
    if (r.outcome != CoreOutcome::kOpen) continue;
    ++out->open_gain_cores;
    results->push_back(r);
  }
  out->median_lod_m = Median(lods);
  out->median_registration_sigma_m = Median(sigmas);
  return true;
}

/// Plain cloud-to-cloud: nearest neighbour in the whole other cloud, both ways.
void RunCloudToCloud(const Context& ctx, std::vector<CoreResult>* results, ChangeReport* out) {
  const ChangeOptions& o = *ctx.o;
  const Stopwatch t0;
  const auto thr = static_cast<float>(o.c2c_threshold_m);
  const auto side = [&](const Cloud& from, const Cloud& to, bool gain) {
    const std::vector<Candidate> cand = CoreCandidates(ctx, from, std::vector<TimeNs>(from.stamps.size(), 0), /*owned=*/false);
    std::vector<CoreResult> res(cand.size());
#pragma omp parallel for schedule(dynamic, 256) num_threads(o.num_threads)
    for (size_t k = 0; k < cand.size(); ++k) {
      const Eigen::Vector3f& p = from.points[cand[k].point];
      float best = std::max(3.0f * thr, 0.3f);  // distances are reported up to this cap
      const Eigen::Vector3f r = Eigen::Vector3f::Constant(best);
      to.grid.ForEachInBox(p - r, p + r, [&](std::uint32_t i) { best = std::min(best, (to.points[i] - p).norm()); });
      CoreResult& cr = res[k];
      cr.outcome = CoreOutcome::kMeasured;
      cr.core.position = p;
      cr.core.from_target = gain;
      cr.core.distance = gain ? best : -best;
      cr.core.lod = thr;
      cr.core.significant = best > thr;
      cr.foot = cand[k].foot;
    }
    return res;
  };
  for (const auto& r : side(*ctx.ref, *ctx.tgt, false)) results->push_back(r);
  for (const auto& r : side(*ctx.tgt, *ctx.ref, true)) results->push_back(r);
  out->candidate_cores = results->size();
  out->measured_cores = results->size();
  out->median_lod_m = o.c2c_threshold_m;
  out->stages.push_back(t0.Stage("c2c"));
}

}  // namespace

const char* ChangeMethodName(ChangeMethod m) { return m == ChangeMethod::kM3c2 ? "m3c2" : "c2c"; }

std::vector<Matrix6d> CovariancesAt(const std::vector<TimeNs>& stamps, const std::vector<Matrix6d>& covariance,
                                    const Trajectory& at) {
  std::vector<Matrix6d> out;
  if (covariance.empty() || covariance.size() != stamps.size()) return out;
  out.reserve(at.size());
  for (TimeNs s : at.stamps) {
    const auto it = std::lower_bound(stamps.begin(), stamps.end(), s);
    size_t i = static_cast<size_t>(it - stamps.begin());
    if (i == stamps.size() || (i > 0 && s - stamps[i - 1] < stamps[i] - s)) --i;
    out.push_back(covariance[i]);
  }
  return out;
}

const char* ChangeKindName(ChangeKind k) {
  switch (k) {
    case ChangeKind::kLoss: return "loss";
    case ChangeKind::kGain: return "gain";
    case ChangeKind::kMoved: return "moved";
  }
  return "?";
}

Status ChangeOptions::Validate() const {
  auto positive = [](double v) { return std::isfinite(v) && v > 0; };
  if (!positive(m3c2.normal_radius)) return InvalidArgument("ChangeOptions.m3c2.normal_radius must be > 0");
  if (!positive(m3c2.cylinder_radius)) return InvalidArgument("ChangeOptions.m3c2.cylinder_radius must be > 0");
  if (!positive(m3c2.max_depth)) return InvalidArgument("ChangeOptions.m3c2.max_depth must be > 0");
  if (!positive(m3c2.layer_gap)) return InvalidArgument("ChangeOptions.m3c2.layer_gap must be > 0");
  if (m3c2.min_points < 2) return InvalidArgument("ChangeOptions.m3c2.min_points must be >= 2");
  if (m3c2.min_normal_points < 3) return InvalidArgument("ChangeOptions.m3c2.min_normal_points must be >= 3");
  if (m3c2.max_normal_points != 0 && m3c2.max_normal_points < m3c2.min_normal_points) {
    return InvalidArgument("ChangeOptions.m3c2.max_normal_points must be 0 (no thinning) or >= min_normal_points");
  }
  if (!(core_spacing_m >= 0.01 && core_spacing_m <= 5)) return InvalidArgument("ChangeOptions.core_spacing_m must be in [0.01, 5] m");
  if (!(min_range_m >= 0 && max_range_m > min_range_m && std::isfinite(max_range_m))) {
    return InvalidArgument("ChangeOptions: need 0 <= min_range_m < max_range_m (finite)");
  }
  if (!positive(window_s)) return InvalidArgument("ChangeOptions.window_s must be > 0");
  if (!positive(pair_max_distance_m)) return InvalidArgument("ChangeOptions.pair_max_distance_m must be > 0");
  if (!positive(visibility_margin_m)) return InvalidArgument("ChangeOptions.visibility_margin_m must be > 0");
  if (!positive(gain_disc_radius_m)) return InvalidArgument("ChangeOptions.gain_disc_radius_m must be > 0");
  if (min_free_rays < 1) return InvalidArgument("ChangeOptions.min_free_rays must be >= 1");
  if (!positive(cluster_link_m)) return InvalidArgument("ChangeOptions.cluster_link_m must be > 0");
  if (min_cluster_cores < 1) return InvalidArgument("ChangeOptions.min_cluster_cores must be >= 1");
  if (!(min_cluster_area_m2 >= 0 && std::isfinite(min_cluster_area_m2))) return InvalidArgument("ChangeOptions.min_cluster_area_m2 must be >= 0");
  if (!positive(base_radius_m)) return InvalidArgument("ChangeOptions.base_radius_m must be > 0");
  if (!(std::isfinite(moved_max_distance_m) && moved_max_distance_m >= 0)) return InvalidArgument("ChangeOptions.moved_max_distance_m must be >= 0");
  if (!(moved_shape_tolerance >= 0 && moved_shape_tolerance < 1)) return InvalidArgument("ChangeOptions.moved_shape_tolerance must be in [0, 1)");
  if (!(min_change_m >= 0 && std::isfinite(min_change_m))) return InvalidArgument("ChangeOptions.min_change_m must be >= 0");
  if (!positive(c2c_threshold_m)) return InvalidArgument("ChangeOptions.c2c_threshold_m must be > 0");
  if (num_threads < 1 || num_threads > 256) return InvalidArgument("ChangeOptions.num_threads must be in [1, 256]");
  return Status::Ok();
}

double SigmaAlongNormal(const Matrix6d& cov, const Eigen::Vector3d& origin, const Eigen::Vector3d& p, const Eigen::Vector3d& n) {
  Eigen::Matrix<double, 1, 6> j;
  j.head<3>() = n.transpose();
  j.tail<3>() = -(n.transpose() * Skew(p - origin));
  const double v = j * cov * j.transpose();
  return v > 0 ? std::sqrt(v) : 0.0;
}

Result<ChangeReport> DetectChanges(const ChangeSessionInput& reference, const ChangeSessionInput& target,
                                   const ChangeOptions& o, const ChangeProgress& progress) {
  const auto t_start = Clock::now();
  VLMA_RETURN_IF_ERROR(o.Validate());
  VLMA_RETURN_IF_ERROR(ValidateInput(reference, "reference"));
  VLMA_RETURN_IF_ERROR(ValidateInput(target, "target"));
  const auto report = [&](const char* stage, double f) {
    if (progress) progress(stage, f);
  };
  const auto cancelled = [] { return Cancelled("change detection cancelled"); };
  ChangeReport out;
  out.method = o.method;

  Stopwatch t0;
  report("load", 0.0);
  VLMA_ASSIGN_OR_RETURN(Cloud ref, LoadCloud(reference, o, "reference"));
  report("load", 0.2);
  VLMA_ASSIGN_OR_RETURN(Cloud tgt, LoadCloud(target, o, "target"));
  out.stages.push_back(t0.Stage("load"));
  out.reference_points = ref.points.size();
  out.target_points = tgt.points.size();
  out.reference_scans = ref.stamps.size();
  out.target_scans = tgt.stamps.size();
  report("index", 0.35);

  t0 = Stopwatch{};
  const float cell = std::max(0.2f, 2.0f * o.m3c2.cylinder_radius);
  ref.grid = SpatialGrid(ref.points, cell);
  tgt.grid = SpatialGrid(tgt.points, cell);
  const Context ctx = BuildContext(o, ref, tgt, target.matched_times, &out);
  out.stages.push_back(t0.Stage("index"));
  if (Stopped(o)) return cancelled();
  report("cores", 0.4);

  std::vector<CoreResult> results;
  if (o.method == ChangeMethod::kM3c2) {
    if (!RunM3c2(ctx, progress, &results, &out)) return cancelled();
  } else {
    RunCloudToCloud(ctx, &results, &out);
  }
  if (Stopped(o)) return cancelled();
  report("cluster", 0.9);

  t0 = Stopwatch{};
  AssembleChanges(ctx, results, &out);
  out.stages.push_back(t0.Stage("cluster"));
  out.total_ms = MsSince(t_start);
  report("done", 1.0);
  return out;
}

}  // namespace vlma::changes
