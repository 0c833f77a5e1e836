// REST gateway: routes built from the google.api.http rules, request dispatch (see
// server/rest_gateway.h). Path templates are in rest_routes.cpp, JSON and field
// reflection in rest_fields.cpp, the gRPC calls in rest_stream.cpp.
#include "server/rest_gateway.h"

#include <google/api/annotations.pb.h>
#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>
#include <grpcpp/client_context.h>
#include <grpcpp/support/byte_buffer.h>

#include <algorithm>

#include "server/rest_internal.h"
#include "server/status_map.h"

namespace vlma::server {

namespace pb = google::protobuf;
using Clock = std::chrono::steady_clock;
using rest_internal::ApplyBody;
using rest_internal::ApplyPath;
using rest_internal::CheckPathFields;
using rest_internal::MessageField;
using rest_internal::PrepareContext;
using rest_internal::ReplySpec;
using rest_internal::ReplyToJson;
using rest_internal::Split;
using rest_internal::StartResponseStream;
using rest_internal::ToByteBuffer;

namespace {

HttpResponse ErrorResponse(grpc::StatusCode code, const std::string& message, int http_status = 0) {
  HttpResponse r;
  r.status = http_status != 0 ? http_status : HttpStatusFromGrpc(code);
  r.body = JsonErrorBody(code, message);
  return r;
}

}  // namespace

Status GatewayOptions::Validate() const { return Status::Ok(); }

// ---- Gateway -------------------------------------------------------------------------------

struct RestGateway::Route {
  RouteInfo info;
  PathTemplate tmpl;
  const pb::MethodDescriptor* method = nullptr;
  const pb::FieldDescriptor* body_field = nullptr;  ///< for body: "<field>"
  ReplySpec reply;
};

struct RestGateway::Match {
  const Route* route = nullptr;
  std::vector<std::pair<std::string, std::string>> bindings;
};

namespace {

Status RulePattern(const google::api::HttpRule& rule, std::string* verb, std::string* path) {
  using R = google::api::HttpRule;
  switch (rule.pattern_case()) {
    case R::kGet:
      *verb = "GET";
      *path = rule.get();
      return Status::Ok();
    case R::kPut:
      *verb = "PUT";
      *path = rule.put();
      return Status::Ok();
    case R::kPost:
      *verb = "POST";
      *path = rule.post();
      return Status::Ok();
    case R::kDelete:
      *verb = "DELETE";
      *path = rule.delete_();
      return Status::Ok();
    case R::kPatch:
      *verb = "PATCH";
      *path = rule.patch();
      return Status::Ok();
    case R::kCustom:
      *verb = rule.custom().kind();
      *path = rule.custom().path();
      return Status::Ok();
    case R::PATTERN_NOT_SET:
      break;
  }
  return InvalidArgument("rule has no HTTP method");
}

}  // namespace

RestGateway::RestGateway(std::shared_ptr<grpc::Channel> channel, GatewayOptions options)
    : channel_(std::move(channel)), options_(options) {}

RestGateway::~RestGateway() = default;

Result<std::unique_ptr<RestGateway>> RestGateway::Create(
    const std::vector<const pb::ServiceDescriptor*>& services,
    std::shared_ptr<grpc::Channel> channel, GatewayOptions options, MetricsRegistry* metrics) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  if (channel == nullptr) return InvalidArgument("RestGateway needs a channel");
  std::unique_ptr<RestGateway> g(new RestGateway(std::move(channel), options));
  if (metrics != nullptr) {
    VLMA_ASSIGN_OR_RETURN(g->rpc_metrics_, RpcMetrics::Register(metrics));
  }
  for (const pb::ServiceDescriptor* s : services) {
    if (s == nullptr) return InvalidArgument("RestGateway: null service descriptor");
    VLMA_RETURN_IF_ERROR(g->AddRoutes(s));
  }
  return Result<std::unique_ptr<RestGateway>>(std::move(g));
}

Status RestGateway::AddRoutes(const pb::ServiceDescriptor* service) {
  for (int i = 0; i < service->method_count(); ++i) {
    const pb::MethodDescriptor* m = service->method(i);
    if (!m->options().HasExtension(google::api::http)) continue;
    const google::api::HttpRule& rule = m->options().GetExtension(google::api::http);
    if (m->client_streaming()) {
      return InvalidArgument(m->full_name() + ": client-streaming methods have no REST mapping");
    }
    std::vector<const google::api::HttpRule*> rules = {&rule};
    for (const auto& extra : rule.additional_bindings()) rules.push_back(&extra);
    for (const google::api::HttpRule* r : rules) {
      auto route = std::make_unique<Route>();
      route->method = m;
      route->info.grpc_method = "/" + service->full_name() + "/" + m->name();
      route->info.server_streaming = m->server_streaming();
      route->info.body = r->body();
      Status st = RulePattern(*r, &route->info.http_method, &route->info.path_template);
      if (st.ok()) {
        Result<PathTemplate> t = ParsePathTemplate(route->info.path_template);
        st = t.ok() ? CheckPathFields(m->input_type(), *t) : t.status();
        if (t.ok()) route->tmpl = std::move(*t);
      }
      if (st.ok() && !r->body().empty() && r->body() != "*") {
        Result<const pb::FieldDescriptor*> f = MessageField(m->input_type(), r->body(), "body");
        st = f.status();
        if (f.ok()) route->body_field = *f;
      }
      route->reply.output = m->output_type();
      if (st.ok() && !r->response_body().empty()) {
        Result<const pb::FieldDescriptor*> f =
            MessageField(m->output_type(), r->response_body(), "response_body");
        st = f.status();
        if (f.ok()) route->reply.response_body = *f;
      }
      if (!st.ok()) return st.WithContext(m->full_name());
      route->reply.print.preserve_proto_field_names = options_.preserve_proto_field_names;
      route->reply.print.always_print_primitive_fields = options_.always_print_primitive_fields;
      routes_.push_back(std::move(route));
    }
  }
  return Status::Ok();
}

