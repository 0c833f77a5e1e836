#include "server/transport.h"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/unknown_field_set.h>
#include <grpc/grpc.h>
#include <grpcpp/client_context.h>
#include <grpcpp/completion_queue.h>
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/health_check_service_interface.h>
#include <grpcpp/resource_quota.h>
#include <grpcpp/security/server_credentials.h>
#include <grpcpp/server_builder.h>
#include <grpcpp/support/channel_arguments.h>
#include <grpcpp/support/server_interceptor.h>
#include <httplib.h>
#include <sys/socket.h>

#include <algorithm>
#include <cctype>
#include <charconv>
#include <climits>
#include <fstream>
#include <sstream>
#include <thread>

#include "server/http_policy.h"
#include "server/status_map.h"

namespace vlma::server {

namespace pb = google::protobuf;
using Clock = std::chrono::steady_clock;

namespace {

// ---- gRPC metrics interceptor ----------------------------------------------------------------

/// Records one RPC (skipping those the REST gateway makes: it records them itself).
class MetricsInterceptor final : public grpc::experimental::Interceptor {
 public:
  MetricsInterceptor(std::string method, RpcMetrics metrics)
      : method_(std::move(method)), metrics_(metrics), start_(Clock::now()) {}
  ~MetricsInterceptor() override {
    if (!recorded_) Record("CANCELLED");  // the call ended without sending a status
  }

  void Intercept(grpc::experimental::InterceptorBatchMethods* methods) override {
    using Hook = grpc::experimental::InterceptionHookPoints;
    if (methods->QueryInterceptionHookPoint(Hook::POST_RECV_INITIAL_METADATA)) {
      const auto* md = methods->GetRecvInitialMetadata();
      if (md != nullptr && md->find(kGatewayMetadataKey) != md->end()) recorded_ = true;
    }
    if (methods->QueryInterceptionHookPoint(Hook::PRE_SEND_STATUS) && !recorded_) {
      Record(GrpcCodeName(methods->GetSendStatus().error_code()));
    }
    methods->Proceed();
  }

 private:
  void Record(const char* code) {
    recorded_ = true;
    const double seconds = std::chrono::duration<double>(Clock::now() - start_).count();
    metrics_.Record("grpc", method_, code, seconds);
  }

  std::string method_;
  RpcMetrics metrics_;
  Clock::time_point start_;
  bool recorded_ = false;
};

class MetricsInterceptorFactory final
    : public grpc::experimental::ServerInterceptorFactoryInterface {
 public:
  explicit MetricsInterceptorFactory(RpcMetrics metrics) : metrics_(metrics) {}
  grpc::experimental::Interceptor* CreateServerInterceptor(
      grpc::experimental::ServerRpcInfo* info) override {
    return new MetricsInterceptor(info->method() != nullptr ? info->method() : "", metrics_);
  }

 private:
  RpcMetrics metrics_;
};

// ---- Health ------------------------------------------------------------------------------------

/// grpc.health.v1.Health/Check for service "" (an empty HealthCheckRequest); the reply's
/// field 1 is the status enum, 1 = SERVING.
bool HealthCheck(const std::shared_ptr<grpc::Channel>& channel) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(2));
  ctx.AddMetadata(kGatewayMetadataKey, "healthz");  // an internal probe: not in the RPC metrics
  grpc::Slice empty("", 0);
  const grpc::ByteBuffer request(&empty, 1);  // an empty HealthCheckRequest
  grpc::ByteBuffer reply;
  const grpc::Status status = GenericUnaryCall(channel, &ctx, "/grpc.health.v1.Health/Check", request, &reply);
  if (!status.ok()) return false;
  std::vector<grpc::Slice> slices;
  if (!reply.Dump(&slices).ok()) return false;
  std::string bytes;
  for (const grpc::Slice& s : slices)
    bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
  pb::UnknownFieldSet fields;
  if (!fields.ParseFromString(bytes)) return false;
  for (int i = 0; i < fields.field_count(); ++i) {
    const pb::UnknownField& f = fields.field(i);
    if (f.number() == 1 && f.type() == pb::UnknownField::TYPE_VARINT) return f.varint() == 1;
  }
  return false;
}

// ---- HTTP helpers ------------------------------------------------------------------------------

std::string Lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

