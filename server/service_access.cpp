// AlignmentService: API tokens and the audit log (admin tokens of every asset; the policy
// entries are in server/auth.cpp).

#include <algorithm>
#include <charconv>

#include "server/convert.h"
#include "server/service.h"
#include "server/service_internal.h"

namespace vlma::server {
namespace {

v1::TokenRole ToProto(TokenRole r) {
  switch (r) {
    case TokenRole::kReader: return v1::TOKEN_ROLE_READER;
    case TokenRole::kUploader: return v1::TOKEN_ROLE_UPLOADER;
    case TokenRole::kAdmin: return v1::TOKEN_ROLE_ADMIN;
  }
  return v1::TOKEN_ROLE_UNSPECIFIED;
}

Result<TokenRole> FromProto(v1::TokenRole r) {
  switch (r) {
    case v1::TOKEN_ROLE_READER: return TokenRole::kReader;
    case v1::TOKEN_ROLE_UPLOADER: return TokenRole::kUploader;
    case v1::TOKEN_ROLE_ADMIN: return TokenRole::kAdmin;
    default: return InvalidArgument("role is required (TOKEN_ROLE_READER, _UPLOADER or _ADMIN)");
  }
}

v1::Token ToProto(const TokenRecord& t) {
  v1::Token out;
  out.set_name(t.name);
  out.set_role(ToProto(t.role));
  for (const std::string& a : t.assets) out.add_assets(a);
  *out.mutable_create_time() = TimestampFromNs(t.created_at);
  if (t.expires_at != 0) *out.mutable_expire_time() = TimestampFromNs(t.expires_at);
  if (t.last_used_at != 0) *out.mutable_last_use_time() = TimestampFromNs(t.last_used_at);
  if (t.revoked_at != 0) *out.mutable_revoke_time() = TimestampFromNs(t.revoked_at);
  return out;
}

v1::AuditEvent ToProto(const AuditRecord& e) {
  v1::AuditEvent out;
  out.set_event_id(e.id);
  *out.mutable_time() = TimestampFromNs(e.time);
  out.set_token(e.token);
  out.set_method(e.method);
  out.set_target(e.target);
  out.set_asset(e.asset);
  out.set_status(GrpcCodeName(static_cast<grpc::StatusCode>(e.code)));
  out.set_message(e.message);
  out.set_peer(e.peer);
  return out;
}

}  // namespace

grpc::Status AlignmentServiceImpl::CreateToken(grpc::ServerContext* ctx, const v1::CreateTokenRequest* r,
                                               v1::CreateTokenResponse* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_ASSIGN_OR_RETURN(const TokenRole role, FromProto(r->role()));
  const std::vector<std::string> assets(r->assets().begin(), r->assets().end());
  VLMA_GRPC_ASSIGN_OR_RETURN(const CreatedToken t, CreateApiToken(*access_archive_, r->name(), role, assets,
                                                                  std::chrono::seconds(r->ttl_seconds())));
  *out->mutable_token() = ToProto(t.record);
  out->set_secret(t.secret);
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::ListTokens(grpc::ServerContext* ctx, const v1::ListTokensRequest* r,
                                              v1::ListTokensResponse* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_ASSIGN_OR_RETURN(const std::vector<TokenRecord> tokens, access_archive_->ListTokens());
  for (const TokenRecord& t : tokens) *out->add_tokens() = ToProto(t);
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::RevokeToken(grpc::ServerContext* ctx, const v1::RevokeTokenRequest* r,
                                               v1::Token* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_ASSIGN_OR_RETURN(const TokenRecord t, access_archive_->RevokeToken(r->name()));
  *out = ToProto(t);
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::ListAuditEvents(grpc::ServerContext* ctx, const v1::ListAuditEventsRequest* r,
                                                   v1::ListAuditEventsResponse* out) {
  VLMA_AUTHORIZE(ctx, r);
  AuditFilter f;
  f.asset = r->asset();
  f.limit = static_cast<size_t>(r->page_size() <= 0 ? options_.default_page_size
                                                    : std::min(r->page_size(), options_.max_page_size));
  if (!r->page_token().empty()) {
    const std::string& t = r->page_token();
    const auto [end, ec] = std::from_chars(t.data() + 1, t.data() + t.size(), f.before_id);
    if (t[0] != 'e' || ec != std::errc() || end != t.data() + t.size() || f.before_id <= 0) {
      return {grpc::StatusCode::INVALID_ARGUMENT, "page_token '" + t + "' is invalid"};
    }
  }
  f.limit += 1;  // one more tells whether there is a next page
  VLMA_GRPC_ASSIGN_OR_RETURN(std::vector<AuditRecord> events, access_archive_->ListAudit(f));
  const bool more = events.size() == f.limit;
  if (more) events.pop_back();
  for (const AuditRecord& e : events) *out->add_events() = ToProto(e);
  if (more && !events.empty()) {
    std::string token(1, 'e');  // (appended: GCC 12 warns falsely on "e" + temporary)
    token += std::to_string(events.back().id);
    out->set_next_page_token(token);
  }
  return grpc::Status::OK;
}

}  // namespace vlma::server
