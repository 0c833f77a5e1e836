// Hostile HTTP and gRPC clients against a real Transport (a small fake service behind it):
// slow and idle connections cannot starve /healthz, request framing that proxies could read
// differently is refused, bodies are counted as they arrive (chunked too), cross-site pages
// and DNS rebinding are refused, the backlog is large; TLS and mutual TLS with certificates
// made by the openssl command.
#include <arpa/inet.h>
#include <grpcpp/create_channel.h>
#include <grpcpp/security/credentials.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <thread>
#include <vector>

#include "server/transport.h"  // (brings httplib, with its <resolv.h> macro undone)
#include "vlma/v1/vlma.grpc.pb.h"

namespace vlma::server {
namespace {

namespace v1 = ::vlma::v1;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

/// GetAsset answers, WatchJob streams until the client goes away.
class TinyService final : public v1::AlignmentService::Service {
 public:
  grpc::Status GetAsset(grpc::ServerContext*, const v1::GetAssetRequest* r, v1::Asset* out) override {
    out->set_name(r->name());
    return grpc::Status::OK;
  }
  grpc::Status CreateAsset(grpc::ServerContext*, const v1::CreateAssetRequest* r, v1::Asset* out) override {
    out->set_name(r->name());
    return grpc::Status::OK;
  }
  grpc::Status WatchJob(grpc::ServerContext* ctx, const v1::WatchJobRequest* r,
                        grpc::ServerWriter<v1::JobEvent>* writer) override {
    v1::JobEvent e;
    e.mutable_job()->set_job_id(r->job_id());
    writer->Write(e);
    while (!ctx->IsCancelled()) std::this_thread::sleep_for(std::chrono::milliseconds(50));
    return grpc::Status::CANCELLED;
  }
};

TransportOptions Options() {
  TransportOptions o;
  o.grpc_address = "127.0.0.1:0";
  o.http_address = "127.0.0.1:0";
  o.max_request_body_bytes = 64 * 1024;
  o.shutdown_grace = std::chrono::milliseconds(500);
  o.http.request_timeout = std::chrono::milliseconds(1500);
  o.http.idle_timeout = std::chrono::milliseconds(1500);
  o.grpc_handshake_timeout = std::chrono::milliseconds(1500);
  return o;
}

/// A raw TCP client: what httplib::Client would never send.
class Raw {
 public:
  explicit Raw(int port) {
    fd_ = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(static_cast<std::uint16_t>(port));
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    connected_ = ::connect(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
  }
  ~Raw() {
    if (fd_ >= 0) ::close(fd_);
  }
  bool connected() const { return connected_; }
  bool Send(const std::string& bytes) { return ::send(fd_, bytes.data(), bytes.size(), MSG_NOSIGNAL) == static_cast<ssize_t>(bytes.size()); }
  /// Everything until the peer closes or `wait` passes without data.
  std::string Read(std::chrono::milliseconds wait = std::chrono::milliseconds(3000)) {
    std::string out;
    char buf[4096];
    for (;;) {
      pollfd p{fd_, POLLIN, 0};
      if (::poll(&p, 1, static_cast<int>(wait.count())) <= 0) break;
      const ssize_t n = ::recv(fd_, buf, sizeof buf, 0);
      if (n <= 0) {
        closed_ = true;
        break;
      }
      out.append(buf, static_cast<size_t>(n));
    }
    return out;
  }
  /// The peer closed the connection (a read returns 0 or fails) within `wait`.
  bool ClosedWithin(std::chrono::milliseconds wait) {
    const auto deadline = Clock::now() + wait;
    while (Clock::now() < deadline) {
      pollfd p{fd_, POLLIN, 0};
      if (::poll(&p, 1, 50) > 0) {
        char c;
        const ssize_t n = ::recv(fd_, &c, 1, MSG_DONTWAIT);
        if (n <= 0) return true;
      }
    }
    return false;
  }
  bool closed() const { return closed_; }
  bool Readable() {
    pollfd p{fd_, POLLIN, 0};
    return ::poll(&p, 1, 0) > 0;
  }

 private:
  int fd_ = -1;
  bool connected_ = false;
  bool closed_ = false;
};

int StatusOf(const std::string& response) {
  if (response.rfind("HTTP/1.1 ", 0) != 0) return 0;
  return std::atoi(response.c_str() + 9);
}

class Hardening : public ::testing::Test {
 protected:
  void Start(TransportOptions o = Options()) {
    auto t = Transport::Start(o, &service_);
    ASSERT_TRUE(t.ok()) << t.status().ToString();
    transport_ = std::move(*t);
    port_ = transport_->http_port();
  }
  void TearDown() override {
    if (transport_) transport_->Shutdown();
  }
  /// GET /healthz on a fresh connection: the status and how long it took.
  std::pair<int, double> Healthz() {
    const auto start = Clock::now();
    httplib::Client c("127.0.0.1", port_);
    c.set_connection_timeout(5, 0);
    c.set_read_timeout(5, 0);
    auto r = c.Get("/healthz");
    return {r ? r->status : -1, std::chrono::duration<double>(Clock::now() - start).count()};
  }
  std::string Request(const std::string& raw) {
    Raw c(port_);
    EXPECT_TRUE(c.connected());
    c.Send(raw);
    return c.Read();
  }

