#include "server/http_server.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <openssl/err.h>
#include <openssl/ssl.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <condition_variable>
#include <deque>
#include <functional>
#include <mutex>
#include <thread>

namespace vlma::server {

using Clock = std::chrono::steady_clock;

namespace {

/// A pool whose threads are made when work arrives and none is idle (up to `max`), and
/// end after a minute without work. Connections beyond `max` wait in the queue.
class GrowingPool final : public httplib::TaskQueue {
 public:
  explicit GrowingPool(size_t max) : max_(max) {}
  ~GrowingPool() override { shutdown(); }

  void enqueue(std::function<void()> fn) override {
    std::unique_lock lock(mu_);
    jobs_.push_back(std::move(fn));
    if (idle_ == 0 && threads_ < max_) {
      ++threads_;
      std::thread([this] { Work(); }).detach();
    }
    cv_.notify_one();
  }

  void shutdown() override {
    std::unique_lock lock(mu_);
    stopping_ = true;
    cv_.notify_all();
    done_cv_.wait(lock, [this] { return threads_ == 0; });
  }

 private:
  void Work() {
    std::unique_lock lock(mu_);
    for (;;) {
      ++idle_;
      const bool got = cv_.wait_for(lock, std::chrono::seconds(60), [this] { return stopping_ || !jobs_.empty(); });
      --idle_;
      if (jobs_.empty() && (stopping_ || !got)) break;  // (queued work is done even when stopping)
      std::function<void()> fn = std::move(jobs_.front());
      jobs_.pop_front();
      lock.unlock();
      fn();
      lock.lock();
    }
    --threads_;
    done_cv_.notify_all();
  }

  const size_t max_;
  std::mutex mu_;
  std::condition_variable cv_, done_cv_;
  std::deque<std::function<void()>> jobs_;
  size_t threads_ = 0, idle_ = 0;
  bool stopping_ = false;
};

void SetNonBlocking(int fd) {
  const int flags = ::fcntl(fd, F_GETFL, 0);
  if (flags >= 0) ::fcntl(fd, F_SETFL, flags | O_NONBLOCK);
}

void AddressOf(const sockaddr_storage& a, std::string* ip, int* port) {
  char buf[INET6_ADDRSTRLEN] = {};
  if (a.ss_family == AF_INET) {
    const auto* v4 = reinterpret_cast<const sockaddr_in*>(&a);
    ::inet_ntop(AF_INET, &v4->sin_addr, buf, sizeof buf);
    *port = ntohs(v4->sin_port);
  } else if (a.ss_family == AF_INET6) {
    const auto* v6 = reinterpret_cast<const sockaddr_in6*>(&a);
    ::inet_ntop(AF_INET6, &v6->sin6_addr, buf, sizeof buf);
    *port = ntohs(v6->sin6_port);
  }
  *ip = buf;
}

std::string SslErrors() {
  std::string out;
  while (const unsigned long e = ERR_get_error()) {
    char buf[256];
    ERR_error_string_n(e, buf, sizeof buf);
    out += (out.empty() ? "" : "; ") + std::string(buf);
  }
  return out.empty() ? "unknown OpenSSL error" : out;
}

}  // namespace

/// One connection: a non-blocking socket (and its TLS session), read under the request
/// deadline while a request is being read, written under the per-write timeout.
struct HardenedHttpServer::Connection final : public httplib::Stream {
  Connection(int fd, SSL* ssl, const HttpServerOptions& o, const std::atomic<socket_t>* listening)
      : fd_(fd), ssl_(ssl), options_(o), listening_(listening) {}

  /// A new request begins now: its line, headers and body must keep the deadline.
  void StartRequest() {
    reading_ = true;
    request_start_ = Clock::now();
    request_bytes_ = 0;
  }
  void RequestRead() { reading_ = false; }

  bool is_readable() const override { return ssl_ != nullptr && SSL_pending(ssl_) > 0; }
  bool is_writable() const override { return Wait(POLLOUT, Clock::now() + options_.io_timeout); }

  ssize_t read(char* ptr, size_t size) override {
    for (;;) {
      const ssize_t n = ssl_ != nullptr ? TlsRead(ptr, size) : ::recv(fd_, ptr, size, 0);
      if (n > 0) {
        request_bytes_ += static_cast<size_t>(n);
        return n;
      }
      if (n == 0) return 0;
      if (n < 0 && errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR) return -1;
      if (!Wait(want_write_ ? POLLOUT : POLLIN, ReadDeadline())) return -1;
    }
  }

  ssize_t write(const char* ptr, size_t size) override {
    const auto deadline = Clock::now() + options_.io_timeout;
    for (;;) {
      const ssize_t n = ssl_ != nullptr ? TlsWrite(ptr, size) : ::send(fd_, ptr, size, MSG_NOSIGNAL);
      if (n >= 0) return n;
      if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR) return -1;
      if (!Wait(want_read_ ? POLLIN : POLLOUT, deadline)) return -1;
    }
  }

