#pragma once
/// A generic REST/JSON -> gRPC bridge driven by the google.api.http options of the
/// services' descriptors, read at run time (no per-method routing code).
///
/// Mapping (google.api.HttpRule semantics):
///  * get/put/post/delete/patch/custom rules and additional_bindings; path templates
///    with literals, `*`, `**` (last segment only), `{field.path}`, `{field=segments}`
///    and a custom verb (`/v1/uploads/{upload_id}:commit`).
///  * Request message = body (`body: "*"`: the whole message, `body: "f"`: field f) parsed
///    by protobuf's JSON parser with unknown fields rejected, then path variables, then
///    query parameters (`?a.b=1&ids=1&ids=2`: dotted field paths, repeated fields repeat
///    the key, enums by name or number, int64 as decimal text, bytes as base64, bools
///    true/false/1/0). Unknown or duplicated query parameters, query parameters with
///    `body: "*"`, and a body on a rule without one are 400.
///  * Reply = the response message (or its response_body field) printed by protobuf's
///    JSON printer: lowerCamel field names (unless preserve_proto_field_names), enums by
///    name, int64 as strings, primitive fields printed even when zero (option).
///  * Server-streaming methods answer 200 with newline-delimited JSON, one object per
///    stream message; an error after the first message ends the stream with one
///    `{"error":{"code":..,"status":"..","message":".."}}` line. An error before the first
///    message is an ordinary HTTP error. Client-streaming methods cannot be mapped.
///  * Errors: the gRPC status mapped by HttpStatusFromGrpc (server/status_map.h), body
///    JsonErrorBody; no route for the path 404, a route for the path but not for the HTTP
///    method 405 (with an Allow header).
///  * Routing precedence: routes with a custom verb beat routes without (so
///    GET /v1/jobs/5:watch never reaches GET /v1/jobs/{job_id}), then more literal
///    segments, then declaration order.
/// Calls go through `channel` (normally the server's in-process channel) as generic
/// calls, with metadata kGatewayMetadataKey = "rest" added (the gRPC metrics interceptor
/// skips those: the gateway records them itself).
/// Thread safety: Handle may be called concurrently; the gateway is immutable after
/// Create. Ownership: the gateway shares `channel`; `metrics` (optional) must outlive it.

#include <grpcpp/channel.h>
#include <grpcpp/support/status.h>

#include <chrono>
#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "core/status.h"
#include "server/metrics.h"

namespace grpc {
class ByteBuffer;
class ClientContext;
}  // namespace grpc

namespace google::protobuf {
class Message;
class ServiceDescriptor;
}  // namespace google::protobuf

namespace vlma::server {

/// Metadata key the gateway adds to every call it makes (value "rest").
inline constexpr const char* kGatewayMetadataKey = "x-vlma-transport";

// ---- Path templates ------------------------------------------------------------------------

struct PathTemplate {
  struct Segment {
    enum class Kind { kLiteral, kWildcard, kDeepWildcard };  ///< "abc", "*", "**"
    Kind kind = Kind::kLiteral;
    std::string literal;
  };
  /// A variable binds segments [begin, end) to a (dotted) field path.
  struct Variable {
    std::string field_path;
    size_t begin = 0, end = 0;
  };
  std::vector<Segment> segments;
  std::vector<Variable> variables;
  std::string verb;  ///< custom verb without the ':'; empty when none

