// The server's change detection end to end: two simulated lab sessions (lidar only; the
// second has a 4 cm spall) uploaded and aligned by a server with change detection on, then
// ListChanges / GetChange / ExportChangeMap / GetTimeline over gRPC and REST: the spall is
// listed, pages visit every change once, bad regions and unknown or other-asset ids are
// refused with the codes of the other RPCs.
#include <cmath>
#include <fstream>
#include <set>

#include "io/trajectory.h"
#include "sim/scene.h"
#include "sim/simulator.h"
#include "tests/server/service_harness.h"  // (httplib comes with server/transport.h, which tames its <resolv.h>)
#include "tests/sim_cache.h"

namespace vlma::server {
namespace {

using namespace testing_harness;

constexpr const char* kAsset = "lab-changes";

/// Two lidar-only lab sessions 30 days apart; the second has a 4 cm deep spall. No SLAM
/// drift (each session is its ground truth in an offset world frame): the test is about the
/// server's flow, so the lidar alignment must not blur a 4 cm change (with drift, a 10 s
/// `lma` alignment of one relative pose leaves cm-level errors that make false changes).
sim::SimOptions Chain() {
  sim::SimOptions o;
  o.scene = sim::SceneKind::kLab;
  o.seed = 4;
  o.sessions = 2;
  o.duration = 10.0;
  o.changes = sim::ChangeLevel::kNone;
  o.growing_spall_m = 0.04;
  o.drift_percent = 0.0;
  o.write_images = false;
  return o;
}

ServerOptions WithChanges() {
  ServerOptions o = NoAuth();
  o.detect_changes = true;
  o.changes.engine.core_spacing_m = 0.1;  // a coarser grid keeps the test quick
  return o;
}

struct World {
  fs::path dir;
  std::int64_t root = 0, target = 0;
  std::string job_message;
  Eigen::Vector3d spall = Eigen::Vector3d::Zero();  ///< asset frame (session 0's world)
};

/// The spall's centre in session 0's world frame (the asset frame): the simulator's truth
/// is in its ground-truth frame; session 0's SLAM pose and ground truth at the scan nearest
/// the spall relate the two.
Eigen::Vector3d SpallInAssetFrame(const fs::path& sims) {
  const sim::SimOptions o = Chain();
  sim::SceneOptions so;
  so.kind = o.scene;
  so.seed = o.seed;
  so.route_length = o.speed * o.duration;
  so.sessions = o.sessions;
  so.changes = o.changes;
  so.growing_spall_m = o.growing_spall_m;
  so.session = 1;
  const sim::Scene scene = sim::BuildScene(so);
  Eigen::Vector3d c = Eigen::Vector3d::Zero();
  for (const auto& d : scene.damage_truth) {
    if (d.growing) c = d.center.cast<double>();
  }
  auto est = ReadTum(sims / "session_0" / "trajectory.tum");
  auto gt = ReadTum(sims / "session_0" / "ground_truth.tum");
  EXPECT_TRUE(est.ok() && gt.ok());
  if (!est.ok() || !gt.ok()) return c;
  size_t best = 0;
  for (size_t i = 0; i < est->size(); ++i) {
    auto g = gt->At(est->stamps[i]);
    auto gb = gt->At(est->stamps[best]);
    if (g.ok() && gb.ok() && (g->translation() - c).norm() < (gb->translation() - c).norm()) best = i;
  }
  const Pose T_est_gt = est->poses[best] * gt->At(est->stamps[best])->inverse();
  return T_est_gt * c;
}

void BuildWorld(const fs::path& dir) {
  auto sims = test::CachedSimulation(Chain());
  ASSERT_TRUE(sims.ok()) << sims.status().ToString();
  World w;
  auto server = Server::Start(dir, WithChanges());
  ASSERT_NE(server, nullptr);
  Stub& stub = server->stub();
  ASSERT_TRUE(CreateAsset(stub, kAsset).ok());
  Uploaded a = UploadChunked(stub, kAsset, "visit-0", TarOf(*sims / "session_0"));
  ASSERT_TRUE(a.status.ok()) << a.status.error_message();
  Uploaded b = UploadChunked(stub, kAsset, "visit-1", TarOf(*sims / "session_1"));
  ASSERT_TRUE(b.status.ok()) << b.status.error_message();
  grpc::Status s;
  const v1::Job job = Align(stub, b.session.session_id(), &s, "lma");
  ASSERT_TRUE(s.ok()) << s.error_message();
  const v1::Job done = WatchToEnd(stub, job.job_id());
  ASSERT_EQ(done.state(), v1::JOB_STATE_SUCCEEDED) << done.message();
  const double job_s = static_cast<double>(done.end_time().seconds() - done.start_time().seconds()) +
                       1e-9 * (done.end_time().nanos() - done.start_time().nanos());
  std::printf("job %lld: %.1f s (alignment + change detection): %s\n", static_cast<long long>(done.job_id()), job_s,
              done.message().c_str());
  server.reset();
  std::ofstream out(dir / "world.txt");
  out << a.session.session_id() << " " << b.session.session_id() << "\n" << done.message() << "\n";
  const Eigen::Vector3d c = SpallInAssetFrame(*sims);
  out.precision(17);
  out << c.x() << " " << c.y() << " " << c.z() << "\n";
}

World Load() {
  static const fs::path cache = CachedDir("vlma_changes_api_" + ExeStamp(), BuildWorld);
  World w;
  EXPECT_FALSE(cache.empty());
  if (cache.empty()) return w;
  w.dir = FreshDir("changes");
  fs::copy(cache, w.dir, fs::copy_options::recursive | fs::copy_options::overwrite_existing);
  std::ifstream in(w.dir / "world.txt");
  in >> w.root >> w.target;
  in.ignore();
  std::getline(in, w.job_message);
  in >> w.spall.x() >> w.spall.y() >> w.spall.z();
  return w;
}

class ChangesApi : public ::testing::Test {
 protected:
  void SetUp() override {
    w_ = Load();
    ASSERT_GT(w_.target, 0);
    server_ = Server::Start(w_.dir, WithChanges());
    ASSERT_NE(server_, nullptr);
  }
  Stub& stub() { return server_->stub(); }
  v1::ListChangesResponse List(v1::ListChangesRequest r, grpc::Status* status = nullptr) {
    if (r.asset().empty()) r.set_asset(kAsset);
    v1::ListChangesResponse out;
    const grpc::Status s = stub().ListChanges(Ctx().get(), r, &out);
    if (status) {
      *status = s;
    } else {
      EXPECT_TRUE(s.ok()) << s.error_message();
    }
    return out;
  }
  World w_;
  std::unique_ptr<Server> server_;
};

TEST_F(ChangesApi, AfterTheAlignmentTheSpallIsListed) {
  EXPECT_NE(w_.job_message.find("changes: "), std::string::npos) << w_.job_message;
  EXPECT_NE(w_.job_message.find("against session " + std::to_string(w_.root)), std::string::npos) << w_.job_message;
  const v1::ListChangesResponse all = List({});
  ASSERT_GT(all.changes_size(), 0) << w_.job_message;
  int found = 0;
  for (const v1::Change& c : all.changes()) {
    EXPECT_EQ(c.session_id(), w_.target);
    EXPECT_EQ(c.reference_session_id(), w_.root);
    EXPECT_TRUE(c.before_thumbnail().empty());  // lists carry none
    const Eigen::Vector3d centre(c.center().x(), c.center().y(), c.center().z());
    if ((centre - w_.spall).norm() > 0.3) continue;
    ++found;
    EXPECT_EQ(c.kind(), v1::CHANGE_KIND_LOSS);
    EXPECT_NEAR(c.magnitude_m(), 0.04, 0.015);
    EXPECT_LT(c.mean_distance_m(), -c.lod_m());
    EXPECT_GT(c.max_depth_m(), 0.0);
    EXPECT_GT(c.area_m2(), 0.05);
  }
  std::string nearest;
  for (const v1::Change& c : all.changes()) {
    const Eigen::Vector3d centre(c.center().x(), c.center().y(), c.center().z());
    if ((centre - w_.spall).norm() < 1.5) {
      nearest += "\n  " + std::to_string(c.kind()) + " at " + std::to_string((centre - w_.spall).norm()) + " m: " +
                 std::to_string(c.magnitude_m()) + " m, " + std::to_string(c.area_m2()) + " m2, offset " +
                 std::to_string(centre.x() - w_.spall.x()) + " " + std::to_string(centre.y() - w_.spall.y()) + " " +
                 std::to_string(centre.z() - w_.spall.z());
    }
  }
  // (The engine may split one spall into two neighbouring clusters: at least one is required.)
  EXPECT_GE(found, 1) << "the 4 cm spall at " << w_.spall.transpose() << "; " << all.changes_size()
                      << " changes; within 1.5 m:" << nearest;
  // Kind and size filters.
  v1::ListChangesRequest gains;
  gains.set_kind(v1::CHANGE_KIND_GAIN);
  const v1::ListChangesResponse gained = List(gains);
  for (const v1::Change& c : gained.changes()) EXPECT_EQ(c.kind(), v1::CHANGE_KIND_GAIN);
  v1::ListChangesRequest huge;
  huge.set_min_area_m2(1e6);
  EXPECT_EQ(List(huge).changes_size(), 0);
  v1::ListChangesRequest pair;
  pair.set_session_id(w_.target);
  pair.set_reference_session_id(w_.root);
  EXPECT_EQ(List(pair).changes_size(), all.changes_size());
  pair.set_session_id(w_.root);  // the root was compared against nothing
  EXPECT_EQ(List(pair).changes_size(), 0);
}

TEST_F(ChangesApi, RegionsSelectAndBadRegionsAreRefused) {
  v1::ListChangesRequest r;
  const auto box = [&](const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
    r.mutable_region()->mutable_min()->set_x(lo.x());
    r.mutable_region()->mutable_min()->set_y(lo.y());
    r.mutable_region()->mutable_min()->set_z(lo.z());
    r.mutable_region()->mutable_max()->set_x(hi.x());
    r.mutable_region()->mutable_max()->set_y(hi.y());
    r.mutable_region()->mutable_max()->set_z(hi.z());
  };
  box(w_.spall - Eigen::Vector3d::Constant(0.2), w_.spall + Eigen::Vector3d::Constant(0.2));
  const v1::ListChangesResponse near = List(r);
  ASSERT_GE(near.changes_size(), 1);
  box(w_.spall + Eigen::Vector3d(500, 500, 0), w_.spall + Eigen::Vector3d(501, 501, 1));
  EXPECT_EQ(List(r).changes_size(), 0);
  grpc::Status s;
  box(Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(NAN, 1, 1));
  List(r, &s);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << s.error_message();
  EXPECT_NE(s.error_message().find("region"), std::string::npos) << s.error_message();
  box(Eigen::Vector3d(1, 0, 0), Eigen::Vector3d(0, 1, 1));
  List(r, &s);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << s.error_message();
  EXPECT_NE(s.error_message().find("inverted"), std::string::npos) << s.error_message();
  v1::ListChangesRequest neg;
  neg.set_min_magnitude_m(-1);
  List(neg, &s);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  // The same region over REST (dotted query parameters).
  httplib::Client http("127.0.0.1", server_->http_port());
  const Eigen::Vector3d lo = w_.spall - Eigen::Vector3d::Constant(0.2), hi = w_.spall + Eigen::Vector3d::Constant(0.2);
  const std::string q = "/v1/assets/" + std::string(kAsset) + "/changes?region.min.x=" + std::to_string(lo.x()) +
                        "&region.min.y=" + std::to_string(lo.y()) + "&region.min.z=" + std::to_string(lo.z()) +
                        "&region.max.x=" + std::to_string(hi.x()) + "&region.max.y=" + std::to_string(hi.y()) +
                        "&region.max.z=" + std::to_string(hi.z());
  auto res = http.Get(q);
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 200) << res->body;
  EXPECT_NE(res->body.find("\"changeId\""), std::string::npos) << res->body;
  res = http.Get("/v1/assets/" + std::string(kAsset) + "/changes?region.min.x=2&region.max.x=1");
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 400) << res->body;
}

