// AlignmentService: changes between aligned sessions and per-place timelines
// (server/change_flow.h computes and stores them after alignments).

#include <cmath>

#include "align/changes/change_map_ply.h"
#include "server/change_flow.h"
#include "server/convert.h"
#include "server/service.h"
#include "server/service_internal.h"

namespace vlma::server {
namespace {

v1::Vec3 ToVec3(const Eigen::Vector3d& p) {
  v1::Vec3 v;
  v.set_x(p.x());
  v.set_y(p.y());
  v.set_z(p.z());
  return v;
}

Eigen::Vector3d FromVec3(const v1::Vec3& v) { return {v.x(), v.y(), v.z()}; }

v1::ChangeKind ToProto(changes::ChangeKind k) {
  switch (k) {
    case changes::ChangeKind::kLoss:
      return v1::CHANGE_KIND_LOSS;
    case changes::ChangeKind::kGain:
      return v1::CHANGE_KIND_GAIN;
    case changes::ChangeKind::kMoved:
      return v1::CHANGE_KIND_MOVED;
  }
  return v1::CHANGE_KIND_UNSPECIFIED;
}

v1::Change ToProto(const ChangeRecord& r) {
  const changes::Change& c = r.change;
  v1::Change out;
  out.set_change_id(r.id);
  out.set_session_id(r.session_id);
  out.set_reference_session_id(r.reference_session_id);
  out.set_kind(ToProto(c.kind));
  *out.mutable_center() = ToVec3(c.center);
  *out.mutable_from_center() = ToVec3(c.from_center);
  *out.mutable_bbox()->mutable_min() = ToVec3(c.box.min());
  *out.mutable_bbox()->mutable_max() = ToVec3(c.box.max());
  out.set_area_m2(c.area_m2);
  out.set_volume_m3(c.volume_m3);
  if (c.kind == changes::ChangeKind::kLoss) out.set_max_depth_m(c.max_magnitude_m);
  if (c.kind == changes::ChangeKind::kGain) out.set_max_height_m(c.max_magnitude_m);
  out.set_magnitude_m(c.magnitude_m);
  out.set_mean_distance_m(c.mean_distance_m);
  out.set_lod_m(c.mean_lod_m);
  out.set_confidence(c.confidence);
  out.set_cores(c.cores);
  out.set_open_cores(c.open_cores);
  out.set_reference_time_ns(c.reference_time);
  out.set_target_time_ns(c.target_time);
  out.set_before_thumbnail(std::string(r.thumbnails.before_jpeg.begin(), r.thumbnails.before_jpeg.end()));
  out.set_after_thumbnail(std::string(r.thumbnails.after_jpeg.begin(), r.thumbnails.after_jpeg.end()));
  *out.mutable_create_time() = TimestampFromNs(r.created_at);
  return out;
}

/// A session id of the request that must belong to `asset_id` (another asset's session is
/// answered like an unknown one, NOT_FOUND, whatever the caller's scope).
Status RequireSessionOfAsset(Archive& archive, std::int64_t id, std::int64_t asset_id, const std::string& field) {
  if (id < 0) return InvalidArgument(field + " must be >= 0 (0: any), got " + std::to_string(id));
  if (id == 0) return Status::Ok();
  Result<SessionRecord> s = archive.GetSession(id);
  if (!s.ok()) return s.status();
  if (s->asset_id != asset_id) return NotFound("session " + std::to_string(id) + " not found");
  return Status::Ok();
}

Status CheckBox(const v1::Box3& b, const std::string& field) {
  const Eigen::Vector3d lo = FromVec3(b.min()), hi = FromVec3(b.max());
  if (!lo.allFinite() || !hi.allFinite()) return InvalidArgument(field + " must be finite");
  if ((lo.array() > hi.array()).any()) return InvalidArgument(field + " has min > max on some axis (an inverted box)");
  return Status::Ok();
}

}  // namespace

grpc::Status AlignmentServiceImpl::ListChanges(grpc::ServerContext* ctx, const v1::ListChangesRequest* r,
                                               v1::ListChangesResponse* out) {
  VLMA_AUTHORIZE(ctx, r);
  if (r->asset().empty()) return ToGrpcStatus(InvalidArgument("asset is required"));
  VLMA_GRPC_ASSIGN_OR_RETURN(const AssetRecord asset, archive_->FindAsset(r->asset()));
  VLMA_GRPC_RETURN_IF_ERROR(RequireSessionOfAsset(*archive_, r->session_id(), asset.id, "session_id"));
  VLMA_GRPC_RETURN_IF_ERROR(
      RequireSessionOfAsset(*archive_, r->reference_session_id(), asset.id, "reference_session_id"));
  ChangeFilter f;
  f.asset_id = asset.id;
  f.session_id = r->session_id();
  f.reference_session_id = r->reference_session_id();
  if (r->has_region()) {
    VLMA_GRPC_RETURN_IF_ERROR(CheckBox(r->region(), "region"));
    f.region = Eigen::AlignedBox3d(FromVec3(r->region().min()), FromVec3(r->region().max()));
  }
  if (!(r->min_area_m2() >= 0) || !std::isfinite(r->min_area_m2())) {
    return ToGrpcStatus(InvalidArgument("min_area_m2 must be a finite value >= 0"));
  }
  if (!(r->min_magnitude_m() >= 0) || !std::isfinite(r->min_magnitude_m())) {
    return ToGrpcStatus(InvalidArgument("min_magnitude_m must be a finite value >= 0"));
  }
  f.min_area_m2 = r->min_area_m2();
  f.min_magnitude_m = r->min_magnitude_m();
  switch (r->kind()) {
    case v1::CHANGE_KIND_UNSPECIFIED:
      break;
    case v1::CHANGE_KIND_LOSS:
      f.kind = changes::ChangeKind::kLoss;
      break;
    case v1::CHANGE_KIND_GAIN:
      f.kind = changes::ChangeKind::kGain;
      break;
    case v1::CHANGE_KIND_MOVED:
      f.kind = changes::ChangeKind::kMoved;
      break;
    default:
      return ToGrpcStatus(InvalidArgument("kind " + std::to_string(r->kind()) + " is unknown"));
  }
  VLMA_GRPC_ASSIGN_OR_RETURN(f.after_id, TokenNumber(r->page_token(), 'c'));
  const size_t limit = PageSize(r->page_size(), options_);
  f.limit = static_cast<std::int64_t>(limit) + 1;  // one more tells whether a next page exists
  VLMA_GRPC_ASSIGN_OR_RETURN(const std::vector<ChangeRecord> found, archive_->ListChanges(f));
  for (size_t i = 0; i < found.size() && i < limit; ++i) *out->add_changes() = ToProto(found[i]);
  if (found.size() > limit) out->set_next_page_token("c" + std::to_string(found[limit - 1].id));
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::GetChange(grpc::ServerContext* ctx, const v1::GetChangeRequest* r, v1::Change* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_RETURN_IF_ERROR(RequireId(r->change_id(), "change_id"));
  VLMA_GRPC_ASSIGN_OR_RETURN(const ChangeRecord c, archive_->GetChange(r->change_id()));
  *out = ToProto(c);
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::ExportChangeMap(grpc::ServerContext* ctx, const v1::ExportChangeMapRequest* r,
                                                   grpc::ServerWriter<v1::ChangeMapChunk>* writer) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_RETURN_IF_ERROR(RequireId(r->session_id(), "session_id"));
  VLMA_GRPC_RETURN_IF_ERROR(authorizer_->CheckSession(ctx, principal, r->reference_session_id()));
  VLMA_GRPC_ASSIGN_OR_RETURN(const SessionRecord session, archive_->GetSession(r->session_id()));
  VLMA_GRPC_RETURN_IF_ERROR(
      RequireSessionOfAsset(*archive_, r->reference_session_id(), session.asset_id, "reference_session_id"));
  ChangeReportRecord report;
  if (r->reference_session_id() > 0) {
    Result<ChangeReportRecord> found = archive_->FindChangeReport(session.id, r->reference_session_id());
    if (!found.ok() && found.status().code() == StatusCode::kNotFound) {
      return ToGrpcStatus(FailedPrecondition(found.status().message()));
    }
    VLMA_GRPC_RETURN_IF_ERROR(found.status());
    report = *found;
  } else {
    VLMA_GRPC_ASSIGN_OR_RETURN(const std::vector<ChangeReportRecord> reports,
                               archive_->ListChangeReports(session.asset_id, session.id));
    if (reports.empty()) {
      return ToGrpcStatus(FailedPrecondition("session " + std::to_string(session.id) +
                                             " has no change report (it is compared after an alignment on servers "
                                             "with change detection on)"));
    }
    report = reports.back();  // by id: the latest
  }
  VLMA_GRPC_ASSIGN_OR_RETURN(const std::shared_ptr<void> slot, TakeStreamSlot("ExportChangeMap"));
  VLMA_GRPC_ASSIGN_OR_RETURN(const std::vector<changes::CorePoint> cores, archive_->LoadChangeMap(report.id));
  const std::string bytes = changes::ChangeMapPlyBytes(cores);
  const size_t step = options_.max_map_chunk_bytes;
  for (size_t offset = 0; offset < bytes.size(); offset += step) {
    if (ctx->IsCancelled()) return {grpc::StatusCode::CANCELLED, "ExportChangeMap cancelled by the client"};
    v1::ChangeMapChunk c;
    c.set_offset(static_cast<std::int64_t>(offset));
    c.set_data(bytes.substr(offset, step));
    c.set_total_bytes(static_cast<std::int64_t>(bytes.size()));
    if (offset == 0) {
      c.set_point_count(cores.size());
      c.set_reference_session_id(report.reference_session_id);
    }
    if (!writer->Write(c)) return grpc::Status::OK;
  }
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::GetTimeline(grpc::ServerContext* ctx, const v1::GetTimelineRequest* r,
                                               v1::Timeline* out) {
  VLMA_AUTHORIZE(ctx, r);
  if (r->asset().empty()) return ToGrpcStatus(InvalidArgument("asset is required"));
  const Eigen::Vector3d point(r->x(), r->y(), r->z());
  if (!point.allFinite()) return ToGrpcStatus(InvalidArgument("x, y, z must be finite"));
  if (!(r->radius_m() > 0 && r->radius_m() <= 5)) {
    return ToGrpcStatus(InvalidArgument("radius_m must be in (0, 5] m, got " + std::to_string(r->radius_m())));
  }
  VLMA_GRPC_ASSIGN_OR_RETURN(const AssetRecord asset, archive_->FindAsset(r->asset()));
  changes::TimelineOptions o = options_.timeline;
  o.radius_m = r->radius_m();
  o.core_spacing_m = std::min(o.core_spacing_m, o.radius_m);
  std::atomic<bool> cancelled{false};
  o.cancel = &cancelled;
  std::vector<SessionRecord> sessions;
  VLMA_GRPC_ASSIGN_OR_RETURN(const changes::Timeline t, TimelineInArchive(*archive_, asset.id, point, o, &sessions));
  out->set_asset(asset.name);
  *out->mutable_point() = ToVec3(point);
  out->set_radius_m(o.radius_m);
  *out->mutable_normal() = ToVec3(t.normal);
  out->set_cores(t.cores);
  for (const changes::TimelineEntry& e : t.entries) {
    const SessionRecord& s = sessions[e.session];
    v1::TimelineEntry* x = out->add_entries();
    x->set_session_id(s.id);
    x->set_session_name(s.name);
    *x->mutable_capture_time() = TimestampFromNs(e.capture_time);
    x->set_observed(e.observed);
    x->set_reference(e.reference);
    x->set_distance_m(e.distance_m);
    x->set_lod_m(e.lod_m);
    x->set_significant(e.significant);
    x->set_cores(e.cores);
    x->set_note(e.note);
  }
  out->set_trend_fitted(t.trend.fitted);
  out->set_rate_mm_per_year(1000 * t.trend.rate_m_per_year);
  out->set_rate_sigma_mm_per_year(1000 * t.trend.rate_sigma_m_per_year);
  out->set_trend_significant(t.trend.significant);
  return grpc::Status::OK;
}

}  // namespace vlma::server
