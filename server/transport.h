#pragma once
/// The two transports of vlma-server around a gRPC service implementation:
///  * gRPC on `grpc_address`: max message sizes, the default health service
///    (grpc.health.v1.Health), server reflection, a metrics interceptor;
///  * HTTP on `http_address` (cpp-httplib): the REST gateway (server/rest_gateway.h) calling
///    the service in-process, `/healthz` (200 "ok" when the health service says SERVING
///    for "", else 503) and `/metrics` (Prometheus text format 0.0.4).
/// Metrics recorded: vlma_rpc_requests_total / vlma_rpc_duration_seconds (server/metrics.h
/// RpcMetrics; transport "grpc" by the interceptor, "rest" by the gateway, so a REST call is
/// counted once) and vlma_http_responses_total{code} (every HTTP response, incl. /healthz,
/// /metrics, 404, 413).
/// Process-wide side effects of Start: grpc::EnableDefaultHealthCheckService(true) and the
/// reflection plugin registration (both global gRPC switches).
/// Service contract: handlers of long streams must return once ServerContext::IsCancelled()
/// is true, or Shutdown cannot finish.
/// HTTP hardening (server/http_server.h, TransportOptions::http): request deadlines, a
/// connection pool that grows to hundreds of threads, keep-alive limits; before routing
/// every request is checked: Host against public_hosts (DNS rebinding; /healthz exempt),
/// Origin against allowed_origins (CORS, preflight answered; same-origin always allowed),
/// at most one Content-Length and not beside Transfer-Encoding (400), chunked the only
/// transfer coding (400), no body on GET/HEAD (400), bodies of POST/PUT/PATCH declared
/// application/json (415) and within max_request_body_bytes, counted as they arrive for
/// chunked ones too (413, connection closed).
/// TLS: tls_cert_file + tls_key_file serve gRPC over TLS and HTTP as HTTPS; with
/// tls_client_ca_file both require client certificates it signed (mutual TLS).
/// gRPC limits: max concurrent streams per connection, a thread quota (calls beyond it are
/// RESOURCE_EXHAUSTED), a handshake timeout and an idle-connection timeout.
/// Thread safety: all methods are thread-safe. Ownership: the services and the metrics
/// registry passed to Start are the caller's and must outlive the Transport.

#include <grpcpp/channel.h>
#include <grpcpp/server.h>

#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "core/status.h"
#include "server/http_server.h"
#include "server/metrics.h"
#include "server/rest_gateway.h"

namespace grpc::experimental {
class ServerInterceptorFactoryInterface;
}  // namespace grpc::experimental

namespace vlma::server {

struct TransportOptions {
  /// gRPC listener, "host:port" ("[::1]:port" for IPv6) or "unix:/path"; port 0 picks a
  /// free port (see Transport::grpc_port); empty: no listener (in-process calls only).
  std::string grpc_address = "127.0.0.1:50051";
  /// HTTP listener, "host:port"; port 0 picks a free port; empty: no HTTP server.
  std::string http_address = "127.0.0.1:8080";
  size_t max_message_bytes = 64 << 20;       ///< gRPC max receive/send message, bytes
  size_t max_request_body_bytes = 64 << 20;  ///< HTTP request bodies above this get 413
  /// Connections, deadlines; its tls_* fields are set from the ones below.
  HttpServerOptions http;
  std::string tls_cert_file;       ///< PEM certificate chain; empty: no TLS
  std::string tls_key_file;        ///< PEM private key
  std::string tls_client_ca_file;  ///< PEM CA of client certificates (mutual TLS); empty: none
  /// Origins ("https://host[:port]") whose pages may call the REST API (CORS). A request
  /// whose Origin is neither listed nor the server's own is 403. Empty: none.
  std::vector<std::string> allowed_origins;
  /// Host names (or addresses) clients use to reach the HTTP server, beside the loopback
  /// names and the listen address; a request for another Host is 403 (DNS rebinding).
  std::vector<std::string> public_hosts;
  int grpc_max_concurrent_streams = 100;  ///< per HTTP/2 connection
  int grpc_max_threads = 256;             ///< calls served at once (ResourceQuota)
  std::chrono::milliseconds grpc_handshake_timeout{10000};
  std::chrono::milliseconds grpc_max_connection_idle{300000};  ///< idle connections close
  /// Extra gRPC server interceptors (e.g. the audit interceptor), made at Start.
  std::function<std::vector<std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>>()>
      interceptors;
  /// Checks the Authorization header of /metrics (null: open). vlma-server: a reader token.
  std::function<Status(const std::string& authorization)> authorize_http;
  /// Extra HTTP routes (e.g. static pages), registered before the REST gateway's catch-all
  /// routes; they get the same pre-routing checks.
  std::function<void(httplib::Server&)> http_routes;
  /// Shutdown lets in-flight RPCs run this long, then cancels them.
  std::chrono::milliseconds shutdown_grace{5000};
  /// How often a streaming REST reply that waits for its next message checks that the
  /// client and the server are still there.
  std::chrono::milliseconds stream_poll{250};
  /// Services (full names, in the generated descriptor pool) the REST gateway maps.
  std::vector<std::string> rest_services = {"vlma.v1.AlignmentService"};
  /// grpc.reflection.v1alpha.ServerReflection (the API's schema, public in proto/; it is not
  /// behind the token check).
  bool enable_reflection = true;
  GatewayOptions gateway;

