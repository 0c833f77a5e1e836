// The asset map (server/map_tiles.h) on hand-built archives whose points are known exactly:
// geometry of the tile pyramid, the decimation contract (one point per voxel, every occupied
// voxel kept), session filters, versions, bad requests; and GetServerInfo's route list.
#include "server/map_tiles.h"

#include <grpcpp/server_context.h>
#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>
#include <map>
#include <set>

#include "core/se3.h"
#include "server/service.h"
#include "storage/scan_codec.h"

namespace vlma::server {
namespace {

namespace fs = std::filesystem;

fs::path FreshDir(const std::string& name) {
  const fs::path p = fs::temp_directory_path() / ("vlma_map_tiles_test_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(p);
  fs::create_directories(p);
  return p;
}

/// A floor of points on voxel centres (0.05 + 0.1 k) over [x0, x0 + w) x [y0, y0 + d) at
/// height z, in the lidar frame.
PointCloud Floor(double x0, double y0, double w, double d, double z) {
  PointCloud c;
  for (double x = x0 + 0.05; x < x0 + w; x += 0.1) {
    for (double y = y0 + 0.05; y < y0 + d; y += 0.1) c.points.emplace_back(float(x), float(y), float(z));
  }
  return c;
}

/// A session whose one scan is `cloud`, taken at T_world_lidar = identity.
NewSession SessionOf(const std::string& name, const PointCloud& cloud, const std::string& date) {
  NewSession s;
  s.name = name;
  s.metadata.capture_date = date;
  const TimeNs t0 = 1'700'000'000'000'000'000;
  for (int i = 0; i < 3; ++i) {
    s.trajectory.stamps.push_back(t0 + i * 100'000'000);
    s.trajectory.poses.push_back(Pose::Identity());
  }
  auto blob = EncodeScan(cloud);
  EXPECT_TRUE(blob.ok()) << blob.status().ToString();
  s.scans.push_back({t0, *blob});
  return s;
}

struct Points {
  std::vector<Eigen::Vector3f> xyz;
  std::vector<std::uint16_t> session;
};

Points Decode(const v1::MapTile& t) {
  Points p;
  EXPECT_EQ(t.positions().size(), size_t(t.point_count()) * 12);
  EXPECT_EQ(t.session_index().size(), size_t(t.point_count()) * 2);
  p.session.resize(size_t(t.point_count()));
  std::vector<float> f(size_t(t.point_count()) * 3);
  std::memcpy(f.data(), t.positions().data(), t.positions().size());
  for (size_t i = 0; i + 2 < f.size(); i += 3) p.xyz.emplace_back(f[i], f[i + 1], f[i + 2]);
  std::memcpy(p.session.data(), t.session_index().data(), t.session_index().size());
  return p;
}

class MapTilesTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = FreshDir(::testing::UnitTest::GetInstance()->current_test_info()->name());
    auto a = Archive::Open(dir_ / "archive.db");
    ASSERT_TRUE(a.ok()) << a.status().ToString();
    archive_ = std::move(a).value();
    auto id = archive_->CreateAsset("site");
    ASSERT_TRUE(id.ok());
    asset_id_ = *id;
  }
  void TearDown() override { fs::remove_all(dir_); }

  std::int64_t AddRoot(const PointCloud& cloud) {
    NewSession s = SessionOf("root", cloud, "2024-01-01");
    s.defines_asset_frame = true;
    auto id = archive_->InsertSession(asset_id_, s);
    EXPECT_TRUE(id.ok()) << id.status().ToString();
    return id.ok() ? *id : 0;
  }

  /// A second session, placed with the rigid T_asset_session.
  std::int64_t AddAligned(const std::string& name, const PointCloud& cloud, const Pose& T_asset_session) {
    auto id = archive_->InsertSession(asset_id_, SessionOf(name, cloud, "2024-06-01"));
    EXPECT_TRUE(id.ok()) << id.status().ToString();
    if (!id.ok()) return 0;
    Place(*id, T_asset_session);
    return *id;
  }

