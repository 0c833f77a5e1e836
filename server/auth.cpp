#include "server/auth.h"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>
#include <openssl/evp.h>
#include <openssl/rand.h>

#include <algorithm>
#include <charconv>

#include "server/convert.h"

namespace vlma::server {

namespace pb = google::protobuf;

namespace {

constexpr const char* kService = "/vlma.v1.AlignmentService/";
constexpr const char* kBearer = "Bearer ";
constexpr size_t kSecretBytes = 32;

std::string M(const char* name) { return std::string(kService) + name; }

std::vector<RpcPolicy> MakePolicies() {
  using R = TokenRole;
  using T = AuthTarget;
  // method, least role, what the request is about, its field, mutating (audited)
  static const std::vector<std::string> names = {
      M("CreateAsset"),  M("ListAssets"),   M("GetAsset"),         M("BeginUpload"),     M("UploadChunk"),
      M("GetUpload"),    M("CommitUpload"), M("UploadSession"),    M("GetSession"),      M("ListSessions"),
      M("DeleteSession"), M("AlignSession"), M("GetJob"),          M("ListJobs"),        M("CancelJob"),
      M("WatchJob"),     M("GetAlignment"), M("ExportTrajectory"), M("ExportMap"),       M("GetAssetHistory"),
      M("FindObservations"), M("GetAssetMap"), M("GetMapTile"),   M("GetThumbnail"),    M("GetServerInfo"),
      M("CreateToken"), M("ListTokens"),    M("RevokeToken"),     M("ListAuditEvents"), M("ListChanges"),
      M("GetChange"),   M("ExportChangeMap"), M("GetTimeline")};
  size_t i = 0;
  const auto p = [&](R role, T target, const char* field, bool mutating) {
    return RpcPolicy{names[i++].c_str(), role, target, field, mutating};
  };
  return {
      p(R::kUploader, T::kAssetName, "name", true),         // CreateAsset (scope must hold the name)
      p(R::kReader, T::kNone, "", false),                   // ListAssets (filtered)
      p(R::kReader, T::kAssetName, "name", false),          // GetAsset
      p(R::kUploader, T::kAssetName, "asset", true),        // BeginUpload
      p(R::kUploader, T::kUploadId, "upload_id", true),     // UploadChunk
      p(R::kReader, T::kUploadId, "upload_id", false),      // GetUpload
      p(R::kUploader, T::kUploadId, "upload_id", true),     // CommitUpload
      p(R::kUploader, T::kInHandler, "", true),             // UploadSession (first message)
      p(R::kReader, T::kSessionId, "session_id", false),    // GetSession
      p(R::kReader, T::kAssetName, "asset", false),         // ListSessions
      p(R::kAdmin, T::kSessionId, "session_id", true),      // DeleteSession
      p(R::kUploader, T::kSessionId, "session_id", true),   // AlignSession (+ references in handler)
      p(R::kReader, T::kJobId, "job_id", false),            // GetJob
      p(R::kReader, T::kSessionId, "session_id", false),    // ListJobs (0: every session, filtered)
      p(R::kUploader, T::kJobId, "job_id", true),           // CancelJob
      p(R::kReader, T::kJobId, "job_id", false),            // WatchJob
      p(R::kReader, T::kSessionId, "session_id", false),    // GetAlignment
      p(R::kReader, T::kSessionId, "session_id", false),    // ExportTrajectory (+ frame in handler)
      p(R::kReader, T::kSessionId, "session_id", false),    // ExportMap (+ frame in handler)
      p(R::kReader, T::kAssetName, "asset", false),         // GetAssetHistory
      p(R::kReader, T::kAssetName, "asset", false),         // FindObservations
      p(R::kReader, T::kAssetName, "asset", false),         // GetAssetMap
      p(R::kReader, T::kAssetName, "asset", false),         // GetMapTile
      p(R::kReader, T::kSessionId, "session_id", false),    // GetThumbnail
      p(R::kReader, T::kNone, "", false),                   // GetServerInfo
      p(R::kAdmin, T::kGlobalAdmin, "", true),              // CreateToken
      p(R::kAdmin, T::kGlobalAdmin, "", false),             // ListTokens
      p(R::kAdmin, T::kGlobalAdmin, "", true),              // RevokeToken
      p(R::kAdmin, T::kGlobalAdmin, "", false),             // ListAuditEvents
      p(R::kReader, T::kAssetName, "asset", false),         // ListChanges (+ session ids in handler)
      p(R::kReader, T::kChangeId, "change_id", false),      // GetChange
      p(R::kReader, T::kSessionId, "session_id", false),    // ExportChangeMap (+ reference in handler)
      p(R::kReader, T::kAssetName, "asset", false),         // GetTimeline
  };
}

std::string Lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

std::string Base64Url(const unsigned char* data, size_t n) {
  static const char* kAlphabet = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_";
  std::string out;
  std::uint32_t acc = 0;
  int bits = 0;
  for (size_t i = 0; i < n; ++i) {
    acc = (acc << 8) | data[i];
    bits += 8;
    while (bits >= 6) {
      bits -= 6;
      out += kAlphabet[(acc >> bits) & 63];
    }
  }
  if (bits > 0) out += kAlphabet[(acc << (6 - bits)) & 63];
  return out;
}

std::int64_t NowUnixNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::system_clock::now().time_since_epoch())
      .count();
}

