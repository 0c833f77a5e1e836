#include "server/queries.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstring>
#include <map>
#include <memory>
#include <optional>
#include <set>

#include "align/kdtree.h"
#include "align/spline.h"
#include "align/voxel.h"
#include "io/covariance.h"
#include "server/convert.h"

namespace vlma::server {
namespace {

std::string SessionName(std::int64_t id) { return "session " + std::to_string(id); }

bool IsPlaced(AlignmentState s) { return s == AlignmentState::kRoot || s == AlignmentState::kAligned; }

Status NotPlaced(const SessionRecord& s, const std::string& frame) {
  return FailedPrecondition(SessionName(s.id) + " is " + AlignmentStateName(s.alignment_state) +
                            ": it has no place in the asset frame, which frame '" + frame + "' needs (align it first)");
}

/// A resolved export frame: maps T_world_lidar(t) of the session to T_frame_lidar(t).
class Frame {
 public:
  std::string name;

  /// Whether the frame depends on the session's own alignment (its support applies).
  bool uses_alignment() const { return kind_ != Kind::kOwn; }

  Pose Apply(TimeNs t, const Pose& T_world_lidar) const {
    switch (kind_) {
      case Kind::kOwn: return T_world_lidar;
      case Kind::kAsset: return spline_.Evaluate(t) * T_world_lidar;
      case Kind::kOther: {
        const Pose T_asset_lidar = spline_.Evaluate(t) * T_world_lidar;
        std::uint32_t index = 0;
        float d2 = 0;
        tree_->NearestSearch(T_asset_lidar.translation().cast<float>(), &index, &d2);
        return other_inv_[index] * T_asset_lidar;
      }
    }
    return T_world_lidar;
  }

  static Result<Frame> Resolve(Archive& archive, const SessionRecord& target, const std::string& requested) {
    Frame f;
    const std::string frame = requested.empty() ? "asset" : requested;
    f.name = frame;
    if (frame == "session") return f;
    if (frame == "asset") {
      VLMA_ASSIGN_OR_RETURN(std::optional<SE3Spline> s, AssetSpline(archive, target));
      if (!s) return NotPlaced(target, frame);
      f.kind_ = Kind::kAsset;
      f.spline_ = std::move(*s);
      return f;
    }
    VLMA_ASSIGN_OR_RETURN(const std::int64_t other_id, FrameSessionId(frame));
    VLMA_ASSIGN_OR_RETURN(const SessionRecord other, archive.GetSession(other_id));
    if (other.asset_id != target.asset_id) {
      return InvalidArgument("frame '" + frame + "': " + SessionName(other_id) + " belongs to another asset");
    }
    if (other.id == target.id) return f;  // its own world
    VLMA_ASSIGN_OR_RETURN(std::optional<SE3Spline> s, AssetSpline(archive, target));
    if (!s) return NotPlaced(target, frame);
    VLMA_ASSIGN_OR_RETURN(std::optional<SE3Spline> so, AssetSpline(archive, other));
    if (!so) return NotPlaced(other, frame);
    VLMA_ASSIGN_OR_RETURN(const Trajectory ot, archive.LoadTrajectory(other.id));
    if (ot.empty()) return DataLoss(SessionName(other.id) + " has an empty trajectory");
    std::vector<Eigen::Vector3f> positions;
    positions.reserve(ot.size());
    f.other_inv_.reserve(ot.size());
    for (size_t i = 0; i < ot.size(); ++i) {
      const Pose T_asset_other = so->Evaluate(ot.stamps[i]);
      positions.push_back((T_asset_other * ot.poses[i]).translation().cast<float>());
      f.other_inv_.push_back(T_asset_other.inverse());
    }
    f.tree_ = std::make_shared<KdTree>(std::move(positions));
    f.kind_ = Kind::kOther;
    f.spline_ = std::move(*s);
    return f;
  }

