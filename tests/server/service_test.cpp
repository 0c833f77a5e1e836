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

#include <google/protobuf/util/message_differencer.h>
#include <gtest/gtest.h>
#include <httplib.h>

#include <algorithm>
#include <cmath>
#include <fstream>

#include "align/metrics.h"
#include "core/se3.h"
#include "io/calibration.h"
#include "io/trajectory.h"
#include "service_fixtures.h"

namespace vlma::server {
namespace {

namespace fs = std::filesystem;
namespace v1 = ::vlma::v1;
using google::protobuf::util::MessageDifferencer;
using namespace service_fixtures;  // NOLINT(google-build-using-namespace): the shared fixtures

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

}  // namespace
}  // namespace vlma::server
