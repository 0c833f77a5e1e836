#pragma once
// The cached inputs of service_test (one binary, several source files): the simulated
// bridge sessions and a data dir with them uploaded and two aligned, built once across the
// test processes (tests/sim_cache.h, service_harness.h's CachedDir), plus small helpers the
// files share. Tests that need an archive copy the cached data dir into their own temp dir.

#include <gtest/gtest.h>

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "sim/simulator.h"
#include "tests/sim_cache.h"
#include "vlma/v1/vlma.grpc.pb.h"
#include "service_harness.h"

namespace vlma::server::service_fixtures {

namespace fs = std::filesystem;
namespace v1 = ::vlma::v1;
using Stub = v1::AlignmentService::Stub;
using namespace testing_harness;  // NOLINT(google-build-using-namespace): the shared harness

inline constexpr const char* kAsset = "bridge";


inline sim::SimOptions SimSet() {
  sim::SimOptions o;
  o.scene = sim::SceneKind::kBridge;
  o.seed = 21;
  o.sessions = 3;
  o.duration = 15;
  o.routes = {sim::RouteMode::kSame, sim::RouteMode::kSame, sim::RouteMode::kReverse};
  return o;
}
inline std::string SimKey() { return "bridge_s21_n3_d15_same-same-reverse"; }

inline fs::path SimDir() {
  static const fs::path dir = [] {
    auto r = test::CachedSimulation(SimSet());
    EXPECT_TRUE(r.ok()) << r.status().ToString();
    return r.ok() ? *r : fs::path();
  }();
  return dir;
}

/// Cached archives of other builds of this test (they are ~250 MB each).
inline void RemoveStaleArchives(const std::string& keep) {
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(fs::temp_directory_path(), ec)) {
    const std::string n = e.path().filename().string();
    if (n.rfind("vlma_service_test_archive_", 0) == 0 && n.rfind(keep, 0) != 0) fs::remove_all(e.path(), ec);
  }
}

inline std::vector<v1::Session> Sessions(Stub& stub, const std::string& asset = kAsset) {
  v1::ListSessionsRequest r;
  r.set_asset(asset);
  v1::ListSessionsResponse resp;
  auto s = stub.ListSessions(Ctx().get(), r, &resp);
  EXPECT_TRUE(s.ok()) << s.error_message();
  return {resp.sessions().begin(), resp.sessions().end()};
}

inline std::int64_t SessionId(Stub& stub, const std::string& name) {
  for (const auto& s : Sessions(stub)) {
    if (s.name() == name) return s.session_id();
  }
  ADD_FAILURE() << "no session " << name;
  return 0;
}

/// Three sessions uploaded (s0, s1 by UploadChunk, s2 by the UploadSession stream), s1 and
/// s2 aligned. Checks every step.
inline void BuildAlignedArchive(const fs::path& data_dir) {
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

inline fs::path AlignedArchive() {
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
inline fs::path AlignedCopy(const std::string& name) {
  const fs::path cache = AlignedArchive();
  EXPECT_FALSE(cache.empty());
  const fs::path dir = FreshDir(name);
  if (!cache.empty()) fs::copy(cache, dir, fs::copy_options::recursive | fs::copy_options::overwrite_existing);
  return dir;
}

inline v1::ExportTrajectoryResponse Export(Stub& stub, std::int64_t id, const std::string& frame, grpc::Status* status = nullptr) {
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

}  // namespace vlma::server::service_fixtures