  void Place(std::int64_t id, const Pose& T_asset_session) {
    auto s = archive_->GetSession(id);
    ASSERT_TRUE(s.ok());
    AlignmentRecord a;
    a.state = AlignmentState::kAligned;
    a.method = "test";
    a.T_asset_session = SE3Spline::Constant(T_asset_session, s->begin_time, s->end_time).parameters();
    ASSERT_TRUE(archive_->StoreAlignment(id, a).ok());
  }

  v1::MapTile TileOk(MapTiles& m, const v1::AssetMap& map, int level, int x, int y, std::vector<std::int64_t> sessions = {}) {
    v1::GetMapTileRequest r;
    r.set_asset("site");
    r.set_level(level);
    r.set_x(x);
    r.set_y(y);
    r.set_version(map.version());
    for (std::int64_t s : sessions) r.add_session_ids(s);
    auto t = m.Tile(r);
    EXPECT_TRUE(t.ok()) << t.status().ToString();
    return t.ok() ? *t : v1::MapTile();
  }

  fs::path dir_;
  std::unique_ptr<Archive> archive_;
  std::int64_t asset_id_ = 0;
};

TEST_F(MapTilesTest, AnAssetWithoutPlacedSessionsHasAnEmptyMap) {
  MapTiles m(*archive_, {});
  auto map = m.Map("site");
  ASSERT_TRUE(map.ok()) << map.status().ToString();
  EXPECT_EQ(map->levels(), 0);
  EXPECT_EQ(map->sessions_size(), 0);
  v1::GetMapTileRequest r;
  r.set_asset("site");
  auto t = m.Tile(r);
  ASSERT_FALSE(t.ok());
  EXPECT_EQ(t.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(t.status().message().find("no map points"), std::string::npos) << t.status().message();
  EXPECT_EQ(m.Map("nope").status().code(), StatusCode::kNotFound);
}

TEST_F(MapTilesTest, FinestTilesHoldEveryVoxelOnceAndCoarserTilesOnePointPerVoxel) {
  const PointCloud floor = Floor(2.0, -14.0, 28.0, 28.0, -1.5);  // 280 x 280 voxels, all within 50 m
  const std::int64_t root = AddRoot(floor);
  MapTiles m(*archive_, {});
  auto map = m.Map("site");
  ASSERT_TRUE(map.ok()) << map.status().ToString();
  ASSERT_EQ(map->sessions_size(), 1);
  EXPECT_EQ(map->sessions(0).session_id(), root);
  EXPECT_EQ(map->point_count(), std::int64_t(floor.size()));
  // 280 cells do not fit a 256-cell tile: two levels, the root tile 51.2 m across.
  EXPECT_EQ(map->levels(), 2);
  EXPECT_NEAR(map->root_size_m(), 51.2, 1e-9);
  EXPECT_NEAR(map->origin_x(), 2.0, 1e-6);
  EXPECT_NEAR(map->origin_y(), -14.0, 1e-6);
  EXPECT_NEAR(map->min_z(), -1.5, 0.005);

  // Finest level: the four tiles together hold every point exactly once, each in its square.
  std::set<std::tuple<int, int>> cells;
  size_t total = 0;
  std::uint32_t children_expected = 0;
  for (int y = 0; y < 2; ++y) {
    for (int x = 0; x < 2; ++x) {
      const v1::MapTile t = TileOk(m, *map, 1, x, y);
      EXPECT_NEAR(t.size_m(), 25.6, 1e-9);
      EXPECT_NEAR(t.voxel_m(), 0.1, 1e-9);
      EXPECT_EQ(t.children(), 0u) << "the finest level has no children";
      const Points p = Decode(t);
      for (const Eigen::Vector3f& q : p.xyz) {
        EXPECT_GE(q.x(), t.min_x() - 1e-4);
        EXPECT_LT(q.x(), t.min_x() + t.size_m() + 1e-4);
        EXPECT_GE(q.y(), t.min_y() - 1e-4);
        EXPECT_LT(q.y(), t.min_y() + t.size_m() + 1e-4);
        cells.emplace(int(std::floor(q.x() * 10)), int(std::floor(q.y() * 10)));
      }
      total += p.xyz.size();
      if (t.point_count() > 0) children_expected |= 1u << (2 * y + x);
    }
  }
  EXPECT_EQ(total, floor.size());
  EXPECT_EQ(cells.size(), floor.size()) << "no point twice";

  // Level 0: one point per 0.2 m voxel, and every occupied voxel represented.
  const v1::MapTile top = TileOk(m, *map, 0, 0, 0);
  EXPECT_NEAR(top.voxel_m(), 0.2, 1e-9);
  EXPECT_EQ(top.children(), children_expected);
  std::set<std::pair<int, int>> occupied, kept;
  for (const Eigen::Vector3f& q : floor.points) {
    occupied.emplace(int(std::floor((q.x() - top.min_x()) / top.voxel_m())), int(std::floor((q.y() - top.min_y()) / top.voxel_m())));
  }
  for (const Eigen::Vector3f& q : Decode(top).xyz) {
    const bool fresh = kept.emplace(int(std::floor((q.x() - top.min_x()) / top.voxel_m())), int(std::floor((q.y() - top.min_y()) / top.voxel_m()))).second;
    EXPECT_TRUE(fresh) << "two points in one voxel at " << q.transpose();
  }
  EXPECT_EQ(kept, occupied);
  // The same request gives the same bytes.
  EXPECT_EQ(TileOk(m, *map, 0, 0, 0).positions(), top.positions());
}

TEST_F(MapTilesTest, SessionsArePlacedByTheirAlignmentAndCanBeFiltered) {
  const std::int64_t root = AddRoot(Floor(2.0, 2.0, 6.0, 6.0, 0.0));
  Pose T = Pose::Identity();
  T.translation() = Eigen::Vector3d(10.0, 0.0, 1.0);
  const std::int64_t second = AddAligned("second", Floor(2.0, 2.0, 6.0, 6.0, 0.0), T);
  // A pending session is not on the map.
  ASSERT_TRUE(archive_->InsertSession(asset_id_, SessionOf("pending", Floor(2, 2, 2, 2, 0), "2024-09-01")).ok());
  MapTiles m(*archive_, {});
  auto map = m.Map("site");
  ASSERT_TRUE(map.ok()) << map.status().ToString();
  ASSERT_EQ(map->sessions_size(), 2);
  EXPECT_EQ(map->sessions(0).session_id(), root);
  EXPECT_EQ(map->sessions(1).session_id(), second);
  EXPECT_NEAR(map->max_x(), 17.95, 0.01) << "the second session moved 10 m along x";
  EXPECT_NEAR(map->max_z(), 1.0, 0.01);

  const v1::MapTile both = TileOk(m, *map, map->levels() - 1, 0, 0);
  ASSERT_EQ(both.session_ids_size(), 2);
  const Points p = Decode(both);
  for (size_t i = 0; i < p.xyz.size(); ++i) {
    ASSERT_LT(p.session[i], 2);
    const bool moved = both.session_ids(p.session[i]) == second;
    EXPECT_NEAR(p.xyz[i].z(), moved ? 1.0 : 0.0, 0.01);
    EXPECT_EQ(p.xyz[i].x() > 9.0, moved);
  }
  const v1::MapTile only = TileOk(m, *map, map->levels() - 1, 0, 0, {second});
  ASSERT_EQ(only.session_ids_size(), 1);
  EXPECT_EQ(only.session_ids(0), second);
  for (const Eigen::Vector3f& q : Decode(only).xyz) EXPECT_GT(q.x(), 9.0);

  v1::GetMapTileRequest bad;
  bad.set_asset("site");
  bad.add_session_ids(999);
  auto t = m.Tile(bad);
  EXPECT_EQ(t.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(t.status().message().find("session 999"), std::string::npos) << t.status().message();
}

TEST_F(MapTilesTest, ANewAlignmentChangesTheVersion) {
  AddRoot(Floor(2.0, 2.0, 4.0, 4.0, 0.0));
  const std::int64_t second = AddAligned("second", Floor(2.0, 2.0, 4.0, 4.0, 0.0), Pose::Identity());
  MapTileOptions o;
  o.revalidate_after = std::chrono::milliseconds(0);  // every tile request checks the archive
  MapTiles m(*archive_, o);
  auto before = m.Map("site");
  ASSERT_TRUE(before.ok());
  EXPECT_EQ(m.Map("site")->version(), before->version()) << "stable while nothing changes";
  Pose T = Pose::Identity();
  T.translation() = Eigen::Vector3d(0.0, 20.0, 0.0);
  Place(second, T);
  v1::GetMapTileRequest r;
  r.set_asset("site");
  r.set_version(before->version());
  auto stale = m.Tile(r);
  ASSERT_FALSE(stale.ok());
  EXPECT_EQ(stale.status().code(), StatusCode::kFailedPrecondition);
  auto after = m.Map("site");
  ASSERT_TRUE(after.ok());
  EXPECT_NE(after->version(), before->version());
  EXPECT_NEAR(after->max_y(), 25.95, 0.01);
}

TEST_F(MapTilesTest, BadTileAddressesAreNamed) {
  AddRoot(Floor(2.0, 2.0, 4.0, 4.0, 0.0));
  MapTileOptions o;
  o.max_tile_points = 100;
  MapTiles m(*archive_, o);
  auto map = m.Map("site");
  ASSERT_TRUE(map.ok());
  ASSERT_EQ(map->levels(), 1);
  EXPECT_EQ(TileOk(m, *map, 0, 0, 0).point_count(), 100) << "capped at max_tile_points";
  v1::GetMapTileRequest r;
  r.set_asset("site");
  r.set_level(1);
  EXPECT_NE(m.Tile(r).status().message().find("level 1 is out of range"), std::string::npos);
  r.set_level(0);
  r.set_x(1);
  EXPECT_NE(m.Tile(r).status().message().find("outside level 0"), std::string::npos);
  r.set_x(0);
  r.set_asset("nope");
  EXPECT_EQ(m.Tile(r).status().code(), StatusCode::kNotFound);
  MapTileOptions bad;
  bad.tile_grid = 100;
  EXPECT_NE(bad.Validate().message().find("tile_grid"), std::string::npos);
}

TEST(ServerInfo, ListsEveryRestRouteOfTheService) {
  const fs::path dir = FreshDir("info");
  ServerOptions o;
  o.data_dir = dir;
  o.auth.required = false;  // called directly, without a transport: no token to present
  auto service = AlignmentServiceImpl::Create(o);
  ASSERT_TRUE(service.ok()) << service.status().ToString();
  grpc::ServerContext ctx;
  const v1::GetServerInfoRequest request;
  v1::ServerInfo info;
  const grpc::Status got = (*service)->GetServerInfo(&ctx, &request, &info);
  ASSERT_TRUE(got.ok()) << got.error_message();
  EXPECT_EQ(info.caller().role(), v1::TOKEN_ROLE_ADMIN) << "without authentication every caller is an admin";
  EXPECT_FALSE(info.version().empty());
  std::map<std::string, std::string> routes;
  for (const v1::ApiRoute& r : info.routes()) routes[r.rpc()] = r.http_method() + " " + r.path();
  EXPECT_EQ(routes["vlma.v1.AlignmentService/GetMapTile"], "GET /v1/assets/{asset}/map/tiles/{level}/{x}/{y}");
  EXPECT_EQ(routes["vlma.v1.AlignmentService/AlignSession"], "POST /v1/sessions/{session_id}:align");
  EXPECT_EQ(routes.count("vlma.v1.AlignmentService/UploadSession"), 0u) << "gRPC only";
  EXPECT_NE(std::find(info.rpcs().begin(), info.rpcs().end(), "UploadSession"), info.rpcs().end());
  service->reset();
  fs::remove_all(dir);
}

}  // namespace
}  // namespace vlma::server
