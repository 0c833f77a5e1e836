// End-to-end tests of vlma-server's AlignmentService: the real service behind a real
// Transport on ephemeral loopback ports, driven by a gRPC stub (and httplib for REST), on
// simulated bridge sessions.
//
// gtest_discover_tests runs every test in its own process, so the expensive inputs are
// built once and cached (built under a file lock, published by rename):
//   the simulated sessions                 tests/sim_cache.h, in the build tree's test-data/
//   vlma_service_test_archive_<exe>_<key>/ (temp dir) a data dir with the three sessions uploaded and
//                                          two aligned (keyed also by this binary's mtime,
//                                          since it depends on the code)
// Tests that need an archive copy the cached data dir into their own temp dir.
#include "server/service.h"

#include <fcntl.h>
#include <google/protobuf/util/message_differencer.h>
#include <grpcpp/create_channel.h>
#include <grpcpp/security/credentials.h>
#include <gtest/gtest.h>
#include <httplib.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <fstream>
#include <functional>
#include <sstream>
#include <thread>
#include <tuple>

#include "align/metrics.h"
#include "core/se3.h"
#include "io/calibration.h"
#include "io/trajectory.h"
#include "server/status_map.h"
#include "server/tar.h"
#include "server/transport.h"
#include "server/uploads.h"
#include "sim/simulator.h"
#include "tests/sim_cache.h"
#include "vlma/v1/vlma.grpc.pb.h"
#include "service_harness.h"

