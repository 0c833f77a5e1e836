#include "align/pipeline.h"

#include <algorithm>
#include <cmath>
#include <atomic>
#include <limits>
#include <map>
#include <memory>
#include <mutex>
#include <set>
#include <string>

#include "align/aggregate_store.h"
#include "align/baselines.h"
#include "align/candidates.h"
#include "align/pipeline_internal.h"
#include "align/registration.h"
#include "core/se3.h"
#include "io/covariance.h"

/// The pipeline of the paper's Figure 1, top-down (AlignWith): place-recognition
/// candidates (align/candidates.h), registration of the aggregates (align/registration.h,
/// aggregates from align/aggregate_store.h), the consensus filter over the relative poses
/// (align/relative_filter.h) and the spline (align/spline.h); the baselines in
/// align/baselines.h; the session indexes in align/session_index.h.

namespace vlma {
namespace {

using namespace stages;  // NOLINT: the stage functions of this pipeline

Status CheckInputs(std::span<const ReferenceSession> refs, const Session& tgt, const PipelineOptions& o) {
  if (refs.empty()) return InvalidArgument("no reference sessions to align to");
  if (tgt.trajectory.empty()) return InvalidArgument("the target session has an empty trajectory");
  if (tgt.scans.empty()) return FailedPrecondition("the target session has no lidar scans");
  for (size_t r = 0; r < refs.size(); ++r) {
    const auto& ref = refs[r];
    const std::string name = "reference " + std::to_string(ref.id);
    if (!ref.session || !ref.index) return InvalidArgument(name + " has no session or index");
    if (ref.session->trajectory.empty()) return InvalidArgument(name + " has an empty trajectory");
    if (ref.session->scans.empty()) return FailedPrecondition(name + " has no lidar scans");
    if (UsesImages(o.method) && !ref.session->calibration) {
      return FailedPrecondition(name + " has no calibration; method " + MethodName(o.method) + " needs images");
    }
  }
  if (UsesImages(o.method) && (!tgt.calibration || tgt.images.empty())) {
    return FailedPrecondition(std::string("method ") + MethodName(o.method) +
                              " needs images and calibration in both sessions; use --method lma for lidar-only sessions");
  }
  if (o.method == Method::kGicp && refs.size() != 1) return InvalidArgument("method gicp aligns to exactly one reference");
  return Status::Ok();
}

/// The middle scans of a session index's ScanContext entries: its places.
std::vector<size_t> PlaceScans(const SessionIndex& index) {
  std::vector<size_t> places;
  places.reserve(index.scans.size());
  for (const auto& s : index.scans) places.push_back(s.scan);
  return places;
}

/// The ScanContext-rejected, visually verified candidates of `items` in registration-stride
/// slots where no candidate passed the fitness check yet: one per slot, the most inliers.
/// ScanContext is egocentric and polar, so a target walking a laterally shifted route fails
/// it at true places (distances 0.16-0.33 against psi 0.15 on low-texture shifted lab pairs),
/// leaving holes in the support that the spline bridges blindly.
std::vector<size_t> FallbackForHoles(const std::vector<size_t>& items, TimeNs t_begin, const PipelineOptions& o,
                                     const AlignmentResult& res) {
  const TimeNs stride = std::max<TimeNs>(1, FromSeconds(o.registration_stride_s));
  std::set<TimeNs> covered;
  for (const auto& c : res.candidates) {
    if (c.fitness_pass) covered.insert((c.target_time - t_begin) / stride);
  }
  std::map<TimeNs, size_t> best;
  for (size_t i : items) {
    const auto& c = res.candidates[i];
    if (c.lidar_retrieved || !c.verified || !c.lpr_run || c.lpr_pass) continue;
    const TimeNs slot = (c.target_time - t_begin) / stride;
    if (covered.count(slot)) continue;
    auto it = best.find(slot);
    if (it == best.end() || c.inliers > res.candidates[it->second].inliers) best[slot] = i;
  }
  std::vector<size_t> out;
  for (const auto& [slot, i] : best) out.push_back(i);
  return out;
}

/// LPR check (vlma modes with the ScanContext filter) and registration of the thinned
/// candidates, one reference at a time, so only one reference's scans and aggregates are in
/// memory. With lidar_only_where_needed the visual candidates go first and a slot's
/// lidar-retrieved candidate only where no visual one registered; then, where a stride slot
/// is still without a relative pose, the ScanContext-rejected verified candidates there at
/// the lidar-only fitness thresholds (o.lpr_fallback). Appends the "lpr", "register" and
/// "lpr_fallback" stage reports.
Status CheckAndRegister(std::span<const ReferenceSession> refs, SessionContext& tgt_ctx, SessionContext* single_ref_ctx,
                        const std::vector<size_t>& todo, TimeNs t_begin, const PipelineOptions& o,
                        const PipelineProgress& progress, AlignmentResult& res) {
  // LPR filter (vlma modes only; vma skips it, lma used it for retrieval).
  const bool vlma_mode = o.method == Method::kVlma || o.method == Method::kVlmaRigid;
  const bool lpr = vlma_mode && o.scancontext_filter;
  StageClock lpr_clock, reg_clock, fallback_clock;
  PipelineOptions strict = o;  // the fallback has no lidar-descriptor support: the lidar-only gate
  strict.fitness_max_mean = std::min(o.fitness_max_mean, o.lidar_only_max_mean);
  strict.fitness_min_inlier_ratio = std::max(o.fitness_min_inlier_ratio, o.lidar_only_min_inlier_ratio);
  std::atomic<size_t> done{0};
  std::mutex progress_mutex;
  const auto on_done = [&](size_t n) {
    const size_t d = done += n;
    if (!progress) return;
    std::lock_guard<std::mutex> lock(progress_mutex);
    progress("register", 0.1 + 0.85 * static_cast<double>(d) / static_cast<double>(std::max<size_t>(1, todo.size())));
  };
  const auto check_and_register = [&](const std::vector<size_t>& batch) {
    std::map<size_t, std::vector<size_t>> by_reference;
    for (size_t i : batch) by_reference[res.candidates[i].reference].push_back(i);
    for (auto& [r, items] : by_reference) {
      std::unique_ptr<SessionContext> owned;
      SessionContext* ctx = single_ref_ctx;
      if (!ctx) {
        owned = std::make_unique<SessionContext>(*refs[r].session, o);
        ctx = owned.get();
      }
      ctx->store.SetPlaces(PlaceScans(*refs[r].index));
      if (IsCancelled(o)) break;
      const std::vector<size_t> checked =
          lpr ? CheckScanContext(*ctx, tgt_ctx, items, o, res, lpr_clock, on_done) : items;
      RegisterCandidates(refs[r], *ctx, tgt_ctx, checked, o, res, reg_clock, on_done);
      if (lpr && o.lpr_fallback && !IsCancelled(o)) {
        const std::vector<size_t> fill = FallbackForHoles(items, t_begin, o, res);
        RegisterCandidates(refs[r], *ctx, tgt_ctx, fill, strict, res, fallback_clock, [](size_t) {});
      }
    }
  };
  if (o.lidar_only_where_needed) {
    std::vector<size_t> visual, lidar;
    for (size_t i : todo) (res.candidates[i].lidar_retrieved ? lidar : visual).push_back(i);
    check_and_register(visual);
    if (!IsCancelled(o)) {
      const std::vector<size_t> needed = ThinSupported(lidar, t_begin, o, res);
      on_done(lidar.size() - needed.size());
      check_and_register(needed);
    }
  } else {
    check_and_register(todo);
  }
  if (IsCancelled(o)) return Cancelled("alignment cancelled");
  if (lpr) res.stages.push_back({"lpr", lpr_clock.in, lpr_clock.out, lpr_clock.ms});
  res.stages.push_back({"register", reg_clock.in, reg_clock.out, reg_clock.ms});
  if (lpr && o.lpr_fallback) {
    res.stages.push_back({"lpr_fallback", fallback_clock.in, fallback_clock.out, fallback_clock.ms});
  }
  return Status::Ok();
}

/// The best-fitness registered candidate per target time (marked best_for_target), by time.
std::vector<size_t> BestPerTargetTime(const std::vector<size_t>& todo, AlignmentResult& res) {
  std::map<TimeNs, size_t> best;
  for (size_t i : todo) {
    const auto& c = res.candidates[i];
    if (!c.fitness_pass) continue;
    auto it = best.find(c.target_time);
    if (it == best.end() || c.fitness_mean < res.candidates[it->second].fitness_mean) best[c.target_time] = i;
  }
  std::vector<size_t> chosen;
  for (const auto& [t, i] : best) {
    res.candidates[i].best_for_target = true;
    chosen.push_back(i);
  }
  return chosen;
}

/// Robust consensus over the chosen relative poses (vlma modes); the paper's vma/lma keep
/// the best single transform. Fills res.relative; appends the "filter" stage report.
Status FilterCandidates(const std::vector<size_t>& chosen, const Session& tgt, const PipelineOptions& o,
                        AlignmentResult& res) {
  const bool vlma_mode = o.method == Method::kVlma || o.method == Method::kVlmaRigid;
  const auto t0 = Clock::now();
  std::vector<RelativePoseMeasurement> meas;
  for (size_t i : chosen) {
    const auto& c = res.candidates[i];
    RelativePoseMeasurement m;
    m.target_time = c.target_time;
    m.T_ref_target = c.T_frame_target;
    auto p = tgt.trajectory.At(c.target_time);
    m.anchor_target = p.ok() ? Eigen::Vector3d(p->translation()) : Eigen::Vector3d::Zero();
    meas.push_back(m);
  }
  if (vlma_mode && !meas.empty()) {
    auto f = FilterRelativePoses(meas, o.filter);
    if (!f.ok()) return f.status();
    for (size_t k = 0; k < chosen.size(); ++k) res.candidates[chosen[k]].filter_inlier = f->inlier[k];
    res.relative = f->has_consensus ? SelectInliers(meas, f->inlier) : std::vector<RelativePoseMeasurement>{};
    if (!f->has_consensus) res.message = "no consensus among relative poses: " + f->reason;
  } else {
    KeepBestSingleTransform(chosen, meas, res);
  }
  res.stages.push_back({"filter", meas.size(), res.relative.size(), MsSince(t0)});
  return Status::Ok();
}

/// Registrations held to the stricter lidar-only gate (lidar-only candidates, and the
/// ScanContext fallback of CheckAndRegister) that failed it but pass the ordinary gate are
/// admitted where they agree with the spline of the relative poses accepted so far: within
/// o.consistency_max_m at their anchor and o.consistency_max_deg, plus the filter's drift
/// allowance per second to the nearest accepted relative pose. The strict gate is there
/// because repetitive structure fits "well" at the wrong place; a wrong place is metres off
/// the accepted ones, while true reverse-route bridge matches fail the strict gate by a few
/// millimetres (mean 0.129-0.130 m against 0.125 m). Needs min_relative_poses accepted.
/// Appends the "consistency" stage report.
Status AdmitConsistent(const Session& tgt, const PipelineOptions& o, AlignmentResult& res) {
  const auto t0 = Clock::now();
  std::vector<size_t> gray;
  std::set<TimeNs> have;
  for (const auto& m : res.relative) have.insert(m.target_time);
  for (size_t i = 0; i < res.candidates.size(); ++i) {
    const auto& c = res.candidates[i];
    const bool strict_gate = (c.lidar_retrieved && !c.verified) || (c.verified && c.lpr_run && !c.lpr_pass);
    if (!strict_gate || !c.registered || c.fitness_pass || have.count(c.target_time)) continue;
    if (c.fitness_mean > o.fitness_max_mean || c.fitness_inlier_ratio < o.fitness_min_inlier_ratio) continue;
    gray.push_back(i);
  }
  size_t admitted = 0;
  if (!gray.empty() && res.relative.size() >= static_cast<size_t>(std::max(2, o.min_relative_poses))) {
    SplineFitOptions so = o.spline;
    so.mode = SplineMode::kSpline;
    auto fit = FitSE3Spline(res.relative, so);
    if (!fit.ok()) return fit.status().WithContext("fitting the accepted relative poses for the consistency check");
    std::vector<TimeNs> times(have.begin(), have.end());
    // Best (lowest fitness mean) gray candidate per target time first.
    std::sort(gray.begin(), gray.end(), [&](size_t a, size_t b) {
      return res.candidates[a].fitness_mean < res.candidates[b].fitness_mean;
    });
    for (size_t i : gray) {
      auto& c = res.candidates[i];
      if (have.count(c.target_time)) continue;
      const auto p = tgt.trajectory.At(c.target_time);
      const Eigen::Vector3d anchor = p.ok() ? Eigen::Vector3d(p->translation()) : Eigen::Vector3d::Zero();
      const auto it = std::lower_bound(times.begin(), times.end(), c.target_time);
      double gap_s = std::numeric_limits<double>::infinity();
      if (it != times.end()) gap_s = ToSeconds(*it - c.target_time);
      if (it != times.begin()) gap_s = std::min(gap_s, ToSeconds(c.target_time - *std::prev(it)));
      const Pose T = fit->spline.Evaluate(c.target_time);
      const double trans = (T * anchor - c.T_frame_target * anchor).norm();
      const double rot = RotationAngleDeg(Pose(T.inverse() * c.T_frame_target));
      if (trans > o.consistency_max_m + o.filter.translation_drift_m_per_s * gap_s) continue;
      if (rot > o.consistency_max_deg + o.filter.rotation_drift_deg_per_s * gap_s) continue;
      RelativePoseMeasurement m;
      m.target_time = c.target_time;
      m.T_ref_target = c.T_frame_target;
      m.anchor_target = anchor;
      res.relative.push_back(m);
      c.best_for_target = true;
      c.filter_inlier = true;
      have.insert(c.target_time);
      ++admitted;
    }
    std::sort(res.relative.begin(), res.relative.end(),
              [](const auto& a, const auto& b) { return a.target_time < b.target_time; });
  }
  res.stages.push_back({"consistency", gray.size(), admitted, MsSince(t0)});
  return Status::Ok();
}

/// res.covariance (one per target pose, PoseCovariance) and res.uncertainty from the fit's
/// covariance.
void SetPoseCovariances(const SplineCovariance& covariance, const Trajectory& target, AlignmentResult& res) {
  res.covariance.reserve(target.size());
  for (size_t i = 0; i < target.size(); ++i) {
    res.covariance.push_back(PoseCovariance(res.spline, covariance, target.stamps[i], target.poses[i]));
  }
  PoseUncertaintySummary& u = res.uncertainty;
  u.valid = true;
  u.estimated = covariance.estimated;
  u.registration_sigma_m = std::sqrt(covariance.variance_factor) * covariance.measurement_sigma_m;
  u.registration_sigma_deg = std::sqrt(covariance.rotation_variance_factor) * covariance.measurement_sigma_rad * 180.0 / M_PI;
  u.translation_inflation = covariance.translation_inflation;
  u.rotation_inflation = covariance.rotation_inflation;
  const CovarianceSummary summary = SummarizeCovariances(res.covariance);
  u.median_sigma_m = summary.median_sigma_m;
  u.max_sigma_m = summary.max_sigma_m;
}

void AssignVerdicts(AlignmentResult& res) {
  for (auto& c : res.candidates) {
    if (c.verdict == "thinned") continue;
    if (c.filter_inlier) c.verdict = "accepted";
    else if (c.best_for_target) c.verdict = "filter";
    else if (c.fitness_pass) c.verdict = "not_best_for_target";
    else if (c.registered) c.verdict = "fitness";
    else if (c.lpr_run && !c.lpr_pass) c.verdict = "scancontext";
    else if (c.verify_run && !c.verified) c.verdict = "verify";
    else c.verdict = "register";
  }
}

/// T_frame_target(t) from res.relative: the B-spline (vlma), one rigid transform fitted to
/// all (vlma-rigid) or the single kept one (vma, lma); then the aligned trajectory.
Status FitTrajectory(const Session& tgt, const PipelineOptions& o, AlignmentResult& res) {
  const auto t0 = Clock::now();
  SplineFitOptions so = o.spline;
  so.mode = o.method == Method::kVlma ? SplineMode::kSpline : SplineMode::kRigid;
  so.compute_covariance = o.pose_covariance;
  SplineCovariance covariance;
  if (o.method == Method::kVma || o.method == Method::kLma) {
    res.spline = SE3Spline::Constant(res.relative.front().T_ref_target, res.relative.front().target_time,
                                     res.relative.front().target_time);
  } else {
    auto fit = FitSE3Spline(res.relative, so);
    if (!fit.ok()) return fit.status().WithContext("fitting T_ref_target(t)");
    res.spline = fit->spline;
    res.spline_summary = fit->summary;
    covariance = std::move(fit->covariance);
  }
  res.stages.push_back({"trajectory", res.relative.size(), res.relative.size(), MsSince(t0)});
  res.aligned = ApplyAlignment(res.spline, tgt.trajectory);
  std::vector<double> sigma_m;
  if (o.pose_covariance && covariance.valid) {
    const auto t_cov = Clock::now();
    SetPoseCovariances(covariance, tgt.trajectory, res);
    for (const auto& c : res.covariance) sigma_m.push_back(PositionSigmaM(c));
    res.uncertainty.time_ms = MsSince(t_cov) + res.spline_summary.covariance_ms;
  }
  std::vector<TimeNs> relative_times;
  for (const auto& m : res.relative) relative_times.push_back(m.target_time);
  res.support = ComputeSupport(relative_times, res.aligned.stamps, o.support, sigma_m);
  res.support_summary = Summarize(res.support);
  return Status::Ok();
}

/// Figure 1 of the paper, top-down, against indexed references (single_ref_ctx: the
/// context of the only reference when the caller already has one, else null).
Result<AlignmentResult> AlignWith(std::span<const ReferenceSession> refs, const Session& tgt, SessionContext& tgt_ctx,
                                  SessionContext* single_ref_ctx, const SessionIndex& tgt_index,
                                  const PipelineOptions& o, const PipelineProgress& progress) {
  const auto t_start = Clock::now();
  AlignmentResult res;
  res.method = o.method;
  const bool vlma_mode = o.method == Method::kVlma || o.method == Method::kVlmaRigid;
  tgt_ctx.store.SetPlaces(PlaceScans(tgt_index));
  // Place recognition: visual (vpr + verify) and lidar (ScanContext retrieval) candidates.
  if (UsesImages(o.method)) VLMA_RETURN_IF_ERROR(VisualCandidates(refs, tgt, tgt_index, o, res));
  if (UsesLidarRetrieval(o)) VLMA_RETURN_IF_ERROR(LidarCandidates(refs, tgt_index, o, res));
  Report(progress, "register", 0.1);
  const std::vector<size_t> todo = Thin(res, tgt.trajectory.begin_time(), o);
  // LPR check and map registration (+ fitness check).
  VLMA_RETURN_IF_ERROR(CheckAndRegister(refs, tgt_ctx, single_ref_ctx, todo, tgt.trajectory.begin_time(), o, progress, res));
  // Relative pose filter.
  const std::vector<size_t> chosen = BestPerTargetTime(todo, res);
  Report(progress, "filter", 0.96);
  VLMA_RETURN_IF_ERROR(FilterCandidates(chosen, tgt, o, res));
  if (vlma_mode && o.consistency_admission) VLMA_RETURN_IF_ERROR(AdmitConsistent(tgt, o, res));
  AssignVerdicts(res);
  const size_t needed = vlma_mode ? static_cast<size_t>(o.min_relative_poses) : 1u;
  if (res.relative.size() < needed) {
    res.status = AlignmentResult::Status::kNoOverlap;
    if (res.message.empty()) {
      res.message = "no overlap: " + std::to_string(res.relative.size()) + " consistent relative poses (need " +
                    std::to_string(needed) + ")";
    }
    res.total_ms = MsSince(t_start);
    return res;
  }
  // B-spline (or the rigid transform) and the aligned trajectory.
  VLMA_RETURN_IF_ERROR(FitTrajectory(tgt, o, res));
  res.status = AlignmentResult::Status::kAligned;
  res.message = "aligned with " + std::to_string(res.relative.size()) + " relative poses; " + SupportText(res);
  res.total_ms = MsSince(t_start);
  Report(progress, "done", 1.0);
  return res;
}

/// Stage reports of an index, prefixed (e.g. "reference features").
void AppendStages(const SessionIndex& index, const std::string& who, std::vector<StageReport>& out) {
  for (const auto& s : index.stages) out.push_back({who + " " + s.name, s.in, s.out, s.time_ms});
}

}  // namespace

Trajectory ApplyAlignment(const SE3Spline& spline, const Trajectory& target) {
  Trajectory out;
  out.stamps = target.stamps;
  out.poses.reserve(target.size());
  for (size_t i = 0; i < target.size(); ++i) out.poses.push_back(spline.Evaluate(target.stamps[i]) * target.poses[i]);
  return out;
}

Result<AlignmentResult> AlignToReferences(std::span<const ReferenceSession> references, const Session& target,
                                          const SessionIndex& target_index, const PipelineOptions& options,
                                          const PipelineProgress& progress) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  VLMA_RETURN_IF_ERROR(CheckInputs(references, target, options));
  if (options.method == Method::kGicp) return WholeMapGicp(*references.front().session, target, options);
  SessionContext tgt_ctx(target, options);
  return AlignWith(references, target, tgt_ctx, nullptr, target_index, options, progress);
}