/// Headers forwarded as gRPC metadata: Authorization, X-Request-Id, Grpc-Metadata-<key>
/// (as <key>), and the peer address as x-forwarded-for.
std::vector<std::pair<std::string, std::string>> ForwardedMetadata(const httplib::Request& req) {
  std::vector<std::pair<std::string, std::string>> md;
  static const std::string kPrefix = "grpc-metadata-";
  for (const auto& [name, value] : req.headers) {
    const std::string key = Lower(name);
    if (key == "authorization" || key == "x-request-id") {
      md.emplace_back(key, value);
    } else if (key.size() > kPrefix.size() && key.compare(0, kPrefix.size(), kPrefix) == 0) {
      md.emplace_back(key.substr(kPrefix.size()), value);
    }
  }
  if (!req.remote_addr.empty()) md.emplace_back("x-forwarded-for", req.remote_addr);
  return md;
}

grpc::StatusCode CodeForHttpError(int status) {
  switch (status) {
    case 400:
    case 414:
    case 431:
      return grpc::StatusCode::INVALID_ARGUMENT;
    case 404:
      return grpc::StatusCode::NOT_FOUND;
    case 405:
      return grpc::StatusCode::UNIMPLEMENTED;
    case 408:
      return grpc::StatusCode::DEADLINE_EXCEEDED;
    case 413:
      return grpc::StatusCode::RESOURCE_EXHAUSTED;
    case 503:
      return grpc::StatusCode::UNAVAILABLE;
    default:
      return grpc::StatusCode::INTERNAL;
  }
}

std::string HttpErrorMessage(int status, size_t max_body) {
  if (status == 413) {
    return "request body larger than the limit of " + std::to_string(max_body) + " bytes";
  }
  return "HTTP error " + std::to_string(status) + " (malformed or unsupported request)";
}

/// The JSON error pages, the body limit and the pre-routing checks of the HTTP server.
void ConfigureServer(const TransportOptions& o, const RequestPolicy& policy, httplib::Server* svr) {
  svr->set_payload_max_length(o.max_request_body_bytes);
  // httplib's default sets SO_REUSEPORT, which lets a second server bind a port in use.
  // SO_REUSEADDR alone still allows a quick restart over TIME_WAIT sockets.
  svr->set_socket_options([](socket_t sock) {
    int yes = 1;
    setsockopt(sock, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof(yes));
  });
  svr->set_pre_routing_handler([policy](const httplib::Request& req, httplib::Response& res) {
    bool close = false;
    const bool answered = ScreenRequest(policy, req, res, &close);
    if (close) HardenedHttpServer::CloseAfterResponse();
    if (answered) HardenedHttpServer::RequestRead();
    return answered ? httplib::Server::HandlerResponse::Handled : httplib::Server::HandlerResponse::Unhandled;
  });
  // "Expect: 100-continue" is answered before routing: refuse oversized bodies there too.
  const size_t max_body = o.max_request_body_bytes;
  svr->set_expect_100_continue_handler([max_body](const httplib::Request& req, httplib::Response& res) {
    const std::string length = req.get_header_value("Content-Length");
    if (!length.empty() && length.size() < 20 && std::all_of(length.begin(), length.end(), ::isdigit) &&
        std::stoull(length) > max_body) {
      HardenedHttpServer::CloseAfterResponse();
      res.set_content(JsonErrorBody(grpc::StatusCode::RESOURCE_EXHAUSTED, HttpErrorMessage(413, max_body)),
                      "application/json");
      return 413;
    }
    return 100;
  });
  // Errors httplib answers itself (malformed requests) get a JSON body too.
  svr->set_error_handler(httplib::Server::HandlerWithResponse(
      [max_body](const httplib::Request&, httplib::Response& res) {
        if (!res.body.empty()) return httplib::Server::HandlerResponse::Unhandled;
        res.set_content(
            JsonErrorBody(CodeForHttpError(res.status), HttpErrorMessage(res.status, max_body)),
            "application/json");
        return httplib::Server::HandlerResponse::Handled;
      }));
  svr->set_exception_handler(
      [](const httplib::Request&, httplib::Response& res, std::exception_ptr) {
        res.status = 500;
        res.set_content(JsonErrorBody(grpc::StatusCode::INTERNAL, "unhandled exception"),
                        "application/json");
      });
}