  Status Validate() const;
};

class Transport {
 public:
  /// Builds and starts both servers; when this returns OK both listen. `services`: at
  /// least one, not null. `metrics`: where to record; nullptr = a registry of the
  /// Transport's own (see metrics()). UNAVAILABLE when a listener cannot bind.
  static Result<std::unique_ptr<Transport>> Start(const TransportOptions& options,
                                                  const std::vector<grpc::Service*>& services,
                                                  MetricsRegistry* metrics = nullptr);
  static Result<std::unique_ptr<Transport>> Start(const TransportOptions& options,
                                                  grpc::Service* service,
                                                  MetricsRegistry* metrics = nullptr) {
    return Start(options, std::vector<grpc::Service*>{service}, metrics);
  }
  ~Transport();  ///< Shutdown()
  Transport(const Transport&) = delete;
  Transport& operator=(const Transport&) = delete;

  int grpc_port() const { return grpc_port_; }  ///< bound TCP port; 0 without a listener
  int http_port() const { return http_port_; }  ///< bound port; 0 without HTTP
  /// "127.0.0.1:<port>" style target for clients (host of grpc_address, bound port; a
  /// wildcard host becomes 127.0.0.1).
  std::string grpc_target() const;
  /// What the listeners are bound to, for logs: "0.0.0.0:50051" (host as given, bound port).
  std::string grpc_listen_address() const;
  std::string http_listen_address() const;

  grpc::Server* grpc_server() const { return server_.get(); }
  /// In-process channel to the gRPC server (what the gateway uses).
  std::shared_ptr<grpc::Channel> in_process_channel() const { return channel_; }
  MetricsRegistry& metrics() const { return *metrics_; }
  const RestGateway& gateway() const { return *gateway_; }

  /// Health status reported for "" and every service (gRPC health, /healthz).
  void SetServing(bool serving);
  /// Asks the health service over the in-process channel: true when "" is SERVING.
  bool IsServing() const;

  /// Stops HTTP from accepting, marks the health service NOT_SERVING, gives in-flight
  /// RPCs shutdown_grace then cancels them, joins the HTTP thread. Idempotent.
  void Shutdown();
  /// Blocks until Shutdown() has completed (e.g. main waits while a signal thread calls
  /// Shutdown).
  void Wait();

  struct Http;  ///< the HTTP server and its thread (defined in transport.cpp)

 private:
  explicit Transport(TransportOptions options);
  Status StartGrpc(const std::vector<grpc::Service*>& services);
  Status StartHttp();

  TransportOptions options_;
  std::unique_ptr<MetricsRegistry> own_metrics_;
  MetricsRegistry* metrics_ = nullptr;
  RpcMetrics rpc_metrics_;
  CounterFamily* http_responses_ = nullptr;
  std::unique_ptr<grpc::Server> server_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<RestGateway> gateway_;
  std::unique_ptr<Http> http_;
  int grpc_port_ = 0;
  int http_port_ = 0;

  std::mutex mu_;
  std::condition_variable done_cv_;
  bool shutting_down_ = false;
  bool done_ = false;
};

/// Splits "host:port" / "[v6]:port" into host (brackets removed) and port (0..65535).
/// INVALID_ARGUMENT naming the address.
Status ParseHostPort(const std::string& address, std::string* host, int* port);

}  // namespace vlma::server