namespace vlma::server {
namespace {

namespace fs = std::filesystem;
namespace v1 = ::vlma::v1;
using google::protobuf::util::MessageDifferencer;
using Stub = v1::AlignmentService::Stub;
using namespace testing_harness;  // NOLINT(google-build-using-namespace): the shared harness

constexpr const char* kAsset = "bridge";

// ---------------------------------------------------------------- cached inputs

sim::SimOptions SimSet() {
  sim::SimOptions o;
  o.scene = sim::SceneKind::kBridge;
  o.seed = 21;
  o.sessions = 3;
  o.duration = 15;
  o.routes = {sim::RouteMode::kSame, sim::RouteMode::kSame, sim::RouteMode::kReverse};
  return o;
}
std::string SimKey() { return "bridge_s21_n3_d15_same-same-reverse"; }

fs::path SimDir() {
  static const fs::path dir = [] {
    auto r = test::CachedSimulation(SimSet());
    EXPECT_TRUE(r.ok()) << r.status().ToString();
    return r.ok() ? *r : fs::path();
  }();
  return dir;
}

/// Cached archives of other builds of this test (they are ~250 MB each).
void RemoveStaleArchives(const std::string& keep) {
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(fs::temp_directory_path(), ec)) {
    const std::string n = e.path().filename().string();
    if (n.rfind("vlma_service_test_archive_", 0) == 0 && n.rfind(keep, 0) != 0) fs::remove_all(e.path(), ec);
  }
}

std::vector<v1::Session> Sessions(Stub& stub, const std::string& asset = kAsset) {
  v1::ListSessionsRequest r;
  r.set_asset(asset);
  v1::ListSessionsResponse resp;
  auto s = stub.ListSessions(Ctx().get(), r, &resp);
  EXPECT_TRUE(s.ok()) << s.error_message();
  return {resp.sessions().begin(), resp.sessions().end()};
}

std::int64_t SessionId(Stub& stub, const std::string& name) {
  for (const auto& s : Sessions(stub)) {
    if (s.name() == name) return s.session_id();
  }
  ADD_FAILURE() << "no session " << name;
  return 0;
}

/// Three sessions uploaded (s0, s1 by UploadChunk, s2 by the UploadSession stream), s1 and
/// s2 aligned. Checks every step.
void BuildAlignedArchive(const fs::path& data_dir) {
  const fs::path sim = SimDir();
  ASSERT_FALSE(sim.empty());
  auto server = Server::Start(data_dir);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  ASSERT_TRUE(CreateAsset(stub, kAsset).ok());
  std::int64_t ids[3] = {};
  for (int k = 0; k < 3; ++k) {
    const std::string tar = TarOf(sim / ("session_" + std::to_string(k)));
    const std::string name = "s" + std::to_string(k);
    Uploaded u = k < 2 ? UploadChunked(stub, kAsset, name, tar) : UploadStream(stub, kAsset, name, tar);
    ASSERT_TRUE(u.status.ok()) << name << ": " << u.status.error_message();
    EXPECT_GT(u.upload_id, 0);
    EXPECT_EQ(u.session.name(), name);
    EXPECT_EQ(u.session.scan_count(), 151);
    EXPECT_EQ(u.session.image_count(), 150);
    EXPECT_EQ(u.session.state(), k == 0 ? v1::SESSION_STATE_ROOT : v1::SESSION_STATE_PENDING);
    ids[k] = u.session.session_id();
  }
  for (int k = 1; k < 3; ++k) {
    grpc::Status s;
    v1::Job job = Align(stub, ids[k], &s);
    ASSERT_TRUE(s.ok()) << s.error_message();
    EXPECT_EQ(job.method(), "vlma");
    std::vector<v1::JobEvent> events;
    v1::Job done = WatchToEnd(stub, job.job_id(), &events);
    ASSERT_EQ(done.state(), v1::JOB_STATE_SUCCEEDED) << done.message();
    EXPECT_GE(events.size(), 3u);
    for (size_t i = 1; i < events.size(); ++i) {
      EXPECT_GE(events[i].job().percent() + 1e-9, events[i - 1].job().percent()) << "event " << i;
    }
    v1::GetSessionRequest g;
    g.set_session_id(ids[k]);
    v1::Session session;
    ASSERT_TRUE(stub.GetSession(Ctx().get(), g, &session).ok());
    EXPECT_EQ(session.state(), v1::SESSION_STATE_ALIGNED) << session.message();
    EXPECT_EQ(session.alignment_job_id(), job.job_id());
  }
}

fs::path AlignedArchive() {
  static const fs::path dir = [] {
    const std::string name = "vlma_service_test_archive_" + ExeStamp() + "_" + SimKey();
    return CachedDir(name, [&name](const fs::path& tmp) {
      RemoveStaleArchives(name);
      BuildAlignedArchive(tmp);
    });
  }();
  return dir;
}

/// A private copy of the cached aligned archive.
fs::path AlignedCopy(const std::string& name) {
  const fs::path cache = AlignedArchive();
  EXPECT_FALSE(cache.empty());
  const fs::path dir = FreshDir(name);
  if (!cache.empty()) fs::copy(cache, dir, fs::copy_options::recursive | fs::copy_options::overwrite_existing);
  return dir;
}

// ================================================================ tar

TEST(Tar, RoundTripsASessionDirectory) {
  const fs::path src = FreshDir("tar_src");
  fs::create_directories(src / "scans");
  std::ofstream(src / "trajectory.tum") << "1 0 0 0 0 0 0 1\n";
  std::ofstream(src / "scans" / "1.bin") << std::string(1000, 'x');
  const std::string long_name = "scans/" + std::string(120, '7') + ".bin";  // > 100 bytes: ustar prefix
  std::ofstream(src / long_name) << "y";
  auto bytes = WriteTar(src);
  ASSERT_TRUE(bytes.ok()) << bytes.status().ToString();
  EXPECT_EQ(bytes->size() % 512, 0u);
  auto again = WriteTar(src);
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(*bytes, *again) << "the writer must be deterministic";
  const fs::path tar = FreshDir("tar_file") / "x.tar";
  std::ofstream(tar, std::ios::binary) << ToString(*bytes);
  const fs::path dst = FreshDir("tar_dst");
  auto stats = ExtractTar(tar, dst);
  ASSERT_TRUE(stats.ok()) << stats.status().ToString();
  EXPECT_EQ(stats->files, 3u);
  EXPECT_EQ(fs::file_size(dst / "scans" / "1.bin"), 1000u);
  EXPECT_TRUE(fs::exists(dst / long_name));
}

TEST(Tar, InteroperatesWithSystemTar) {
  if (std::system("tar --version > /dev/null 2>&1") != 0) GTEST_SKIP() << "no tar(1)";
  const fs::path src = FreshDir("tar_interop_src");
  fs::create_directories(src / "images");
  fs::create_directories(src / "scans");
  std::ofstream(src / "metadata.yaml") << "asset: x\n";
  std::ofstream(src / "images" / "1700000000100000000.jpg") << std::string(777, 'i');
  const std::string long_name = "scans/" + std::string(110, '1') + ".bin";
  std::ofstream(src / long_name) << std::string(513, 's');
  const auto same = [&](const fs::path& dst) {
    EXPECT_EQ(fs::file_size(dst / "metadata.yaml"), 9u);
    EXPECT_EQ(fs::file_size(dst / "images" / "1700000000100000000.jpg"), 777u);
    EXPECT_EQ(fs::file_size(dst / long_name), 513u);
  };
  for (const std::string format : {"gnu", "pax", "ustar"}) {
    if (format == "ustar") fs::rename(src / long_name, src / "scans" / "2.bin");  // ustar cannot hold it
    const fs::path tar = FreshDir("tar_interop_" + format) / "x.tar";
    const std::string cmd = "tar --format=" + format + " -C " + src.string() + " -cf " + tar.string() + " .";
    ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
    const fs::path dst = FreshDir("tar_interop_dst_" + format);
    auto stats = ExtractTar(tar, dst);
    ASSERT_TRUE(stats.ok()) << format << ": " << stats.status().ToString();
    EXPECT_EQ(stats->files, 3u) << format;
    if (format != "ustar") same(dst);
  }
  fs::rename(src / "scans" / "2.bin", src / long_name);
  auto ours = WriteTar(src);
  ASSERT_TRUE(ours.ok());
  const fs::path tar = FreshDir("tar_interop_ours") / "x.tar";
  std::ofstream(tar, std::ios::binary) << ToString(*ours);
  const fs::path dst = FreshDir("tar_interop_dst_ours");
  const std::string cmd = "tar -C " + dst.string() + " -xf " + tar.string();
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  same(dst);
}

Status ExtractOne(const std::function<void(TarWriter&)>& add) {
  std::string out;
  TarWriter w([&out](const char* d, size_t n) {
    out.append(d, n);
    return Status::Ok();
  });
  add(w);
  EXPECT_TRUE(w.Finish().ok());
  const fs::path tar = FreshDir("tar_bad") / "x.tar";
  std::ofstream(tar, std::ios::binary) << out;
  return ExtractTar(tar, FreshDir("tar_bad_dst")).status();
}

TEST(Tar, RefusesUnsafeEntriesNamingThem) {
  const struct {
    std::function<void(TarWriter&)> add;
    std::string expect;
  } cases[] = {
      {[](TarWriter& w) { (void)w.AddFile("../evil.txt", "x"); }, "'..'"},
      {[](TarWriter& w) { (void)w.AddFile("scans/../../evil", "x"); }, "'..'"},
      {[](TarWriter& w) { (void)w.AddFile("/etc/passwd", "x"); }, "absolute"},
      {[](TarWriter& w) { (void)w.AddRaw("scans/1.bin", '2', "/etc/passwd", ""); }, "symbolic link"},
      {[](TarWriter& w) { (void)w.AddRaw("scans/1.bin", '1', "trajectory.tum", ""); }, "hard link"},
      {[](TarWriter& w) { (void)w.AddRaw("scans/dev", '3', "", ""); }, "character device"},
      {[](TarWriter& w) { (void)w.AddFile("notes.txt", "x"); }, "outside the session layout"},
      {[](TarWriter& w) { (void)w.AddFile("scans/sub/1.bin", "x"); }, "outside the session layout"},
      {[](TarWriter& w) {
         (void)w.AddFile("trajectory.tum", "a");
         (void)w.AddFile("./trajectory.tum", "b");
       },
       "duplicate"},
  };
  for (const auto& c : cases) {
    const Status s = ExtractOne(c.add);
    EXPECT_EQ(s.code(), StatusCode::kInvalidArgument) << s.ToString();
    EXPECT_NE(s.message().find(c.expect), std::string::npos) << s.message();
    EXPECT_NE(s.message().find("tar entry "), std::string::npos) << s.message();
  }
}

TEST(Tar, RefusesCorruptAndTruncatedArchives) {
  std::string out;
  TarWriter w([&out](const char* d, size_t n) {
    out.append(d, n);
    return Status::Ok();
  });
  ASSERT_TRUE(w.AddFile("trajectory.tum", std::string(3000, 'a')).ok());
  ASSERT_TRUE(w.Finish().ok());
  const fs::path dir = FreshDir("tar_corrupt");
  std::string corrupt = out;
  corrupt[10] ^= 1;  // in the name: checksum no longer matches
  std::ofstream(dir / "c.tar", std::ios::binary) << corrupt;
  Status s = ExtractTar(dir / "c.tar", dir / "c").status();
  EXPECT_NE(s.message().find("checksum"), std::string::npos) << s.message();
  std::ofstream(dir / "t.tar", std::ios::binary) << out.substr(0, 512 + 1000);
  s = ExtractTar(dir / "t.tar", dir / "t").status();
  EXPECT_NE(s.message().find("truncated"), std::string::npos) << s.message();
  std::ofstream(dir / "g.tar", std::ios::binary) << std::string(1024, 'g');
  s = ExtractTar(dir / "g.tar", dir / "g").status();
  EXPECT_NE(s.message().find("ustar"), std::string::npos) << s.message();
}

// ================================================================ bad inputs

/// A small session: session_0's text files and its first few scans and images.
fs::path MiniSession(const std::string& name) {
  const fs::path src = SimDir() / "session_0";
  const fs::path dir = FreshDir(name);
  for (const char* f : {"trajectory.tum", "calibration.yaml", "metadata.yaml"}) fs::copy(src / f, dir / f);
  for (const char* sub : {"scans", "images"}) {
    fs::create_directories(dir / sub);
    std::vector<fs::path> files;
    for (const auto& e : fs::directory_iterator(src / sub)) files.push_back(e.path());
    std::sort(files.begin(), files.end());
    for (size_t i = 0; i < 3 && i < files.size(); ++i) fs::copy(files[i], dir / sub / files[i].filename());
  }
  return dir;
}

/// Replaces line `line` (1-based) of a text file.
void ReplaceLine(const fs::path& file, int line, const std::string& text) {
  std::ifstream in(file);
  std::stringstream out;
  std::string l;
  for (int i = 1; std::getline(in, l); ++i) out << (i == line ? text : l) << "\n";
  in.close();
  std::ofstream(file) << out.str();
}

class BadInputs : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_FALSE(SimDir().empty());
    dir_ = FreshDir("bad_inputs");
    ServerOptions o = NoAuth();
    o.max_chunk_bytes = 256 << 10;
    server_ = Server::Start(dir_, o);
    ASSERT_NE(server_, nullptr);
    ASSERT_TRUE(CreateAsset(stub(), kAsset).ok());
  }
  void TearDown() override {
    if (server_) {
      // Nothing of a failed upload is stored.
      EXPECT_TRUE(Sessions(stub()).empty());
      EXPECT_EQ(StagingEntries(dir_), 0u);
    }
    server_.reset();
    fs::remove_all(dir_);
  }
  Stub& stub() { return server_->stub(); }

  /// Uploads `tar` completely and commits; returns the commit status, checks the upload
  /// ended FAILED with its bytes removed.
  grpc::Status CommitFails(const std::string& tar, const std::string& name, const std::string& sha = {}) {
    Uploaded u = UploadChunked(stub(), kAsset, name, tar, sha, 200 << 10);
    EXPECT_FALSE(u.status.ok());
    std::printf("  %s -> %s: %s\n", name.c_str(), GrpcCodeName(u.status.error_code()),
                u.status.error_message().substr(0, 400).c_str());
    if (u.upload_id > 0) {
      v1::GetUploadRequest g;
      g.set_upload_id(u.upload_id);
      v1::Upload up;
      EXPECT_TRUE(stub().GetUpload(Ctx().get(), g, &up).ok());
      EXPECT_EQ(up.state(), v1::UPLOAD_STATE_FAILED);
      EXPECT_FALSE(up.message().empty());
      EXPECT_FALSE(fs::exists(dir_ / "uploads" / (std::to_string(u.upload_id) + ".part")));
    }
    return u.status;
  }

  fs::path dir_;
  std::unique_ptr<Server> server_;
};

