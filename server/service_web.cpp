// AlignmentService: what viewers such as the web page need: the asset map
// (server/map_tiles.h), keyframe thumbnails and the server's feature list.
#include <google/api/annotations.pb.h>
#include <google/protobuf/descriptor.h>

#include <algorithm>

#include "server/service.h"
#include "server/service_internal.h"
#include "server/status_map.h"

namespace vlma::server {

grpc::Status AlignmentServiceImpl::GetAssetMap(grpc::ServerContext* ctx, const v1::GetAssetMapRequest* r,
                                               v1::AssetMap* out) {
  VLMA_AUTHORIZE(ctx, r);
  Result<v1::AssetMap> map = map_->Map(r->asset(), [ctx] { return ctx->IsCancelled(); });
  if (!map.ok()) return ToGrpcStatus(map.status());
  *out = std::move(map).value();
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::GetMapTile(grpc::ServerContext* ctx, const v1::GetMapTileRequest* r, v1::MapTile* out) {
  VLMA_AUTHORIZE(ctx, r);
  Result<v1::MapTile> tile = map_->Tile(*r, [ctx] { return ctx->IsCancelled(); });
  if (!tile.ok()) return ToGrpcStatus(tile.status());
  *out = std::move(tile).value();
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::GetThumbnail(grpc::ServerContext* ctx, const v1::GetThumbnailRequest* r,
                                                v1::Thumbnail* out) {
  VLMA_AUTHORIZE(ctx, r);
  if (r->session_id() <= 0) {
    return {grpc::StatusCode::INVALID_ARGUMENT, "session_id is required (> 0), got " + std::to_string(r->session_id())};
  }
  Result<SessionRecord> session = archive_->GetSession(r->session_id());
  if (!session.ok()) return ToGrpcStatus(session.status());
  // Within the session's span, so that the distance to a keyframe cannot overflow.
  const TimeNs stamp = std::clamp<TimeNs>(r->stamp_ns(), session->begin_time, session->end_time);
  Result<KeyframeThumbnail> thumbnail = archive_->LoadThumbnailNear(session->id, stamp);
  if (!thumbnail.ok()) return ToGrpcStatus(thumbnail.status());
  out->set_session_id(session->id);
  out->set_stamp_ns(thumbnail->stamp);
  out->set_content_type("image/jpeg");
  out->set_data(std::string(thumbnail->jpeg.begin(), thumbnail->jpeg.end()));
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::GetServerInfo(grpc::ServerContext* ctx, const v1::GetServerInfoRequest* r,
                                                 v1::ServerInfo* out) {
  VLMA_AUTHORIZE(ctx, r);
  out->set_version(VLMA_VERSION);
  v1::Caller* caller = out->mutable_caller();
  caller->set_authenticated(!principal.token_name.empty());
  caller->set_token_name(principal.token_name);
  caller->set_role(ToProtoRole(principal.role));
  if (!principal.all_assets) {
    for (const std::string& a : principal.assets) caller->add_assets(a);
  }
  const google::protobuf::ServiceDescriptor* service =
      google::protobuf::DescriptorPool::generated_pool()->FindServiceByName(v1::AlignmentService::service_full_name());
  if (service == nullptr) return {grpc::StatusCode::INTERNAL, "the AlignmentService descriptor is not linked in"};
  for (int i = 0; i < service->method_count(); ++i) {
    const google::protobuf::MethodDescriptor* m = service->method(i);
    out->add_rpcs(m->name());
    if (!m->options().HasExtension(google::api::http)) continue;
    const google::api::HttpRule& rule = m->options().GetExtension(google::api::http);
    std::vector<const google::api::HttpRule*> rules = {&rule};
    for (const google::api::HttpRule& extra : rule.additional_bindings()) rules.push_back(&extra);
    for (const google::api::HttpRule* binding : rules) {
      v1::ApiRoute* route = out->add_routes();
      route->set_rpc(service->full_name() + "/" + m->name());
      switch (binding->pattern_case()) {
        case google::api::HttpRule::kGet: route->set_http_method("GET"), route->set_path(binding->get()); break;
        case google::api::HttpRule::kPost: route->set_http_method("POST"), route->set_path(binding->post()); break;
        case google::api::HttpRule::kPut: route->set_http_method("PUT"), route->set_path(binding->put()); break;
        case google::api::HttpRule::kDelete: route->set_http_method("DELETE"), route->set_path(binding->delete_()); break;
        case google::api::HttpRule::kPatch: route->set_http_method("PATCH"), route->set_path(binding->patch()); break;
        case google::api::HttpRule::kCustom:
          route->set_http_method(binding->custom().kind());
          route->set_path(binding->custom().path());
          break;
        case google::api::HttpRule::PATTERN_NOT_SET: out->mutable_routes()->RemoveLast(); break;
      }
    }
  }
  return grpc::Status::OK;
}

}  // namespace vlma::server