TEST_F(ChangesApi, PagesVisitEveryChangeOnce) {
  const v1::ListChangesResponse all = List({});
  ASSERT_GT(all.changes_size(), 0);
  std::vector<std::int64_t> ids;
  v1::ListChangesRequest r;
  r.set_page_size(1);
  for (int page = 0; page < 1000; ++page) {
    const v1::ListChangesResponse p = List(r);
    ASSERT_LE(p.changes_size(), 1);
    for (const v1::Change& c : p.changes()) ids.push_back(c.change_id());
    if (p.next_page_token().empty()) break;
    r.set_page_token(p.next_page_token());
  }
  ASSERT_EQ(ids.size(), static_cast<size_t>(all.changes_size()));
  for (int i = 0; i < all.changes_size(); ++i) EXPECT_EQ(ids[static_cast<size_t>(i)], all.changes(i).change_id());
  v1::ListChangesRequest bad;
  bad.set_page_token("x12");
  grpc::Status s;
  List(bad, &s);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << s.error_message();
}

TEST_F(ChangesApi, GetChangeAndTheStreamedChangeMap) {
  const v1::ListChangesResponse all = List({});
  ASSERT_GT(all.changes_size(), 0);
  v1::GetChangeRequest g;
  g.set_change_id(all.changes(0).change_id());
  v1::Change one;
  ASSERT_TRUE(stub().GetChange(Ctx().get(), g, &one).ok());
  EXPECT_EQ(one.center().x(), all.changes(0).center().x());
  EXPECT_EQ(one.lod_m(), all.changes(0).lod_m());
  EXPECT_TRUE(one.after_thumbnail().empty());  // lidar-only sessions have no keyframe images

  v1::ExportChangeMapRequest e;
  e.set_session_id(w_.target);
  auto ctx = Ctx();
  auto reader = stub().ExportChangeMap(ctx.get(), e);
  std::string ply;
  v1::ChangeMapChunk c;
  std::uint64_t points = 0;
  while (reader->Read(&c)) {
    EXPECT_EQ(c.offset(), static_cast<std::int64_t>(ply.size()));
    if (c.offset() == 0) {
      points = c.point_count();
      EXPECT_EQ(c.reference_session_id(), w_.root);
    }
    ply += c.data();
  }
  ASSERT_TRUE(reader->Finish().ok());
  ASSERT_GT(points, 1000u);
  const size_t header_end = ply.find("end_header\n");
  ASSERT_NE(header_end, std::string::npos);
  const std::string header = ply.substr(0, header_end);
  EXPECT_NE(header.find("element vertex " + std::to_string(points)), std::string::npos);
  for (const char* p : {"distance_m", "lod_m", "change_id"}) EXPECT_NE(header.find(p), std::string::npos) << p;
  EXPECT_EQ(ply.size() - header_end - 11, points * 38);
}