std::string_view Ref(const grpc::string_ref& r) { return {r.data(), r.size()}; }

/// The request's metadata value of `key` (lower case), or nullopt.
std::optional<std::string> Metadata(const grpc::ServerContext& ctx, const char* key) {
  const auto& md = ctx.client_metadata();
  const auto it = md.find(key);
  if (it == md.end()) return std::nullopt;
  return std::string(Ref(it->second));
}

/// The client's address: the peer, or for calls of the REST gateway (in-process, where a
/// client cannot set the metadata itself) the HTTP peer it forwarded.
std::string PeerOf(const grpc::ServerContext& ctx) {
  std::string peer = ctx.peer();
  if (peer.rfind("ipv4:", 0) != 0 && peer.rfind("ipv6:", 0) != 0 && peer.rfind("unix:", 0) != 0) {
    if (auto fwd = Metadata(ctx, "x-forwarded-for")) return "http:" + *fwd;
  }
  return peer;
}

const pb::FieldDescriptor* Field(const pb::Message& m, const char* name) {
  return m.GetDescriptor()->FindFieldByName(name);
}

std::int64_t IntField(const pb::Message& m, const char* name) {
  const pb::FieldDescriptor* f = Field(m, name);
  if (f == nullptr || f->cpp_type() != pb::FieldDescriptor::CPPTYPE_INT64 || f->is_repeated()) return 0;
  return m.GetReflection()->GetInt64(m, f);
}

std::string StringField(const pb::Message& m, const char* name) {
  const pb::FieldDescriptor* f = Field(m, name);
  if (f == nullptr || f->cpp_type() != pb::FieldDescriptor::CPPTYPE_STRING || f->is_repeated()) return {};
  return m.GetReflection()->GetString(m, f);
}

}  // namespace

// ---------------------------------------------------------------- policy table

const std::vector<RpcPolicy>& RpcPolicies() {
  static const std::vector<RpcPolicy> table = MakePolicies();
  return table;
}

const RpcPolicy* FindPolicy(std::string_view method) {
  for (const RpcPolicy& p : RpcPolicies()) {
    if (method == p.method) return &p;
  }
  return nullptr;
}

// ---------------------------------------------------------------- tokens

std::string NewTokenSecret() {
  unsigned char bytes[kSecretBytes];
  if (RAND_bytes(bytes, sizeof bytes) != 1) std::abort();  // no entropy: never hand out a weak token
  return "vlma_" + Base64Url(bytes, sizeof bytes);
}

std::vector<std::uint8_t> TokenHash(std::string_view secret) {
  std::vector<std::uint8_t> out(EVP_MAX_MD_SIZE);
  unsigned n = 0;
  EVP_Digest(secret.data(), secret.size(), out.data(), &n, EVP_sha256(), nullptr);
  out.resize(n);
  return out;
}

Result<std::chrono::seconds> ParseTokenLifetime(std::string_view text) {
  if (text == "never" || text == "0") return std::chrono::seconds(0);
  const auto bad = [&] {
    return InvalidArgument("lifetime '" + std::string(text) +
                           "' is not a positive number with a unit d, h, m or s (e.g. 90d), or 'never'");
  };
  if (text.size() < 2) return bad();
  std::int64_t n = 0;
  const char* end = text.data() + text.size() - 1;
  auto [p, ec] = std::from_chars(text.data(), end, n);
  if (ec != std::errc() || p != end || n <= 0 || n > 100000) return bad();
  switch (text.back()) {
    case 'd': return std::chrono::seconds(n * 86400);
    case 'h': return std::chrono::seconds(n * 3600);
    case 'm': return std::chrono::seconds(n * 60);
    case 's': return std::chrono::seconds(n);
    default: return bad();
  }
}