  size_t literal_count() const;
};

/// Parses `/seg/{var=a/*}/**:verb`. INVALID_ARGUMENT naming the problem (no leading '/',
/// unbalanced braces, nested variables, `**` not last, empty segment or field path).
Result<PathTemplate> ParsePathTemplate(std::string_view text);

/// Matches the raw (still percent-encoded) segments of a request path whose custom verb
/// was already split off. On success fills *bindings with (field path, percent-decoded
/// value; multi-segment values joined by '/'). False when it does not match or a
/// segment's percent-encoding is malformed.
bool MatchPathTemplate(const PathTemplate& tmpl, const std::vector<std::string>& segments,
                       std::vector<std::pair<std::string, std::string>>* bindings);

/// Sets the scalar field at `field_path` (dot-separated proto or JSON names; every
/// component but the last a singular message field) from its text form, as described
/// above; repeated fields get the value appended. INVALID_ARGUMENT naming the field.
Status SetFieldFromString(google::protobuf::Message* message, std::string_view field_path,
                          std::string_view value);

/// Decodes %XX escapes (and '+' as a space when plus_is_space). INVALID_ARGUMENT on a
/// malformed escape.
Result<std::string> PercentDecode(std::string_view text, bool plus_is_space);

// ---- Gateway -------------------------------------------------------------------------------

struct GatewayOptions {
  bool preserve_proto_field_names = false;    ///< JSON output names; input takes both
  bool always_print_primitive_fields = true;  ///< print zero/empty scalars and lists
  Status Validate() const;                    ///< every combination is valid today
};

/// One REST route (for listings and logs).
struct RouteInfo {
  std::string http_method;    ///< "GET", "POST", ...
  std::string path_template;  ///< as written in the rule
  std::string grpc_method;    ///< "/vlma.v1.AlignmentService/GetAsset"
  std::string body;           ///< "", "*" or a field name
  bool server_streaming = false;
};

/// One blocking unary call of `method` ("/pkg.Service/Method") through a generic stub on
/// `channel`, with its own completion queue (drained before returning). The reply's bytes
/// land in `reply`; the call's status is returned. Thread-safe (no shared state).
grpc::Status GenericUnaryCall(const std::shared_ptr<grpc::Channel>& channel, grpc::ClientContext* ctx,
                              const std::string& method, const grpc::ByteBuffer& request, grpc::ByteBuffer* reply);

/// Chunks of a server-streaming reply, each one JSON object without the newline.
/// Destroying the stream cancels the call if it is still running. Not thread-safe: one
/// reader; Cancel may be called from any thread.
class ResponseStream {
 public:
  enum class Poll { kChunk, kWaiting, kEnd };
  virtual ~ResponseStream() = default;
  /// Waits at most `wait` for the next chunk: kChunk (stored in *chunk), kWaiting (none
  /// yet), kEnd (the stream is over; every later call returns kEnd too).
  virtual Poll Next(std::string* chunk, std::chrono::milliseconds wait) = 0;
  /// Cancels the call (client went away); Next then soon returns kEnd.
  virtual void Cancel() = 0;
};

struct HttpRequest {
  std::string method;  ///< "GET", "POST", ...
  std::string target;  ///< raw request target: path plus optional "?query", percent-encoded
  std::string body;
  /// Forwarded as gRPC metadata (keys lower-case, e.g. "authorization").
  std::vector<std::pair<std::string, std::string>> metadata;
};

struct HttpResponse {
  int status = 200;
  std::string content_type = "application/json";
  std::string body;
  std::vector<std::pair<std::string, std::string>> headers;  ///< extra, e.g. Allow
  /// Set for a streaming reply (status 200, body empty, content type
  /// "application/x-ndjson"): the chunks to send.
  std::shared_ptr<ResponseStream> stream;
  /// gRPC method the request was routed to ("/pkg.Service/Method"); empty when no route
  /// matched (404/405). For metrics labels and logs.
  std::string grpc_method;
};

class RestGateway {
 public:
  /// Builds the routes of every method of `services` that has a google.api.http option.
  /// INVALID_ARGUMENT for a rule that cannot work (bad template, unknown or non-scalar
  /// path field, unknown body field, a client-streaming method with a rule).
  static Result<std::unique_ptr<RestGateway>> Create(
      const std::vector<const google::protobuf::ServiceDescriptor*>& services,
      std::shared_ptr<grpc::Channel> channel, GatewayOptions options = {},
      MetricsRegistry* metrics = nullptr);
  ~RestGateway();
  RestGateway(const RestGateway&) = delete;
  RestGateway& operator=(const RestGateway&) = delete;

  /// Routes, converts and calls; never throws. Blocks for the duration of a unary call
  /// (or until a stream's first message).
  HttpResponse Handle(const HttpRequest& request) const;

  std::vector<RouteInfo> routes() const;

 private:
  struct Route;
  struct Match;
  RestGateway(std::shared_ptr<grpc::Channel> channel, GatewayOptions options);
  Status AddRoutes(const google::protobuf::ServiceDescriptor* service);
  Result<Match> FindRoute(const std::string& method, const std::string& path,
                          std::vector<std::string>* allowed) const;
  HttpResponse Call(const Route& route, std::unique_ptr<google::protobuf::Message> request,
                    const HttpRequest& http) const;
  HttpResponse CallStreaming(const Route& route, std::unique_ptr<google::protobuf::Message> request,
                             const HttpRequest& http) const;

  std::shared_ptr<grpc::Channel> channel_;
  GatewayOptions options_;
  RpcMetrics rpc_metrics_;
  std::vector<std::unique_ptr<Route>> routes_;
};

}  // namespace vlma::server