/// Sends a streaming reply as chunks, one JSON line each; one chunk (or one poll) per
/// call, so httplib notices a stopping server between calls.
void SetStreamingContent(std::shared_ptr<ResponseStream> stream, const std::string& type,
                         std::chrono::milliseconds poll, httplib::Response* res) {
  res->set_chunked_content_provider(
      type,
      [stream, poll](size_t, httplib::DataSink& sink) {
        std::string chunk;
        switch (stream->Next(&chunk, poll)) {
          case ResponseStream::Poll::kChunk:
            chunk += '\n';
            return sink.write(chunk.data(), chunk.size());
          case ResponseStream::Poll::kWaiting:
            return sink.is_writable();  // false: the client is gone
          case ResponseStream::Poll::kEnd:
            sink.done();
            return true;
        }
        return false;
      },
      [stream](bool success) {
        if (!success) stream->Cancel();
      });
}

/// One REST request through the gateway (HEAD is answered as GET without the body).
void ServeRest(const RestGateway& gateway, std::chrono::milliseconds poll, const httplib::Request& req,
               const std::string& body, httplib::Response* res) {
  HardenedHttpServer::RequestRead();
  const std::string method = req.method == "HEAD" ? "GET" : req.method;
  HttpResponse out = gateway.Handle({method, req.target, body, ForwardedMetadata(req)});
  res->status = out.status;
  for (const auto& [k, v] : out.headers) res->set_header(k, v);
  if (out.status == 401) res->set_header("WWW-Authenticate", "Bearer realm=\"vlma\"");
  if (out.stream == nullptr) {
    res->set_content(out.body, out.content_type);
  } else {
    SetStreamingContent(std::move(out.stream), out.content_type, poll, res);
  }
}

/// A REST request with a body: read it (at most `limit` bytes, chunked or not), then serve.
void ServeRestWithBody(const RestGateway& gateway, std::chrono::milliseconds poll, size_t limit,
                       const httplib::Request& req, const httplib::ContentReader& reader, httplib::Response* res) {
  std::string body;
  const int refused = ReadLimitedBody(reader, limit, &body);
  if (refused != 0) {
    HardenedHttpServer::RequestRead();
    HardenedHttpServer::CloseAfterResponse();  // the rest of the body is not read
    res->status = refused;
    res->set_content(JsonErrorBody(refused == 413 ? grpc::StatusCode::RESOURCE_EXHAUSTED
                                                  : grpc::StatusCode::INVALID_ARGUMENT,
                                   refused == 413 ? HttpErrorMessage(413, limit)
                                                  : "the request body broke off or came too slowly"),
                     "application/json");
    return;
  }
  ServeRest(gateway, poll, req, body, res);
}

void CheckPositive(std::chrono::milliseconds d, const char* name, Status* st) {
  if (st->ok() && d.count() <= 0)
    *st = InvalidArgument(std::string("TransportOptions.") + name + " must be > 0");
}

}  // namespace

// ---- Options -----------------------------------------------------------------------------------

Status ParseHostPort(const std::string& address, std::string* host, int* port) {
  const size_t colon = address.rfind(':');
  if (colon == std::string::npos || colon + 1 == address.size()) {
    return InvalidArgument("address '" + address + "' is not host:port");
  }
  *host = address.substr(0, colon);
  if (host->size() >= 2 && host->front() == '[' && host->back() == ']') {
    *host = host->substr(1, host->size() - 2);
  }
  const char* begin = address.data() + colon + 1;
  const char* end = address.data() + address.size();
  auto [p, ec] = std::from_chars(begin, end, *port);
  if (host->empty() || ec != std::errc() || p != end || *port < 0 || *port > 65535) {
    return InvalidArgument("address '" + address + "' is not host:port (port 0..65535)");
  }
  return Status::Ok();
}