Result<CreatedToken> CreateApiToken(Archive& archive, const std::string& name, TokenRole role,
                                    const std::vector<std::string>& assets, std::chrono::seconds lifetime) {
  if (lifetime.count() < 0) return InvalidArgument("the token lifetime must be >= 0 (0 = never expires)");
  if (lifetime.count() > 100LL * 365 * 86400) return InvalidArgument("the token lifetime is longer than 100 years");
  for (const std::string& a : assets) VLMA_RETURN_IF_ERROR(ValidateAssetName(a, "assets"));
  CreatedToken out;
  out.secret = NewTokenSecret();
  NewToken t;
  t.name = name;
  t.role = role;
  t.assets = assets;
  t.expires_at = lifetime.count() == 0 ? 0 : NowUnixNs() + std::chrono::nanoseconds(lifetime).count();
  t.hash = TokenHash(out.secret);
  VLMA_ASSIGN_OR_RETURN(const std::int64_t id, archive.CreateToken(t));
  VLMA_ASSIGN_OR_RETURN(const std::vector<TokenRecord> all, archive.ListTokens());
  const auto it = std::find_if(all.begin(), all.end(), [id](const TokenRecord& r) { return r.id == id; });
  if (it == all.end()) return Internal("the new token " + name + " is not listed");
  out.record = *it;
  return out;
}

// ---------------------------------------------------------------- authorizer

Authorizer::Authorizer(Archive* tokens, Archive* archive, AuthOptions options)
    : tokens_(tokens), archive_(archive), options_(options) {}

void Authorizer::Remember(const grpc::ServerContextBase* ctx, Call call) {
  std::lock_guard lock(mu_);
  calls_[ctx] = std::move(call);
}

void Authorizer::UpdateTarget(const grpc::ServerContextBase* ctx, const std::string& target, const std::string& asset) {
  std::lock_guard lock(mu_);
  auto it = calls_.find(ctx);
  if (it == calls_.end()) return;
  it->second.target = target;
  it->second.asset = asset;
}

Result<Principal> Authorizer::Authenticate(const std::optional<std::string>& header, Call* call) {
  if (!options_.required) {
    Principal p;
    p.role = TokenRole::kAdmin;
    call->token = "(no auth)";
    return p;
  }
  if (!header) return Unauthenticated("this call needs an API token: send 'authorization: Bearer <token>'");
  if (Lower(header->substr(0, 7)) != Lower(kBearer) || header->size() <= 7) {
    return Unauthenticated("the authorization header must be 'Bearer <token>'");
  }
  const std::string secret = header->substr(7);
  Result<TokenRecord> found = tokens_->FindTokenByHash(TokenHash(secret));
  if (!found.ok()) {
    if (found.status().code() == StatusCode::kNotFound) return Unauthenticated("the API token is not valid");
    return found.status();
  }
  const TokenRecord& t = *found;
  call->token = t.name;
  const TimeNs now = NowUnixNs();
  if (t.revoked_at != 0) return Unauthenticated("API token '" + t.name + "' was revoked");
  if (t.expires_at != 0 && t.expires_at <= now) return Unauthenticated("API token '" + t.name + "' has expired");
  {
    std::lock_guard lock(mu_);
    auto& last = touched_[t.id];
    const auto steady = std::chrono::steady_clock::now();
    if (last == std::chrono::steady_clock::time_point{} || steady - last >= options_.touch_interval) {
      last = steady;
      (void)tokens_->TouchToken(t.id, now);  // best effort: a busy archive must not fail the call
    }
  }
  Principal p;
  p.token_name = t.name;
  p.role = t.role;
  p.all_assets = t.assets.empty();
  p.assets.insert(t.assets.begin(), t.assets.end());
  return p;
}

Result<Principal> Authorizer::Authorize(grpc::ServerContext* ctx, std::string_view method, const pb::Message& request) {
  const RpcPolicy* policy = FindPolicy(method);
  Call call;
  call.peer = PeerOf(*ctx);
  call.mutating = policy == nullptr || policy->mutating;
  Result<Principal> principal = Authenticate(Metadata(*ctx, "authorization"), &call);
  if (!principal.ok()) {
    Remember(ctx, std::move(call));
    return principal.status();
  }
  Status s;
  if (policy == nullptr) {
    s = Internal("method " + std::string(method) + " has no authorization policy (server/auth.cpp RpcPolicies)");
  } else if (principal->role < policy->role) {
    s = PermissionDenied(std::string(TokenRoleName(principal->role)) + " token '" + principal->token_name +
                         "' may not call " + std::string(method) + " (needs " + TokenRoleName(policy->role) + ")");
  } else {
    s = CheckTarget(*policy, *principal, request, &call);
  }
  Remember(ctx, std::move(call));
  if (!s.ok()) return s;
  return principal;
}

