#include "align/pipeline.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <list>
#include <map>
#include <memory>
#include <mutex>
#include <numeric>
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

bool IsCancelled(const PipelineOptions& o) { return o.cancel && o.cancel->load(); }

bool UsesImages(Method m) { return m == Method::kVlma || m == Method::kVlmaRigid || m == Method::kVma; }

/// Voxel of the coarse registration clouds, m.
constexpr double kCoarseVoxel = 0.3;

/// Middle-frame aggregates (eq. 4.4) by (middle scan, radius, voxel), with their GICP
/// preprocessing (KD-tree + covariances), shared by every candidate that needs them.
/// Thread-safe; a key computed twice concurrently is harmless (same result). Keeps at most
/// kCapacity aggregates (least recently used dropped first).
class AggregateStore {
 public:
  /// One aggregate and, computed on first use (each independently), its GICP preprocessing
  /// at two resolutions: the reference side needs the fine one (registration target, fitness
  /// check), the target side only the coarse one (registration source).
  class Item {
   public:
    Aggregate aggregate;  ///< cloud in the middle scan's lidar frame
    /// Fine (the aggregate's voxel) GICP cloud; null if too small.
    const GicpCloud* Fine() const {
      std::call_once(fine_once_, [this] { fine_ = Prepare(aggregate.cloud, 100); });
      return fine_.get();
    }
    /// Coarse (kCoarseVoxel) GICP cloud; null if too small.
    const GicpCloud* Coarse() const {
      std::call_once(coarse_once_, [this] {
        if (aggregate.cloud.size() < 100) return;
        if (auto down = VoxelDownsample(aggregate.cloud, kCoarseVoxel); down.ok()) coarse_ = Prepare(*down, 50);
      });
      return coarse_.get();
    }

   private:
    static std::unique_ptr<GicpCloud> Prepare(const PointCloud& cloud, size_t min_points) {
      if (cloud.size() < min_points) return nullptr;
      GicpOptions g;
      g.num_threads = 1;
      auto c = GicpCloud::Create(cloud, g);
      return c.ok() ? std::make_unique<GicpCloud>(std::move(c).value()) : nullptr;
    }
    mutable std::once_flag fine_once_, coarse_once_;
    mutable std::unique_ptr<GicpCloud> fine_, coarse_;
  };

  AggregateStore(ScanCache& cache, const AggregateOptions& base, size_t capacity)
      : cache_(cache), base_(base), capacity_(std::max<size_t>(1, capacity)) {}