Status TransportOptions::Validate() const {
  std::string host;
  int port = 0;
  if (!grpc_address.empty() && grpc_address.rfind("unix:", 0) != 0) {
    VLMA_RETURN_IF_ERROR(ParseHostPort(grpc_address, &host, &port).WithContext("grpc_address"));
  }
  if (!http_address.empty()) {
    VLMA_RETURN_IF_ERROR(ParseHostPort(http_address, &host, &port).WithContext("http_address"));
  }
  if (max_message_bytes == 0 || max_message_bytes > static_cast<size_t>(INT_MAX)) {
    return InvalidArgument("TransportOptions.max_message_bytes must be in 1..2^31-1");
  }
  if (max_request_body_bytes == 0) {
    return InvalidArgument("TransportOptions.max_request_body_bytes must be > 0");
  }
  VLMA_RETURN_IF_ERROR(http.Validate().WithContext("TransportOptions.http"));
  if (tls_cert_file.empty() != tls_key_file.empty()) {
    return InvalidArgument("TLS needs both --tls-cert and --tls-key");
  }
  if (!tls_client_ca_file.empty() && tls_cert_file.empty()) {
    return InvalidArgument("--tls-client-ca needs --tls-cert and --tls-key too");
  }
  for (const std::string& f : {tls_cert_file, tls_key_file, tls_client_ca_file}) {
    std::ifstream in(f);
    if (!f.empty() && !in) return InvalidArgument("TLS file '" + f + "' cannot be read");
  }
  for (const std::string& o : allowed_origins) {
    if (o.rfind("http://", 0) != 0 && o.rfind("https://", 0) != 0) {
      return InvalidArgument("allowed origin '" + o + "' must be scheme://host[:port]");
    }
  }
  if (grpc_max_concurrent_streams < 1 || grpc_max_threads < 2) {
    return InvalidArgument("TransportOptions: grpc_max_concurrent_streams >= 1 and grpc_max_threads >= 2 required");
  }
  if (shutdown_grace.count() < 0) {
    return InvalidArgument("TransportOptions.shutdown_grace must be >= 0");
  }
  Status st;
  CheckPositive(stream_poll, "stream_poll", &st);
  CheckPositive(grpc_handshake_timeout, "grpc_handshake_timeout", &st);
  CheckPositive(grpc_max_connection_idle, "grpc_max_connection_idle", &st);
  VLMA_RETURN_IF_ERROR(st);
  if (rest_services.empty() && !http_address.empty()) {
    return InvalidArgument("TransportOptions.rest_services is empty but HTTP is enabled");
  }
  return gateway.Validate();
}

// ---- Transport ---------------------------------------------------------------------------------

struct Transport::Http {
  std::unique_ptr<HardenedHttpServer> server;
  std::thread thread;
};

namespace {

/// Binds `address` (port 0: any free port), stores the bound port, and runs the listen
/// loop on http->thread; returns once the loop runs (stop() is a no-op before that).
Status BindAndListen(const std::string& address, Transport::Http* http, int* bound_port) {
  std::string host;
  int port = 0;
  VLMA_RETURN_IF_ERROR(ParseHostPort(address, &host, &port));
  HardenedHttpServer& svr = *http->server;
  Result<int> got = svr.Bind(host, port);
  if (!got.ok()) return {StatusCode::kUnavailable, "cannot bind the HTTP server to '" + address + "' (port in use?)"};
  *bound_port = *got;
  http->thread = std::thread([&svr] { svr.listen_after_bind(); });
  const auto deadline = Clock::now() + std::chrono::seconds(10);
  while (!svr.is_running() && Clock::now() < deadline) {
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  if (!svr.is_running()) return Internal("the HTTP server did not start");
  return Status::Ok();
}

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

}  // namespace

Transport::Transport(TransportOptions options) : options_(std::move(options)) {}

Transport::~Transport() { Shutdown(); }

Result<std::unique_ptr<Transport>> Transport::Start(const TransportOptions& options,
                                                    const std::vector<grpc::Service*>& services,
                                                    MetricsRegistry* metrics) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  if (services.empty() || std::count(services.begin(), services.end(), nullptr) > 0) {
    return InvalidArgument("Transport::Start needs at least one non-null service");
  }
  std::unique_ptr<Transport> t(new Transport(options));
  if (metrics == nullptr) {
    t->own_metrics_ = std::make_unique<MetricsRegistry>();
    metrics = t->own_metrics_.get();
  }
  t->metrics_ = metrics;
  VLMA_ASSIGN_OR_RETURN(t->rpc_metrics_, RpcMetrics::Register(metrics));
  VLMA_ASSIGN_OR_RETURN(t->http_responses_,
                        metrics->AddCounter("vlma_http_responses_total",
                                            "HTTP responses sent, by status code.", {"code"}));
  VLMA_RETURN_IF_ERROR(t->StartGrpc(services));
  Status st = t->StartHttp();
  if (!st.ok()) {
    t->Shutdown();
    return st;
  }
  return Result<std::unique_ptr<Transport>>(std::move(t));
}

