#pragma once
/// The HTTP server of vlma-server: cpp-httplib's request parsing and routing, with the
/// connection handling replaced so that slow or hostile clients cannot take it down:
///  * one thread per connection from a pool that grows on demand to max_connections
///    (idle threads exit), so hundreds of slow connections leave threads for the others;
///  * a request deadline: from the end of the previous response (or the accept / TLS
///    handshake) the request line, headers and body must arrive within
///    request_timeout + body bytes / min_body_rate; a client that sends headers a byte at a
///    time is cut off at request_timeout. Handlers call RequestRead() once they have the
///    body (the REST gateway does), after which only the per-write timeout applies;
///  * keep-alive connections wait idle_timeout for their next request, at most
///    max_requests_per_connection requests each;
///  * the listen backlog is SOMAXCONN (httplib's is 5);
///  * TLS (OpenSSL, TLS 1.2+) with the handshake under the same deadline, optionally
///    requiring client certificates signed by tls_client_ca_file (mutual TLS).
/// A handler may ask for the connection to close after its response (CloseAfterResponse),
/// e.g. when it refused a body it did not read.
/// Thread safety: the httplib::Server API as documented by httplib (configure, then
/// listen on one thread, stop from any). The static helpers act on the calling thread's
/// connection.

#include <httplib.h>
// <resolv.h>, which httplib.h includes, defines _res as a macro; Eigen uses _res as a name.
#undef _res

#include <chrono>
#include <cstddef>
#include <memory>
#include <string>

#include "core/status.h"

struct ssl_ctx_st;  // OpenSSL's SSL_CTX

namespace vlma::server {

struct HttpServerOptions {
  int max_connections = 512;  ///< connections served at once (threads); more wait to be accepted
  std::chrono::milliseconds request_timeout{10000};  ///< request line + headers (+ body grace)
  double min_body_rate = 64 * 1024;                   ///< bytes/s a body must keep up, averaged
  std::chrono::milliseconds idle_timeout{5000};       ///< keep-alive wait for the next request
  std::chrono::milliseconds io_timeout{30000};        ///< one read or write of a response
  int max_requests_per_connection = 100;
  std::string tls_cert_file;       ///< PEM certificate chain; empty: plain HTTP
  std::string tls_key_file;        ///< PEM private key (with tls_cert_file)
  std::string tls_client_ca_file;  ///< PEM CA: clients must present a certificate it signed
  Status Validate() const;
};

class HardenedHttpServer final : public httplib::Server {
 public:
  /// Loads the TLS files (INVALID_ARGUMENT naming a file that cannot be used).
  static Result<std::unique_ptr<HardenedHttpServer>> Create(const HttpServerOptions& options);
  ~HardenedHttpServer() override;

  /// Binds (port 0: any free port) and sets the backlog; the bound port or UNAVAILABLE.
  Result<int> Bind(const std::string& host, int port);
  bool tls() const { return ssl_ctx_ != nullptr; }

  /// On the calling handler's connection: the request (headers and body) is read; lift the
  /// request deadline.
  static void RequestRead();
  /// On the calling handler's connection: close it after this response.
  static void CloseAfterResponse();

  struct Connection;  ///< one connection's stream and deadlines (http_server.cpp)

 private:
  explicit HardenedHttpServer(HttpServerOptions options);
  bool process_and_close_socket(socket_t sock) override;

  HttpServerOptions options_;
  ssl_ctx_st* ssl_ctx_ = nullptr;  ///< owned SSL_CTX; null for plain HTTP
};

}  // namespace vlma::server