Result<AlignmentResult> AlignSessions(const Session& ref, const Session& tgt, const PipelineOptions& o,
                                      const PipelineProgress& progress) {
  VLMA_RETURN_IF_ERROR(o.Validate());
  const auto t_start = Clock::now();
  SessionIndex ref_index;  // filled below; the reference spans the call
  ReferenceSession reference{0, &ref, &ref_index, SE3Spline()};
  VLMA_RETURN_IF_ERROR(CheckInputs({&reference, 1}, tgt, o));
  if (o.method == Method::kGicp) return WholeMapGicp(ref, tgt, o);

  // One context per session for the whole call: the aggregates described for retrieval are
  // the ones the registration of lidar candidates uses.
  SessionContext ref_ctx(ref, o), tgt_ctx(tgt, o);
  const bool images = UsesImages(o.method);
  const bool scans = UsesLidarRetrieval(o);  // vma never queries ScanContext: no index
  IndexOptions what_ref{.reference = true, .query = false, .images = images, .scans = scans};
  IndexOptions what_tgt{.reference = false, .query = true, .images = images, .scans = scans};
  VLMA_ASSIGN_OR_RETURN(ref_index, IndexWith(ref, ref_ctx, o, what_ref, ProgressSpan{progress, 0.0, 0.25}));
  VLMA_ASSIGN_OR_RETURN(SessionIndex tgt_index, IndexWith(tgt, tgt_ctx, o, what_tgt, ProgressSpan{progress, 0.25, 0.45}));
  size_t words = 0;
  double vocab_ms = 0;
  if (images) {
    const auto t0 = Clock::now();
    auto vocab = TrainVocabulary(ref_index, o.vocabulary);
    if (!vocab.ok()) return vocab.status().WithContext("training the vocabulary on the reference keyframes");
    ApplyVocabulary(*vocab, ref_index);
    ApplyVocabulary(*vocab, tgt_index);
    words = vocab->num_words();
    vocab_ms = MsSince(t0);
  }
  VLMA_ASSIGN_OR_RETURN(AlignmentResult res, AlignWith({&reference, 1}, tgt, tgt_ctx, &ref_ctx, tgt_index, o,
                                                        ProgressSpan{progress, 0.45, 1.0}));
  std::vector<StageReport> stages;
  AppendStages(ref_index, "reference", stages);
  AppendStages(tgt_index, "target", stages);
  if (images) stages.push_back({"vocabulary", ref_index.images.size(), words, vocab_ms});
  stages.insert(stages.end(), res.stages.begin(), res.stages.end());
  res.stages = std::move(stages);
  res.vocabulary_words = words;
  res.total_ms = MsSince(t_start);
  return res;
}

}  // namespace vlma