TEST_F(BadInputs, BeginUploadValidatesTheHeader) {
  const std::string tar = TarOf(MiniSession("mini_begin"));
  grpc::Status s;
  Begin(stub(), "nope", "x", tar, &s);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::NOT_FOUND) << s.error_message();
  Begin(stub(), kAsset, "bad name!", tar, &s);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(s.error_message().find("session_name"), std::string::npos) << s.error_message();
  Begin(stub(), kAsset, "x", tar, &s, "abc");
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(s.error_message().find("sha256"), std::string::npos) << s.error_message();
  v1::BeginUploadRequest huge;
  huge.set_asset(kAsset);
  huge.set_session_name("huge");
  huge.set_total_bytes(9ll << 30);
  huge.set_sha256(std::string(64, 'a'));
  v1::Upload u;
  s = stub().BeginUpload(Ctx().get(), huge, &u);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_NE(s.error_message().find("limit"), std::string::npos) << s.error_message();
  huge.set_total_bytes(0);
  EXPECT_EQ(stub().BeginUpload(Ctx().get(), huge, &u).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
}

TEST_F(BadInputs, ChunksAreCheckedAndResumable) {
  const std::string tar = TarOf(MiniSession("mini_chunks"));
  ASSERT_GT(tar.size(), 600u << 10);
  grpc::Status s;
  const v1::Upload up = Begin(stub(), kAsset, "mini", tar, &s);
  ASSERT_TRUE(s.ok()) << s.error_message();
  EXPECT_EQ(up.state(), v1::UPLOAD_STATE_RECEIVING);
  EXPECT_EQ(up.max_chunk_bytes(), 256 << 10);
  const std::int64_t id = up.upload_id();
  const size_t kChunk = 100000;
  ASSERT_TRUE(Chunk(stub(), id, 0, tar.substr(0, kChunk)).ok());

  // Bad crc: DATA_LOSS, nothing stored.
  s = Chunk(stub(), id, kChunk, tar.substr(kChunk, kChunk), nullptr, Crc32("other"));
  EXPECT_EQ(s.error_code(), grpc::StatusCode::DATA_LOSS) << s.error_message();
  // Missing crc.
  v1::UploadChunkRequest no_crc;
  no_crc.set_upload_id(id);
  no_crc.set_offset(kChunk);
  no_crc.set_data("x");
  v1::UploadChunkResponse resp;
  s = stub().UploadChunk(Ctx().get(), no_crc, &resp);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(s.error_message().find("crc32"), std::string::npos) << s.error_message();
  // Oversize chunk.
  s = Chunk(stub(), id, kChunk, tar.substr(kChunk, (256 << 10) + 1));
  EXPECT_EQ(s.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << s.error_message();
  // Offset above received: OUT_OF_RANGE naming both.
  s = Chunk(stub(), id, kChunk + 10, tar.substr(kChunk + 10, 10));
  EXPECT_EQ(s.error_code(), grpc::StatusCode::OUT_OF_RANGE);
  EXPECT_NE(s.error_message().find(std::to_string(kChunk + 10)), std::string::npos) << s.error_message();
  EXPECT_NE(s.error_message().find(std::to_string(kChunk)), std::string::npos) << s.error_message();
  // Past the end.
  s = Chunk(stub(), id, 0, tar.substr(0, 10) + tar, nullptr);
  EXPECT_NE(s.error_code(), grpc::StatusCode::OK);

  // A client that lost the id gets the same upload back.
  const v1::Upload again = Begin(stub(), kAsset, "mini", tar, &s);
  ASSERT_TRUE(s.ok());
  EXPECT_EQ(again.upload_id(), id);
  EXPECT_EQ(again.received_bytes(), static_cast<std::int64_t>(kChunk));

  // Overlapping resend: the stored part is skipped.
  ASSERT_TRUE(Chunk(stub(), id, kChunk / 2, tar.substr(kChunk / 2, kChunk), &resp).ok());
  EXPECT_EQ(resp.received_bytes(), static_cast<std::int64_t>(kChunk / 2 + kChunk));
  // A duplicate below received changes nothing.
  ASSERT_TRUE(Chunk(stub(), id, 0, tar.substr(0, 1000), &resp).ok());
  EXPECT_EQ(resp.received_bytes(), static_cast<std::int64_t>(kChunk / 2 + kChunk));

  // Commit before every byte arrived: FAILED_PRECONDITION, the upload stays RECEIVING.
  v1::CommitUploadRequest c;
  c.set_upload_id(id);
  v1::Session session;
  s = stub().CommitUpload(Ctx().get(), c, &session);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_NE(s.error_message().find(std::to_string(tar.size())), std::string::npos) << s.error_message();
  v1::GetUploadRequest g;
  g.set_upload_id(id);
  v1::Upload state;
  ASSERT_TRUE(stub().GetUpload(Ctx().get(), g, &state).ok());
  EXPECT_EQ(state.state(), v1::UPLOAD_STATE_RECEIVING);
  EXPECT_TRUE(state.has_expire_time());
}

TEST_F(BadInputs, WrongSha256IsDataLoss) {
  const std::string tar = TarOf(MiniSession("mini_sha"));
  const grpc::Status s = CommitFails(tar, "sha", Sha256Hex("something else"));
  EXPECT_EQ(s.error_code(), grpc::StatusCode::DATA_LOSS) << s.error_message();
  EXPECT_NE(s.error_message().find("SHA-256"), std::string::npos) << s.error_message();
}

TEST_F(BadInputs, MalformedTrajectoryIsInvalidArgumentNamingFileAndLine) {
  const fs::path dir = MiniSession("mini_tum");
  ReplaceLine(dir / "trajectory.tum", 4, "1700000051.2 1 2 three 0 0 0 1");
  const grpc::Status s = CommitFails(TarOf(dir), "tum");
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(s.error_message().find("trajectory.tum:4"), std::string::npos) << s.error_message();
}

TEST_F(BadInputs, NanPoseIsInvalidArgument) {
  const fs::path dir = MiniSession("mini_nan");
  ReplaceLine(dir / "trajectory.tum", 5, "1700000051.300000000 nan 94.6 1.5 0 0 0.8 0.6");
  const grpc::Status s = CommitFails(TarOf(dir), "nan");
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(s.error_message().find("trajectory.tum:5"), std::string::npos) << s.error_message();
}

TEST_F(BadInputs, SessionWithoutScansIsInvalidArgument) {
  const fs::path dir = MiniSession("mini_empty");
  fs::remove_all(dir / "scans");
  const grpc::Status s = CommitFails(TarOf(dir), "empty");
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(s.error_message().find("scan"), std::string::npos) << s.error_message();
}

TEST_F(BadInputs, PathTraversalAndLinksInTheTarAreRefused) {
  const std::string good = TarOf(MiniSession("mini_traversal"));
  for (const auto& [name, entry, type] : std::vector<std::tuple<std::string, std::string, char>>{
           {"trav", "../../evil.sh", '0'}, {"link", "scans/9.bin", '2'}, {"abs", "/tmp/evil", '0'}}) {
    std::string tar;
    TarWriter w([&tar](const char* d, size_t n) {
      tar.append(d, n);
      return Status::Ok();
    });
    ASSERT_TRUE(w.AddRaw(entry, type, type == '2' ? "/etc/passwd" : "", "boom").ok());
    tar += good;  // the real session after the bad entry: never reached
    const grpc::Status s = CommitFails(tar, name);
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << s.error_message();
    EXPECT_NE(s.error_message().find(entry), std::string::npos) << s.error_message();
  }
  EXPECT_FALSE(fs::exists(dir_ / "evil.sh"));
  EXPECT_FALSE(fs::exists(dir_.parent_path() / "evil.sh"));
}

TEST_F(BadInputs, UnknownIdsAreNotFound) {
  const std::int64_t kNo = 987654;
  v1::GetUploadRequest gu;
  gu.set_upload_id(kNo);
  v1::Upload u;
  EXPECT_EQ(stub().GetUpload(Ctx().get(), gu, &u).error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(Chunk(stub(), kNo, 0, "x").error_code(), grpc::StatusCode::NOT_FOUND);
  v1::CommitUploadRequest cu;
  cu.set_upload_id(kNo);
  v1::Session session;
  EXPECT_EQ(stub().CommitUpload(Ctx().get(), cu, &session).error_code(), grpc::StatusCode::NOT_FOUND);
  v1::GetSessionRequest gs;
  gs.set_session_id(kNo);
  EXPECT_EQ(stub().GetSession(Ctx().get(), gs, &session).error_code(), grpc::StatusCode::NOT_FOUND);
  v1::DeleteSessionRequest ds;
  ds.set_session_id(kNo);
  v1::DeleteSessionResponse dr;
  EXPECT_EQ(stub().DeleteSession(Ctx().get(), ds, &dr).error_code(), grpc::StatusCode::NOT_FOUND);
  grpc::Status s;
  Align(stub(), kNo, &s);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::NOT_FOUND) << s.error_message();
  Align(stub(), 0, &s);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << s.error_message();
  v1::GetJobRequest gj;
  gj.set_job_id(kNo);
  v1::Job job;
  EXPECT_EQ(stub().GetJob(Ctx().get(), gj, &job).error_code(), grpc::StatusCode::NOT_FOUND);
  v1::CancelJobRequest cj;
  cj.set_job_id(kNo);
  EXPECT_EQ(stub().CancelJob(Ctx().get(), cj, &job).error_code(), grpc::StatusCode::NOT_FOUND);
  v1::WatchJobRequest wj;
  wj.set_job_id(kNo);
  auto wctx = Ctx();
  auto reader = stub().WatchJob(wctx.get(), wj);
  v1::JobEvent e;
  EXPECT_FALSE(reader->Read(&e));
  EXPECT_EQ(reader->Finish().error_code(), grpc::StatusCode::NOT_FOUND);
  v1::GetAlignmentRequest ga;
  ga.set_session_id(kNo);
  v1::Alignment a;
  EXPECT_EQ(stub().GetAlignment(Ctx().get(), ga, &a).error_code(), grpc::StatusCode::NOT_FOUND);
  v1::ExportTrajectoryRequest et;
  et.set_session_id(kNo);
  v1::ExportTrajectoryResponse er;
  EXPECT_EQ(stub().ExportTrajectory(Ctx().get(), et, &er).error_code(), grpc::StatusCode::NOT_FOUND);
  v1::GetAssetRequest gaa;
  gaa.set_name("nope");
  v1::Asset asset;
  EXPECT_EQ(stub().GetAsset(Ctx().get(), gaa, &asset).error_code(), grpc::StatusCode::NOT_FOUND);
  v1::GetAssetHistoryRequest h;
  h.set_asset("nope");
  v1::AssetHistory history;
  EXPECT_EQ(stub().GetAssetHistory(Ctx().get(), h, &history).error_code(), grpc::StatusCode::NOT_FOUND);
  v1::ListSessionsRequest ls;
  ls.set_asset("nope");
  v1::ListSessionsResponse lr;
  EXPECT_EQ(stub().ListSessions(Ctx().get(), ls, &lr).error_code(), grpc::StatusCode::NOT_FOUND);
  v1::FindObservationsRequest fo;
  fo.set_asset(kAsset);
  fo.set_radius_m(0);
  v1::FindObservationsResponse fr;
  EXPECT_EQ(stub().FindObservations(Ctx().get(), fo, &fr).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  // Asset names.
  EXPECT_EQ(CreateAsset(stub(), "Bad Name").error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(CreateAsset(stub(), kAsset).error_code(), grpc::StatusCode::ALREADY_EXISTS);
  // Page tokens.
  ls.set_asset(kAsset);
  ls.set_page_token("garbage");
  EXPECT_EQ(stub().ListSessions(Ctx().get(), ls, &lr).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
}

// ================================================================ uploads over restarts

TEST(Uploads, IdleUploadsExpire) {
  const fs::path dir = FreshDir("expire");
  ServerOptions o = NoAuth();
  o.upload_expiry = std::chrono::seconds(1);
  auto server = Server::Start(dir, o);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  ASSERT_TRUE(CreateAsset(stub, kAsset).ok());
  const std::string tar(4096, 't');
  grpc::Status s;
  const v1::Upload first = Begin(stub, kAsset, "idle", tar, &s);
  ASSERT_TRUE(s.ok()) << s.error_message();
  ASSERT_TRUE(Chunk(stub, first.upload_id(), 0, tar.substr(0, 1000)).ok());
  std::this_thread::sleep_for(std::chrono::milliseconds(2100));
  const v1::Upload second = Begin(stub, kAsset, "idle", tar, &s);  // runs the expiry
  ASSERT_TRUE(s.ok()) << s.error_message();
  EXPECT_NE(second.upload_id(), first.upload_id());
  v1::GetUploadRequest g;
  g.set_upload_id(first.upload_id());
  v1::Upload u;
  ASSERT_TRUE(stub.GetUpload(Ctx().get(), g, &u).ok());
  EXPECT_EQ(u.state(), v1::UPLOAD_STATE_EXPIRED);
  EXPECT_FALSE(fs::exists(dir / "uploads" / (std::to_string(first.upload_id()) + ".part")));
  s = Chunk(stub, first.upload_id(), 1000, tar.substr(1000, 10));
  EXPECT_EQ(s.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_NE(s.error_message().find("expired"), std::string::npos) << s.error_message();
  server.reset();
  fs::remove_all(dir);
}

TEST(Uploads, ResumeAfterARestartWithTheStream) {
  const fs::path dir = FreshDir("resume");
  auto server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  ASSERT_TRUE(CreateAsset(server->stub(), kAsset).ok());
  const std::string tar = TarOf(SimDir() / "session_0");
  grpc::Status s;
  const v1::Upload up = Begin(server->stub(), kAsset, "s0", tar, &s);
  ASSERT_TRUE(s.ok()) << s.error_message();
  const size_t part = 30u << 20;
  ASSERT_TRUE(SendRange(server->stub(), up.upload_id(), tar, 0, part).ok());
  server.reset();  // the server goes away mid-upload

  server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  v1::GetUploadRequest g;
  g.set_upload_id(up.upload_id());
  v1::Upload after;
  ASSERT_TRUE(stub.GetUpload(Ctx().get(), g, &after).ok());
  EXPECT_EQ(after.state(), v1::UPLOAD_STATE_RECEIVING);
  EXPECT_EQ(after.received_bytes(), static_cast<std::int64_t>(part));
  EXPECT_EQ(after.session_name(), "s0");
  // Resume on the stream, from an earlier offset (the overlap is skipped).
  auto ctx = Ctx();
  v1::UploadSessionResponse resp;
  auto writer = stub.UploadSession(ctx.get(), &resp);
  v1::UploadSessionRequest first;
  first.set_resume_upload_id(up.upload_id());
  ASSERT_TRUE(writer->Write(first));
  for (size_t off = part - (5u << 20); off < tar.size(); off += 1u << 20) {
    v1::UploadSessionRequest m;
    m.mutable_chunk()->set_offset(static_cast<std::int64_t>(off));
    m.mutable_chunk()->set_data(tar.substr(off, 1u << 20));
    m.mutable_chunk()->set_crc32(Crc32(m.chunk().data()));
    ASSERT_TRUE(writer->Write(m));
  }
  writer->WritesDone();
  s = writer->Finish();
  ASSERT_TRUE(s.ok()) << s.error_message();
  EXPECT_EQ(resp.upload().state(), v1::UPLOAD_STATE_COMMITTED);
  EXPECT_EQ(resp.upload().session_id(), resp.session().session_id());
  EXPECT_EQ(resp.session().state(), v1::SESSION_STATE_ROOT);
  EXPECT_FALSE(fs::exists(dir / "uploads" / (std::to_string(up.upload_id()) + ".part")));
  // Committed: no more chunks, no second commit.
  EXPECT_EQ(Chunk(stub, up.upload_id(), 0, "x").error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  v1::CommitUploadRequest c;
  c.set_upload_id(up.upload_id());
  v1::Session again;
  EXPECT_EQ(stub.CommitUpload(Ctx().get(), c, &again).error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  // The same session name cannot be uploaded twice.
  Begin(stub, kAsset, "s0", tar, &s);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::ALREADY_EXISTS) << s.error_message();
  server.reset();
  fs::remove_all(dir);
}

// ================================================================ end to end

/// Asset-frame trajectory accuracy against the simulator's ground truth (as pipeline_test).
double AssetAte(const v1::ExportTrajectoryResponse& exported, int target, int reference) {
  const fs::path sim = SimDir();
  Trajectory aligned;
  for (const auto& p : exported.samples()) {
    aligned.stamps.push_back(p.stamp_ns());
    aligned.poses.push_back(MakePose(Eigen::Vector3d(p.pose().x(), p.pose().y(), p.pose().z()),
                                     Eigen::Quaterniond(p.pose().qw(), p.pose().qx(), p.pose().qy(), p.pose().qz())));
  }
  auto tgt_truth = ReadTum(sim / ("session_" + std::to_string(target)) / "ground_truth.tum");
  auto ref = ReadTum(sim / ("session_" + std::to_string(reference)) / "trajectory.tum");
  auto ref_truth = ReadTum(sim / ("session_" + std::to_string(reference)) / "ground_truth.tum");
  EXPECT_TRUE(tgt_truth.ok() && ref.ok() && ref_truth.ok());
  auto ate = ComputeAlignedAte(aligned, *tgt_truth, *ref, *ref_truth);
  EXPECT_TRUE(ate.ok()) << ate.status().ToString();
  return ate.ok() ? ate->rmse : 1e9;
}

v1::ExportTrajectoryResponse Export(Stub& stub, std::int64_t id, const std::string& frame, grpc::Status* status = nullptr) {
  v1::ExportTrajectoryRequest r;
  r.set_session_id(id);
  r.set_frame(frame);
  v1::ExportTrajectoryResponse out;
  auto s = stub.ExportTrajectory(Ctx().get(), r, &out);
  if (status) {
    *status = s;
  } else {
    EXPECT_TRUE(s.ok()) << frame << ": " << s.error_message();
  }
  return out;
}

/// Everything the read side answers, for the before/after-restart comparison.
std::vector<std::unique_ptr<google::protobuf::Message>> Snapshot(Stub& stub, std::int64_t s0, std::int64_t s1,
                                                                 std::int64_t s2) {
  std::vector<std::unique_ptr<google::protobuf::Message>> out;
  for (std::int64_t id : {s0, s1, s2}) {
    auto a = std::make_unique<v1::Alignment>();
    v1::GetAlignmentRequest r;
    r.set_session_id(id);
    EXPECT_TRUE(stub.GetAlignment(Ctx().get(), r, a.get()).ok());
    out.push_back(std::move(a));
    auto s = std::make_unique<v1::Session>();
    v1::GetSessionRequest g;
    g.set_session_id(id);
    EXPECT_TRUE(stub.GetSession(Ctx().get(), g, s.get()).ok());
    out.push_back(std::move(s));
    out.push_back(std::make_unique<v1::ExportTrajectoryResponse>(Export(stub, id, "asset")));
  }
  out.push_back(std::make_unique<v1::ExportTrajectoryResponse>(Export(stub, s2, "session:" + std::to_string(s1))));
  auto h = std::make_unique<v1::AssetHistory>();
  v1::GetAssetHistoryRequest hr;
  hr.set_asset(kAsset);
  EXPECT_TRUE(stub.GetAssetHistory(Ctx().get(), hr, h.get()).ok());
  out.push_back(std::move(h));
  auto asset = std::make_unique<v1::Asset>();
  v1::GetAssetRequest ar;
  ar.set_name(kAsset);
  EXPECT_TRUE(stub.GetAsset(Ctx().get(), ar, asset.get()).ok());
  out.push_back(std::move(asset));
  auto jobs = std::make_unique<v1::ListJobsResponse>();
  v1::ListJobsRequest jr;
  EXPECT_TRUE(stub.ListJobs(Ctx().get(), jr, jobs.get()).ok());
  out.push_back(std::move(jobs));
  return out;
}

v1::FindObservationsResponse Observe(Stub& stub, const Eigen::Vector3d& p, double radius) {
  v1::FindObservationsRequest r;
  r.set_asset(kAsset);
  r.set_x(p.x());
  r.set_y(p.y());
  r.set_z(p.z());
  r.set_radius_m(radius);
  v1::FindObservationsResponse out;
  auto s = stub.FindObservations(Ctx().get(), r, &out);
  EXPECT_TRUE(s.ok()) << s.error_message();
  return out;
}

TEST(EndToEnd, UploadAlignQueryExportAndRestart) {
  const fs::path dir = FreshDir("e2e");
  BuildAlignedArchive(dir);
  ASSERT_FALSE(HasFatalFailure());
  auto server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  const std::int64_t s0 = SessionId(stub, "s0"), s1 = SessionId(stub, "s1"), s2 = SessionId(stub, "s2");

  // The asset's texts live in the archive with it.
  {
    v1::ListAssetsRequest r;
    v1::ListAssetsResponse out;
    ASSERT_TRUE(stub.ListAssets(Ctx().get(), r, &out).ok());
    ASSERT_EQ(out.assets_size(), 1);
    EXPECT_EQ(out.assets(0).display_name(), "Bridge " + out.assets(0).name());
    EXPECT_EQ(out.assets(0).description(), "test asset");
  }

  // Alignments.
  for (std::int64_t id : {s1, s2}) {
    v1::GetAlignmentRequest r;
    r.set_session_id(id);
    v1::Alignment a;
    ASSERT_TRUE(stub.GetAlignment(Ctx().get(), r, &a).ok());
    EXPECT_EQ(a.state(), v1::SESSION_STATE_ALIGNED) << a.message();
    EXPECT_EQ(a.method(), "vlma");
    EXPECT_GT(a.job_id(), 0);
    EXPECT_EQ(a.samples_size(), 151);
    EXPECT_GE(a.spline().control_poses_size(), 1);
    EXPECT_FALSE(a.relative().empty());
    EXPECT_GT(a.matches_size(), 0);
    EXPECT_GE(a.quality().relative_poses(), 2);
    EXPECT_GE(a.quality().accepted_matches(), 2);
    EXPECT_GE(a.stages_size(), 5);
    std::vector<std::string> names;
    for (const auto& stage : a.stages()) names.push_back(stage.name());
    const auto pos = [&names](const std::string& n) {
      return static_cast<size_t>(std::find(names.begin(), names.end(), n) - names.begin());
    };
    EXPECT_TRUE(pos("vpr") < pos("verify") && pos("verify") < pos("lpr_retrieval") && pos("lpr") < pos("register") &&
                pos("register") < pos("filter") && pos("filter") < pos("trajectory") && pos("trajectory") < names.size())
        << "stages out of the engine's order: " << ::testing::PrintToString(names);
    EXPECT_GT(a.quality().total_ms(), 0);
    // Every placed pose carries its support; the counts add up.
    ASSERT_EQ(a.support_size(), a.samples_size());
    int supported = 0;
    for (const auto& s : a.support()) {
      EXPECT_NE(s.status(), v1::POSE_SUPPORT_STATUS_UNSPECIFIED);
      supported += s.status() == v1::POSE_SUPPORT_STATUS_SUPPORTED;
      if (s.status() == v1::POSE_SUPPORT_STATUS_SUPPORTED) {
        EXPECT_LE(s.gap_s(), 3.0);
      }
    }
    EXPECT_EQ(a.quality().supported_poses(), supported);
    EXPECT_EQ(a.quality().supported_poses() + a.quality().extrapolated_poses() + a.quality().unsupported_poses(),
              a.samples_size());
    EXPECT_GT(supported, a.samples_size() / 2);
  }
  v1::GetAlignmentRequest root_req;
  root_req.set_session_id(s0);
  v1::Alignment root;
  ASSERT_TRUE(stub.GetAlignment(Ctx().get(), root_req, &root).ok());
  EXPECT_EQ(root.state(), v1::SESSION_STATE_ROOT);

  // Trajectories: the asset frame is session 0's world; accuracy against ground truth.
  const auto own = Export(stub, s1, "session");
  const auto asset1 = Export(stub, s1, "asset");
  EXPECT_EQ(own.samples_size(), 151);
  EXPECT_EQ(own.support_size(), 0);  // its own world does not depend on the alignment
  EXPECT_EQ(asset1.support_size(), asset1.samples_size());
  EXPECT_EQ(asset1.frame(), "asset");
  EXPECT_NE(asset1.text().find("\n17"), std::string::npos) << asset1.text().substr(0, 200);
  const double ate1 = AssetAte(asset1, 1, 0), ate2 = AssetAte(Export(stub, s2, "asset"), 2, 0);
  std::printf("asset-frame ATE rmse: s1 %.3f m, s2 %.3f m\n", ate1, ate2);
  EXPECT_LT(ate1, 0.15);
  EXPECT_LT(ate2, 0.15);
  const auto via_root = Export(stub, s1, "session:" + std::to_string(s0));
  ASSERT_EQ(via_root.samples_size(), asset1.samples_size());
  EXPECT_NEAR(via_root.samples(10).pose().x(), asset1.samples(10).pose().x(), 1e-9);
  const auto self = Export(stub, s1, "session:" + std::to_string(s1));
  EXPECT_NEAR(self.samples(10).pose().x(), own.samples(10).pose().x(), 1e-9);
  grpc::Status bad;
  Export(stub, s1, "lidar", &bad);
  EXPECT_EQ(bad.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  Export(stub, s1, "session:x", &bad);
  EXPECT_EQ(bad.error_code(), grpc::StatusCode::INVALID_ARGUMENT);

  // History.
  v1::GetAssetHistoryRequest hr;
  hr.set_asset(kAsset);
  v1::AssetHistory history;
  ASSERT_TRUE(stub.GetAssetHistory(Ctx().get(), hr, &history).ok());
  ASSERT_EQ(history.entries_size(), 3);
  EXPECT_EQ(history.entries(0).session_id(), s0);
  EXPECT_EQ(history.entries(0).state(), v1::SESSION_STATE_ROOT);
  EXPECT_NEAR(history.entries(0).t_asset_session().qw(), 1.0, 1e-12);
  EXPECT_EQ(history.entries(0).supported_fraction(), 1.0);
  for (int i = 1; i < 3; ++i) {
    EXPECT_EQ(history.entries(i).state(), v1::SESSION_STATE_ALIGNED);
    EXPECT_TRUE(history.entries(i).has_t_asset_session());
    EXPECT_LT(history.entries(i).max_deviation_m(), 2.0);
    EXPECT_GT(history.entries(i).alignment_job_id(), 0);
    EXPECT_GT(history.entries(i).supported_fraction(), 0.5);
    EXPECT_LE(history.entries(i).supported_fraction(), 1.0);
    EXPECT_LT(history.entries(i - 1).capture_time().seconds(), history.entries(i).capture_time().seconds());
  }

  // Observations: a point 4 m in front of session 0's camera at its 50th pose.
  const auto s0_traj = Export(stub, s0, "asset");
  const auto& mid = s0_traj.samples(50).pose();
  const Pose T_asset_lidar = MakePose(Eigen::Vector3d(mid.x(), mid.y(), mid.z()),
                                      Eigen::Quaterniond(mid.qw(), mid.qx(), mid.qy(), mid.qz()));
  auto calib = ReadCalibration(SimDir() / "session_0" / "calibration.yaml");
  ASSERT_TRUE(calib.ok());
  const Pose T_asset_camera = T_asset_lidar * calib->T_lidar_camera;
  const Eigen::Vector3d point = T_asset_camera * Eigen::Vector3d(0, 0, 4);
  const auto obs = Observe(stub, point, 6.0);
  ASSERT_GE(obs.observations_size(), 2);
  EXPECT_EQ(obs.observations(0).session_id(), s0);
  EXPECT_TRUE(obs.observations(0).in_camera_view());
  EXPECT_EQ(obs.observations(0).support(), v1::POSE_SUPPORT_STATUS_SUPPORTED);  // the root
  for (const auto& o : obs.observations()) EXPECT_NE(o.support(), v1::POSE_SUPPORT_STATUS_UNSPECIFIED);
  EXPECT_LE(obs.observations(0).distance_m(), 6.0);
  for (int i = 1; i < obs.observations_size(); ++i) {
    EXPECT_LE(obs.observations(i - 1).capture_time().seconds(), obs.observations(i).capture_time().seconds());
  }
  v1::FindObservationsRequest one;
  one.set_asset(kAsset);
  one.set_x(point.x());
  one.set_y(point.y());
  one.set_z(point.z());
  one.set_radius_m(6.0);
  one.set_max_sessions(1);
  v1::FindObservationsResponse nearest;
  ASSERT_TRUE(stub.FindObservations(Ctx().get(), one, &nearest).ok());
  EXPECT_EQ(nearest.observations_size(), 1);
  EXPECT_TRUE(Observe(stub, point + Eigen::Vector3d(0, 0, 500), 5.0).observations().empty());

  // Map export: a binary PLY in <= 1 MiB chunks.
  v1::ExportMapRequest mr;
  mr.set_session_id(s2);
  mr.set_voxel_m(0.3);
  auto mctx = Ctx();
  auto reader = stub.ExportMap(mctx.get(), mr);
  v1::MapChunk chunk;
  std::string ply;
  std::uint64_t points = 0;
  std::int64_t total = 0;
  while (reader->Read(&chunk)) {
    EXPECT_EQ(chunk.offset(), static_cast<std::int64_t>(ply.size()));
    EXPECT_LE(chunk.data().size(), 1u << 20);
    if (ply.empty()) points = chunk.point_count();
    total = chunk.total_bytes();
    ply += chunk.data();
  }
  ASSERT_TRUE(reader->Finish().ok());
  EXPECT_EQ(static_cast<std::int64_t>(ply.size()), total);
  const size_t header_end = ply.find("end_header\n");
  ASSERT_NE(header_end, std::string::npos);
  EXPECT_NE(ply.find("element vertex " + std::to_string(points)), std::string::npos);
  EXPECT_EQ(ply.size() - header_end - 11, points * 12);
  EXPECT_GT(points, 1000u);

  // Restart: identical answers.
  const auto before = Snapshot(stub, s0, s1, s2);
  server.reset();
  server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  const auto after = Snapshot(server->stub(), s0, s1, s2);
  ASSERT_EQ(before.size(), after.size());
  for (size_t i = 0; i < before.size(); ++i) {
    EXPECT_TRUE(MessageDifferencer::Equals(*before[i], *after[i]))
        << before[i]->GetTypeName() << " #" << i << " differs after restart";
  }
  fs::remove_all(dir);
}

// ================================================================ jobs

TEST(Jobs, CancelRunningJobKeepsTheEarlierAlignment) {
  const fs::path dir = AlignedCopy("cancel");
  auto server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  const std::int64_t s2 = SessionId(stub, "s2");
  v1::GetAlignmentRequest ar;
  ar.set_session_id(s2);
  v1::Alignment before;
  ASSERT_TRUE(stub.GetAlignment(Ctx().get(), ar, &before).ok());
  grpc::Status s;
  const v1::Job job = Align(stub, s2, &s);
  ASSERT_TRUE(s.ok()) << s.error_message();
  EXPECT_EQ(Align(stub, s2, &s).job_id(), job.job_id()) << "the same request again is the same job";
  Align(stub, s2, &s, "vlma-rigid");
  EXPECT_EQ(s.error_code(), grpc::StatusCode::FAILED_PRECONDITION) << s.error_message();

  // Watch until running; a second watcher is cancelled by its client and must stop.
  v1::WatchJobRequest wr;
  wr.set_job_id(job.job_id());
  auto wctx = Ctx();
  auto reader = stub.WatchJob(wctx.get(), wr);
  v1::JobEvent e;
  ASSERT_TRUE(reader->Read(&e));
  while (e.job().state() != v1::JOB_STATE_RUNNING && reader->Read(&e)) {
  }
  ASSERT_EQ(e.job().state(), v1::JOB_STATE_RUNNING);
  {
    auto c = Ctx();
    auto other = stub.WatchJob(c.get(), wr);
    v1::JobEvent first;
    ASSERT_TRUE(other->Read(&first));
    c->TryCancel();
    while (other->Read(&first)) {
    }
    EXPECT_EQ(other->Finish().error_code(), grpc::StatusCode::CANCELLED);
  }
  v1::CancelJobRequest cr;
  cr.set_job_id(job.job_id());
  v1::Job cancelled;
  ASSERT_TRUE(stub.CancelJob(Ctx().get(), cr, &cancelled).ok());
  while (reader->Read(&e)) {
  }
  EXPECT_TRUE(reader->Finish().ok());
  EXPECT_EQ(e.job().state(), v1::JOB_STATE_CANCELLED) << e.job().message();
  v1::GetJobRequest gr;
  gr.set_job_id(job.job_id());
  v1::Job after_job;
  ASSERT_TRUE(stub.GetJob(Ctx().get(), gr, &after_job).ok());
  EXPECT_EQ(after_job.state(), v1::JOB_STATE_CANCELLED);
  EXPECT_EQ(stub.CancelJob(Ctx().get(), cr, &cancelled).error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  v1::Alignment after;
  ASSERT_TRUE(stub.GetAlignment(Ctx().get(), ar, &after).ok());
  EXPECT_TRUE(MessageDifferencer::Equals(before, after));
  // The root cannot be aligned.
  Align(stub, SessionId(stub, "s0"), &s);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::FAILED_PRECONDITION) << s.error_message();
  Align(stub, s2, &s, "icp");
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << s.error_message();
  server.reset();
  fs::remove_all(dir);
}

TEST(Jobs, AlignAgainstChosenReferencesOnly) {
  const fs::path dir = AlignedCopy("chosen");
  auto server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  const std::int64_t s1 = SessionId(stub, "s1"), s2 = SessionId(stub, "s2");
  const auto align = [&](std::vector<std::int64_t> refs, grpc::Status* st) {
    v1::AlignSessionRequest r;
    r.set_session_id(s2);
    for (std::int64_t id : refs) r.mutable_options()->add_reference_session_ids(id);
    v1::Job j;
    *st = stub.AlignSession(Ctx().get(), r, &j);
    return j;
  };
  grpc::Status st;
  align({s2}, &st);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << st.error_message();
  align({987654}, &st);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::NOT_FOUND) << st.error_message();
  const v1::Job job = align({s1}, &st);
  ASSERT_TRUE(st.ok()) << st.error_message();
  const v1::Job done = WatchToEnd(stub, job.job_id());
  ASSERT_EQ(done.state(), v1::JOB_STATE_SUCCEEDED) << done.message();
  v1::GetAlignmentRequest ar;
  ar.set_session_id(s2);
  v1::Alignment a;
  ASSERT_TRUE(stub.GetAlignment(Ctx().get(), ar, &a).ok());
  EXPECT_EQ(a.state(), v1::SESSION_STATE_ALIGNED) << a.message();
  EXPECT_EQ(a.job_id(), job.job_id());
  ASSERT_FALSE(a.relative().empty());
  for (const auto& r : a.relative()) EXPECT_EQ(r.reference_session_id(), s1);
  ASSERT_GT(a.matches_size(), 0);
  for (const auto& m : a.matches()) EXPECT_EQ(m.reference_session_id(), s1);
  server.reset();
  fs::remove_all(dir);
}

TEST(Jobs, ASessionOfAnotherStructureEndsNoOverlapStoredNotForced) {
  sim::SimOptions o = SimSet();
  o.sessions = 2;
  o.duration = 10;
  o.routes = {sim::RouteMode::kSame};
  o.foreign = true;  // session_1 is of a different bridge
  auto cached = test::CachedSimulation(o);
  ASSERT_TRUE(cached.ok()) << cached.status().ToString();
  const fs::path foreign = *cached;
  const fs::path dir = AlignedCopy("foreign");
  auto server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  const Uploaded u = UploadChunked(stub, kAsset, "elsewhere", TarOf(foreign / "session_1"));
  ASSERT_TRUE(u.status.ok()) << u.status.error_message();
  const std::int64_t id = u.session.session_id();
  grpc::Status st;
  const v1::Job job = Align(stub, id, &st);
  ASSERT_TRUE(st.ok()) << st.error_message();
  const v1::Job done = WatchToEnd(stub, job.job_id());
  EXPECT_EQ(done.state(), v1::JOB_STATE_SUCCEEDED) << done.message();  // the job ran; its answer is "no overlap"
  v1::GetAlignmentRequest ar;
  ar.set_session_id(id);
  v1::Alignment a;
  ASSERT_TRUE(stub.GetAlignment(Ctx().get(), ar, &a).ok());
  EXPECT_EQ(a.state(), v1::SESSION_STATE_NO_OVERLAP);
  EXPECT_FALSE(a.message().empty());
  EXPECT_EQ(a.samples_size(), 0) << "no transform is stored for a session that does not overlap";
  EXPECT_GT(a.matches_size(), 0) << "the rejected candidates are kept for inspection";
  Export(stub, id, "asset", &st);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::FAILED_PRECONDITION) << st.error_message();
  Export(stub, id, "session", &st);
  EXPECT_TRUE(st.ok()) << "its own trajectory is still there: " << st.error_message();
  // It observes nothing in the asset frame, while the aligned sessions still do.
  v1::FindObservationsRequest fo;
  fo.set_asset(kAsset);
  const auto s0 = Export(stub, SessionId(stub, "s0"), "asset");
  ASSERT_GT(s0.samples_size(), 0);
  fo.set_x(s0.samples(0).pose().x());
  fo.set_y(s0.samples(0).pose().y());
  fo.set_z(s0.samples(0).pose().z());
  fo.set_radius_m(5.0);
  v1::FindObservationsResponse fr;
  ASSERT_TRUE(stub.FindObservations(Ctx().get(), fo, &fr).ok());
  EXPECT_GE(fr.observations_size(), 1);
  for (const auto& ob : fr.observations()) EXPECT_NE(ob.session_id(), id);
  server.reset();
  fs::remove_all(dir);
  fs::remove_all(foreign);
}

TEST(Jobs, RunningJobIsInterruptedByARestartAndCanBeRerun) {
  const fs::path dir = AlignedCopy("interrupt");
  auto server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  const std::int64_t s1 = SessionId(server->stub(), "s1");
  grpc::Status s;
  const v1::Job job = Align(server->stub(), s1, &s, "vlma-rigid");
  ASSERT_TRUE(s.ok()) << s.error_message();
  // Wait for it to run, then stop the server under it.
  v1::GetJobRequest gr;
  gr.set_job_id(job.job_id());
  v1::Job now;
  for (int i = 0; i < 600; ++i) {
    ASSERT_TRUE(server->stub().GetJob(Ctx().get(), gr, &now).ok());
    if (now.state() != v1::JOB_STATE_QUEUED) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_EQ(now.state(), v1::JOB_STATE_RUNNING);
  server.reset();
  server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  ASSERT_TRUE(stub.GetJob(Ctx().get(), gr, &now).ok());
  EXPECT_EQ(now.state(), v1::JOB_STATE_INTERRUPTED) << now.message();
  const v1::Job rerun = Align(stub, s1, &s, "vlma-rigid");
  ASSERT_TRUE(s.ok()) << s.error_message();
  EXPECT_NE(rerun.job_id(), job.job_id()) << "a new job; the interrupted one keeps its record";
  const v1::Job done = WatchToEnd(stub, rerun.job_id());
  EXPECT_EQ(done.state(), v1::JOB_STATE_SUCCEEDED) << done.message();
  v1::GetAlignmentRequest ar;
  ar.set_session_id(s1);
  v1::Alignment a;
  ASSERT_TRUE(stub.GetAlignment(Ctx().get(), ar, &a).ok());
  EXPECT_EQ(a.method(), "vlma-rigid");
  EXPECT_EQ(a.job_id(), rerun.job_id());
  v1::GetJobRequest old;
  old.set_job_id(job.job_id());
  v1::Job interrupted;
  ASSERT_TRUE(stub.GetJob(Ctx().get(), old, &interrupted).ok());
  EXPECT_EQ(interrupted.state(), v1::JOB_STATE_INTERRUPTED) << "its record is not overwritten";
  EXPECT_EQ(a.spline().control_poses_size(), 1);
  server.reset();
  fs::remove_all(dir);
}

// ================================================================ concurrency

TEST(Concurrency, UploadsAndQueriesWhileAnAlignmentRuns) {
  const fs::path dir = AlignedCopy("concurrency");
  auto server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  const std::int64_t s1 = SessionId(stub, "s1"), s2 = SessionId(stub, "s2");
  const std::string tar = TarOf(SimDir() / "session_1");
  grpc::Status s;
  const v1::Job job = Align(stub, s2, &s, "vlma-rigid");
  ASSERT_TRUE(s.ok()) << s.error_message();

  std::atomic<int> errors{0}, queries{0};
  std::atomic<bool> uploading{true}, saw_running{false};
  std::vector<std::thread> threads;
  std::vector<std::int64_t> new_ids(2, 0);
  for (int i = 0; i < 2; ++i) {
    threads.emplace_back([&, i] {
      Uploaded u = UploadChunked(stub, kAsset, "copy-" + std::to_string(i), tar);
      if (!u.status.ok()) {
        ++errors;
        ADD_FAILURE() << "upload " << i << ": " << u.status.error_message();
      }
      new_ids[static_cast<size_t>(i)] = u.session.session_id();
    });
  }
  for (int i = 0; i < 2; ++i) {
    threads.emplace_back([&] {
      while (uploading) {
        v1::GetAssetRequest ar;
        ar.set_name(kAsset);
        v1::Asset a;
        v1::GetAlignmentRequest al;
        al.set_session_id(s1);
        v1::Alignment alignment;
        v1::GetAssetHistoryRequest hr;
        hr.set_asset(kAsset);
        v1::AssetHistory h;
        v1::GetJobRequest jr;
        jr.set_job_id(job.job_id());
        v1::Job j;
        const bool ok = stub.GetAsset(Ctx().get(), ar, &a).ok() && stub.GetAlignment(Ctx().get(), al, &alignment).ok() &&
                        stub.GetAssetHistory(Ctx().get(), hr, &h).ok() && stub.GetJob(Ctx().get(), jr, &j).ok() &&
                        !Sessions(stub).empty();
        if (!ok) ++errors;
        if (j.state() == v1::JOB_STATE_RUNNING) saw_running = true;
        // Counts only grow: 3 sessions, then up to 5.
        if (a.session_count() < 3 || a.session_count() > 5 || h.entries_size() < 3) ++errors;
        ++queries;
      }
    });
  }
  threads[0].join();
  threads[1].join();
  uploading = false;
  threads[2].join();
  threads[3].join();
  const v1::Job done = WatchToEnd(stub, job.job_id());
  EXPECT_EQ(done.state(), v1::JOB_STATE_SUCCEEDED) << done.message();
  EXPECT_EQ(errors.load(), 0);
  EXPECT_GT(queries.load(), 0);
  EXPECT_TRUE(saw_running) << "the queries should have overlapped the alignment";
  const auto sessions = Sessions(stub);
  EXPECT_EQ(sessions.size(), 5u);
  v1::GetAssetRequest ar;
  ar.set_name(kAsset);
  v1::Asset a;
  ASSERT_TRUE(stub.GetAsset(Ctx().get(), ar, &a).ok());
  EXPECT_EQ(a.session_count(), 5);
  EXPECT_NE(new_ids[0], new_ids[1]);
  for (std::int64_t id : new_ids) {
    v1::GetSessionRequest g;
    g.set_session_id(id);
    v1::Session session;
    ASSERT_TRUE(stub.GetSession(Ctx().get(), g, &session).ok());
    EXPECT_EQ(session.state(), v1::SESSION_STATE_PENDING);
    EXPECT_EQ(session.scan_count(), 151);
  }
  EXPECT_EQ(StagingEntries(dir), 0u);
  server.reset();
  fs::remove_all(dir);
}

// ================================================================ sessions, REST

TEST(Sessions, DeleteRefusesTheRootAndReferencedSessions) {
  const fs::path dir = AlignedCopy("delete");
  auto server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  const std::int64_t s0 = SessionId(stub, "s0"), s2 = SessionId(stub, "s2");
  v1::DeleteSessionRequest r;
  v1::DeleteSessionResponse resp;
  r.set_session_id(s0);
  auto s = stub.DeleteSession(Ctx().get(), r, &resp);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_NE(s.error_message().find("root"), std::string::npos) << s.error_message();
  r.set_force(true);
  s = stub.DeleteSession(Ctx().get(), r, &resp);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::FAILED_PRECONDITION) << "aligned sessions live in its frame";
  r.set_session_id(s2);
  r.set_force(false);
  s = stub.DeleteSession(Ctx().get(), r, &resp);
  ASSERT_TRUE(s.ok()) << s.error_message();
  EXPECT_EQ(resp.session_id(), s2);
  v1::GetSessionRequest g;
  g.set_session_id(s2);
  v1::Session gone;
  EXPECT_EQ(stub.GetSession(Ctx().get(), g, &gone).error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(Sessions(stub).size(), 2u);
  // Paging.
  v1::ListSessionsRequest lr;
  lr.set_asset(kAsset);
  lr.set_page_size(1);
  v1::ListSessionsResponse page;
  ASSERT_TRUE(stub.ListSessions(Ctx().get(), lr, &page).ok());
  ASSERT_EQ(page.sessions_size(), 1);
  EXPECT_EQ(page.sessions(0).session_id(), s0);
  ASSERT_FALSE(page.next_page_token().empty());
  lr.set_page_token(page.next_page_token());
  ASSERT_TRUE(stub.ListSessions(Ctx().get(), lr, &page).ok());
  ASSERT_EQ(page.sessions_size(), 1);
  EXPECT_TRUE(page.next_page_token().empty());
  server.reset();
  fs::remove_all(dir);
}

TEST(Rest, AssetsSessionsAndHistoryOverHttp) {
  const fs::path dir = AlignedCopy("rest");
  auto server = Server::Start(dir);
  ASSERT_NE(server, nullptr);
  const std::int64_t s1 = SessionId(server->stub(), "s1");
  httplib::Client http("127.0.0.1", server->http_port());
  http.set_read_timeout(60, 0);
  auto created = http.Post("/v1/assets", R"({"name":"rest-asset","displayName":"Over REST"})", "application/json");
  ASSERT_TRUE(created);
  EXPECT_EQ(created->status, 200) << created->body;
  EXPECT_NE(created->body.find("\"displayName\":\"Over REST\""), std::string::npos) << created->body;
  auto dup = http.Post("/v1/assets", R"({"name":"rest-asset"})", "application/json");
  ASSERT_TRUE(dup);
  EXPECT_EQ(dup->status, 409) << dup->body;
  auto list = http.Get("/v1/assets");
  ASSERT_TRUE(list);
  EXPECT_EQ(list->status, 200);
  EXPECT_NE(list->body.find("\"rest-asset\""), std::string::npos) << list->body;
  EXPECT_NE(list->body.find("\"bridge\""), std::string::npos) << list->body;
  auto session = http.Get("/v1/sessions/" + std::to_string(s1));
  ASSERT_TRUE(session);
  EXPECT_EQ(session->status, 200) << session->body;
  EXPECT_NE(session->body.find("SESSION_STATE_ALIGNED"), std::string::npos) << session->body;
  EXPECT_NE(session->body.find("\"name\":\"s1\""), std::string::npos) << session->body;
  auto history = http.Get("/v1/assets/bridge/history");
  ASSERT_TRUE(history);
  EXPECT_EQ(history->status, 200) << history->body;
  EXPECT_NE(history->body.find("SESSION_STATE_ROOT"), std::string::npos) << history->body;
  auto missing = http.Get("/v1/sessions/424242");
  ASSERT_TRUE(missing);
  EXPECT_EQ(missing->status, 404) << missing->body;
  server.reset();
  fs::remove_all(dir);
}

}  // namespace
}  // namespace vlma::server
