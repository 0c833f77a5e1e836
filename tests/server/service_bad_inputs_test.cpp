// Bad uploads and unknown ids against the real service: each refused with a status naming
// the problem, nothing of a failed upload stored.
#include "server/service.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <fstream>
#include <sstream>
#include <tuple>

#include "server/status_map.h"
#include "service_fixtures.h"

namespace vlma::server {
namespace {

namespace fs = std::filesystem;
namespace v1 = ::vlma::v1;
using namespace service_fixtures;  // NOLINT(google-build-using-namespace): the shared fixtures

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

}  // namespace
}  // namespace vlma::server
