#include "server/ingest.h"

#include <algorithm>
#include <map>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "storage/scan_codec.h"

namespace vlma {
namespace {

/// JPEG thumbnail of a session image, `width` pixels wide; empty on any failure (a
/// thumbnail is a convenience, never a reason to refuse a session).
std::vector<std::uint8_t> Thumbnail(const Session& s, size_t image, int width, int quality) {
  if (width <= 0) return {};
  auto img = s.LoadImage(image, false);
  if (!img.ok() || img->empty()) return {};
  const int type = img->channels == 3 ? CV_8UC3 : CV_8UC1;
  const cv::Mat full(img->height, img->width, type, img->data.data());
  const int height = std::max(1, img->height * width / std::max(1, img->width));
  cv::Mat small;
  cv::resize(full, small, cv::Size(width, height), 0, 0, cv::INTER_AREA);
  std::vector<std::uint8_t> jpeg;
  if (!cv::imencode(".jpg", small, jpeg, {cv::IMWRITE_JPEG_QUALITY, quality})) return {};
  return jpeg;
}

Result<Pose> PoseAt(const Trajectory& t, TimeNs stamp) {
  // Index entries lie inside the span by construction; clamp against rounding anyway.
  return t.At(std::clamp(stamp, t.begin_time(), t.end_time()));
}

/// Every scan of the session, encoded, in parallel.
Result<std::vector<NewScan>> EncodeScans(const Session& s, const IngestOptions& o, const IngestProgress& progress) {
  std::vector<NewScan> scans(s.scans.size());
  std::vector<Status> errors(s.scans.size());
  ScanCodecOptions codec;
  codec.step_m = o.scan_quantum_m;
#pragma omp parallel for schedule(dynamic, 8) num_threads(o.pipeline.num_threads)
  for (size_t i = 0; i < s.scans.size(); ++i) {
    auto cloud = s.LoadScan(i);
    if (!cloud.ok()) {
      errors[i] = cloud.status().WithContext("scan " + std::to_string(i));
      continue;
    }
    auto bytes = EncodeScan(*cloud, codec);
    if (!bytes.ok()) {
      errors[i] = bytes.status().WithContext("encoding scan " + std::to_string(i));
      continue;
    }
    scans[i].stamp = s.scans[i].stamp;
    scans[i].data = std::move(bytes).value();
  }
  for (const Status& e : errors) VLMA_RETURN_IF_ERROR(e);
  if (progress) progress("scans", 1.0);
  return scans;
}

std::string AssetPrefix(std::int64_t id) { return "session " + std::to_string(id); }

}  // namespace

Status IngestOptions::Validate() const {
  VLMA_RETURN_IF_ERROR(pipeline.Validate().WithContext("pipeline"));
  if (!(scan_quantum_m > 0 && scan_quantum_m <= 0.05)) return InvalidArgument("scan_quantum_m must be in (0, 0.05] m");
  if (thumbnail_width_px < 0 || thumbnail_width_px > 1024) return InvalidArgument("thumbnail_width_px must be in [0, 1024]");
  if (thumbnail_quality < 1 || thumbnail_quality > 100) return InvalidArgument("thumbnail_quality must be in [1, 100]");
  return Status::Ok();
}

Result<NewSession> PrepareSession(const Session& session, const std::string& name, const Vocabulary* vocabulary,
                                  bool defines_asset_frame, const IngestOptions& options,
                                  const IngestProgress& progress) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  if (session.trajectory.empty()) return InvalidArgument("the session has an empty trajectory");
  if (session.scans.empty()) return InvalidArgument("the session has no lidar scans");
  const auto sub = [&](double lo, double hi) {
    return [&progress, lo, hi](const std::string& stage, double f) {
      if (progress) progress(stage, lo + (hi - lo) * f);
    };
  };
  IndexOptions what;  // everything: the session is a target now and a reference later
  what.images = session.calibration.has_value() && !session.images.empty();
  VLMA_ASSIGN_OR_RETURN(SessionIndex index, IndexSession(session, options.pipeline, what, sub(0.0, 0.6)));

