#include "align/pipeline.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <list>
#include <map>
#include <memory>
#include <mutex>
#include <tuple>

#include "align/image_database.h"
#include "align/kdtree.h"
#include "align/voxel.h"
#include "core/se3.h"

namespace vlma {
namespace {

using Clock = std::chrono::steady_clock;

double MsSince(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

bool UsesImages(Method m) { return m == Method::kVlma || m == Method::kVlmaRigid || m == Method::kVma; }

struct ImageFeatures {
  size_t image = 0;
  TimeNs stamp = 0;
  Features features;
  BowVector bow;
};

/// ORB on the given images of a session, in parallel; images that fail to load are skipped.
std::vector<ImageFeatures> ExtractAll(const Session& s, const std::vector<size_t>& images,
                                      const OrbOptions& orb, int threads) {
  std::vector<ImageFeatures> out(images.size());
  std::vector<char> ok(images.size(), 0);
#pragma omp parallel for schedule(dynamic) num_threads(threads)
  for (size_t i = 0; i < images.size(); ++i) {
    auto img = s.LoadImage(images[i], true);
    if (!img.ok()) continue;
    auto f = ExtractOrb(*img, orb);
    if (!f.ok()) continue;
    out[i].image = images[i];
    out[i].stamp = s.images[images[i]].stamp;
    out[i].features = std::move(f).value();
    ok[i] = 1;
  }
  std::vector<ImageFeatures> kept;
  for (size_t i = 0; i < out.size(); ++i) {
    if (ok[i]) kept.push_back(std::move(out[i]));
  }
  return kept;
}

/// Middle-frame aggregates (eq. 4.4) by (middle scan, radius, voxel), with their GICP
/// preprocessing (KD-tree + covariances), shared by every candidate that needs them.
/// Thread-safe; a key computed twice concurrently is harmless (same result). Keeps at most
/// kCapacity aggregates (least recently used dropped first).
class AggregateStore {
 public:
  /// One aggregate and, computed on first use, its GICP preprocessing at two resolutions.
  class Item {
   public:
    Aggregate aggregate;  ///< cloud in the middle scan's lidar frame
    /// Fine (the aggregate's voxel) / coarse (0.4 m) GICP clouds; null if too small.
    const GicpCloud* Fine() const {
      std::call_once(once_, [this] { Prepare(); });
      return fine_.get();
    }
    const GicpCloud* Coarse() const {
      std::call_once(once_, [this] { Prepare(); });
      return coarse_.get();
    }

   private:
    void Prepare() const {
      GicpOptions g;
      g.num_threads = 1;
      if (aggregate.cloud.size() < 100) return;
      if (auto c = GicpCloud::Create(aggregate.cloud, g); c.ok()) fine_ = std::make_unique<GicpCloud>(std::move(c).value());
      auto down = VoxelDownsample(aggregate.cloud, 0.4);
      if (!down.ok() || down->size() < 50) return;
      if (auto c = GicpCloud::Create(*down, g); c.ok()) coarse_ = std::make_unique<GicpCloud>(std::move(c).value());
    }
    mutable std::once_flag once_;
    mutable std::unique_ptr<GicpCloud> fine_, coarse_;
  };

  AggregateStore(ScanCache& cache, const AggregateOptions& base) : cache_(cache), base_(base) {}

  /// Index of the scan nearest to t (sessions keep scans sorted by stamp).
  size_t NearestScan(TimeNs t) const {
    const auto& scans = cache_.session().scans;
    auto it = std::lower_bound(scans.begin(), scans.end(), t,
                               [](const StampedFile& f, TimeNs v) { return f.stamp < v; });
    if (it == scans.end()) return scans.size() - 1;
    if (it != scans.begin() && (t - std::prev(it)->stamp) < (it->stamp - t)) --it;
    return static_cast<size_t>(it - scans.begin());
  }

  std::shared_ptr<const Item> Get(size_t middle, int radius) {
    const std::pair<size_t, int> key{middle, radius};
    {
      std::lock_guard<std::mutex> lock(mutex_);
      auto it = items_.find(key);
      if (it != items_.end()) {
        lru_.splice(lru_.begin(), lru_, it->second.lru);
        return it->second.item;
      }
    }
    AggregateOptions o = base_;
    o.radius = radius;
    auto agg = AggregateScans(cache_, cache_.session().scans[middle].stamp, o, AggregateFrame::kMiddleScan);
    auto item = std::make_shared<Item>();
    if (agg.ok()) item->aggregate = std::move(agg).value();
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = items_.find(key);
    if (it != items_.end()) return it->second.item;  // computed meanwhile by another thread
    lru_.push_front(key);
    items_.emplace(key, Slot{item, lru_.begin()});
    // Bounded memory: drop the least recently used (holders keep theirs alive).
    while (items_.size() > kCapacity) {
      items_.erase(lru_.back());
      lru_.pop_back();
    }
    return item;
  }

 private:
  using Key = std::pair<size_t, int>;
  struct Slot {
    std::shared_ptr<const Item> item;
    std::list<Key>::iterator lru;
  };
  static constexpr size_t kCapacity = 192;  ///< aggregates kept (~10-20 MB each with GICP data)
  ScanCache& cache_;
  AggregateOptions base_;
  std::mutex mutex_;
  std::list<Key> lru_;  ///< front = most recently used
  std::map<Key, Slot> items_;
};

struct Registered {
  bool ok = false;
  Pose T_ref_target = Pose::Identity();
  int iterations = 0;
  double fitness_mean = 0, fitness_inlier_ratio = 0;
};

/// GICP of the aggregates around the two times in their middle-scan frames, coarse (0.4 m
/// voxels, wide pairing) then fine; T_Lref_Ltarget_guess is what the earlier stages know
/// about the relative pose of the two sensors. Returns T_ref_target (world to world):
/// T_WR_WT = T_WR_Li * T_Li_Lj * inv(T_WT_Lj)  (eq. 4.5 / 4.6 with the refined T_Li_Lj).
Registered Register(AggregateStore& ref_store, AggregateStore& tgt_store, TimeNs t_ref, TimeNs t_tgt,
                    const Pose& T_Lref_Ltarget_guess, const PipelineOptions& o) {
  Registered r;
  const size_t i = ref_store.NearestScan(t_ref), j = tgt_store.NearestScan(t_tgt);
  const int R = o.aggregate.radius;
  auto ref = ref_store.Get(i, R);
  auto tgt = tgt_store.Get(j, R);
  if (!ref->Fine() || !tgt->Fine()) return r;
  GicpOptions g = o.gicp;
  g.num_threads = 1;
  Pose T_li_lj = T_Lref_Ltarget_guess;
  if (ref->Coarse() && tgt->Coarse()) {
    GicpOptions gc = g;
    gc.max_correspondence_distance = 4.0;
    gc.max_iterations = 30;
    auto c = AlignGicp(*ref->Coarse(), *tgt->Coarse(), T_li_lj, gc);
    if (c.ok()) T_li_lj = c->T_target_source;
  }
  auto fine = AlignGicp(*ref->Fine(), *tgt->Fine(), T_li_lj, g);
  if (!fine.ok()) return r;
  T_li_lj = fine->T_target_source;
  r.T_ref_target = ref->aggregate.T_world_middle * T_li_lj * tgt->aggregate.T_world_middle.inverse();
  r.iterations = fine->iterations;
  // Fitness on larger aggregates (paper: 2R) so a locally consistent but wrong fit fails.
  auto ref_big = o.fitness_radius == R ? ref : ref_store.Get(i, o.fitness_radius);
  auto tgt_big = o.fitness_radius == R ? tgt : tgt_store.Get(j, o.fitness_radius);
  if (!ref_big->Fine()) return r;
  auto fit = EvaluateFitness(ref_big->Fine()->tree(), tgt_big->aggregate.cloud, T_li_lj, o.fitness_max_distance, 1);
  if (!fit.ok()) return r;
  r.fitness_mean = fit->mean_distance;
  r.fitness_inlier_ratio = fit->inlier_ratio;
  r.ok = true;
  return r;
}

/// Rotation between the two lidar frames implied by the cameras' relative rotation.
Pose LidarRotationFromCameras(const Pose& T_cref_ctgt, const Calibration& ref, const Calibration& tgt) {
  Pose T = ref.T_lidar_camera * T_cref_ctgt * tgt.T_lidar_camera.inverse();
  T.translation().setZero();
  return T;
}

Pose YawPose(double yaw) { return MakePose(Eigen::Vector3d::Zero(), 0.0, 0.0, yaw); }

void Report(const PipelineProgress& p, const std::string& stage, double f) {
  if (p) p(stage, f);
}

/// LPR check of a candidate: ScanContext of both middle-frame aggregates.
void RunLpr(AggregateStore& ref_store, AggregateStore& tgt_store, MatchCandidate& c, const PipelineOptions& o) {
  c.lpr_run = true;
  auto a = ref_store.Get(ref_store.NearestScan(c.reference_time), o.aggregate.radius);
  auto b = tgt_store.Get(tgt_store.NearestScan(c.target_time), o.aggregate.radius);
  if (a->aggregate.cloud.empty() || b->aggregate.cloud.empty()) return;
  auto sa = MakeScanContext(a->aggregate.cloud, o.scancontext);
  auto sb = MakeScanContext(b->aggregate.cloud, o.scancontext);
  if (!sa.ok() || !sb.ok()) return;
  auto d = Distance(*sa, *sb);
  if (!d.ok()) return;
  c.sc_distance = d->distance;
  c.sc_yaw_deg = d->yaw_rad * 180.0 / M_PI;  // R_ref_target = Rz(yaw): b = target into a = reference
  c.lpr_pass = d->distance <= o.scancontext_max_distance;
}

}  // namespace

const char* MethodName(Method m) {
  switch (m) {
    case Method::kVlma: return "vlma";
    case Method::kVlmaRigid: return "vlma-rigid";
    case Method::kVma: return "vma";
    case Method::kLma: return "lma";
    case Method::kGicp: return "gicp";
  }
  return "?";
}

Result<Method> ParseMethod(const std::string& name) {
  for (Method m : {Method::kVlma, Method::kVlmaRigid, Method::kVma, Method::kLma, Method::kGicp}) {
    if (name == MethodName(m)) return m;
  }
  return InvalidArgument("unknown method '" + name + "' (vlma | vlma-rigid | vma | lma | gicp)");
}

Status PipelineOptions::Validate() const {
  VLMA_RETURN_IF_ERROR(keyframes.Validate().WithContext("keyframes"));
  VLMA_RETURN_IF_ERROR(orb.Validate().WithContext("orb"));
  VLMA_RETURN_IF_ERROR(vocabulary.Validate().WithContext("vocabulary"));
  VLMA_RETURN_IF_ERROR(verify.Validate().WithContext("verify"));
  VLMA_RETURN_IF_ERROR(aggregate.Validate().WithContext("aggregate"));
  VLMA_RETURN_IF_ERROR(scancontext.Validate().WithContext("scancontext"));
  VLMA_RETURN_IF_ERROR(gicp.Validate().WithContext("gicp"));
  VLMA_RETURN_IF_ERROR(filter.Validate().WithContext("filter"));
  VLMA_RETURN_IF_ERROR(spline.Validate().WithContext("spline"));
  if (vpr_candidates < 1 || vpr_candidates > 20) return InvalidArgument("vpr_candidates must be in [1, 20]");
  if (!(scancontext_max_distance > 0 && scancontext_max_distance <= 1)) {
    return InvalidArgument("scancontext_max_distance must be in (0, 1]");
  }
  if (!(fitness_max_distance > 0) || !(fitness_max_mean > 0)) {
    return InvalidArgument("fitness_max_distance and fitness_max_mean must be > 0 m");
  }
  if (fitness_radius < 1 || fitness_radius > 500) return InvalidArgument("fitness_radius must be in [1, 500] scans");
  if (min_relative_poses < 1) return InvalidArgument("min_relative_poses must be >= 1");
  if (!(lma_stride_s > 0)) return InvalidArgument("lma_stride_s must be > 0");
  if (!(registration_stride_s >= 0)) return InvalidArgument("registration_stride_s must be >= 0 s");
  if (num_threads < 1 || num_threads > 256) return InvalidArgument("num_threads must be in [1, 256]");
  return Status::Ok();
}

Trajectory ApplyAlignment(const SE3Spline& spline, const Trajectory& target) {
  Trajectory out;
  out.stamps = target.stamps;
  out.poses.reserve(target.size());
  for (size_t i = 0; i < target.size(); ++i) out.poses.push_back(spline.Evaluate(target.stamps[i]) * target.poses[i]);
  return out;
}

namespace {

/// Visual candidates (vlma, vma): vocabulary + database on the reference keyframes, one
/// query per rate-limited target image, then geometric verification.
Status VisualCandidates(const Session& ref, const Session& tgt, const PipelineOptions& o,
                        AlignmentResult& res, const PipelineProgress& progress) {
  auto t0 = Clock::now();
  const std::vector<size_t> ref_kf = SelectKeyframes(ref, o.keyframes);
  const std::vector<size_t> tgt_img = SelectImagesByRate(tgt, o.keyframes.max_image_rate_hz);
  res.reference_keyframes = ref_kf.size();
  res.target_queries = tgt_img.size();
  res.stages.push_back({"keyframes", ref.images.size() + tgt.images.size(), ref_kf.size() + tgt_img.size(), MsSince(t0)});
  Report(progress, "features", 0.05);

  t0 = Clock::now();
  std::vector<ImageFeatures> ref_f = ExtractAll(ref, ref_kf, o.orb, o.num_threads);
  std::vector<ImageFeatures> tgt_f = ExtractAll(tgt, tgt_img, o.orb, o.num_threads);
  std::vector<std::vector<Descriptor>> training;
  for (const auto& f : ref_f) training.push_back(f.features.descriptors);
  auto vocab = Vocabulary::Train(training, o.vocabulary);
  if (!vocab.ok()) return vocab.status().WithContext("training the vocabulary on the reference keyframes");
  res.vocabulary_words = vocab->num_words();
  ImageDatabase db(vocab->num_words());
  for (size_t i = 0; i < ref_f.size(); ++i) {
    ref_f[i].bow = vocab->Transform(ref_f[i].features.descriptors);
    VLMA_RETURN_IF_ERROR(db.Add(i, ref_f[i].bow));
  }
  for (auto& f : tgt_f) f.bow = vocab->Transform(f.features.descriptors);
  res.stages.push_back({"features", ref_kf.size() + tgt_img.size(), ref_f.size() + tgt_f.size(), MsSince(t0)});
  Report(progress, "vpr", 0.25);

  t0 = Clock::now();
  std::vector<std::pair<size_t, size_t>> pairs;  // (target feature index, reference feature index)
  for (size_t q = 0; q < tgt_f.size(); ++q) {
    for (const auto& r : db.Query(tgt_f[q].bow, o.vpr_candidates)) {
      if (r.score < o.vpr_min_score) continue;
      MatchCandidate c;
      c.target_time = tgt_f[q].stamp;
      c.reference_time = ref_f[r.id].stamp;
      c.bow_score = r.score;
      res.candidates.push_back(c);
      pairs.emplace_back(q, static_cast<size_t>(r.id));
    }
  }
  res.stages.push_back({"vpr", tgt_f.size(), res.candidates.size(), MsSince(t0)});
  Report(progress, "verify", 0.35);

  t0 = Clock::now();
  size_t passed = 0;
  if (o.geometric_verification) {
#pragma omp parallel for schedule(dynamic) num_threads(o.num_threads) reduction(+ : passed)
    for (size_t i = 0; i < pairs.size(); ++i) {
      MatchCandidate& c = res.candidates[i];
      auto v = VerifyPair(ref_f[pairs[i].second].features, ref.calibration->camera, tgt_f[pairs[i].first].features,
                          tgt.calibration->camera, o.verify);
      c.verify_run = true;
      if (!v.ok()) continue;
      c.matches = v->num_matches;
      c.inliers = v->num_inliers;
      c.inlier_ratio = v->inlier_ratio;
      c.verified = v->verified;
      if (c.verified) {
        // T_a_b with a = reference camera, b = target camera: keep the rotation for the guess.
        c.T_ref_target = LidarRotationFromCameras(v->T_a_b, *ref.calibration, *tgt.calibration);
        ++passed;
      }
    }
  } else {
    for (auto& c : res.candidates) c.verified = true;
    passed = res.candidates.size();
  }
  res.stages.push_back({"verify", res.candidates.size(), passed, MsSince(t0)});
  return Status::Ok();
}

/// Lidar-only candidates (lma): ScanContext index over reference scan keyframes, one query
/// per lma_stride_s of the target.
Status LidarCandidates(const Session& ref, const Session& tgt, AggregateStore& ref_store, AggregateStore& tgt_store,
                       const PipelineOptions& o, AlignmentResult& res) {
  auto t0 = Clock::now();
  const std::vector<size_t> ref_kf = SelectScanKeyframes(ref, o.keyframes);
  res.reference_keyframes = ref_kf.size();
  std::vector<TimeNs> queries;
  for (TimeNs t = tgt.trajectory.begin_time(); t <= tgt.trajectory.end_time(); t += FromSeconds(o.lma_stride_s)) queries.push_back(t);
  res.target_queries = queries.size();
  std::vector<ScanContext> ref_sc(ref_kf.size());
  std::vector<char> ok(ref_kf.size(), 0);
#pragma omp parallel for schedule(dynamic) num_threads(o.num_threads)
  for (size_t i = 0; i < ref_kf.size(); ++i) {
    auto a = ref_store.Get(ref_kf[i], o.aggregate.radius);
    if (a->aggregate.cloud.empty()) continue;
    auto sc = MakeScanContext(a->aggregate.cloud, o.scancontext);
    if (!sc.ok()) continue;
    ref_sc[i] = std::move(sc).value();
    ok[i] = 1;
  }
  ScanContextIndex index;
  for (size_t i = 0; i < ref_kf.size(); ++i) {
    if (ok[i]) VLMA_RETURN_IF_ERROR(index.Add(i, ref_sc[i]));
  }
  std::vector<MatchCandidate> found(queries.size());
  std::vector<char> hit(queries.size(), 0);
#pragma omp parallel for schedule(dynamic) num_threads(o.num_threads)
  for (size_t q = 0; q < queries.size(); ++q) {
    auto b = tgt_store.Get(tgt_store.NearestScan(queries[q]), o.aggregate.radius);
    if (b->aggregate.cloud.empty()) continue;
    auto sc = MakeScanContext(b->aggregate.cloud, o.scancontext);
    if (!sc.ok()) continue;
    ScanContextIndex::QueryOptions qo;
    qo.max_distance = o.scancontext_max_distance;
    auto m = index.Query(*sc, qo);
    if (!m.ok() || m->empty()) continue;
    MatchCandidate& c = found[q];
    c.target_time = b->aggregate.middle_stamp;
    c.reference_time = ref.scans[ref_kf[m->front().id]].stamp;
    c.lpr_run = true;
    c.sc_distance = m->front().distance.distance;
    // Query = a = target, stored = b = reference: R_target_ref = Rz(yaw); keep R_ref_target.
    c.sc_yaw_deg = -m->front().distance.yaw_rad * 180.0 / M_PI;
    c.lpr_pass = true;
    c.bow_score = 1.0 - c.sc_distance;
    c.lidar_retrieved = true;
    hit[q] = 1;
  }
  for (size_t q = 0; q < queries.size(); ++q) {
    if (hit[q]) res.candidates.push_back(found[q]);
  }
  size_t found_count = 0;
  for (char h : hit) found_count += h != 0;
  res.stages.push_back({"lpr_retrieval", queries.size(), found_count, MsSince(t0)});
  return Status::Ok();
}

}  // namespace

Result<AlignmentResult> AlignSessions(const Session& ref, const Session& tgt, const PipelineOptions& o,
                                      const PipelineProgress& progress) {
  VLMA_RETURN_IF_ERROR(o.Validate());
  const auto t_start = Clock::now();
  if (ref.trajectory.empty() || tgt.trajectory.empty()) return InvalidArgument("a session has an empty trajectory");
  if (ref.scans.empty() || tgt.scans.empty()) return FailedPrecondition("both sessions need lidar scans");
  if (UsesImages(o.method)) {
    if (ref.images.empty() || tgt.images.empty() || !ref.calibration || !tgt.calibration) {
      return FailedPrecondition(std::string("method ") + MethodName(o.method) +
                                " needs images and calibration in both sessions; use --method lma for lidar-only sessions");
    }
  }
  AlignmentResult res;
  res.method = o.method;
  ScanCacheOptions cache_options;
  cache_options.capacity = static_cast<size_t>(4 * o.fitness_radius + 64);
  cache_options.crop = o.aggregate.crop;
  cache_options.scan_voxel = 0.05;
  ScanCache ref_cache(ref, cache_options);
  ScanCache tgt_cache(tgt, cache_options);
  AggregateStore ref_store(ref_cache, o.aggregate), tgt_store(tgt_cache, o.aggregate);

  if (o.method == Method::kGicp) {
    auto t0 = Clock::now();
    std::vector<size_t> all_r(ref.scans.size()), all_t(tgt.scans.size());
    for (size_t i = 0; i < all_r.size(); ++i) all_r[i] = i;
    for (size_t i = 0; i < all_t.size(); ++i) all_t[i] = i;
    auto map_r = BuildMap(ref_cache, all_r, 0.3);
    auto map_t = BuildMap(tgt_cache, all_t, 0.3);
    if (!map_r.ok()) return map_r.status();
    if (!map_t.ok()) return map_t.status();
    GicpOptions g = o.gicp;
    g.num_threads = o.num_threads;
    auto fit = AlignGicp(*map_r, *map_t, Pose::Identity(), g);
    if (!fit.ok()) return fit.status();
    const KdTree tree(map_r->points);
    auto fr = EvaluateFitness(tree, *map_t, fit->T_target_source, o.fitness_max_distance, o.num_threads);
    MatchCandidate c;
    c.registered = true;
    c.T_ref_target = fit->T_target_source;
    c.gicp_iterations = fit->iterations;
    if (fr.ok()) {
      c.fitness_mean = fr->mean_distance;
      c.fitness_inlier_ratio = fr->inlier_ratio;
    }
    c.fitness_pass = fr.ok() && fr->mean_distance <= o.fitness_max_mean && fr->inlier_ratio >= o.fitness_min_inlier_ratio;
    c.verdict = c.fitness_pass ? "accepted" : "fitness";
    res.candidates.push_back(c);
    res.stages.push_back({"register", 1, c.fitness_pass ? 1u : 0u, MsSince(t0)});
    res.spline = SE3Spline::Constant(c.T_ref_target, tgt.trajectory.begin_time(), tgt.trajectory.end_time());
    res.status = AlignmentResult::Status::kAligned;  // the naive baseline always answers
    res.message = c.fitness_pass ? "whole-map GICP" : "whole-map GICP (fitness check failed)";
    res.aligned = ApplyAlignment(res.spline, tgt.trajectory);
    res.total_ms = MsSince(t_start);
    return res;
  }

  const bool vlma_mode = o.method == Method::kVlma || o.method == Method::kVlmaRigid;
  if (UsesImages(o.method)) VLMA_RETURN_IF_ERROR(VisualCandidates(ref, tgt, o, res, progress));
  if (o.method == Method::kLma || (vlma_mode && o.lidar_retrieval)) {
    const size_t keyframes = res.reference_keyframes, queries = res.target_queries;
    VLMA_RETURN_IF_ERROR(LidarCandidates(ref, tgt, ref_store, tgt_store, o, res));
    if (o.method != Method::kLma) {  // keep the visual counts in the report
      res.reference_keyframes = keyframes;
      res.target_queries = queries;
    }
  }
  Report(progress, "lpr", 0.45);

  // LPR filter (vlma modes only; vma skips it, lma used it for retrieval).
  auto t0 = Clock::now();
  const bool lpr = (o.method == Method::kVlma || o.method == Method::kVlmaRigid) && o.scancontext_filter;
  size_t lpr_in = 0, lpr_out = 0;
  // Per registration_stride_s of target time, one visual candidate (the most inliers, then
  // the best score) and one lidar-retrieved candidate: the relative trajectory is smooth at
  // that scale and registrations are not cheap. The two kinds do not displace each other (a
  // verified view across the route must not hide a lidar match at the same time).
  std::map<std::pair<TimeNs, bool>, size_t> per_slot;
  const TimeNs stride = std::max<TimeNs>(1, FromSeconds(o.registration_stride_s));
  for (size_t i = 0; i < res.candidates.size(); ++i) {
    const auto& c = res.candidates[i];
    if (!(c.verified || c.lidar_retrieved)) continue;
    const std::pair<TimeNs, bool> slot{(c.target_time - tgt.trajectory.begin_time()) / stride, c.lidar_retrieved};
    auto it = per_slot.find(slot);
    auto better = [&](const MatchCandidate& x, const MatchCandidate& y) {
      // Visually verified first (inliers), then the score.
      return std::make_tuple(!x.lidar_retrieved, x.inliers, x.bow_score) >
             std::make_tuple(!y.lidar_retrieved, y.inliers, y.bow_score);
    };
    if (it == per_slot.end() || better(c, res.candidates[it->second])) per_slot[slot] = i;
  }
  std::vector<size_t> todo;
  for (const auto& [slot, i] : per_slot) todo.push_back(i);
  for (size_t i = 0; i < res.candidates.size(); ++i) {
    auto& c = res.candidates[i];
    if ((c.verified || c.lidar_retrieved) &&
        std::find(todo.begin(), todo.end(), i) == todo.end()) c.verdict = "thinned";
  }
  if (lpr) {
    lpr_in = todo.size();
#pragma omp parallel for schedule(dynamic) num_threads(o.num_threads)
    for (size_t k = 0; k < todo.size(); ++k) {
      if (!res.candidates[todo[k]].lidar_retrieved) RunLpr(ref_store, tgt_store, res.candidates[todo[k]], o);
    }
    std::vector<size_t> kept;
    for (size_t i : todo) {
      if (res.candidates[i].lpr_pass) kept.push_back(i);
    }
    todo.swap(kept);
    lpr_out = todo.size();
    res.stages.push_back({"lpr", lpr_in, lpr_out, MsSince(t0)});
  }
  Report(progress, "register", 0.55);

  // Registration with the best rotation guess, then the fitness check.
  t0 = Clock::now();
  std::atomic<size_t> done{0};
  std::mutex progress_mutex;
#pragma omp parallel for schedule(dynamic) num_threads(o.num_threads)
  for (size_t k = 0; k < todo.size(); ++k) {
    MatchCandidate& c = res.candidates[todo[k]];
    Pose guess = Pose::Identity();
    if (c.verify_run && c.verified) guess = c.T_ref_target;  // camera rotation, in lidar frames
    else if (c.lpr_run) guess = YawPose(c.sc_yaw_deg * M_PI / 180.0);
    const Registered r = Register(ref_store, tgt_store, c.reference_time, c.target_time, guess, o);
    c.registered = r.ok;
    c.T_ref_target = r.T_ref_target;
    c.gicp_iterations = r.iterations;
    c.fitness_mean = r.fitness_mean;
    c.fitness_inlier_ratio = r.fitness_inlier_ratio;
    const bool lidar_only = c.lidar_retrieved && !c.verified;
    const double max_mean = lidar_only ? o.lidar_only_max_mean : o.fitness_max_mean;
    const double min_ratio = lidar_only ? o.lidar_only_min_inlier_ratio : o.fitness_min_inlier_ratio;
    c.fitness_pass = r.ok && r.fitness_mean <= max_mean && r.fitness_inlier_ratio >= min_ratio;
    const size_t n = ++done;
    if (progress) {
      std::lock_guard<std::mutex> lock(progress_mutex);
      progress("register", 0.55 + 0.35 * static_cast<double>(n) / std::max<size_t>(1, todo.size()));
    }
  }
  size_t fit_ok = 0;
  for (size_t i : todo) fit_ok += res.candidates[i].fitness_pass;
  res.stages.push_back({"register", todo.size(), fit_ok, MsSince(t0)});

  // Best-fitness match per target time.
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
  Report(progress, "filter", 0.92);

  // Robust consensus (vlma modes); the paper's vma/lma keep the best single transform.
  t0 = Clock::now();
  std::vector<RelativePoseMeasurement> meas;
  for (size_t i : chosen) {
    const auto& c = res.candidates[i];
    RelativePoseMeasurement m;
    m.target_time = c.target_time;
    m.T_ref_target = c.T_ref_target;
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
  } else if (!meas.empty()) {
    size_t b = 0;
    for (size_t k = 1; k < chosen.size(); ++k) {
      if (res.candidates[chosen[k]].fitness_mean < res.candidates[chosen[b]].fitness_mean) b = k;
    }
    res.candidates[chosen[b]].filter_inlier = true;
    res.relative = {meas[b]};
  }
  res.stages.push_back({"filter", meas.size(), res.relative.size(), MsSince(t0)});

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

  t0 = Clock::now();
  SplineFitOptions so = o.spline;
  so.mode = o.method == Method::kVlma ? SplineMode::kSpline : SplineMode::kRigid;
  if (o.method == Method::kVma || o.method == Method::kLma) {
    res.spline = SE3Spline::Constant(res.relative.front().T_ref_target, res.relative.front().target_time,
                                     res.relative.front().target_time);
  } else {
    auto fit = FitSE3Spline(res.relative, so);
    if (!fit.ok()) return fit.status().WithContext("fitting T_ref_target(t)");
    res.spline = fit->spline;
    res.spline_summary = fit->summary;
  }
  res.stages.push_back({"trajectory", res.relative.size(), res.relative.size(), MsSince(t0)});
  res.aligned = ApplyAlignment(res.spline, tgt.trajectory);
  res.status = AlignmentResult::Status::kAligned;
  res.message = "aligned with " + std::to_string(res.relative.size()) + " relative poses";
  res.total_ms = MsSince(t_start);
  Report(progress, "done", 1.0);
  return res;
}

}  // namespace vlma
