#pragma once
/// Who may call what on vlma-server: API tokens (authentication), the per-RPC policy table
/// (role and the asset a request is about) and its enforcement (authorization), and the
/// audit log of mutating calls.
///
/// Tokens: "vlma_" + 43 base64url characters (256 random bits from OpenSSL's RAND_bytes).
/// The archive stores only their SHA-256 (libcrypto), with name, role, asset scope,
/// created / expires / last used / revoked times (storage/archive.h TokenRecord). A call
/// carries one as gRPC metadata or HTTP header `authorization: Bearer <token>`.
///
/// Roles (storage TokenRole): reader = list, get, history, observations, exports;
/// uploader = reader + create assets, upload, align, cancel; admin = everything, including
/// deletes, tokens and the audit log. Scope: every asset, or a list of asset names.
/// Object-level rule: a token whose scope lacks asset A gets NOT_FOUND for A's objects
/// (asset, sessions, uploads, jobs) with exactly the message an id that does not exist
/// gets; lists are filtered to the scope. Token and audit RPCs need an admin token of
/// every asset (a scoped admin gets PERMISSION_DENIED).
///
/// Enforcement: every RPC handler starts with Authorizer::Authorize (one line, see
/// service.cpp VLMA_AUTHORIZE), which finds the method's entry in RpcPolicies() — the one
/// table, keyed by full method name — so the REST gateway (which calls the same handlers
/// through the in-process channel, forwarding the Authorization header) gets identical
/// checks. A method without an entry is refused (INTERNAL), and tests/server fail for any
/// RPC of the proto without one. Errors: UNAUTHENTICATED (no, malformed, unknown, revoked
/// or expired token), PERMISSION_DENIED (role or scope too small), NOT_FOUND (see above).
///
/// Audit: Authorize remembers the call (token name, target, asset, peer); the
/// AuditInterceptor writes one archive row per mutating call when its status is sent,
/// denied calls included. The interceptor also sanitizes every reply's status (Sanitize).
///
/// Thread safety: every method may be called concurrently. Ownership: the archives are the
/// caller's and must outlive the Authorizer.

#include <grpcpp/server_context.h>
#include <grpcpp/support/server_interceptor.h>

#include <array>
#include <chrono>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <string_view>
#include <vector>

#include "core/status.h"
#include "storage/archive.h"

namespace google::protobuf {
class Message;
}  // namespace google::protobuf

namespace vlma::server {

/// What a request is about, for the object-level check (`field` names the request field).
enum class AuthTarget {
  kNone,         ///< nothing to check beyond the role (lists filter by scope themselves)
  kAssetName,    ///< string field: an asset name
  kSessionId,    ///< int64 field: a session id (0: none, e.g. ListJobs of every session)
  kJobId,        ///< int64 field: a job id
  kUploadId,     ///< int64 field: an upload id
  kChangeId,     ///< int64 field: a change id (its report's target session decides)
  kInHandler,    ///< the handler checks (UploadSession: its first stream message)
  kGlobalAdmin,  ///< tokens and audit: the admin role with every asset in scope
};

struct RpcPolicy {
  const char* method;  ///< full name, "/vlma.v1.AlignmentService/GetSession"
  TokenRole role;      ///< least role allowed
  AuthTarget target;
  const char* field;   ///< request field holding the target ("" for none)
  bool mutating;       ///< audited
};

/// Every RPC of the server, one entry each. New RPCs add one line here.
const std::vector<RpcPolicy>& RpcPolicies();
/// The entry of `method` ("/pkg.Service/Method"), or nullptr.
const RpcPolicy* FindPolicy(std::string_view method);

/// The caller of one RPC.
struct Principal {
  std::string token_name;       ///< "" without authentication (--insecure-no-auth)
  TokenRole role = TokenRole::kReader;
  bool all_assets = true;
  std::set<std::string> assets;  ///< when !all_assets
  /// May see objects of `asset`.
  bool CanSee(const std::string& asset) const { return all_assets || assets.count(asset) > 0; }
};

/// Token text helpers (pure).
std::string NewTokenSecret();                                     ///< "vlma_" + 256 random bits
std::vector<std::uint8_t> TokenHash(std::string_view secret);     ///< SHA-256, 32 bytes
/// "90d", "12h", "30m", "45s" or "never" (0). INVALID_ARGUMENT naming the text.
Result<std::chrono::seconds> ParseTokenLifetime(std::string_view text);

/// A token made by CreateApiToken: its record and the secret (shown once, never stored).
struct CreatedToken {
  TokenRecord record;
  std::string secret;
};
/// Creates a token (the CreateToken RPC and `vlma-server token create`): asset names follow
/// the API rule, lifetime 0 = never expires. ALREADY_EXISTS for a name in use.
Result<CreatedToken> CreateApiToken(Archive& archive, const std::string& name, TokenRole role,
                                    const std::vector<std::string>& assets, std::chrono::seconds lifetime);

struct AuthOptions {
  /// false (--insecure-no-auth): every call runs as an admin of every asset; only for a
  /// server that listens on loopback addresses (main refuses otherwise).
  bool required = true;
  /// last_used_at is written at most this often per token.
  std::chrono::seconds touch_interval{60};
};

class Authorizer {
 public:
  /// `tokens`: the archive holding tokens and the audit log (its own connection, so token
  /// lookups never wait behind a long ingest); `archive`: where ids are resolved to assets.
  Authorizer(Archive* tokens, Archive* archive, AuthOptions options);