  NewSession out;
  out.name = name;
  out.metadata = session.metadata;
  out.calibration = session.calibration;
  out.trajectory = session.trajectory;
  out.defines_asset_frame = defines_asset_frame;
  if (!index.images.empty()) {
    if (vocabulary) {
      ApplyVocabulary(*vocabulary, index);
    } else {
      auto trained = TrainVocabulary(index, options.pipeline.vocabulary);
      if (!trained.ok()) return trained.status().WithContext("training the asset's vocabulary on this session");
      ApplyVocabulary(*trained, index);
      out.vocabulary = trained->Serialize();
    }
  }
  if (progress) progress("keyframes", 0.65);
  for (auto& im : index.images) {
    VLMA_ASSIGN_OR_RETURN(Pose pose, PoseAt(session.trajectory, im.stamp));
    KeyframeRecord k;
    k.stamp = im.stamp;
    k.T_world_lidar = pose;
    k.reference = im.reference;
    k.features = std::move(im.features);
    k.bow = std::move(im.bow);
    if (im.reference) k.thumbnail_jpeg = Thumbnail(session, im.image, options.thumbnail_width_px, options.thumbnail_quality);
    out.keyframes.push_back(std::move(k));
  }
  for (auto& sc : index.scans) {
    VLMA_ASSIGN_OR_RETURN(Pose pose, PoseAt(session.trajectory, sc.stamp));
    KeyframeRecord k;
    k.stamp = sc.stamp;
    k.T_world_lidar = pose;
    k.reference = sc.reference;
    k.scancontext = std::move(sc.descriptor);
    k.scancontext_ring_key = options.pipeline.scancontext.ring_key;
    out.keyframes.push_back(std::move(k));
  }
  std::stable_sort(out.keyframes.begin(), out.keyframes.end(),
                   [](const KeyframeRecord& a, const KeyframeRecord& b) { return a.stamp < b.stamp; });
  VLMA_ASSIGN_OR_RETURN(out.scans, EncodeScans(session, options, sub(0.7, 1.0)));
  return out;
}

Result<Session> ArchivedSession(Archive& archive, std::int64_t session_id) {
  VLMA_ASSIGN_OR_RETURN(SessionRecord record, archive.GetSession(session_id));
  Session s;
  s.metadata = record.metadata;
  VLMA_ASSIGN_OR_RETURN(s.trajectory, archive.LoadTrajectory(session_id));
  if (record.has_calibration) {
    VLMA_ASSIGN_OR_RETURN(Calibration c, archive.LoadCalibration(session_id));
    s.calibration = c;
  }
  VLMA_ASSIGN_OR_RETURN(std::vector<TimeNs> stamps, archive.ScanStamps(session_id));
  for (TimeNs t : stamps) s.scans.push_back({t, {}});
  // Images are represented by their keyframe stamps: their features are in the index.
  KeyframeSelect light;
  light.with_bow = false;
  light.with_scancontext = true;
  VLMA_ASSIGN_OR_RETURN(std::vector<KeyframeRecord> keyframes, archive.LoadKeyframes(session_id, light));
  for (const auto& k : keyframes) {
    if (!k.scancontext) s.images.push_back({k.stamp, {}});
  }
  s.scan_source = [&archive, session_id](size_t i) {
    return archive.LoadScan(session_id, static_cast<std::int64_t>(i));
  };
  return s;
}

Result<SessionIndex> ArchivedIndex(Archive& archive, std::int64_t session_id, bool as_reference) {
  KeyframeSelect select;
  select.reference_only = as_reference;
  select.with_features = true;
  select.with_bow = true;
  select.with_scancontext = true;
  VLMA_ASSIGN_OR_RETURN(std::vector<KeyframeRecord> keyframes, archive.LoadKeyframes(session_id, select));
  VLMA_ASSIGN_OR_RETURN(std::vector<TimeNs> stamps, archive.ScanStamps(session_id));
  SessionIndex index;
  for (auto& k : keyframes) {
    if (k.scancontext) {
      const auto it = std::lower_bound(stamps.begin(), stamps.end(), k.stamp);
      if (it == stamps.end() || *it != k.stamp) {
        return DataLoss(AssetPrefix(session_id) + ": a ScanContext keyframe at " + std::to_string(k.stamp) +
                        " ns has no scan with that stamp");
      }
      IndexedScan e;
      e.scan = static_cast<size_t>(it - stamps.begin());
      e.stamp = k.stamp;
      e.reference = k.reference;
      e.query = true;
      e.descriptor = std::move(*k.scancontext);
      index.scans.push_back(std::move(e));
    } else {
      IndexedImage e;
      e.image = index.images.size();
      e.stamp = k.stamp;
      e.reference = k.reference;
      e.query = true;
      e.features = std::move(k.features);
      e.bow = std::move(k.bow);
      index.images.push_back(std::move(e));
    }
  }
  return index;
}

