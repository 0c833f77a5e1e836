#pragma once
// The end-to-end harness of the server tests (service_test, access_test, hardening_test,
// bad_input_test): directories built once across test processes (gtest_discover_tests runs
// each test in its own), the real service behind a real Transport on loopback ports, and
// upload / job helpers over its gRPC stub.

#include <fcntl.h>
#include <grpcpp/create_channel.h>
#include <grpcpp/security/credentials.h>
#include <grpcpp/support/server_interceptor.h>
#include <gtest/gtest.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "server/auth.h"
#include "server/service.h"
#include "server/tar.h"
#include "server/transport.h"
#include "server/uploads.h"
#include "vlma/v1/vlma.grpc.pb.h"

namespace vlma::server::testing_harness {

namespace fs = std::filesystem;
namespace v1 = ::vlma::v1;
using Stub = v1::AlignmentService::Stub;

/// This test binary's identity (mtime + size): cached archives depend on the code.
inline std::string ExeStamp() {
  struct stat st {};
  if (::stat("/proc/self/exe", &st) != 0) return "unknown";
  return std::to_string(static_cast<long long>(st.st_mtim.tv_sec)) + "-" + std::to_string(static_cast<long long>(st.st_size));
}

/// `temp/name`, built once by `build(dir)` across processes (a build that records a gtest
/// failure is not published). Empty path on failure.
inline fs::path CachedDir(const std::string& name, const std::function<void(const fs::path&)>& build) {
  const fs::path root = fs::temp_directory_path();
  const fs::path dir = root / name;
  if (fs::exists(dir / ".complete")) return dir;
  const fs::path lock_path = root / (name + ".lock");
  const int fd = ::open(lock_path.c_str(), O_CREAT | O_RDWR | O_CLOEXEC, 0644);
  if (fd >= 0) ::flock(fd, LOCK_EX);
  fs::path result = dir;
  if (!fs::exists(dir / ".complete")) {
    fs::remove_all(dir);
    const fs::path tmp = root / (name + ".tmp" + std::to_string(::getpid()));
    fs::remove_all(tmp);
    fs::create_directories(tmp);
    build(tmp);
    if (::testing::Test::HasFailure()) {
      fs::remove_all(tmp);
      result.clear();
    } else {
      std::ofstream(tmp / ".complete") << "ok\n";
      fs::rename(tmp, dir);
    }
  }
  if (fd >= 0) {
    ::flock(fd, LOCK_UN);
    ::close(fd);
  }
  return result;
}

/// Removes the per-process temp dirs at the end of the run.
class TempDirs : public ::testing::Environment {
 public:
  static std::vector<fs::path>& dirs() {
    static std::vector<fs::path> d;
    return d;
  }
  void TearDown() override {
    for (const fs::path& p : dirs()) {
      std::error_code ec;
      fs::remove_all(p, ec);
    }
  }
};
inline ::testing::Environment* const kTempDirs = ::testing::AddGlobalTestEnvironment(new TempDirs);

inline fs::path FreshDir(const std::string& name) {
  const fs::path p = fs::temp_directory_path() / ("vlma_service_test_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(p);
  fs::create_directories(p);
  TempDirs::dirs().push_back(p);
  return p;
}

inline std::string ToString(const std::vector<std::uint8_t>& v) { return std::string(v.begin(), v.end()); }

inline std::string TarOf(const fs::path& dir) {
  auto t = WriteTar(dir);
  EXPECT_TRUE(t.ok()) << t.status().ToString();
  return t.ok() ? ToString(*t) : std::string();
}

// ---------------------------------------------------------------- server harness

/// Server options of the tests that are not about access control (tokens are off).
inline ServerOptions NoAuth() {
  ServerOptions o;
  o.auth.required = false;
  return o;
}

class Server {
 public:
  /// Loopback listeners on free ports, a short shutdown grace.
  static TransportOptions Loopback() {
    TransportOptions t;
    t.grpc_address = "127.0.0.1:0";
    t.http_address = "127.0.0.1:0";
    t.shutdown_grace = std::chrono::milliseconds(2000);
    return t;
  }
  /// The service over `data_dir` behind a Transport (with the audit interceptor, as
  /// vlma-server runs it); the stub is an insecure channel to the gRPC port (TLS tests make
  /// their own).
  static std::unique_ptr<Server> Start(const fs::path& data_dir, ServerOptions o = NoAuth(),
                                       TransportOptions t = Loopback()) {
    auto s = std::make_unique<Server>();
    o.data_dir = data_dir;
    auto service = AlignmentServiceImpl::Create(o);
    EXPECT_TRUE(service.ok()) << service.status().ToString();
    if (!service.ok()) return nullptr;
    s->service_ = std::move(service).value();
    Authorizer* auth = s->service_->authorizer();
    t.interceptors = [auth] {
      std::vector<std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>> v;
      v.push_back(MakeAuditInterceptorFactory(auth));
      return v;
    };
    if (o.auth.required) {
      t.authorize_http = [auth](const std::string& header) { return auth->CheckHeader(header, TokenRole::kReader); };
    }
    auto transport = Transport::Start(t, s->service_.get());
    EXPECT_TRUE(transport.ok()) << transport.status().ToString();
    if (!transport.ok()) return nullptr;
    s->transport_ = std::move(transport).value();
    grpc::ChannelArguments args;
    args.SetMaxReceiveMessageSize(64 << 20);
    args.SetMaxSendMessageSize(64 << 20);
    s->stub_ = v1::AlignmentService::NewStub(
        grpc::CreateCustomChannel(s->transport_->grpc_target(), grpc::InsecureChannelCredentials(), args));
    return s;
  }
  ~Server() {
    if (transport_) transport_->Shutdown();
    transport_.reset();
    service_.reset();
  }
  Stub& stub() { return *stub_; }
  int http_port() const { return transport_->http_port(); }
  Transport& transport() { return *transport_; }
  AlignmentServiceImpl& service() { return *service_; }

 private:
  std::unique_ptr<AlignmentServiceImpl> service_;
  std::unique_ptr<Transport> transport_;
  std::unique_ptr<Stub> stub_;
};

inline std::unique_ptr<grpc::ClientContext> Ctx(int seconds = 600, const std::string& token = {}) {
  auto c = std::make_unique<grpc::ClientContext>();
  c->set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(seconds));
  if (!token.empty()) c->AddMetadata("authorization", "Bearer " + token);
  return c;
}

inline grpc::Status CreateAsset(Stub& stub, const std::string& name, v1::Asset* out = nullptr) {
  v1::CreateAssetRequest r;
  r.set_name(name);
  r.set_display_name("Bridge " + name);
  r.set_description("test asset");
  v1::Asset a;
  auto s = stub.CreateAsset(Ctx().get(), r, &a);
  if (out) *out = a;
  return s;
}

inline v1::Upload Begin(Stub& stub, const std::string& asset, const std::string& name, const std::string& tar,
                 grpc::Status* status, const std::string& sha = {}) {
  v1::BeginUploadRequest r;
  r.set_asset(asset);
  r.set_session_name(name);
  r.set_total_bytes(static_cast<std::int64_t>(tar.size()));
  r.set_sha256(sha.empty() ? Sha256Hex(tar) : sha);
  v1::Upload u;
  *status = stub.BeginUpload(Ctx().get(), r, &u);
  return u;
}

inline grpc::Status Chunk(Stub& stub, std::int64_t id, std::int64_t offset, const std::string& data,
                   v1::UploadChunkResponse* out = nullptr, std::optional<std::uint32_t> crc = {}) {
  v1::UploadChunkRequest r;
  r.set_upload_id(id);
  r.set_offset(offset);
  r.set_data(data);
  r.set_crc32(crc ? *crc : Crc32(data));
  v1::UploadChunkResponse resp;
  auto s = stub.UploadChunk(Ctx().get(), r, &resp);
  if (out) *out = resp;
  return s;
}

/// Sends tar[from, to) in chunks.
inline grpc::Status SendRange(Stub& stub, std::int64_t id, const std::string& tar, size_t from, size_t to,
                       size_t chunk = 1 << 20) {
  for (size_t off = from; off < to; off += chunk) {
    auto s = Chunk(stub, id, static_cast<std::int64_t>(off), tar.substr(off, std::min(chunk, to - off)));
    if (!s.ok()) return s;
  }
  return grpc::Status::OK;
}

struct Uploaded {
  grpc::Status status;
  std::int64_t upload_id = 0;
  v1::Session session;
};

inline Uploaded UploadChunked(Stub& stub, const std::string& asset, const std::string& name, const std::string& tar,
                       const std::string& sha = {}, size_t chunk = 1 << 20) {
  Uploaded u;
  v1::Upload up = Begin(stub, asset, name, tar, &u.status, sha);
  if (!u.status.ok()) return u;
  u.upload_id = up.upload_id();
  u.status = SendRange(stub, u.upload_id, tar, 0, tar.size(), chunk);
  if (!u.status.ok()) return u;
  v1::CommitUploadRequest c;
  c.set_upload_id(u.upload_id);
  u.status = stub.CommitUpload(Ctx().get(), c, &u.session);
  return u;
}

inline Uploaded UploadStream(Stub& stub, const std::string& asset, const std::string& name, const std::string& tar) {
  Uploaded u;
  auto ctx = Ctx();
  v1::UploadSessionResponse resp;
  auto writer = stub.UploadSession(ctx.get(), &resp);
  v1::UploadSessionRequest first;
  first.mutable_begin()->set_asset(asset);
  first.mutable_begin()->set_session_name(name);
  first.mutable_begin()->set_total_bytes(static_cast<std::int64_t>(tar.size()));
  first.mutable_begin()->set_sha256(Sha256Hex(tar));
  bool ok = writer->Write(first);
  constexpr size_t kChunk = 1 << 20;
  for (size_t off = 0; ok && off < tar.size(); off += kChunk) {
    v1::UploadSessionRequest m;
    m.mutable_chunk()->set_offset(static_cast<std::int64_t>(off));
    m.mutable_chunk()->set_data(tar.substr(off, kChunk));
    m.mutable_chunk()->set_crc32(Crc32(m.chunk().data()));
    ok = writer->Write(m);
  }
  writer->WritesDone();
  u.status = writer->Finish();
  const auto& md = ctx->GetServerInitialMetadata();
  if (auto it = md.find("x-vlma-upload-id"); it != md.end()) {
    u.upload_id = std::stoll(std::string(it->second.data(), it->second.size()));
  }
  u.session = resp.session();
  EXPECT_EQ(resp.upload().state(), u.status.ok() ? v1::UPLOAD_STATE_COMMITTED : v1::UPLOAD_STATE_UNSPECIFIED);
  return u;
}

/// Watches a job to its final state; the events seen go to *events.
inline v1::Job WatchToEnd(Stub& stub, std::int64_t job_id, std::vector<v1::JobEvent>* events = nullptr) {
  v1::WatchJobRequest r;
  r.set_job_id(job_id);
  auto ctx = Ctx(1200);
  auto reader = stub.WatchJob(ctx.get(), r);
  v1::JobEvent e;
  v1::Job last;
  while (reader->Read(&e)) {
    last = e.job();
    if (events) events->push_back(e);
  }
  auto s = reader->Finish();
  EXPECT_TRUE(s.ok()) << s.error_message();
  return last;
}

inline v1::Job Align(Stub& stub, std::int64_t session_id, grpc::Status* status = nullptr, const std::string& method = {}) {
  v1::AlignSessionRequest r;
  r.set_session_id(session_id);
  r.set_method(method);
  v1::Job j;
  auto s = stub.AlignSession(Ctx().get(), r, &j);
  if (status) *status = s;
  return j;
}

inline size_t StagingEntries(const fs::path& data_dir) {
  size_t n = 0;
  for ([[maybe_unused]] const auto& e : fs::directory_iterator(data_dir / "staging")) ++n;
  return n;
}


}  // namespace vlma::server::testing_harness