 private:
  enum class Kind { kOwn, kAsset, kOther };
  Kind kind_ = Kind::kOwn;
  SE3Spline spline_;                    ///< T_asset_session of the target
  std::vector<Pose> other_inv_;         ///< inv(T_asset_other) at the other's samples
  std::shared_ptr<const KdTree> tree_;  ///< the other's asset-frame positions
};

}  // namespace

Result<std::int64_t> FrameSessionId(const std::string& frame) {
  if (frame.empty() || frame == "asset" || frame == "session") return std::int64_t{0};
  if (frame.rfind("session:", 0) != 0) {
    return InvalidArgument("frame '" + frame + "' is unknown (expected asset, session or session:<id>)");
  }
  const std::string digits = frame.substr(8);
  std::int64_t id = 0;
  const auto [end, ec] = std::from_chars(digits.data(), digits.data() + digits.size(), id);
  if (digits.empty() || ec != std::errc() || end != digits.data() + digits.size() || id <= 0) {
    return InvalidArgument("frame '" + frame + "': '" + digits + "' is not a session id (1 to 2^63-1)");
  }
  return id;
}

namespace {

v1::SplineParameters ToProto(const SE3SplineParameters& p) {
  v1::SplineParameters out;
  for (TimeNs t : p.knot_times) out.add_knot_times_ns(t);
  for (const Pose& c : p.control_poses) *out.add_control_poses() = server::ToProto(c);
  out.set_valid_begin_ns(p.valid_begin);
  out.set_valid_end_ns(p.valid_end);
  return out;
}

v1::Match ToProto(const StoredMatch& m) {
  const MatchCandidate& c = m.candidate;
  v1::Match out;
  out.set_target_time_ns(c.target_time);
  out.set_reference_session_id(m.reference_session_id);
  out.set_reference_time_ns(c.reference_time);
  out.set_bow_score(c.bow_score);
  out.set_lidar_retrieved(c.lidar_retrieved);
  out.set_verified(c.verified);
  out.set_inliers(static_cast<int>(c.inliers));
  out.set_inlier_ratio(c.inlier_ratio);
  out.set_sc_distance(c.sc_distance);
  out.set_sc_yaw_deg(c.sc_yaw_deg);
  out.set_registered(c.registered);
  out.set_fitness_mean_m(c.fitness_mean);
  out.set_fitness_inlier_ratio(c.fitness_inlier_ratio);
  out.set_verdict(c.verdict);
  *out.mutable_t_ref_target() = server::ToProto(c.T_ref_target);
  out.set_depth_votes(static_cast<int>(c.depth_votes));
  out.set_depth_agreeing(static_cast<int>(c.depth_agreeing));
  out.set_depth_guess(c.depth_guess);
  out.set_guess_correction_m(c.guess_correction_m);
  return out;
}

double Figure(const AlignmentQuality& q, const std::string& key, double fallback = 0.0) {
  auto it = q.figures.find(key);
  return it == q.figures.end() ? fallback : it->second;
}

/// Stage reports stored as figures "stage.<name>.{order,in,out,ms}", in the engine's order
/// (alignments stored without "order" come by name).
void AddStages(const AlignmentQuality& q, v1::Alignment* out) {
  std::map<std::string, std::pair<double, v1::StageReport>> stages;  // name -> (order, report)
  for (const auto& [key, value] : q.figures) {
    if (key.rfind("stage.", 0) != 0) continue;
    const size_t dot = key.rfind('.');
    if (dot <= 6) continue;
    const std::string name = key.substr(6, dot - 6), field = key.substr(dot + 1);
    auto& [order, s] = stages.try_emplace(name, 1e9, v1::StageReport{}).first->second;
    s.set_name(name);
    if (field == "order") order = value;
    if (field == "in") s.set_in(static_cast<std::int64_t>(value));
    if (field == "out") s.set_out(static_cast<std::int64_t>(value));
    if (field == "ms") s.set_time_ms(value);
  }
  std::vector<std::pair<double, v1::StageReport>> sorted;
  for (auto& [name, entry] : stages) sorted.push_back(std::move(entry));
  std::stable_sort(sorted.begin(), sorted.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  for (auto& [order, s] : sorted) *out->add_stages() = std::move(s);
}

Trajectory IdentitySamples(const Trajectory& t) {
  Trajectory out;
  out.stamps = t.stamps;
  out.poses.assign(t.size(), Pose::Identity());
  return out;
}

void AddSamples(const Trajectory& t, google::protobuf::RepeatedPtrField<v1::StampedPose>* out) {
  out->Reserve(static_cast<int>(t.size()));
  for (size_t i = 0; i < t.size(); ++i) {
    v1::StampedPose* p = out->Add();
    p->set_stamp_ns(t.stamps[i]);
    *p->mutable_pose() = server::ToProto(t.poses[i]);
  }
}

}  // namespace

std::int64_t AlignmentJobId(const AlignmentRecord& record) { return record.job_id; }

Result<std::optional<SE3Spline>> AssetSpline(Archive& archive, const SessionRecord& s) {
  if (s.alignment_state == AlignmentState::kRoot) return std::optional<SE3Spline>(SE3Spline());
  if (s.alignment_state != AlignmentState::kAligned) return std::optional<SE3Spline>();
  VLMA_ASSIGN_OR_RETURN(const AlignmentRecord a, archive.LoadAlignment(s.id));
  Result<SE3Spline> spline = SE3Spline::FromParameters(a.T_asset_session);
  if (!spline.ok()) return DataLoss(SessionName(s.id) + ": stored T_asset_session: " + spline.status().message());
  return std::optional<SE3Spline>(std::move(spline).value());
}

Result<std::vector<SessionRecord>> SessionsByCaptureTime(Archive& archive, std::int64_t asset_id) {
  VLMA_ASSIGN_OR_RETURN(std::vector<SessionRecord> sessions, archive.ListSessions(asset_id));
  std::stable_sort(sessions.begin(), sessions.end(), [](const SessionRecord& a, const SessionRecord& b) {
    const auto ta = CaptureTimeNs(a), tb = CaptureTimeNs(b);
    return ta != tb ? ta < tb : a.id < b.id;
  });
  return sessions;
}

// ---------------------------------------------------------------- alignment

Result<v1::Alignment> BuildAlignment(Archive& archive, std::int64_t session_id) {
  if (session_id <= 0) return InvalidArgument("session_id is required (> 0)");
  VLMA_ASSIGN_OR_RETURN(const SessionRecord session, archive.GetSession(session_id));
  v1::Alignment out;
  out.set_session_id(session_id);
  Result<AlignmentRecord> stored = archive.LoadAlignment(session_id);
  if (!stored.ok() && stored.status().code() != StatusCode::kNotFound) return stored.status();
  if (!stored.ok()) {
    if (session.alignment_state != AlignmentState::kRoot) {
      return NotFound(SessionName(session_id) + " has no alignment yet (state " +
                      AlignmentStateName(session.alignment_state) + "); call AlignSession");
    }
    VLMA_ASSIGN_OR_RETURN(const Trajectory t, archive.LoadTrajectory(session_id));
    out.set_state(v1::SESSION_STATE_ROOT);
    out.set_message("the root session defines the asset frame");
    AddSamples(IdentitySamples(t), out.mutable_samples());
    *out.mutable_spline() = ToProto(SE3Spline::Constant(Pose::Identity(), session.begin_time, session.end_time).parameters());
    const v1::PoseUncertainty exact = ToProto(Eigen::Matrix<double, 6, 6>::Zero().eval());
    for (size_t i = 0; i < t.size(); ++i) *out.add_uncertainty() = exact;  // it defines the frame
    return out;
  }
  const AlignmentRecord& a = *stored;
  out.set_state(ToProto(a.state));
  out.set_message(a.message);
  out.set_method(a.method);
  out.set_job_id(AlignmentJobId(a));
  if (!a.T_asset_session_samples.empty()) {
    AddSamples(a.T_asset_session_samples, out.mutable_samples());
  } else if (IsPlaced(a.state) && !a.T_asset_session.control_poses.empty()) {
    VLMA_ASSIGN_OR_RETURN(const SE3Spline s, SE3Spline::FromParameters(a.T_asset_session));
    VLMA_ASSIGN_OR_RETURN(const Trajectory t, archive.LoadTrajectory(session_id));
    Trajectory samples;
    samples.stamps = t.stamps;
    for (TimeNs stamp : t.stamps) samples.poses.push_back(s.Evaluate(stamp));
    AddSamples(samples, out.mutable_samples());
  }
  if (!a.T_asset_session.control_poses.empty()) *out.mutable_spline() = ToProto(a.T_asset_session);
  if (a.support.size() == static_cast<size_t>(out.samples_size())) {
    for (const PoseSupport& s : a.support) *out.add_support() = ToProto(s);
  }
  if (a.covariance.size() == static_cast<size_t>(out.samples_size())) {
    for (const auto& c : a.covariance) *out.add_uncertainty() = ToProto(c);
  }
  for (const RelativeTrajectory& r : a.relative) {
    v1::RelativeTrajectory* rt = out.add_relative();
    rt->set_reference_session_id(r.reference_session_id);
    AddSamples(r.T_reference_session, rt->mutable_samples());
  }
  int accepted = 0;
  for (const StoredMatch& m : a.matches) {
    *out.add_matches() = ToProto(m);
    if (m.candidate.verdict == "accepted") ++accepted;
  }
  v1::AlignmentQuality& q = *out.mutable_quality();
  q.set_candidates(static_cast<int>(Figure(a.quality, "candidates", static_cast<double>(a.matches.size()))));
  q.set_accepted_matches(accepted);
  q.set_relative_poses(a.quality.num_relative_poses);
  q.set_rotation_residual_rms_deg(Figure(a.quality, "spline.rotation_rms_deg"));
  q.set_translation_residual_rms_m(a.quality.spline_rmse_m);
  q.set_spline_converged(Figure(a.quality, "spline.converged") != 0.0);
  q.set_control_poses(static_cast<int>(a.T_asset_session.control_poses.size()));
  q.set_knot_spacing_s(Figure(a.quality, "spline.knot_spacing_s"));
  q.set_total_ms(a.quality.total_ms);
  const SupportSummary support = Summarize(a.support);
  q.set_supported_poses(static_cast<int>(support.supported));
  q.set_extrapolated_poses(static_cast<int>(support.extrapolated));
  q.set_unsupported_poses(static_cast<int>(support.unsupported));
  const CovarianceSummary uncertainty = SummarizeCovariances(a.covariance);
  q.set_median_sigma_m(uncertainty.median_sigma_m);
  q.set_max_sigma_m(uncertainty.max_sigma_m);
  AddStages(a.quality, &out);
  return out;
}

// ---------------------------------------------------------------- exports

Result<v1::ExportTrajectoryResponse> ExportTrajectory(Archive& archive, const v1::ExportTrajectoryRequest& request) {
  if (request.session_id() <= 0) return InvalidArgument("session_id is required (> 0)");
  const std::string format = request.format().empty() ? "tum" : request.format();
  if (format != "tum") return InvalidArgument("format '" + format + "' is unknown (expected tum)");
  VLMA_ASSIGN_OR_RETURN(const SessionRecord session, archive.GetSession(request.session_id()));
  VLMA_ASSIGN_OR_RETURN(const Frame frame, Frame::Resolve(archive, session, request.frame()));
  VLMA_ASSIGN_OR_RETURN(const Trajectory t, archive.LoadTrajectory(session.id));
  Trajectory out_t;
  out_t.stamps = t.stamps;
  out_t.poses.reserve(t.size());
  for (size_t i = 0; i < t.size(); ++i) out_t.poses.push_back(frame.Apply(t.stamps[i], t.poses[i]));
  v1::ExportTrajectoryResponse out;
  out.set_session_id(session.id);
  out.set_frame(frame.name);
  out.set_format(format);
  AddSamples(out_t, out.mutable_samples());
  out.set_text(ToTumText(out_t));
  if (request.with_covariance() && frame.name != "asset") {
    return InvalidArgument("with_covariance: the covariance is of the pose in the asset frame; export with frame "
                           "'asset' (got '" + frame.name + "')");
  }
  if (frame.uses_alignment()) {
    // The alignment's samples are at the trajectory's stamps: one support entry per pose.
    Result<AlignmentRecord> a = archive.LoadAlignment(session.id);
    if (a.ok() && a->support.size() == t.size()) {
      for (const PoseSupport& s : a->support) *out.add_support() = ToProto(s);
    }
    if (request.with_covariance()) {
      PoseCovariances c;
      c.stamps = t.stamps;
      if (session.alignment_state == AlignmentState::kRoot) {
        c.covariance.assign(t.size(), Eigen::Matrix<double, 6, 6>::Zero());  // it defines the frame
      } else if (a.ok() && a->covariance.size() == t.size()) {
        c.covariance = a->covariance;
      } else {
        return FailedPrecondition(SessionName(session.id) +
                                  "'s alignment has no stored covariance (aligned before schema version 8 or by a "
                                  "rigid baseline method); align it again to get one");
      }
      for (const auto& m : c.covariance) *out.add_uncertainty() = ToProto(m);
      out.set_covariance_csv(FormatCovarianceCsv(c));
    }
  }
  return out;
}

Result<PointCloud> PlacedScans(Archive& archive, const SessionRecord& session,
                               const std::function<Pose(TimeNs, const Pose&)>& T_frame_lidar, double voxel_m,
                               const CropOptions* crop, const std::function<bool()>& cancelled) {
  VLMA_ASSIGN_OR_RETURN(const Trajectory t, archive.LoadTrajectory(session.id));
  VLMA_ASSIGN_OR_RETURN(const std::vector<TimeNs> stamps, archive.ScanStamps(session.id));
  PointCloud map;
  constexpr size_t kReduceAbove = 4u << 20;  // points; downsample in between to bound memory
  for (size_t i = 0; i < stamps.size(); ++i) {
    if (cancelled && cancelled()) return Cancelled("cancelled while reading the scans of " + SessionName(session.id));
    const TimeNs stamp = std::clamp(stamps[i], t.begin_time(), t.end_time());
    VLMA_ASSIGN_OR_RETURN(const Pose T_world_lidar, t.At(stamp));
    const Eigen::Isometry3f T = T_frame_lidar(stamp, T_world_lidar).cast<float>();
    VLMA_ASSIGN_OR_RETURN(PointCloud scan, archive.LoadScan(session.id, static_cast<std::int64_t>(i)));
    scan.intensity.clear();
    if (crop != nullptr) {
      VLMA_ASSIGN_OR_RETURN(scan, CropCloud(scan, *crop));
    }
    for (const Eigen::Vector3f& p : scan.points) map.points.push_back(T * p);
    if (map.points.size() > kReduceAbove) {
      VLMA_ASSIGN_OR_RETURN(map, VoxelDownsample(map, voxel_m));
    }
  }
  return VoxelDownsample(map, voxel_m);
}

Result<PlyMap> BuildMapPly(Archive& archive, const v1::ExportMapRequest& request, double default_voxel_m,
                           const std::function<bool()>& cancelled) {
  if (request.session_id() <= 0) return InvalidArgument("session_id is required (> 0)");
  if (!std::isfinite(request.voxel_m())) {
    return InvalidArgument("voxel_m must be a finite number of metres (<= 0 for the server default), got " +
                           std::to_string(request.voxel_m()));
  }
  const double voxel = request.voxel_m() > 0 ? request.voxel_m() : default_voxel_m;
  if (!std::isfinite(voxel) || voxel < 0.01 || voxel > 100.0) {
    return InvalidArgument("voxel_m must be in [0.01, 100] m, got " + std::to_string(request.voxel_m()));
  }
  VLMA_ASSIGN_OR_RETURN(const SessionRecord session, archive.GetSession(request.session_id()));
  VLMA_ASSIGN_OR_RETURN(const Frame frame, Frame::Resolve(archive, session, request.frame()));
  VLMA_ASSIGN_OR_RETURN(const PointCloud map,
                        PlacedScans(archive, session, [&frame](TimeNs t, const Pose& T) { return frame.Apply(t, T); }, voxel,
                                    nullptr, cancelled));
  PlyMap out;
  out.frame = frame.name;
  out.points = map.size();
  out.bytes = "ply\nformat binary_little_endian 1.0\ncomment vlma session " + std::to_string(session.id) + " frame " +
              frame.name + " voxel " + std::to_string(voxel) + " m\nelement vertex " + std::to_string(map.size()) +
              "\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
  const size_t header = out.bytes.size();
  out.bytes.resize(header + map.size() * 12);
  char* dst = out.bytes.data() + header;
  for (const Eigen::Vector3f& p : map.points) {  // x86-64 and aarch64 are little-endian
    std::memcpy(dst, p.data(), 12);
    dst += 12;
  }
  return out;
}

// ---------------------------------------------------------------- history

Result<v1::AssetHistory> BuildHistory(Archive& archive, const std::string& asset_name) {
  if (asset_name.empty()) return InvalidArgument("asset is required");
  VLMA_ASSIGN_OR_RETURN(const AssetRecord asset, archive.FindAsset(asset_name));
  VLMA_ASSIGN_OR_RETURN(const std::vector<SessionRecord> sessions, SessionsByCaptureTime(archive, asset.id));
  v1::AssetHistory out;
  out.set_asset(asset.name);
  for (const SessionRecord& s : sessions) {
    v1::HistoryEntry* e = out.add_entries();
    e->set_session_id(s.id);
    e->set_session_name(s.name);
    *e->mutable_capture_time() = TimestampFromNs(CaptureTimeNs(s));
    e->set_state(ToProto(s.alignment_state));
    Result<AlignmentRecord> a = archive.LoadAlignment(s.id);
    if (a.ok()) e->set_alignment_job_id(AlignmentJobId(*a));
    VLMA_ASSIGN_OR_RETURN(const std::optional<SE3Spline> spline, AssetSpline(archive, s));
    if (!spline) continue;
    if (s.alignment_state == AlignmentState::kRoot) {
      e->set_supported_fraction(1.0);
    } else if (a.ok() && !a->support.empty()) {
      const SupportSummary support = Summarize(a->support);
      e->set_supported_fraction(support.supported_fraction());
      e->set_extrapolated_poses(static_cast<int>(support.extrapolated));
      e->set_unsupported_poses(static_cast<int>(support.unsupported));
    }
    if (a.ok()) {
      const CovarianceSummary u = SummarizeCovariances(a->covariance);
      e->set_median_sigma_m(u.median_sigma_m);
      e->set_max_sigma_m(u.max_sigma_m);
      e->set_median_sigma_deg(u.median_sigma_deg);
    }
    const Pose summary = spline->Evaluate(s.begin_time + (s.end_time - s.begin_time) / 2);
    *e->mutable_t_asset_session() = ToProto(summary);
    double deviation = 0;
    if (!spline->is_constant()) {
      VLMA_ASSIGN_OR_RETURN(const Trajectory t, archive.LoadTrajectory(s.id));
      for (size_t i = 0; i < t.size(); ++i) {
        const Eigen::Vector3d p = t.poses[i].translation();
        deviation = std::max(deviation, (spline->Evaluate(t.stamps[i]) * p - summary * p).norm());
      }
    }
    e->set_max_deviation_m(deviation);
  }
  return out;
}

// ---------------------------------------------------------------- observations

namespace {

/// Support of a placed session's pose at `stamp` (the alignment sample nearest in time).
v1::PoseSupportStatus ObservationSupport(Archive& archive, const SessionRecord& s, TimeNs stamp) {
  if (s.alignment_state == AlignmentState::kRoot) return v1::POSE_SUPPORT_STATUS_SUPPORTED;
  Result<AlignmentRecord> a = archive.LoadAlignment(s.id);
  if (!a.ok() || a->support.empty()) return v1::POSE_SUPPORT_STATUS_UNSPECIFIED;
  return server::ToProto(a->support[a->T_asset_session_samples.NearestIndex(stamp)].status);
}

}  // namespace

Result<v1::FindObservationsResponse> FindObservations(Archive& archive, const v1::FindObservationsRequest& r) {
  if (r.asset().empty()) return InvalidArgument("asset is required");
  const Eigen::Vector3d p(r.x(), r.y(), r.z());
  if (!p.allFinite()) return InvalidArgument("x, y, z must be finite");
  if (!(r.radius_m() > 0) || !std::isfinite(r.radius_m())) {
    return InvalidArgument("radius_m must be > 0, got " + std::to_string(r.radius_m()));
  }
  VLMA_ASSIGN_OR_RETURN(const AssetRecord asset, archive.FindAsset(r.asset()));
  VLMA_ASSIGN_OR_RETURN(const std::vector<SessionRecord> sessions, SessionsByCaptureTime(archive, asset.id));
  // Calibrations (the lever arm widens the lidar search radius), per placed session.
  std::map<std::int64_t, const SessionRecord*> by_id;
  std::map<std::int64_t, Calibration> calibration;
  double lever = 0;
  for (const SessionRecord& s : sessions) {
    by_id[s.id] = &s;
    if (!IsPlaced(s.alignment_state) || !s.has_calibration) continue;
    VLMA_ASSIGN_OR_RETURN(Calibration c, archive.LoadCalibration(s.id));
    lever = std::max(lever, c.T_lidar_camera.translation().norm());
    calibration.emplace(s.id, std::move(c));
  }
  VLMA_ASSIGN_OR_RETURN(const std::vector<NearbyKeyframe> near, archive.KeyframesNear(asset.id, p, r.radius_m() + lever));
  // Image keyframes of each session involved (ScanContext rows are scan times).
  std::map<std::int64_t, std::set<std::int64_t>> image_rows;
  for (const NearbyKeyframe& k : near) {
    if (!calibration.count(k.session_id) || image_rows.count(k.session_id)) continue;
    KeyframeSelect select;
    select.with_bow = false;
    select.with_scancontext = true;
    VLMA_ASSIGN_OR_RETURN(const std::vector<KeyframeRecord> rows, archive.LoadKeyframes(k.session_id, select));
    auto& set = image_rows[k.session_id];
    for (const KeyframeRecord& row : rows) {
      if (!row.scancontext) set.insert(row.index);
    }
  }
  struct Best {
    v1::Observation o;
    double distance = 0;
  };
  std::map<std::int64_t, Best> best;
  for (const NearbyKeyframe& k : near) {
    auto s = by_id.find(k.session_id);
    if (s == by_id.end() || !IsPlaced(s->second->alignment_state)) continue;
    auto c = calibration.find(k.session_id);
    if (c != calibration.end() && !image_rows[k.session_id].count(k.keyframe_index)) continue;
    const Pose T_asset_camera = c != calibration.end() ? k.T_asset_lidar * c->second.T_lidar_camera : k.T_asset_lidar;
    const double d = (T_asset_camera.translation() - p).norm();
    if (d > r.radius_m()) continue;
    bool in_view = false;
    if (c != calibration.end()) {
      const auto pixel = c->second.camera.Project(T_asset_camera.inverse() * p);
      in_view = pixel.has_value() && c->second.camera.InImage(*pixel);
    }
    // A view that sees the point beats a nearer one that does not.
    auto it = best.find(k.session_id);
    if (it != best.end() && (it->second.o.in_camera_view() > in_view ||
                             (it->second.o.in_camera_view() == in_view && it->second.distance <= d))) {
      continue;
    }
    Best b;
    b.distance = d;
    b.o.set_session_id(k.session_id);
    b.o.set_session_name(s->second->name);
    *b.o.mutable_capture_time() = TimestampFromNs(CaptureTimeNs(*s->second));
    b.o.set_stamp_ns(k.stamp);
    *b.o.mutable_t_asset_camera() = ToProto(T_asset_camera);
    b.o.set_distance_m(d);
    b.o.set_in_camera_view(in_view);
    best[k.session_id] = std::move(b);
  }
  std::vector<const Best*> chosen;
  for (const auto& [id, b] : best) chosen.push_back(&b);
  std::sort(chosen.begin(), chosen.end(), [](const Best* a, const Best* b) {
    return a->distance != b->distance ? a->distance < b->distance : a->o.session_id() < b->o.session_id();
  });
  if (r.max_sessions() > 0 && chosen.size() > static_cast<size_t>(r.max_sessions())) {
    chosen.resize(static_cast<size_t>(r.max_sessions()));
  }
  // Capture-time order = the order of `sessions`.
  std::map<std::int64_t, size_t> rank;
  for (size_t i = 0; i < sessions.size(); ++i) rank[sessions[i].id] = i;
  std::sort(chosen.begin(), chosen.end(),
            [&rank](const Best* a, const Best* b) { return rank[a->o.session_id()] < rank[b->o.session_id()]; });
  v1::FindObservationsResponse out;
  for (const Best* b : chosen) {
    v1::Observation& o = *out.add_observations() = b->o;
    o.set_support(ObservationSupport(archive, *by_id[o.session_id()], o.stamp_ns()));
  }
  return out;
}

}  // namespace vlma::server
