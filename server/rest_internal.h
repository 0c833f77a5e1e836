#pragma once
/// Internal to vlma_transport: what the REST gateway's files (rest_gateway.cpp routing of
/// requests to methods, rest_routes.cpp path templates, rest_fields.cpp JSON and field
/// reflection, rest_stream.cpp gRPC calls and streamed replies) share. Not a public API.

#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>
#include <google/protobuf/util/json_util.h>
#include <grpcpp/channel.h>
#include <grpcpp/client_context.h>
#include <grpcpp/support/byte_buffer.h>

#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "core/status.h"
#include "server/metrics.h"
#include "server/rest_gateway.h"

namespace vlma::server::rest_internal {

// ---- text (rest_routes.cpp) ------------------------------------------------------------------

std::vector<std::string> Split(std::string_view s, char sep);
bool IsBlank(std::string_view s);  ///< only spaces, tabs, CR, LF (or empty)

// ---- fields and JSON (rest_fields.cpp) -------------------------------------------------------

/// A field by proto name or JSON name.
const google::protobuf::FieldDescriptor* FindField(const google::protobuf::Descriptor* d,
                                                   std::string_view name);
/// Walks `path` through singular message fields of `d`; returns the leaf field.
Result<const google::protobuf::FieldDescriptor*> ResolveFieldPath(
    const google::protobuf::Descriptor* d, std::string_view path);

struct FieldRef {
  google::protobuf::Message* owner = nullptr;
  const google::protobuf::FieldDescriptor* field = nullptr;
  std::string canonical;  ///< proto names joined by '.'
};
/// Like ResolveFieldPath, creating the intermediate messages.
Result<FieldRef> ResolveMutable(google::protobuf::Message* message, std::string_view path);
/// Sets or appends one scalar value from its text form.
Status SetScalar(const FieldRef& ref, std::string_view v);

/// Path variables of a rule must be singular scalars of the input message.
Status CheckPathFields(const google::protobuf::Descriptor* input, const PathTemplate& tmpl);
/// `name` must be a singular message field of `d` (body / response_body); `what` names it.
Result<const google::protobuf::FieldDescriptor*> MessageField(const google::protobuf::Descriptor* d,
                                                              const std::string& name,
                                                              const char* what);
/// The JSON body into the request (rule body "*", a field, or none).
Status ApplyBody(const std::string& rule_body, const google::protobuf::FieldDescriptor* body_field,
                 const std::string& body, google::protobuf::Message* message);
/// Path variables, then query parameters (each field at most once unless repeated).
Status ApplyPath(const std::vector<std::pair<std::string, std::string>>& bindings,
                 std::string_view raw_query, const std::string& rule_body,
                 google::protobuf::Message* message);

/// How a route's replies are printed.
struct ReplySpec {
  const google::protobuf::Descriptor* output = nullptr;
  const google::protobuf::FieldDescriptor* response_body = nullptr;  ///< nullptr: the whole message
  google::protobuf::util::JsonPrintOptions print;
};
/// Parses a reply and prints it as one line of JSON.
Result<std::string> ReplyToJson(const ReplySpec& spec, const grpc::ByteBuffer& buffer);

// ---- gRPC calls (rest_stream.cpp) ------------------------------------------------------------

grpc::ByteBuffer ToByteBuffer(const google::protobuf::Message& message);
bool FromByteBuffer(const grpc::ByteBuffer& buffer, google::protobuf::Message* message);
/// Adds kGatewayMetadataKey and the request's forwardable metadata to a call.
void PrepareContext(grpc::ClientContext* ctx, const HttpRequest& http);

/// Starts a server-streaming call of `method` with `request` and waits for its first
/// message. On an error before any message, returns nullptr and sets *status.
std::shared_ptr<ResponseStream> StartResponseStream(std::shared_ptr<grpc::Channel> channel,
                                                    const std::string& method,
                                                    const ReplySpec& spec, RpcMetrics metrics,
                                                    const google::protobuf::Message& request,
                                                    const HttpRequest& http, grpc::Status* status);

}  // namespace vlma::server::rest_internal