  void get_remote_ip_and_port(std::string& ip, int& port) const override {
    sockaddr_storage a{};
    socklen_t len = sizeof a;
    if (::getpeername(fd_, reinterpret_cast<sockaddr*>(&a), &len) == 0) AddressOf(a, &ip, &port);
  }
  void get_local_ip_and_port(std::string& ip, int& port) const override {
    sockaddr_storage a{};
    socklen_t len = sizeof a;
    if (::getsockname(fd_, reinterpret_cast<sockaddr*>(&a), &len) == 0) AddressOf(a, &ip, &port);
  }
  socket_t socket() const override { return fd_; }

  /// Waits until the next request's first byte arrives (true), idle_timeout passes or the
  /// server stops listening.
  bool WaitForRequest() const {
    if (is_readable()) return true;
    const auto deadline = Clock::now() + options_.idle_timeout;
    while (*listening_ != INVALID_SOCKET) {
      const auto slice = std::min(deadline, Clock::now() + std::chrono::milliseconds(200));
      if (Wait(POLLIN, slice)) return true;
      if (Clock::now() >= deadline) return false;
    }
    return false;
  }

  /// TLS handshake under the request deadline.
  bool Handshake() {
    StartRequest();
    for (;;) {
      const int rc = SSL_accept(ssl_);
      if (rc == 1) return true;
      const int e = SSL_get_error(ssl_, rc);
      if (e != SSL_ERROR_WANT_READ && e != SSL_ERROR_WANT_WRITE) return false;
      if (!Wait(e == SSL_ERROR_WANT_READ ? POLLIN : POLLOUT, ReadDeadline())) return false;
    }
  }

  bool close_after_response = false;

 private:
  Clock::time_point ReadDeadline() const {
    if (!reading_) return Clock::now() + options_.io_timeout;
    const auto grace = std::chrono::duration<double>(static_cast<double>(request_bytes_) / options_.min_body_rate);
    return request_start_ + options_.request_timeout + std::chrono::duration_cast<Clock::duration>(grace);
  }

  bool Wait(short events, Clock::time_point deadline) const {
    for (;;) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now()).count();
      if (left <= 0) return false;
      pollfd p{fd_, events, 0};
      const int rc = ::poll(&p, 1, static_cast<int>(std::min<long long>(left, 1000)));
      if (rc > 0) return (p.revents & (events | POLLHUP | POLLERR)) != 0;
      if (rc < 0 && errno != EINTR) return false;
    }
  }

  ssize_t TlsRead(char* ptr, size_t size) {
    want_write_ = false;
    const int n = SSL_read(ssl_, ptr, static_cast<int>(std::min<size_t>(size, 1 << 30)));
    if (n > 0) return n;
    const int e = SSL_get_error(ssl_, n);
    if (e == SSL_ERROR_ZERO_RETURN) return 0;
    if (e == SSL_ERROR_WANT_READ || e == SSL_ERROR_WANT_WRITE) {
      want_write_ = e == SSL_ERROR_WANT_WRITE;
      errno = EAGAIN;
      return -1;
    }
    errno = EIO;
    return -1;
  }

  ssize_t TlsWrite(const char* ptr, size_t size) {
    want_read_ = false;
    if (size == 0) return 0;
    const int n = SSL_write(ssl_, ptr, static_cast<int>(std::min<size_t>(size, 1 << 30)));
    if (n > 0) return n;
    const int e = SSL_get_error(ssl_, n);
    if (e == SSL_ERROR_WANT_READ || e == SSL_ERROR_WANT_WRITE) {
      want_read_ = e == SSL_ERROR_WANT_READ;
      errno = EAGAIN;
      return -1;
    }
    errno = EIO;
    return -1;
  }

  int fd_;
  SSL* ssl_;
  const HttpServerOptions& options_;
  const std::atomic<socket_t>* listening_;
  bool reading_ = false;
  bool want_read_ = false, want_write_ = false;
  Clock::time_point request_start_{};
  size_t request_bytes_ = 0;
};

namespace {
thread_local HardenedHttpServer::Connection* tls_connection = nullptr;
}  // namespace

Status HttpServerOptions::Validate() const {
  if (max_connections < 1 || max_connections > 65536) {
    return InvalidArgument("HttpServerOptions.max_connections must be in [1, 65536]");
  }
  if (request_timeout.count() <= 0 || idle_timeout.count() <= 0 || io_timeout.count() <= 0) {
    return InvalidArgument("HttpServerOptions timeouts must be > 0");
  }
  if (!(min_body_rate > 0)) return InvalidArgument("HttpServerOptions.min_body_rate must be > 0");
  if (max_requests_per_connection < 1) {
    return InvalidArgument("HttpServerOptions.max_requests_per_connection must be >= 1");
  }
  if (tls_cert_file.empty() != tls_key_file.empty()) {
    return InvalidArgument("TLS needs both a certificate and a private key file");
  }
  if (!tls_client_ca_file.empty() && tls_cert_file.empty()) {
    return InvalidArgument("a client CA (mutual TLS) needs the server's certificate and key too");
  }
  return Status::Ok();
}