Status Transport::StartGrpc(const std::vector<grpc::Service*>& services) {
  grpc::EnableDefaultHealthCheckService(true);
  if (options_.enable_reflection) grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  const int max_bytes = static_cast<int>(options_.max_message_bytes);
  builder.SetMaxReceiveMessageSize(max_bytes);
  builder.SetMaxSendMessageSize(max_bytes);
  // Without this gRPC sets SO_REUSEPORT and a second server "binds" a taken port.
  builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  // Slow and idle clients: bounded handshakes, streams per connection, threads (calls
  // beyond the quota are RESOURCE_EXHAUSTED), idle connections closed.
  builder.AddChannelArgument(GRPC_ARG_MAX_CONCURRENT_STREAMS, options_.grpc_max_concurrent_streams);
  builder.AddChannelArgument(GRPC_ARG_SERVER_HANDSHAKE_TIMEOUT_MS,
                             static_cast<int>(options_.grpc_handshake_timeout.count()));
  builder.AddChannelArgument(GRPC_ARG_MAX_CONNECTION_IDLE_MS,
                             static_cast<int>(options_.grpc_max_connection_idle.count()));
  grpc::ResourceQuota quota("vlma-server");
  quota.SetMaxThreads(options_.grpc_max_threads);
  builder.SetResourceQuota(quota);
  if (!options_.grpc_address.empty()) {
    std::shared_ptr<grpc::ServerCredentials> creds = grpc::InsecureServerCredentials();
    if (!options_.tls_cert_file.empty()) {
      grpc::SslServerCredentialsOptions ssl(options_.tls_client_ca_file.empty()
                                                ? GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE
                                                : GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY);
      ssl.pem_key_cert_pairs.push_back({ReadFile(options_.tls_key_file), ReadFile(options_.tls_cert_file)});
      if (!options_.tls_client_ca_file.empty()) ssl.pem_root_certs = ReadFile(options_.tls_client_ca_file);
      creds = grpc::SslServerCredentials(ssl);
    }
    builder.AddListeningPort(options_.grpc_address, creds, &grpc_port_);
  }
  for (grpc::Service* s : services) builder.RegisterService(s);
  std::vector<std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>> creators;
  if (options_.interceptors) {
    for (auto& f : options_.interceptors()) creators.push_back(std::move(f));
  }
  creators.push_back(std::make_unique<MetricsInterceptorFactory>(rpc_metrics_));
  builder.experimental().SetInterceptorCreators(std::move(creators));
  server_ = builder.BuildAndStart();
  if (server_ == nullptr) {
    return {StatusCode::kUnavailable,
            "cannot start the gRPC server on '" + options_.grpc_address + "' (port in use?)"};
  }
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(max_bytes);
  args.SetMaxSendMessageSize(max_bytes);
  channel_ = server_->InProcessChannel(args);
  return Status::Ok();
}