std::vector<RouteInfo> RestGateway::routes() const {
  std::vector<RouteInfo> out;
  for (const auto& r : routes_) out.push_back(r->info);
  return out;
}

Result<RestGateway::Match> RestGateway::FindRoute(const std::string& method,
                                                  const std::string& path,
                                                  std::vector<std::string>* allowed) const {
  if (path.empty() || path[0] != '/') return NotFound("no route");
  const std::vector<std::string> segments = Split(std::string_view(path).substr(1), '/');
  std::vector<Match> hits;
  for (const auto& route : routes_) {
    std::vector<std::string> segs = segments;
    if (!route->tmpl.verb.empty()) {
      const std::string suffix = ":" + route->tmpl.verb;
      std::string& last = segs.back();
      if (last.size() <= suffix.size() ||
          last.compare(last.size() - suffix.size(), suffix.size(), suffix) != 0) {
        continue;
      }
      last.resize(last.size() - suffix.size());
    }
    Match m{route.get(), {}};
    if (MatchPathTemplate(route->tmpl, segs, &m.bindings)) hits.push_back(std::move(m));
  }
  const bool any_verb = std::any_of(hits.begin(), hits.end(),
                                    [](const Match& m) { return !m.route->tmpl.verb.empty(); });
  if (any_verb) {
    hits.erase(std::remove_if(hits.begin(), hits.end(),
                              [](const Match& m) { return m.route->tmpl.verb.empty(); }),
               hits.end());
  }
  const Match* best = nullptr;
  for (const Match& m : hits) {
    if (m.route->info.http_method != method) {
      if (std::find(allowed->begin(), allowed->end(), m.route->info.http_method) ==
          allowed->end()) {
        allowed->push_back(m.route->info.http_method);
      }
      continue;
    }
    if (best == nullptr || m.route->tmpl.literal_count() > best->route->tmpl.literal_count()) {
      best = &m;
    }
  }
  if (best == nullptr) return NotFound("no route");
  allowed->clear();
  return *best;
}

HttpResponse RestGateway::Handle(const HttpRequest& http) const {
  const size_t q = http.target.find('?');
  const std::string path = http.target.substr(0, q);
  const std::string_view query =
      q == std::string::npos ? std::string_view() : std::string_view(http.target).substr(q + 1);
  std::vector<std::string> allowed;
  Result<Match> match = FindRoute(http.method, path, &allowed);
  if (!match.ok() && allowed.empty()) {
    return ErrorResponse(grpc::StatusCode::NOT_FOUND, "no route for " + http.method + " " + path);
  }
  if (!match.ok()) {
    std::string allow;
    for (const std::string& a : allowed) allow += (allow.empty() ? "" : ", ") + a;
    HttpResponse r = ErrorResponse(
        grpc::StatusCode::UNIMPLEMENTED,
        "method " + http.method + " not allowed for " + path + " (allowed: " + allow + ")", 405);
    r.headers.emplace_back("Allow", allow);
    return r;
  }
  const Route& route = *match->route;
  const pb::Message* proto =
      pb::MessageFactory::generated_factory()->GetPrototype(route.method->input_type());
  std::unique_ptr<pb::Message> request(proto->New());
  Status st = ApplyBody(route.info.body, route.body_field, http.body, request.get());
  if (st.ok()) st = ApplyPath(match->bindings, query, route.info.body, request.get());
  HttpResponse r;
  if (!st.ok()) {
    rpc_metrics_.Record("rest", route.info.grpc_method, "INVALID_ARGUMENT", 0.0);
    r = ErrorResponse(grpc::StatusCode::INVALID_ARGUMENT, st.message());
  } else if (route.info.server_streaming) {
    r = CallStreaming(route, std::move(request), http);
  } else {
    r = Call(route, std::move(request), http);
  }
  r.grpc_method = route.info.grpc_method;
  return r;
}

HttpResponse RestGateway::Call(const Route& route, std::unique_ptr<pb::Message> request,
                               const HttpRequest& http) const {
  const auto start = Clock::now();
  grpc::ClientContext ctx;
  PrepareContext(&ctx, http);
  grpc::ByteBuffer reply;
  const grpc::Status status =
      GenericUnaryCall(channel_, &ctx, route.info.grpc_method, ToByteBuffer(*request), &reply);
  const double seconds = std::chrono::duration<double>(Clock::now() - start).count();
  rpc_metrics_.Record("rest", route.info.grpc_method, GrpcCodeName(status.error_code()), seconds);
  if (!status.ok()) return ErrorResponse(status.error_code(), status.error_message());
  Result<std::string> json = ReplyToJson(route.reply, reply);
  if (!json.ok()) return ErrorResponse(grpc::StatusCode::INTERNAL, json.status().message());
  HttpResponse r;
  r.body = std::move(*json);
  return r;
}

HttpResponse RestGateway::CallStreaming(const Route& route, std::unique_ptr<pb::Message> request,
                                        const HttpRequest& http) const {
  grpc::Status status;
  std::shared_ptr<ResponseStream> stream = StartResponseStream(
      channel_, route.info.grpc_method, route.reply, rpc_metrics_, *request, http, &status);
  if (stream == nullptr) return ErrorResponse(status.error_code(), status.error_message());
  HttpResponse r;
  r.content_type = "application/x-ndjson";
  r.stream = std::move(stream);
  return r;
}

}  // namespace vlma::server