TEST_F(ChangesApi, UnknownIdsAndOtherAssetsAreNotFound) {
  grpc::Status s;
  v1::GetChangeRequest g;
  g.set_change_id(987654321);
  v1::Change c;
  EXPECT_EQ(stub().GetChange(Ctx().get(), g, &c).error_code(), grpc::StatusCode::NOT_FOUND);
  g.set_change_id(0);
  EXPECT_EQ(stub().GetChange(Ctx().get(), g, &c).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  v1::ListChangesRequest r;
  r.set_asset("no-such-asset");
  List(r, &s);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::NOT_FOUND);
  r.set_asset(kAsset);
  r.set_session_id(987654321);
  List(r, &s);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::NOT_FOUND);
  // A session of this asset named under another asset: as unknown.
  ASSERT_TRUE(CreateAsset(stub(), "elsewhere").ok());
  r.set_asset("elsewhere");
  r.set_session_id(w_.target);
  List(r, &s);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::NOT_FOUND) << s.error_message();
  EXPECT_EQ(s.error_message(), "session " + std::to_string(w_.target) + " not found");
  // Change maps: unknown session NOT_FOUND; a session without a report FAILED_PRECONDITION.
  const auto export_code = [&](std::int64_t session, std::int64_t reference) {
    v1::ExportChangeMapRequest e;
    e.set_session_id(session);
    e.set_reference_session_id(reference);
    auto ctx = Ctx();
    auto reader = stub().ExportChangeMap(ctx.get(), e);
    v1::ChangeMapChunk chunk;
    while (reader->Read(&chunk)) {
    }
    return reader->Finish().error_code();
  };
  EXPECT_EQ(export_code(987654321, 0), grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(export_code(w_.root, 0), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_EQ(export_code(w_.target, 987654321), grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(export_code(w_.target, w_.root), grpc::StatusCode::OK);
}

TEST_F(ChangesApi, TimelineOfTheSpallAndBadTimelineRequests) {
  v1::GetTimelineRequest t;
  t.set_asset(kAsset);
  t.set_x(w_.spall.x());
  t.set_y(w_.spall.y());
  t.set_z(w_.spall.z());
  t.set_radius_m(0.2);
  v1::Timeline tl;
  const grpc::Status s = stub().GetTimeline(Ctx().get(), t, &tl);
  ASSERT_TRUE(s.ok()) << s.error_message();
  ASSERT_EQ(tl.entries_size(), 2);
  EXPECT_TRUE(tl.entries(0).reference());
  EXPECT_EQ(tl.entries(0).session_id(), w_.root);
  ASSERT_TRUE(tl.entries(1).observed()) << tl.entries(1).note();
  EXPECT_NEAR(tl.entries(1).distance_m(), -0.04, 0.01);
  EXPECT_TRUE(tl.entries(1).significant());
  EXPECT_TRUE(tl.trend_fitted());
  EXPECT_LT(tl.rate_mm_per_year(), 0.0);
  t.set_radius_m(0);
  EXPECT_EQ(stub().GetTimeline(Ctx().get(), t, &tl).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  t.set_radius_m(0.2);
  t.set_x(NAN);
  EXPECT_EQ(stub().GetTimeline(Ctx().get(), t, &tl).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  t.set_x(0);
  t.set_asset("no-such-asset");
  EXPECT_EQ(stub().GetTimeline(Ctx().get(), t, &tl).error_code(), grpc::StatusCode::NOT_FOUND);
}

}  // namespace
}  // namespace vlma::server