namespace {

/// T_asset_session(t) of a reference: identity for the root, its stored spline otherwise.
Result<SE3Spline> FrameOf(Archive& archive, const SessionRecord& s) {
  if (s.alignment_state == AlignmentState::kRoot) return SE3Spline();
  VLMA_ASSIGN_OR_RETURN(AlignmentRecord a, archive.LoadAlignment(s.id));
  auto spline = SE3Spline::FromParameters(a.T_asset_session);
  if (!spline.ok()) return spline.status().WithContext(AssetPrefix(s.id) + ": stored T_asset_session");
  return spline;
}

Trajectory Samples(const SE3Spline& spline, const Trajectory& t) {
  Trajectory out;
  out.stamps = t.stamps;
  for (TimeNs s : t.stamps) out.poses.push_back(spline.Evaluate(s));
  return out;
}

/// Relative trajectory to each reference, from the accepted candidates.
std::vector<RelativeTrajectory> Relatives(const AlignmentResult& r) {
  std::map<std::int64_t, std::map<TimeNs, Pose>> by_ref;
  for (const auto& c : r.candidates) {
    if (c.verdict == "accepted") by_ref[c.reference_id].emplace(c.target_time, c.T_ref_target);
  }
  std::vector<RelativeTrajectory> out;
  for (const auto& [id, samples] : by_ref) {
    RelativeTrajectory rt;
    rt.reference_session_id = id;
    for (const auto& [t, T] : samples) {
      rt.T_reference_session.stamps.push_back(t);
      rt.T_reference_session.poses.push_back(T);
    }
    out.push_back(std::move(rt));
  }
  return out;
}

double Finite(double v) { return std::isfinite(v) ? v : 0.0; }

AlignmentQuality Quality(const AlignmentResult& r) {
  AlignmentQuality q;
  q.num_relative_poses = static_cast<int>(r.relative.size());
  q.spline_iterations = r.spline_summary.iterations;
  q.total_ms = Finite(r.total_ms);
  for (size_t i = 0; i < r.stages.size(); ++i) {
    const StageReport& s = r.stages[i];
    q.figures["stage." + s.name + ".order"] = static_cast<double>(i);
    q.figures["stage." + s.name + ".in"] = static_cast<double>(s.in);
    q.figures["stage." + s.name + ".out"] = static_cast<double>(s.out);
    q.figures["stage." + s.name + ".ms"] = Finite(s.time_ms);
  }
  q.figures["candidates"] = static_cast<double>(r.candidates.size());
  q.figures["reference_keyframes"] = static_cast<double>(r.reference_keyframes);
  q.figures["target_queries"] = static_cast<double>(r.target_queries);
  // Translation RMS of the accepted relative poses about the fitted spline, metres.
  double sum = 0;
  for (const auto& m : r.relative) {
    sum += (r.spline.Evaluate(m.target_time).translation() - m.T_ref_target.translation()).squaredNorm();
  }
  q.spline_rmse_m = r.relative.empty() ? 0.0 : std::sqrt(sum / static_cast<double>(r.relative.size()));
  return q;
}

}  // namespace