HardenedHttpServer::HardenedHttpServer(HttpServerOptions options) : options_(std::move(options)) {
  const size_t max = static_cast<size_t>(options_.max_connections);
  new_task_queue = [max] { return new GrowingPool(max); };
}

HardenedHttpServer::~HardenedHttpServer() {
  if (ssl_ctx_ != nullptr) SSL_CTX_free(ssl_ctx_);
}

Result<std::unique_ptr<HardenedHttpServer>> HardenedHttpServer::Create(const HttpServerOptions& options) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  std::unique_ptr<HardenedHttpServer> s(new HardenedHttpServer(options));
  if (options.tls_cert_file.empty()) return s;
  SSL_CTX* ctx = SSL_CTX_new(TLS_server_method());
  if (ctx == nullptr) return Internal("cannot create a TLS context: " + SslErrors());
  s->ssl_ctx_ = ctx;
  SSL_CTX_set_min_proto_version(ctx, TLS1_2_VERSION);
  SSL_CTX_set_options(ctx, SSL_OP_NO_COMPRESSION | SSL_OP_NO_RENEGOTIATION);
  if (SSL_CTX_use_certificate_chain_file(ctx, options.tls_cert_file.c_str()) != 1) {
    return InvalidArgument("TLS certificate '" + options.tls_cert_file + "' cannot be used: " + SslErrors());
  }
  if (SSL_CTX_use_PrivateKey_file(ctx, options.tls_key_file.c_str(), SSL_FILETYPE_PEM) != 1 ||
      SSL_CTX_check_private_key(ctx) != 1) {
    return InvalidArgument("TLS private key '" + options.tls_key_file + "' cannot be used with the certificate: " +
                           SslErrors());
  }
  if (!options.tls_client_ca_file.empty()) {
    if (SSL_CTX_load_verify_locations(ctx, options.tls_client_ca_file.c_str(), nullptr) != 1) {
      return InvalidArgument("TLS client CA '" + options.tls_client_ca_file + "' cannot be used: " + SslErrors());
    }
    SSL_CTX_set_verify(ctx, SSL_VERIFY_PEER | SSL_VERIFY_FAIL_IF_NO_PEER_CERT, nullptr);
  }
  return s;
}

Result<int> HardenedHttpServer::Bind(const std::string& host, int port) {
  const int got = port == 0 ? bind_to_any_port(host) : (bind_to_port(host, port) ? port : -1);
  if (got <= 0) return Unavailable("cannot bind the HTTP server to " + host + ":" + std::to_string(port) + " (in use?)");
  // httplib listens with a backlog of 5; a second listen() raises it.
  ::listen(svr_sock_, SOMAXCONN);
  return got;
}

void HardenedHttpServer::RequestRead() {
  if (tls_connection != nullptr) tls_connection->RequestRead();
}

void HardenedHttpServer::CloseAfterResponse() {
  if (tls_connection != nullptr) tls_connection->close_after_response = true;
}

bool HardenedHttpServer::process_and_close_socket(socket_t sock) {
  SetNonBlocking(sock);
  int one = 1;
  ::setsockopt(sock, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
  SSL* ssl = nullptr;
  if (ssl_ctx_ != nullptr) {
    ssl = SSL_new(ssl_ctx_);
    if (ssl != nullptr) SSL_set_fd(ssl, sock);
  }
  Connection conn(sock, ssl, options_, &svr_sock_);
  bool ok = ssl_ctx_ == nullptr || (ssl != nullptr && conn.Handshake());
  tls_connection = &conn;
  for (int served = 0; ok && svr_sock_ != INVALID_SOCKET && served < options_.max_requests_per_connection; ++served) {
    if (!conn.WaitForRequest()) break;
    conn.StartRequest();
    bool closed = false;
    const bool last = served + 1 == options_.max_requests_per_connection;
    ok = process_request(conn, last, closed, [ssl](httplib::Request& req) { req.ssl = ssl; });
    if (closed || conn.close_after_response) break;
  }
  tls_connection = nullptr;
  if (ssl != nullptr) {
    SSL_shutdown(ssl);
    SSL_free(ssl);
  }
  if (conn.close_after_response) {
    // Lingering close: the client may still be sending the body we refused; closing now
    // would reset the connection and could destroy our answer before it reads it.
    ::shutdown(sock, SHUT_WR);
    const auto until = Clock::now() + std::chrono::seconds(1);
    char drain[16384];
    size_t drained = 0;
    while (Clock::now() < until && drained < (8u << 20)) {
      pollfd p{sock, POLLIN, 0};
      if (::poll(&p, 1, 100) <= 0) continue;
      const ssize_t n = ::recv(sock, drain, sizeof drain, 0);
      if (n <= 0) break;
      drained += static_cast<size_t>(n);
    }
  }
  ::shutdown(sock, SHUT_RDWR);
  ::close(sock);
  return ok;
}

}  // namespace vlma::server