  TinyService service_;
  std::unique_ptr<Transport> transport_;
  int port_ = 0;
};

// ---------------------------------------------------------------- slow and idle clients

TEST_F(Hardening, HealthzAnswersWithinASecondWhileHundredsOfSlowConnectionsAreOpen) {
  Start();
  std::vector<std::unique_ptr<Raw>> idle, dripping;
  for (int i = 0; i < 120; ++i) idle.push_back(std::make_unique<Raw>(port_));  // connect, send nothing
  for (int i = 0; i < 120; ++i) {  // headers a byte at a time
    dripping.push_back(std::make_unique<Raw>(port_));
    dripping.back()->Send("G");
  }
  std::atomic<int> streaming{0};
  std::vector<std::thread> watchers;
  for (int i = 0; i < 60; ++i) {  // long-lived watch streams (curl -N .../jobs/J:watch)
    watchers.emplace_back([this, &streaming] {
      httplib::Client c("127.0.0.1", port_);
      c.set_read_timeout(60, 0);
      bool counted = false;
      c.Get("/v1/jobs/7:watch", [&](const char*, size_t) {
        if (!counted) ++streaming;
        counted = true;
        return true;  // keep the stream open
      });
    });
  }
  const auto wait_streams = Clock::now() + std::chrono::seconds(20);
  while (streaming < 60 && Clock::now() < wait_streams) std::this_thread::sleep_for(std::chrono::milliseconds(20));
  EXPECT_EQ(streaming.load(), 60);
  const auto until = Clock::now() + std::chrono::milliseconds(1000);
  int polls = 0;
  double worst = 0;
  while (Clock::now() < until) {
    for (auto& d : dripping) d->Send("E");  // keep dripping
    const auto [status, seconds] = Healthz();
    EXPECT_EQ(status, 200);
    worst = std::max(worst, seconds);
    ++polls;
  }
  EXPECT_LT(worst, 1.0) << "/healthz took " << worst << " s with 300 connections open";
  EXPECT_GT(polls, 3);
  // Slow-header and idle connections are cut once their deadlines pass (1.5 s here).
  size_t cut = 0, idle_cut = 0;
  for (auto& d : dripping) cut += d->ClosedWithin(std::chrono::milliseconds(2500)) ? 1 : 0;
  for (auto& d : idle) idle_cut += d->ClosedWithin(std::chrono::milliseconds(2500)) ? 1 : 0;
  EXPECT_EQ(cut, dripping.size()) << "slow-header connections must not live forever";
  EXPECT_EQ(idle_cut, idle.size());
  EXPECT_EQ(Healthz().first, 200);
  transport_->Shutdown();  // ends the watch streams
  for (auto& t : watchers) t.join();
}

TEST_F(Hardening, TheListenBacklogIsNotFive) {
  Start();
  if (std::system("command -v ss > /dev/null 2>&1") != 0) GTEST_SKIP() << "ss (iproute2) is not installed";
  const fs::path out = fs::temp_directory_path() / ("vlma_backlog_" + std::to_string(::getpid()));
  const std::string cmd = "ss -ltnH 'sport = :" + std::to_string(port_) + "' > " + out.string();
  ASSERT_EQ(std::system(cmd.c_str()), 0);
  std::ifstream in(out);
  std::string state, recv_q, send_q;
  in >> state >> recv_q >> send_q;
  fs::remove(out);
  EXPECT_GE(std::atoi(send_q.c_str()), 128) << "listen backlog (ss Send-Q) " << send_q;
}

TEST_F(Hardening, GrpcConnectionsThatNeverHandshakeAreClosed) {
  Start();
  Raw c(transport_->grpc_port());
  ASSERT_TRUE(c.connected());
  EXPECT_TRUE(c.ClosedWithin(std::chrono::milliseconds(4000)));
}

// ---------------------------------------------------------------- framing and bodies

TEST_F(Hardening, ChunkedBodiesCountAgainstTheLimit) {
  Start();
  Raw c(port_);
  ASSERT_TRUE(c.connected());
  ASSERT_TRUE(c.Send("POST /v1/assets HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                     "Transfer-Encoding: chunked\r\n\r\n"));
  const std::string piece(16 * 1024, ' ');
  char size[16];
  std::snprintf(size, sizeof size, "%zx\r\n", piece.size());
  for (int i = 0; i < 200 && !c.Readable(); ++i) {  // up to 3.2 MB against a 64 KiB limit, until it answers
    if (!c.Send(size + piece + "\r\n")) break;
  }
  const std::string reply = c.Read();
  EXPECT_EQ(StatusOf(reply), 413) << reply.substr(0, 200);
  EXPECT_NE(reply.find("RESOURCE_EXHAUSTED"), std::string::npos);
  EXPECT_TRUE(c.closed()) << "the connection closes: the rest of the body is not read";
  // A small chunked JSON body is served.
  const std::string ok = Request("POST /v1/assets HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                                 "Transfer-Encoding: chunked\r\nConnection: close\r\n\r\n"
                                 "10\r\n{\"name\": \"a12\"} \r\n0\r\n\r\n");
  EXPECT_EQ(StatusOf(ok), 200) << ok;
}

TEST_F(Hardening, AmbiguousFramingIsRefused) {
  Start();
  const std::string head = "POST /v1/assets HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n";
  const std::string body = "{\"name\":\"x\"}";
  struct Row {
    const char* what;
    std::string request;
    int status;
  };
  const std::vector<Row> rows = {
      {"two Content-Length", head + "Content-Length: 12\r\nContent-Length: 12\r\n\r\n" + body, 400},
      {"conflicting Content-Length", head + "Content-Length: 12\r\nContent-Length: 5\r\n\r\n" + body, 400},
      {"Content-Length and Transfer-Encoding", head + "Content-Length: 12\r\nTransfer-Encoding: chunked\r\n\r\n" + body,
       400},
      {"Transfer-Encoding gzip", head + "Transfer-Encoding: gzip, chunked\r\n\r\n", 400},
      {"Content-Length not a number", head + "Content-Length: 12abc\r\n\r\n" + body, 400},
      {"GET with a body", "GET /v1/assets/x HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 2\r\n\r\n{}", 400},
      {"declared body above the limit", head + "Content-Length: 999999999\r\n\r\n", 413},
  };
  for (const Row& r : rows) {
    const std::string reply = Request(r.request);
    EXPECT_EQ(StatusOf(reply), r.status) << r.what << ": " << reply.substr(0, 300);
  }
}

TEST_F(Hardening, OnlyJsonBodiesReachTheApi) {
  Start();
  httplib::Client c("127.0.0.1", port_);
  for (const char* type : {"text/plain", "application/x-www-form-urlencoded", "multipart/form-data; boundary=x"}) {
    auto r = c.Post("/v1/assets", R"({"name":"x"})", type);
    ASSERT_TRUE(r);
    EXPECT_EQ(r->status, 415) << type;
  }
  auto none = c.Post("/v1/jobs/3:cancel", httplib::Headers{}, "", "");
  ASSERT_TRUE(none);
  EXPECT_EQ(none->status, 415) << "a body-less POST without a type is a simple cross-site request";
  auto json = c.Post("/v1/assets", R"({"name":"x"})", "application/json; charset=utf-8");
  ASSERT_TRUE(json);
  EXPECT_EQ(json->status, 200) << json->body;
}

// ---------------------------------------------------------------- who is asking

TEST_F(Hardening, ForeignHostsAndOriginsAreRefused) {
  TransportOptions o = Options();
  o.allowed_origins = {"https://ops.agency.example"};
  o.public_hosts = {"vlma.agency.example"};
  Start(o);
  const auto get = [&](const std::string& host, const std::string& extra = "") {
    return Request("GET /v1/assets/x HTTP/1.1\r\nHost: " + host + "\r\n" + extra + "Connection: close\r\n\r\n");
  };
  EXPECT_EQ(StatusOf(get("evil.example")), 403) << "DNS rebinding: a page of evil.example resolved to us";
  EXPECT_EQ(StatusOf(get("127.0.0.1:" + std::to_string(port_))), 200);
  EXPECT_EQ(StatusOf(get("localhost")), 200);
  EXPECT_EQ(StatusOf(get("VLMA.agency.example:8443")), 200) << "--public-host, any port, any case";
  EXPECT_EQ(StatusOf(Request("GET /healthz HTTP/1.1\r\nHost: 10.1.2.3\r\nConnection: close\r\n\r\n")), 200)
      << "probes may use any address";

  const std::string post = "POST /v1/assets HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\n"
                           "Content-Length: 12\r\nConnection: close\r\n";
  const std::string body = "\r\n\r\n{\"name\":\"x\"}";
  EXPECT_EQ(StatusOf(Request(post + "Origin: https://evil.example" + body)), 403);
  const std::string allowed = Request(post + "Origin: https://ops.agency.example" + body);
  EXPECT_EQ(StatusOf(allowed), 200);
  EXPECT_NE(allowed.find("Access-Control-Allow-Origin: https://ops.agency.example"), std::string::npos) << allowed;
  EXPECT_EQ(StatusOf(Request(post + "Origin: http://localhost" + body)), 200) << "the server's own origin";
  const std::string preflight =
      Request("OPTIONS /v1/assets HTTP/1.1\r\nHost: localhost\r\nOrigin: https://ops.agency.example\r\n"
              "Access-Control-Request-Method: POST\r\nConnection: close\r\n\r\n");
  EXPECT_EQ(StatusOf(preflight), 204) << preflight;
  EXPECT_NE(preflight.find("Access-Control-Allow-Headers: Authorization, Content-Type"), std::string::npos);
  EXPECT_EQ(StatusOf(Request("OPTIONS /v1/assets HTTP/1.1\r\nHost: localhost\r\nOrigin: https://evil.example\r\n"
                             "Connection: close\r\n\r\n")),
            403);
}

// ---------------------------------------------------------------- TLS

/// A CA, a server certificate for localhost / 127.0.0.1, a client certificate, and a second
/// CA that signed nothing here: made by the openssl command.
struct Pki {
  fs::path dir;
  bool ok = false;
  fs::path ca() const { return dir / "ca.pem"; }
  fs::path other_ca() const { return dir / "other-ca.pem"; }
};

std::string ReadAll(const fs::path& p) {
  std::ifstream in(p);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

Pki MakePki() {
  Pki k;
  k.dir = fs::temp_directory_path() / ("vlma_pki_" + std::to_string(::getpid()));
  fs::remove_all(k.dir);
  fs::create_directories(k.dir);
  const std::string d = k.dir.string();
  const std::string ec = " -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes";
  { std::ofstream(k.dir / "san.cnf") << "subjectAltName=DNS:localhost,IP:127.0.0.1\n"; }
  const std::string script =
      "set -e; cd " + d + ";" +
      "openssl req -x509" + ec + " -keyout ca.key -out ca.pem -days 2 -subj /CN=vlma-test-ca;" +
      "openssl req -x509" + ec + " -keyout other-ca.key -out other-ca.pem -days 2 -subj /CN=other-ca;" +
      "openssl req" + ec + " -keyout server.key -out server.csr -subj /CN=localhost;" +
      "openssl x509 -req -in server.csr -CA ca.pem -CAkey ca.key -CAcreateserial -out server.pem -days 2 "
      "-extfile san.cnf;" +
      "openssl req" + ec + " -keyout client.key -out client.csr -subj /CN=inspector;" +
      "openssl x509 -req -in client.csr -CA ca.pem -CAkey ca.key -CAcreateserial -out client.pem -days 2;" +
      "openssl req" + ec + " -keyout rogue.key -out rogue.csr -subj /CN=rogue;" +
      "openssl x509 -req -in rogue.csr -CA other-ca.pem -CAkey other-ca.key -CAcreateserial -out rogue.pem -days 2";
  k.ok = std::system(("sh -c '" + script + "' > " + d + "/openssl.log 2>&1").c_str()) == 0;
  return k;
}

class Tls : public Hardening {
 protected:
  void SetUp() override {
    if (std::system("command -v openssl > /dev/null 2>&1") != 0) GTEST_SKIP() << "the openssl command is not installed";
    pki_ = MakePki();
    ASSERT_TRUE(pki_.ok) << ReadAll(pki_.dir / "openssl.log");
  }
  void TearDown() override {
    Hardening::TearDown();
    fs::remove_all(pki_.dir);
  }
  void StartTls(bool mutual) {
    TransportOptions o = Options();
    o.tls_cert_file = (pki_.dir / "server.pem").string();
    o.tls_key_file = (pki_.dir / "server.key").string();
    if (mutual) o.tls_client_ca_file = pki_.ca().string();
    Start(o);
  }
  grpc::Status GrpcGet(const fs::path& ca, const std::string& cert = "", const std::string& key = "") {
    grpc::SslCredentialsOptions ssl;
    ssl.pem_root_certs = ReadAll(ca);
    if (!cert.empty()) {
      ssl.pem_cert_chain = ReadAll(pki_.dir / cert);
      ssl.pem_private_key = ReadAll(pki_.dir / key);
    }
    auto stub = v1::AlignmentService::NewStub(
        grpc::CreateChannel("localhost:" + std::to_string(transport_->grpc_port()), grpc::SslCredentials(ssl)));
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
    v1::GetAssetRequest r;
    r.set_name("tls");
    v1::Asset a;
    return stub->GetAsset(&ctx, r, &a);
  }
  int HttpsGet(const fs::path& ca, const std::string& cert = "", const std::string& key = "") {
    std::unique_ptr<httplib::SSLClient> c =
        cert.empty() ? std::make_unique<httplib::SSLClient>("localhost", port_)
                     : std::make_unique<httplib::SSLClient>("localhost", port_, (pki_.dir / cert).string(),
                                                            (pki_.dir / key).string());
    c->set_ca_cert_path(ca.string().c_str());
    c->enable_server_certificate_verification(true);
    c->set_connection_timeout(5, 0);
    c->set_read_timeout(5, 0);
    auto r = c->Get("/v1/assets/tls");
    return r ? r->status : -1;
  }
  Pki pki_;
};

TEST_F(Tls, GrpcAndHttpsWithTheRightCaOnly) {
  StartTls(false);
  const grpc::Status good = GrpcGet(pki_.ca());
  EXPECT_TRUE(good.ok()) << good.error_message();
  EXPECT_EQ(GrpcGet(pki_.other_ca()).error_code(), grpc::StatusCode::UNAVAILABLE) << "a client with the wrong CA";
  EXPECT_EQ(HttpsGet(pki_.ca()), 200);
  EXPECT_EQ(HttpsGet(pki_.other_ca()), -1) << "the wrong CA: the handshake fails";
  httplib::Client plain("127.0.0.1", port_);
  plain.set_read_timeout(3, 0);
  auto r = plain.Get("/healthz");
  EXPECT_FALSE(r && r->status == 200) << "plain HTTP to the HTTPS listener";
  // A TLS handshake that never comes is cut off like a slow request.
  Raw silent(port_);
  EXPECT_TRUE(silent.ClosedWithin(std::chrono::milliseconds(4000)));
}

TEST_F(Tls, MutualTlsNeedsAClientCertificateOfTheCa) {
  StartTls(true);
  EXPECT_NE(GrpcGet(pki_.ca()).error_code(), grpc::StatusCode::OK) << "no client certificate";
  const grpc::Status with = GrpcGet(pki_.ca(), "client.pem", "client.key");
  EXPECT_TRUE(with.ok()) << with.error_message();
  EXPECT_NE(GrpcGet(pki_.ca(), "rogue.pem", "rogue.key").error_code(), grpc::StatusCode::OK) << "another CA's client";
  EXPECT_EQ(HttpsGet(pki_.ca()), -1);
  EXPECT_EQ(HttpsGet(pki_.ca(), "client.pem", "client.key"), 200);
  EXPECT_EQ(HttpsGet(pki_.ca(), "rogue.pem", "rogue.key"), -1);
}

}  // namespace
}  // namespace vlma::server