  /// Authenticates the call and checks `method`'s policy against `request`. Records the
  /// call for the audit (also when refused).
  Result<Principal> Authorize(grpc::ServerContext* ctx, std::string_view method,
                              const google::protobuf::Message& request);

  /// Object checks handlers make themselves (UploadSession's first message, reference
  /// session ids, export frames "session:<id>"): NOT_FOUND with the unknown-id message
  /// when the object exists but lies outside the principal's scope; OK otherwise (also for
  /// ids that do not exist: the handler answers those). Updates the audit target.
  Status CheckAsset(grpc::ServerContext* ctx, const Principal& p, const std::string& asset);
  Status CheckSession(grpc::ServerContext* ctx, const Principal& p, std::int64_t session_id);
  Status CheckUpload(grpc::ServerContext* ctx, const Principal& p, std::int64_t upload_id);

  /// Called by the AuditInterceptor when the call's status is sent: writes the audit row
  /// of a mutating call and forgets the call.
  void Finish(const grpc::ServerContextBase* ctx, const std::string& method, const grpc::Status& status);

  /// For HTTP routes outside the gateway (/metrics): the value of an Authorization header
  /// must be a valid token of at least `role`. UNAUTHENTICATED / PERMISSION_DENIED.
  Status CheckHeader(const std::string& authorization, TokenRole role);

  /// What a client may see of a reply's status: `paths` (the data directory) replaced by
  /// "DATA_DIR", messages cut to 2 KiB (gRPC refuses status metadata above its limit).
  grpc::Status Sanitize(const grpc::Status& status) const;
  void SetRedactedPaths(std::vector<std::string> paths) { redacted_ = std::move(paths); }

  bool required() const { return options_.required; }

 private:
  struct Call {
    std::string token, target, asset, peer;
    bool mutating = false;
  };
  Result<Principal> Authenticate(const std::optional<std::string>& header, Call* call);
  Status CheckTarget(const RpcPolicy& policy, const Principal& p, const google::protobuf::Message& request,
                     Call* call);
  Result<std::string> AssetOfSession(std::int64_t session_id);
  void Remember(const grpc::ServerContextBase* ctx, Call call);
  void UpdateTarget(const grpc::ServerContextBase* ctx, const std::string& target, const std::string& asset);

  Archive* tokens_;
  Archive* archive_;
  AuthOptions options_;
  std::vector<std::string> redacted_;  ///< set before serving, read-only afterwards
  std::mutex mu_;
  std::map<const grpc::ServerContextBase*, Call> calls_;      ///< between Authorize and Finish
  std::map<std::int64_t, std::chrono::steady_clock::time_point> touched_;  ///< token id -> last touch
};

/// gRPC server interceptor factory: hands every call's final status to Authorizer::Finish.
std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface> MakeAuditInterceptorFactory(
    Authorizer* authorizer);

}  // namespace vlma::server