Result<ArchiveAlignment> AlignInArchive(Archive& archive, std::int64_t session_id, const ArchiveAlignOptions& options,
                                        const PipelineProgress& progress, const std::atomic<bool>* cancel) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  VLMA_ASSIGN_OR_RETURN(SessionRecord target, archive.GetSession(session_id));
  VLMA_ASSIGN_OR_RETURN(AssetRecord asset, archive.GetAsset(target.asset_id));
  if (asset.frame_session_id == session_id) {
    return FailedPrecondition(AssetPrefix(session_id) + " defines the frame of asset '" + asset.name +
                              "'; there is nothing to align it to");
  }
  const auto stopped = [cancel] { return cancel && cancel->load(); };
  ArchiveAlignment out;
  out.record.method = MethodName(options.pipeline.method);
  VLMA_ASSIGN_OR_RETURN(std::vector<SessionRecord> sessions, archive.ListSessions(asset.id));
  std::vector<SessionRecord> placed;
  const auto& chosen = options.reference_session_ids;
  for (const auto& s : sessions) {
    const bool is_placed = s.alignment_state == AlignmentState::kRoot || s.alignment_state == AlignmentState::kAligned;
    if (s.id != session_id && is_placed &&
        (chosen.empty() || std::find(chosen.begin(), chosen.end(), s.id) != chosen.end())) {
      placed.push_back(s);
    }
  }
  for (std::int64_t id : chosen) {
    const auto found = std::find_if(placed.begin(), placed.end(), [id](const SessionRecord& s) { return s.id == id; });
    if (found == placed.end()) {
      return InvalidArgument("reference session " + std::to_string(id) + " is not a placed (root or aligned) session of asset '" +
                             asset.name + "' other than " + std::to_string(session_id));
    }
  }
  if (placed.empty()) {
    out.record.state = AlignmentState::kNoOverlap;
    out.record.message = "no session of asset '" + asset.name + "' has a place in the asset frame yet";
    return out;
  }
  if (progress) progress("load", 0.0);
  // Sessions and indexes live in these vectors for the whole call (references point at them).
  std::vector<Session> ref_sessions;
  std::vector<SessionIndex> ref_indexes;
  ref_sessions.reserve(placed.size());
  ref_indexes.reserve(placed.size());
  std::vector<ReferenceSession> refs;
  for (const auto& s : placed) {
    VLMA_ASSIGN_OR_RETURN(Session rs, ArchivedSession(archive, s.id));
    VLMA_ASSIGN_OR_RETURN(SessionIndex ri, ArchivedIndex(archive, s.id, true));
    VLMA_ASSIGN_OR_RETURN(SE3Spline frame, FrameOf(archive, s));
    ref_sessions.push_back(std::move(rs));
    ref_indexes.push_back(std::move(ri));
    refs.push_back({s.id, &ref_sessions.back(), &ref_indexes.back(), frame});
    out.references.push_back(s.id);
  }
  VLMA_ASSIGN_OR_RETURN(Session tgt, ArchivedSession(archive, session_id));
  VLMA_ASSIGN_OR_RETURN(SessionIndex tgt_index, ArchivedIndex(archive, session_id, false));
  if (stopped()) return Cancelled("alignment cancelled");

  PipelineOptions po = options.pipeline;
  po.cancel = cancel;
  const PipelineProgress inner = [&progress](const std::string& stage, double f) {
    if (progress) progress(stage, 0.05 + 0.9 * f);
  };
  VLMA_ASSIGN_OR_RETURN(out.result, AlignToReferences(refs, tgt, tgt_index, po, inner));
  if (stopped()) return Cancelled("alignment cancelled");

  const AlignmentResult& r = out.result;
  AlignmentRecord& rec = out.record;
  rec.message = r.message;
  rec.quality = Quality(r);
  rec.relative = Relatives(r);
  for (const auto& c : r.candidates) rec.matches.push_back({c.reference_id, c});
  if (r.status != AlignmentResult::Status::kAligned) {
    rec.state = AlignmentState::kNoOverlap;
    return out;
  }
  rec.state = AlignmentState::kAligned;
  rec.T_asset_session = r.spline.parameters();
  rec.T_asset_session_samples = Samples(r.spline, tgt.trajectory);
  if (r.support.size() == rec.T_asset_session_samples.size()) rec.support = r.support;  // same stamps
  if (r.covariance.size() == rec.T_asset_session_samples.size()) rec.covariance = r.covariance;
  KeyframeSelect light;
  light.with_bow = false;
  light.with_scancontext = false;
  VLMA_ASSIGN_OR_RETURN(std::vector<KeyframeRecord> keyframes, archive.LoadKeyframes(session_id, light));
  for (const auto& k : keyframes) rec.keyframe_poses.push_back({k.index, r.spline.Evaluate(k.stamp) * k.T_world_lidar});
  if (progress) progress("done", 1.0);
  return out;
}

}  // namespace vlma