  const Session& session() const { return cache_.session(); }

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
    while (items_.size() > capacity_) {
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
  ScanCache& cache_;
  AggregateOptions base_;
  size_t capacity_;  ///< aggregates kept (a few MB each with GICP data)
  std::mutex mutex_;
  std::list<Key> lru_;  ///< front = most recently used
  std::map<Key, Slot> items_;
};

/// Every stride-th point of a cloud (the fitness statistics do not need every point).
PointCloud Strided(const PointCloud& cloud, int stride) {
  if (stride <= 1) return cloud;
  PointCloud out;
  out.points.reserve(cloud.size() / static_cast<size_t>(stride) + 1);
  for (size_t i = 0; i < cloud.size(); i += static_cast<size_t>(stride)) out.points.push_back(cloud.points[i]);
  return out;
}

struct Registered {
  bool ok = false;
  Pose T_ref_target = Pose::Identity();
  int iterations = 0;
  double fitness_mean = 0, fitness_inlier_ratio = 0;
  DepthGuess depth;  ///< the lidar-depth guess, when one was tried
  double guess_correction_m = 0;  ///< |translation of registered T_Li_Lj - of the initial guess|
};

/// The camera at time t in the frame of an aggregate (its middle scan's lidar frame):
/// T_middle_camera = inv(T_world_middle) * T_world_lidar(t) * T_lidar_camera.
Pose CameraInAggregate(const Session& s, const Aggregate& a, TimeNs t) {
  auto T_world_lidar = s.trajectory.At(t);
  const Pose T_middle_lidar = T_world_lidar.ok() ? a.T_world_middle.inverse() * *T_world_lidar : Pose::Identity();
  return T_middle_lidar * s.calibration->T_lidar_camera;
}

/// The lidar-depth translation of a visually verified candidate (rotation_guess: the
/// cameras' rotation in lidar frames), in the aggregates' middle-scan frames.
DepthGuess GuessFromDepth(const AggregateStore& ref_store, const Aggregate& ref, const AggregateStore& tgt_store,
                          const Aggregate& tgt, const MatchCandidate& c, const Pose& rotation_guess,
                          const PipelineOptions& o) {
  const Session& rs = ref_store.session();
  const Session& ts = tgt_store.session();
  if (!rs.calibration || !ts.calibration) return {};
  const auto& cam = rs.calibration->camera;
  auto g = GuessTranslationFromDepth(rotation_guess, ref.cloud, CameraInAggregate(rs, ref, c.reference_time),
                                     c.inliers_ref_xy, tgt.cloud, CameraInAggregate(ts, tgt, c.target_time),
                                     c.inliers_target_xy, 0.5 * (cam.fx + cam.fy), o.depth);
  return g.ok() ? *g : DepthGuess{};
}

/// GICP of the aggregates around the two times in their middle-scan frames, coarse (0.4 m
/// voxels, wide pairing) then fine; T_Lref_Ltarget_guess is what the earlier stages know
/// about the relative pose of the two sensors (rotation; a visually verified candidate's
/// translation comes from lidar depth at its inlier features when they agree, and then the
/// coarse stage is skipped). Returns T_ref_target (world to world):
/// T_WR_WT = T_WR_Li * T_Li_Lj * inv(T_WT_Lj)  (eq. 4.5 / 4.6 with the refined T_Li_Lj).
Registered Register(AggregateStore& ref_store, AggregateStore& tgt_store, const MatchCandidate& c,
                    const Pose& T_Lref_Ltarget_guess, const PipelineOptions& o) {
  Registered r;
  const size_t i = ref_store.NearestScan(c.reference_time), j = tgt_store.NearestScan(c.target_time);
  const int R = o.aggregate.radius;
  auto ref = ref_store.Get(i, R);
  auto tgt = tgt_store.Get(j, R);
  if (!ref->Fine()) return r;
  GicpOptions g = o.gicp;
  g.num_threads = 1;
  Pose T_li_lj = T_Lref_Ltarget_guess;
  T_li_lj.translation().setZero();  // eq. 4.5: the sensors coincide unless lidar depth says otherwise
  bool coarse = true;
  if (o.depth_guess && !c.inliers_ref_xy.empty()) {
    r.depth = GuessFromDepth(ref_store, ref->aggregate, tgt_store, tgt->aggregate, c, T_Lref_Ltarget_guess, o);
    if (r.depth.ok) {
      T_li_lj = r.depth.T_A_B;
      coarse = !o.depth_guess_skips_coarse;
    }
  }
  const Eigen::Vector3d t_guess = T_li_lj.translation();
  if (coarse && ref->Coarse() && tgt->Coarse()) {
    GicpOptions gc = g;
    gc.max_correspondence_distance = 4.0;
    gc.max_iterations = 30;
    auto cr = AlignGicp(*ref->Coarse(), *tgt->Coarse(), T_li_lj, gc);
    if (cr.ok()) T_li_lj = cr->T_target_source;
  }
  const GicpCloud* source = o.coarse_registration_source && tgt->Coarse() ? tgt->Coarse() : tgt->Fine();
  if (!source) return r;
  auto fine = AlignGicp(*ref->Fine(), *source, T_li_lj, g);
  if (!fine.ok()) return r;
  T_li_lj = fine->T_target_source;
  r.guess_correction_m = (T_li_lj.translation() - t_guess).norm();
  r.T_ref_target = ref->aggregate.T_world_middle * T_li_lj * tgt->aggregate.T_world_middle.inverse();
  r.iterations = fine->iterations;
  // Fitness on larger aggregates (paper: 2R) so a locally consistent but wrong fit fails.
  auto ref_big = o.fitness_radius == R ? ref : ref_store.Get(i, o.fitness_radius);
  auto tgt_big = o.fitness_radius == R ? tgt : tgt_store.Get(j, o.fitness_radius);
  if (!ref_big->Fine()) return r;
  auto fit = EvaluateFitness(ref_big->Fine()->tree(), Strided(tgt_big->aggregate.cloud, o.fitness_stride), T_li_lj,
                             o.fitness_max_distance, 1);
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

/// The verified inliers' normalised coordinates, for the depth guess at registration.
void KeepInlierCoordinates(const VerificationResult& v, const Features& ref, const CameraIntrinsics& ref_camera,
                           const Features& tgt, const CameraIntrinsics& tgt_camera, MatchCandidate& c) {
  c.inliers_ref_xy.reserve(v.inliers.size());
  c.inliers_target_xy.reserve(v.inliers.size());
  for (const FeatureMatch& m : v.inliers) {
    const Keypoint& a = ref.keypoints[m.index_a];
    const Keypoint& b = tgt.keypoints[m.index_b];
    c.inliers_ref_xy.push_back(ref_camera.PixelToNormalized({a.x, a.y}));
    c.inliers_target_xy.push_back(tgt_camera.PixelToNormalized({b.x, b.y}));
  }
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
  VLMA_RETURN_IF_ERROR(depth.Validate().WithContext("depth"));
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
  if (fitness_stride < 1 || fitness_stride > 1000) return InvalidArgument("fitness_stride must be in [1, 1000]");
  if (aggregate_capacity < 1) return InvalidArgument("aggregate_capacity must be >= 1");
  if (!(scan_voxel >= 0 && scan_voxel <= 1)) return InvalidArgument("scan_voxel must be in [0, 1] m");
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

/// A session's scans and aggregates for the duration of one call.
struct SessionContext {
  SessionContext(const Session& s, const PipelineOptions& o)
      : cache(s, CacheOptions(o)), store(cache, o.aggregate, o.aggregate_capacity) {}
  static ScanCacheOptions CacheOptions(const PipelineOptions& o) {
    ScanCacheOptions c;
    c.capacity = static_cast<size_t>(4 * o.fitness_radius + 64);
    c.crop = o.aggregate.crop;
    c.scan_voxel = o.scan_voxel;
    return c;
  }
  ScanCache cache;
  AggregateStore store;
};

/// Maps [0, 1] of a sub-task onto [lo, hi] of the caller's progress.
struct ProgressSpan {
  const PipelineProgress& progress;
  double lo = 0, hi = 1;
  void operator()(const std::string& stage, double f) const { Report(progress, stage, lo + (hi - lo) * f); }
};

/// Drops the entries whose ok flag is 0, keeping the order.
template <class T>
void KeepOk(std::vector<T>& v, const std::vector<char>& ok) {
  size_t k = 0;
  for (size_t i = 0; i < v.size(); ++i) {
    if (!ok[i]) continue;
    if (k != i) v[k] = std::move(v[i]);  // never self-move (it empties the vectors)
    ++k;
  }
  v.resize(k);
}

/// Index entries from a (session index -> flagged entry) map, stamped from `files`.
template <class Entry>
std::vector<Entry> Entries(std::map<size_t, Entry>& m, const std::vector<StampedFile>& files, size_t Entry::*index) {
  std::vector<Entry> out;
  out.reserve(m.size());
  for (auto& [i, e] : m) {
    e.*index = i;
    e.stamp = files[i].stamp;
    out.push_back(std::move(e));
  }
  return out;
}

/// ORB features of the index's images, in parallel; images that fail to load are dropped.
void ExtractFeatures(const Session& s, const PipelineOptions& o, std::vector<IndexedImage>& images) {
  std::vector<char> ok(images.size(), 0);
#pragma omp parallel for schedule(dynamic) num_threads(o.num_threads)
  for (size_t i = 0; i < images.size(); ++i) {
    auto img = s.LoadImage(images[i].image, true);
    if (!img.ok()) continue;
    auto f = ExtractOrb(*img, o.orb);
    if (!f.ok()) continue;
    images[i].features = std::move(f).value();
    ok[i] = 1;
  }
  KeepOk(images, ok);
}

/// ScanContext of the aggregates around the index's scans; empty aggregates are dropped.
void DescribeScans(SessionContext& ctx, const PipelineOptions& o, std::vector<IndexedScan>& scans) {
  std::vector<char> ok(scans.size(), 0);
#pragma omp parallel for schedule(dynamic) num_threads(o.num_threads)
  for (size_t i = 0; i < scans.size(); ++i) {
    auto a = ctx.store.Get(scans[i].scan, o.aggregate.radius);
    if (a->aggregate.cloud.empty()) continue;
    auto sc = MakeScanContext(a->aggregate.cloud, o.scancontext);
    if (!sc.ok()) continue;
    scans[i].descriptor = std::move(sc).value();
    ok[i] = 1;
  }
  KeepOk(scans, ok);
}

Result<SessionIndex> IndexWith(const Session& s, SessionContext& ctx, const PipelineOptions& o, const IndexOptions& what,
                               const PipelineProgress& progress) {
  VLMA_RETURN_IF_ERROR(o.Validate());
  if (s.trajectory.empty()) return InvalidArgument("cannot index a session with an empty trajectory");
  SessionIndex index;
  if (what.images && !s.images.empty()) {
    const auto t0 = Clock::now();
    std::map<size_t, IndexedImage> m;
    if (what.reference) {
      for (size_t i : SelectKeyframes(s, o.keyframes)) m[i].reference = true;
    }
    if (what.query) {
      for (size_t i : SelectImagesByRate(s, o.keyframes.max_image_rate_hz)) m[i].query = true;
    }
    index.images = Entries(m, s.images, &IndexedImage::image);
    const size_t selected = index.images.size();
    ExtractFeatures(s, o, index.images);
    index.stages.push_back({"features", selected, index.images.size(), MsSince(t0)});
  }
  Report(progress, "scancontext", 0.5);
  if (what.scans && !s.scans.empty()) {
    const auto t0 = Clock::now();
    std::map<size_t, IndexedScan> m;
    if (what.reference) {
      for (size_t i : SelectScanKeyframes(s, o.keyframes)) m[i].reference = true;
    }
    if (what.query) {
      for (TimeNs t = s.trajectory.begin_time(); t <= s.trajectory.end_time(); t += FromSeconds(o.lma_stride_s)) {
        m[ctx.store.NearestScan(t)].query = true;
      }
    }
    index.scans = Entries(m, s.scans, &IndexedScan::scan);
    const size_t selected = index.scans.size();
    DescribeScans(ctx, o, index.scans);
    index.stages.push_back({"scancontext", selected, index.scans.size(), MsSince(t0)});
  }
  Report(progress, "indexed", 1.0);
  return index;
}

/// Visual candidates (vlma, vma): one inverted-index query per target query image over the
/// reference images of every reference, then geometric verification.
Status VisualCandidates(std::span<const ReferenceSession> refs, const Session& tgt, const SessionIndex& tgt_index,
                        const PipelineOptions& o, AlignmentResult& res) {
  auto t0 = Clock::now();
  size_t words = 0;
  for (const auto& r : refs) {
    for (const auto& im : r.index->images) {
      for (const auto& [w, v] : im.bow) words = std::max<size_t>(words, static_cast<size_t>(w) + 1);
    }
  }
  ImageDatabase db(words);
  size_t entries = 0;
  for (size_t r = 0; r < refs.size(); ++r) {
    const auto& images = refs[r].index->images;
    for (size_t k = 0; k < images.size(); ++k) {
      if (!images[k].reference) continue;
      VLMA_RETURN_IF_ERROR(db.Add(PackEntryId(static_cast<std::uint32_t>(r), static_cast<std::uint32_t>(k)), images[k].bow));
      ++entries;
    }
  }
  res.reference_keyframes = entries;
  std::vector<size_t> queries;
  for (size_t q = 0; q < tgt_index.images.size(); ++q) {
    if (tgt_index.images[q].query) queries.push_back(q);
  }
  res.target_queries = queries.size();
  std::vector<std::pair<size_t, EntryId>> pairs;  // (target image entry, reference entry)
  for (size_t q : queries) {
    for (const auto& hit : db.Query(tgt_index.images[q].bow, o.vpr_candidates)) {
      if (hit.score < o.vpr_min_score) continue;
      const auto& ref_image = refs[EntrySession(hit.id)].index->images[EntryKeyframe(hit.id)];
      MatchCandidate c;
      c.reference = EntrySession(hit.id);
      c.reference_id = refs[c.reference].id;
      c.target_time = tgt_index.images[q].stamp;
      c.reference_time = ref_image.stamp;
      c.bow_score = hit.score;
      res.candidates.push_back(c);
      pairs.emplace_back(q, hit.id);
    }
  }
  res.stages.push_back({"vpr", queries.size(), res.candidates.size(), MsSince(t0)});

  t0 = Clock::now();
  size_t passed = 0;
  if (o.geometric_verification) {
#pragma omp parallel for schedule(dynamic) num_threads(o.num_threads) reduction(+ : passed)
    for (size_t i = 0; i < pairs.size(); ++i) {
      MatchCandidate& c = res.candidates[i];
      const ReferenceSession& ref = refs[c.reference];
      const auto& ref_image = ref.index->images[EntryKeyframe(pairs[i].second)];
      auto v = VerifyPair(ref_image.features, ref.session->calibration->camera, tgt_index.images[pairs[i].first].features,
                          tgt.calibration->camera, o.verify);
      c.verify_run = true;
      if (!v.ok()) continue;
      c.matches = v->num_matches;
      c.inliers = v->num_inliers;
      c.inlier_ratio = v->inlier_ratio;
      c.verified = v->verified;
      if (c.verified) {
        // T_a_b with a = reference camera, b = target camera: keep the rotation for the guess.
        c.T_ref_target = LidarRotationFromCameras(v->T_a_b, *ref.session->calibration, *tgt.calibration);
        if (o.depth_guess) KeepInlierCoordinates(*v, ref_image.features, ref.session->calibration->camera,
                                                 tgt_index.images[pairs[i].first].features, tgt.calibration->camera, c);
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

/// Lidar candidates (lma; vlma's lidar retrieval): a ScanContext ring-key index over the
/// reference scans of every reference, one query per target query scan.
Status LidarCandidates(std::span<const ReferenceSession> refs, const SessionIndex& tgt_index, const PipelineOptions& o,
                       AlignmentResult& res) {
  auto t0 = Clock::now();
  ScanContextIndex index;
  size_t entries = 0;
  for (size_t r = 0; r < refs.size(); ++r) {
    const auto& scans = refs[r].index->scans;
    for (size_t k = 0; k < scans.size(); ++k) {
      if (!scans[k].reference || scans[k].descriptor.empty()) continue;
      VLMA_RETURN_IF_ERROR(
          index.Add(PackEntryId(static_cast<std::uint32_t>(r), static_cast<std::uint32_t>(k)), scans[k].descriptor));
      ++entries;
    }
  }
  std::vector<const IndexedScan*> queries;
  for (const auto& s : tgt_index.scans) {
    if (s.query && !s.descriptor.empty()) queries.push_back(&s);
  }
  if (o.method == Method::kLma) {
    res.reference_keyframes = entries;
    res.target_queries = queries.size();
  }
  std::vector<MatchCandidate> found(queries.size());
  std::vector<char> hit(queries.size(), 0);
  ScanContextIndex::QueryOptions qo;
  qo.max_distance = o.scancontext_max_distance;
#pragma omp parallel for schedule(dynamic) num_threads(o.num_threads)
  for (size_t q = 0; q < queries.size(); ++q) {
    if (index.empty()) continue;
    auto m = index.Query(queries[q]->descriptor, qo);
    if (!m.ok() || m->empty()) continue;
    const auto id = static_cast<EntryId>(m->front().id);
    MatchCandidate& c = found[q];
    c.reference = EntrySession(id);
    c.reference_id = refs[c.reference].id;
    c.target_time = queries[q]->stamp;
    c.reference_time = refs[c.reference].index->scans[EntryKeyframe(id)].stamp;
    c.lpr_run = true;
    c.sc_distance = m->front().distance.distance;
    // Query = a = target, stored = b = reference: R_target_ref = Rz(yaw); keep R_ref_target.
    c.sc_yaw_deg = -m->front().distance.yaw_rad * 180.0 / M_PI;
    c.lpr_pass = true;
    c.bow_score = 1.0 - c.sc_distance;
    c.lidar_retrieved = true;
    hit[q] = 1;
  }
  size_t found_count = 0;
  for (size_t q = 0; q < queries.size(); ++q) {
    if (!hit[q]) continue;
    res.candidates.push_back(found[q]);
    ++found_count;
  }
  res.stages.push_back({"lpr_retrieval", queries.size(), found_count, MsSince(t0)});
  return Status::Ok();
}

/// Per registration_stride_s of target time, one visual candidate (the most inliers, then
/// the best score) and one lidar-retrieved candidate: the relative trajectory is smooth at
/// that scale and registrations are not cheap. The two kinds do not displace each other (a
/// verified view across the route must not hide a lidar match at the same time). The rest
/// are marked "thinned". Returns the kept candidate indices.
std::vector<size_t> Thin(AlignmentResult& res, TimeNs t_begin, const PipelineOptions& o) {
  std::map<std::pair<TimeNs, bool>, size_t> per_slot;
  const TimeNs stride = std::max<TimeNs>(1, FromSeconds(o.registration_stride_s));
  auto better = [](const MatchCandidate& x, const MatchCandidate& y) {
    return std::make_tuple(!x.lidar_retrieved, x.inliers, x.bow_score) >
           std::make_tuple(!y.lidar_retrieved, y.inliers, y.bow_score);
  };
  for (size_t i = 0; i < res.candidates.size(); ++i) {
    const auto& c = res.candidates[i];
    if (!(c.verified || c.lidar_retrieved)) continue;
    const std::pair<TimeNs, bool> slot{(c.target_time - t_begin) / stride, c.lidar_retrieved};
    auto it = per_slot.find(slot);
    if (it == per_slot.end() || better(c, res.candidates[it->second])) per_slot[slot] = i;
  }
  std::vector<char> kept(res.candidates.size(), 0);
  std::vector<size_t> todo;
  for (const auto& [slot, i] : per_slot) {
    todo.push_back(i);
    kept[i] = 1;
  }
  for (size_t i = 0; i < res.candidates.size(); ++i) {
    auto& c = res.candidates[i];
    if ((c.verified || c.lidar_retrieved) && !kept[i]) c.verdict = "thinned";
  }
  return todo;
}

/// Stage timings accumulated over the references.
struct StageClock {
  size_t in = 0, out = 0;
  double ms = 0;
};

/// LPR check and registration of the candidates `todo` of reference r (all in its context).
/// The fitness check; stricter for candidates without visual support.
bool PassesFitness(const Registered& r, const MatchCandidate& c, const PipelineOptions& o) {
  const bool lidar_only = c.lidar_retrieved && !c.verified;
  const double max_mean = lidar_only ? o.lidar_only_max_mean : o.fitness_max_mean;
  const double min_ratio = lidar_only ? o.lidar_only_min_inlier_ratio : o.fitness_min_inlier_ratio;
  return r.ok && r.fitness_mean <= max_mean && r.fitness_inlier_ratio >= min_ratio;
}

void CheckAndRegister(const ReferenceSession& ref, SessionContext& ref_ctx, SessionContext& tgt_ctx,
                      std::vector<size_t> todo, bool lpr, const PipelineOptions& o, AlignmentResult& res,
                      StageClock& lpr_clock, StageClock& reg_clock, const std::function<void(size_t)>& on_done) {
  auto t0 = Clock::now();
  if (lpr) {
    lpr_clock.in += todo.size();
#pragma omp parallel for schedule(dynamic) num_threads(o.num_threads)
    for (size_t k = 0; k < todo.size(); ++k) {
      if (IsCancelled(o)) continue;
      if (!res.candidates[todo[k]].lidar_retrieved) RunLpr(ref_ctx.store, tgt_ctx.store, res.candidates[todo[k]], o);
    }
    std::vector<size_t> kept;
    for (size_t i : todo) {
      if (res.candidates[i].lpr_pass) kept.push_back(i);
    }
    on_done(todo.size() - kept.size());
    todo.swap(kept);
    lpr_clock.out += todo.size();
    lpr_clock.ms += MsSince(t0);
  }
  // Registration with the best rotation guess, then the fitness check.
  t0 = Clock::now();
  reg_clock.in += todo.size();
#pragma omp parallel for schedule(dynamic) num_threads(o.num_threads)
  for (size_t k = 0; k < todo.size(); ++k) {
    if (IsCancelled(o)) continue;
    MatchCandidate& c = res.candidates[todo[k]];
    Pose guess = Pose::Identity();
    if (c.verify_run && c.verified) guess = c.T_ref_target;  // camera rotation, in lidar frames
    else if (c.lpr_run) guess = YawPose(c.sc_yaw_deg * M_PI / 180.0);
    Registered r = Register(ref_ctx.store, tgt_ctx.store, c, guess, o);
    if (r.depth.ok && !PassesFitness(r, c, o)) {
      // A misleading depth guess (say, matches on a repeated element) must not cost the
      // candidate: register again the paper's way, coarse stage from zero translation.
      PipelineOptions without = o;
      without.depth_guess = false;
      const DepthGuess tried = r.depth;
      r = Register(ref_ctx.store, tgt_ctx.store, c, guess, without);
      r.depth = tried;
      r.depth.ok = false;
    }
    c.depth_votes = r.depth.votes;
    c.depth_agreeing = r.depth.agreeing;
    c.depth_guess = r.depth.ok;
    c.guess_correction_m = r.guess_correction_m;
    c.inliers_ref_xy = {};
    c.inliers_target_xy = {};
    c.registered = r.ok;
    c.T_ref_target = r.T_ref_target;
    c.T_frame_target = ref.T_frame_ref.Evaluate(c.reference_time) * r.T_ref_target;
    c.gicp_iterations = r.iterations;
    c.fitness_mean = r.fitness_mean;
    c.fitness_inlier_ratio = r.fitness_inlier_ratio;
    c.fitness_pass = PassesFitness(r, c, o);
    on_done(1);
  }
  for (size_t i : todo) reg_clock.out += res.candidates[i].fitness_pass;
  reg_clock.ms += MsSince(t0);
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

/// The naive baseline: GICP of the two whole maps (0.3 m voxels) from the identity, then the
/// fitness check of the whole target map. No false alignments here either: a GICP that
/// finds no correspondences under the identity, or a fit that fails the check, is
/// no_overlap (the candidate row keeps the rejected transform and its figures).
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
  } else {
    res.status = AlignmentResult::Status::kNoOverlap;
    res.message = c.registered ? std::string("whole-map GICP failed the fitness check (") + figures + ")"
                               : "whole-map GICP: " + std::string(fit.status().message());
  }
  res.total_ms = MsSince(t_start);
  return res;
}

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

Result<AlignmentResult> AlignWith(std::span<const ReferenceSession> refs, const Session& tgt, SessionContext& tgt_ctx,
                                  SessionContext* single_ref_ctx, const SessionIndex& tgt_index,
                                  const PipelineOptions& o, const PipelineProgress& progress) {
  const auto t_start = Clock::now();
  AlignmentResult res;
  res.method = o.method;
  const bool vlma_mode = o.method == Method::kVlma || o.method == Method::kVlmaRigid;
  if (UsesImages(o.method)) VLMA_RETURN_IF_ERROR(VisualCandidates(refs, tgt, tgt_index, o, res));
  if (o.method == Method::kLma || (vlma_mode && o.lidar_retrieval)) VLMA_RETURN_IF_ERROR(LidarCandidates(refs, tgt_index, o, res));
  Report(progress, "register", 0.1);

  const std::vector<size_t> todo = Thin(res, tgt.trajectory.begin_time(), o);
  // LPR filter (vlma modes only; vma skips it, lma used it for retrieval). References one
  // at a time, so only one reference's scans and aggregates are in memory.
  const bool lpr = vlma_mode && o.scancontext_filter;
  std::map<size_t, std::vector<size_t>> by_reference;
  for (size_t i : todo) by_reference[res.candidates[i].reference].push_back(i);
  StageClock lpr_clock, reg_clock;
  std::atomic<size_t> done{0};
  std::mutex progress_mutex;
  const auto on_done = [&](size_t n) {
    const size_t d = done += n;
    if (!progress) return;
    std::lock_guard<std::mutex> lock(progress_mutex);
    progress("register", 0.1 + 0.85 * static_cast<double>(d) / static_cast<double>(std::max<size_t>(1, todo.size())));
  };
  for (auto& [r, items] : by_reference) {
    std::unique_ptr<SessionContext> owned;
    SessionContext* ctx = single_ref_ctx;
    if (!ctx) {
      owned = std::make_unique<SessionContext>(*refs[r].session, o);
      ctx = owned.get();
    }
    if (IsCancelled(o)) break;
    CheckAndRegister(refs[r], *ctx, tgt_ctx, items, lpr, o, res, lpr_clock, reg_clock, on_done);
  }
  if (IsCancelled(o)) return Cancelled("alignment cancelled");
  if (lpr) res.stages.push_back({"lpr", lpr_clock.in, lpr_clock.out, lpr_clock.ms});
  res.stages.push_back({"register", reg_clock.in, reg_clock.out, reg_clock.ms});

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
  Report(progress, "filter", 0.96);

  // Robust consensus (vlma modes); the paper's vma/lma keep the best single transform.
  auto t0 = Clock::now();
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
  } else if (!meas.empty()) {
    size_t b = 0;
    for (size_t k = 1; k < chosen.size(); ++k) {
      if (res.candidates[chosen[k]].fitness_mean < res.candidates[chosen[b]].fitness_mean) b = k;
    }
    res.candidates[chosen[b]].filter_inlier = true;
    res.relative = {meas[b]};
  }
  res.stages.push_back({"filter", meas.size(), res.relative.size(), MsSince(t0)});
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

/// Stage reports of an index, prefixed (e.g. "reference features").
void AppendStages(const SessionIndex& index, const std::string& who, std::vector<StageReport>& out) {
  for (const auto& s : index.stages) out.push_back({who + " " + s.name, s.in, s.out, s.time_ms});
}

}  // namespace

Result<SessionIndex> IndexSession(const Session& session, const PipelineOptions& options, const IndexOptions& what,
                                  const PipelineProgress& progress) {
  SessionContext ctx(session, options);
  return IndexWith(session, ctx, options, what, progress);
}

Result<Vocabulary> TrainVocabulary(const SessionIndex& index, const VocabularyOptions& options) {
  std::vector<std::vector<Descriptor>> training;
  for (const auto& im : index.images) {
    if (im.reference) training.push_back(im.features.descriptors);
  }
  return Vocabulary::Train(training, options);
}

void ApplyVocabulary(const Vocabulary& vocabulary, SessionIndex& index) {
  for (auto& im : index.images) im.bow = vocabulary.Transform(im.features.descriptors);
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
  const bool scans = o.method == Method::kLma || o.lidar_retrieval;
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
