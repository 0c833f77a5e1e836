#include "align/candidates.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <map>
#include <tuple>
#include <utility>

#include "align/image_database.h"

namespace vlma::stages {
namespace {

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

std::vector<size_t> CheckScanContext(SessionContext& ref_ctx, SessionContext& tgt_ctx, std::vector<size_t> todo,
                                     const PipelineOptions& o, AlignmentResult& res, StageClock& lpr_clock,
                                     const std::function<void(size_t)>& on_done) {
  auto t0 = Clock::now();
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
  lpr_clock.out += kept.size();
  lpr_clock.ms += MsSince(t0);
  return kept;
}

}  // namespace vlma::stages