Status Authorizer::CheckHeader(const std::string& authorization, TokenRole role) {
  Call call;
  VLMA_ASSIGN_OR_RETURN(const Principal p, Authenticate(authorization.empty() ? std::nullopt
                                                                              : std::optional<std::string>(authorization),
                                                        &call));
  if (p.role < role) {
    return PermissionDenied(std::string(TokenRoleName(p.role)) + " token '" + p.token_name + "' may not read this (needs " +
                            TokenRoleName(role) + ")");
  }
  return Status::Ok();
}

Result<std::string> Authorizer::AssetOfSession(std::int64_t session_id) {
  VLMA_ASSIGN_OR_RETURN(const SessionRecord s, archive_->GetSession(session_id));
  VLMA_ASSIGN_OR_RETURN(const AssetRecord a, archive_->GetAsset(s.asset_id));
  return a.name;
}

Status Authorizer::CheckTarget(const RpcPolicy& policy, const Principal& p, const pb::Message& request, Call* call) {
  const auto hidden = [](const std::string& what) { return NotFound(what + " not found"); };
  switch (policy.target) {
    case AuthTarget::kNone:
    case AuthTarget::kInHandler:
      return Status::Ok();
    case AuthTarget::kGlobalAdmin:
      if (!p.all_assets) {
        return PermissionDenied("token '" + p.token_name +
                                "' is scoped to some assets; tokens and the audit log need an admin token of every asset");
      }
      return Status::Ok();
    case AuthTarget::kAssetName: {
      const std::string asset = StringField(request, policy.field);
      call->target = "asset '" + asset + "'";
      call->asset = asset;
      if (asset.empty() || p.CanSee(asset)) return Status::Ok();
      if (policy.mutating && std::string_view(policy.field) == "name") {  // CreateAsset
        return PermissionDenied("token '" + p.token_name + "' may not create asset '" + asset +
                                "' (outside its asset scope)");
      }
      return hidden("asset '" + asset + "'");
    }
    case AuthTarget::kSessionId:
    case AuthTarget::kJobId:
    case AuthTarget::kUploadId:
    case AuthTarget::kChangeId: {
      const std::int64_t id = IntField(request, policy.field);
      const char* kind = policy.target == AuthTarget::kSessionId ? "session"
                         : policy.target == AuthTarget::kJobId   ? "job"
                         : policy.target == AuthTarget::kChangeId ? "change"
                                                                  : "upload";
      call->target = std::string(kind) + " " + std::to_string(id);
      if (id <= 0) return Status::Ok();  // the handler answers INVALID_ARGUMENT (or lists every session)
      Result<std::string> asset = NotFound("");
      if (policy.target == AuthTarget::kSessionId) {
        asset = AssetOfSession(id);
      } else if (policy.target == AuthTarget::kJobId) {
        Result<JobRecord> job = archive_->GetJob(id);
        asset = job.ok() ? AssetOfSession(job->session_id) : Result<std::string>(job.status());
      } else if (policy.target == AuthTarget::kChangeId) {
        Result<ChangeRecord> change = archive_->GetChange(id);
        asset = change.ok() ? AssetOfSession(change->session_id) : Result<std::string>(change.status());
      } else {
        Result<UploadRecord> upload = archive_->GetUpload(std::to_string(id));
        asset = upload.ok() ? Result<std::string>(upload->asset_name) : Result<std::string>(upload.status());
      }
      if (!asset.ok()) {
        return asset.status().code() == StatusCode::kNotFound ? Status::Ok() : asset.status();
      }
      call->asset = *asset;
      if (p.CanSee(*asset)) return Status::Ok();
      return hidden(call->target);
    }
  }
  return Internal("unknown authorization target");
}

Status Authorizer::CheckAsset(grpc::ServerContext* ctx, const Principal& p, const std::string& asset) {
  UpdateTarget(ctx, "asset '" + asset + "'", asset);
  if (p.CanSee(asset)) return Status::Ok();
  return NotFound("asset '" + asset + "' not found");
}