Status Transport::StartHttp() {
  if (options_.http_address.empty()) return Status::Ok();
  std::vector<const pb::ServiceDescriptor*> services;
  for (const std::string& name : options_.rest_services) {
    const pb::ServiceDescriptor* d = pb::DescriptorPool::generated_pool()->FindServiceByName(name);
    if (d == nullptr) return InvalidArgument("REST service '" + name + "' is not linked in");
    services.push_back(d);
  }
  VLMA_ASSIGN_OR_RETURN(gateway_,
                        RestGateway::Create(services, channel_, options_.gateway, metrics_));

  http_ = std::make_unique<Http>();
  HttpServerOptions ho = options_.http;
  ho.tls_cert_file = options_.tls_cert_file;
  ho.tls_key_file = options_.tls_key_file;
  ho.tls_client_ca_file = options_.tls_client_ca_file;
  VLMA_ASSIGN_OR_RETURN(http_->server, HardenedHttpServer::Create(ho));
  httplib::Server& svr = *http_->server;
  std::string host;
  int port = 0;
  VLMA_RETURN_IF_ERROR(ParseHostPort(options_.http_address, &host, &port));
  RequestPolicy policy;
  policy.allowed_hosts = AllowedHosts(host, options_.public_hosts);
  policy.allowed_origins = options_.allowed_origins;
  policy.max_body_bytes = options_.max_request_body_bytes;
  policy.tls = !options_.tls_cert_file.empty();
  ConfigureServer(options_, policy, &svr);
  svr.Get("/healthz", [this](const httplib::Request&, httplib::Response& res) {
    const bool serving = IsServing();
    res.status = serving ? 200 : 503;
    res.set_content(serving ? "ok\n" : "not serving\n", "text/plain; charset=utf-8");
  });
  svr.Get("/metrics", [this](const httplib::Request& req, httplib::Response& res) {
    if (options_.authorize_http) {
      const Status s = options_.authorize_http(req.get_header_value("Authorization"));
      if (!s.ok()) {
        const grpc::Status g = ToGrpcStatus(s);
        res.status = HttpStatusFromGrpc(g.error_code());
        if (res.status == 401) res.set_header("WWW-Authenticate", "Bearer realm=\"vlma\"");
        res.set_content(JsonErrorBody(g.error_code(), g.error_message()), "application/json");
        return;
      }
    }
    res.set_content(metrics_->RenderPrometheus(), kPrometheusContentType);
  });
  if (options_.http_routes) options_.http_routes(svr);
  const auto rest = [this](const httplib::Request& req, httplib::Response& res) {
    ServeRest(*gateway_, options_.stream_poll, req, std::string(), &res);
  };
  const size_t limit = options_.max_request_body_bytes;
  const auto rest_body = [this, limit](const httplib::Request& req, httplib::Response& res,
                                       const httplib::ContentReader& reader) {
    ServeRestWithBody(*gateway_, options_.stream_poll, limit, req, reader, &res);
  };
  svr.Get(".*", rest);
  svr.Post(".*", rest_body);
  svr.Put(".*", rest_body);
  svr.Patch(".*", rest_body);
  svr.Delete(".*", rest_body);
  svr.set_logger([this](const httplib::Request&, const httplib::Response& res) {
    http_responses_->Increment({std::to_string(res.status)});
  });
  return BindAndListen(options_.http_address, http_.get(), &http_port_);
}

std::string Transport::grpc_target() const {
  std::string host;
  int port = 0;
  if (options_.grpc_address.rfind("unix:", 0) == 0) return options_.grpc_address;
  if (!ParseHostPort(options_.grpc_address, &host, &port).ok()) return {};
  if (host == "0.0.0.0" || host == "::" || host == "[::]") host = "127.0.0.1";
  if (host.find(':') != std::string::npos) host = "[" + host + "]";
  return host + ":" + std::to_string(grpc_port_);
}

namespace {

std::string HostAndPort(const std::string& address, int port) {
  std::string host;
  int ignored = 0;
  if (!ParseHostPort(address, &host, &ignored).ok()) return address;
  if (host.find(':') != std::string::npos) host = "[" + host + "]";
  return host + ":" + std::to_string(port);
}

}  // namespace

std::string Transport::grpc_listen_address() const {
  if (options_.grpc_address.empty() || options_.grpc_address.rfind("unix:", 0) == 0) return options_.grpc_address;
  return HostAndPort(options_.grpc_address, grpc_port_);
}

std::string Transport::http_listen_address() const {
  if (options_.http_address.empty()) return {};
  return HostAndPort(options_.http_address, http_port_);
}

void Transport::SetServing(bool serving) {
  if (server_ != nullptr && server_->GetHealthCheckService() != nullptr) {
    server_->GetHealthCheckService()->SetServingStatus(serving);
  }
}

bool Transport::IsServing() const { return channel_ != nullptr && HealthCheck(channel_); }

void Transport::Shutdown() {
  {
    std::unique_lock lock(mu_);
    if (shutting_down_) {
      done_cv_.wait(lock, [this] { return done_; });
      return;
    }
    shutting_down_ = true;
  }
  if (http_ != nullptr) http_->server->stop();
  if (server_ != nullptr) {
    if (server_->GetHealthCheckService() != nullptr) server_->GetHealthCheckService()->Shutdown();
    server_->Shutdown(std::chrono::system_clock::now() + options_.shutdown_grace);
    server_->Wait();
  }
  if (http_ != nullptr && http_->thread.joinable()) http_->thread.join();
  {
    std::lock_guard lock(mu_);
    done_ = true;
  }
  done_cv_.notify_all();
}

void Transport::Wait() {
  std::unique_lock lock(mu_);
  done_cv_.wait(lock, [this] { return done_; });
}

}  // namespace vlma::server
