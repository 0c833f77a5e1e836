// vlma audit and vlma token: the admin RPCs ListAuditEvents, CreateToken, ListTokens and
// RevokeToken (client/remote.h).
#include <iostream>

#include "client/remote.h"
#include "client/remote_channel.h"

namespace vlma::cli {
namespace {

std::string ShortMethod(const std::string& method) {
  const std::size_t slash = method.rfind('/');
  return slash == std::string::npos ? method : method.substr(slash + 1);
}

std::string RoleName(v1::TokenRole role) { return ShortEnumName(v1::TokenRole_Name(role), "TOKEN_ROLE_"); }

std::string JoinNames(const google::protobuf::RepeatedPtrField<std::string>& items, const std::string& empty) {
  std::string out;
  for (const std::string& s : items) out += (out.empty() ? "" : ",") + s;
  return out.empty() ? empty : out;
}

int AuditCommand(Remote& r, const AuditArgs& a) {
  v1::ListAuditEventsRequest req;
  req.set_asset(a.asset);
  req.set_page_size(std::min(a.limit, 1000));
  v1::ListAuditEventsResponse all;
  while (all.events_size() < a.limit) {
    v1::ListAuditEventsResponse page;
    if (grpc::Status s = r.Call(&Stub::ListAuditEvents, req, &page); !s.ok()) return r.Report("ListAuditEvents", s);
    for (v1::AuditEvent& e : *page.mutable_events()) {
      if (all.events_size() < a.limit) *all.add_events() = std::move(e);
    }
    if (page.next_page_token().empty() || page.next_page_token() == req.page_token()) break;
    req.set_page_token(page.next_page_token());
  }
  if (r.opts().json) return PrintJson(all);
  Table t({{"ID", true}, {"TIME"}, {"TOKEN"}, {"METHOD"}, {"TARGET"}, {"STATUS"}, {"PEER"}, {"MESSAGE"}});
  for (const v1::AuditEvent& e : all.events()) {
    t.AddRow({std::to_string(e.event_id()), Ts(e.time()), e.token().empty() ? "-" : e.token(), ShortMethod(e.method()),
              e.target(), e.status(), e.peer(), e.message()});
  }
  return PrintTable(t, a.asset.empty() ? "no audited calls" : "no audited calls about asset " + a.asset);
}

int TokenList(Remote& r) {
  v1::ListTokensResponse resp;
  if (grpc::Status s = r.Call(&Stub::ListTokens, v1::ListTokensRequest(), &resp); !s.ok()) {
    return r.Report("ListTokens", s);
  }
  if (r.opts().json) return PrintJson(resp);
  Table t({{"NAME"}, {"ROLE"}, {"STATE"}, {"CREATED"}, {"EXPIRES"}, {"LAST USED"}, {"ASSETS"}});
  for (const v1::Token& k : resp.tokens()) {
    t.AddRow({k.name(), RoleName(k.role()), k.has_revoke_time() ? "revoked " + Ts(k.revoke_time()) : "active",
              Ts(k.create_time()), k.has_expire_time() ? Ts(k.expire_time()) : "never",
              k.has_last_use_time() ? Ts(k.last_use_time()) : "-", JoinNames(k.assets(), "(all)")});
  }
  return PrintTable(t, "no tokens");
}

int TokenCreate(Remote& r, const TokenArgs& a) {
  v1::CreateTokenRequest req;
  req.set_name(a.name);
  v1::TokenRole role = v1::TOKEN_ROLE_UNSPECIFIED;
  v1::TokenRole_Parse("TOKEN_ROLE_" + std::string(a.role == "admin" ? "ADMIN" : a.role == "uploader" ? "UPLOADER" : "READER"),
                      &role);
  req.set_role(role);
  for (const std::string& asset : a.assets) req.add_assets(asset);
  req.set_ttl_seconds(a.ttl_seconds);
  v1::CreateTokenResponse resp;
  if (grpc::Status s = r.Call(&Stub::CreateToken, req, &resp); !s.ok()) return r.Report("CreateToken", s);
  if (r.opts().json) return PrintJson(resp);
  const v1::Token& k = resp.token();
  std::cout << "token " << Printable(k.name()) << ": role " << RoleName(k.role()) << ", assets "
            << Printable(JoinNames(k.assets(), "(all)")) << ", expires "
            << (k.has_expire_time() ? Ts(k.expire_time()) : "never")
            << "\nthe secret below is shown once; send it as 'authorization: Bearer <secret>' (vlma: "
               "--token-file FILE or $VLMA_TOKEN)\n"
            << resp.secret() << "\n";
  return kExitOk;
}

int TokenRevoke(Remote& r, const TokenArgs& a) {
  v1::RevokeTokenRequest req;
  req.set_name(a.name);
  v1::Token k;
  if (grpc::Status s = r.Call(&Stub::RevokeToken, req, &k); !s.ok()) return r.Report("RevokeToken", s);
  if (r.opts().json) return PrintJson(k);
  std::cout << "revoked token " << Printable(k.name()) << "\n";
  return kExitOk;
}

}  // namespace

int RunAudit(const RemoteOptions& opts, const AuditArgs& a) {
  Remote r(opts);
  return AuditCommand(r, a);
}

int RunToken(const RemoteOptions& opts, const TokenArgs& a) {
  Remote r(opts);
  if (a.action == "create") return TokenCreate(r, a);
  if (a.action == "revoke") return TokenRevoke(r, a);
  return TokenList(r);
}

}  // namespace vlma::cli