Status Authorizer::CheckSession(grpc::ServerContext*, const Principal& p, std::int64_t session_id) {
  if (p.all_assets || session_id <= 0) return Status::Ok();
  Result<std::string> asset = AssetOfSession(session_id);
  if (!asset.ok()) return asset.status().code() == StatusCode::kNotFound ? Status::Ok() : asset.status();
  if (p.CanSee(*asset)) return Status::Ok();
  return NotFound("session " + std::to_string(session_id) + " not found");
}

Status Authorizer::CheckUpload(grpc::ServerContext* ctx, const Principal& p, std::int64_t upload_id) {
  UpdateTarget(ctx, "upload " + std::to_string(upload_id), "");
  if (upload_id <= 0) return Status::Ok();
  Result<UploadRecord> upload = archive_->GetUpload(std::to_string(upload_id));
  if (!upload.ok()) return upload.status().code() == StatusCode::kNotFound ? Status::Ok() : upload.status();
  UpdateTarget(ctx, "upload " + std::to_string(upload_id), upload->asset_name);
  if (p.CanSee(upload->asset_name)) return Status::Ok();
  return NotFound("upload " + std::to_string(upload_id) + " not found");
}

grpc::Status Authorizer::Sanitize(const grpc::Status& status) const {
  constexpr size_t kMaxMessage = 2048;
  std::string m = status.error_message();
  bool changed = false;
  for (const std::string& path : redacted_) {
    for (size_t at = path.empty() ? std::string::npos : m.find(path); at != std::string::npos; at = m.find(path, at)) {
      m.replace(at, path.size(), "DATA_DIR");
      changed = true;
    }
  }
  if (m.size() > kMaxMessage) {
    const size_t cut = m.size() - kMaxMessage;
    m.resize(kMaxMessage);
    m += "... (" + std::to_string(cut) + " more bytes)";
    changed = true;
  }
  return changed ? grpc::Status(status.error_code(), m, status.error_details()) : status;
}

void Authorizer::Finish(const grpc::ServerContextBase* ctx, const std::string& method, const grpc::Status& status) {
  Call call;
  {
    std::lock_guard lock(mu_);
    auto it = calls_.find(ctx);
    if (it == calls_.end()) return;  // never reached Authorize (e.g. health, reflection)
    call = std::move(it->second);
    calls_.erase(it);
  }
  if (!call.mutating) return;
  AuditRecord e;
  e.token = call.token;
  e.method = method;
  e.target = call.target;
  e.asset = call.asset;
  e.code = static_cast<int>(status.error_code());
  e.message = status.error_message();
  e.peer = call.peer;
  const Result<std::int64_t> written = tokens_->AppendAudit(e);
  if (!written.ok()) {
    std::fprintf(stderr, "vlma-server: audit row of %s not written: %s\n", method.c_str(),
                 written.status().ToString().c_str());
  }
}

// ---------------------------------------------------------------- interceptor

namespace {

class AuditInterceptor final : public grpc::experimental::Interceptor {
 public:
  AuditInterceptor(Authorizer* auth, grpc::experimental::ServerRpcInfo* info) : auth_(auth), info_(info) {}
  ~AuditInterceptor() override {
    if (!done_) auth_->Finish(info_->server_context(), info_->method(), grpc::Status::CANCELLED);
  }
  void Intercept(grpc::experimental::InterceptorBatchMethods* methods) override {
    using Hook = grpc::experimental::InterceptionHookPoints;
    if (methods->QueryInterceptionHookPoint(Hook::PRE_SEND_STATUS)) {
      done_ = true;
      const grpc::Status sent = methods->GetSendStatus();
      const grpc::Status clean = auth_->Sanitize(sent);
      if (clean.error_message() != sent.error_message()) methods->ModifySendStatus(clean);
      auth_->Finish(info_->server_context(), info_->method() != nullptr ? info_->method() : "", clean);
    }
    methods->Proceed();
  }

 private:
  Authorizer* auth_;
  grpc::experimental::ServerRpcInfo* info_;
  bool done_ = false;
};

class AuditInterceptorFactory final : public grpc::experimental::ServerInterceptorFactoryInterface {
 public:
  explicit AuditInterceptorFactory(Authorizer* auth) : auth_(auth) {}
  grpc::experimental::Interceptor* CreateServerInterceptor(grpc::experimental::ServerRpcInfo* info) override {
    return new AuditInterceptor(auth_, info);
  }

 private:
  Authorizer* auth_;
};

}  // namespace

std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface> MakeAuditInterceptorFactory(
    Authorizer* authorizer) {
  return std::make_unique<AuditInterceptorFactory>(authorizer);
}

}  // namespace vlma::server
