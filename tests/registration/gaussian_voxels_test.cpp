// Per-voxel Gaussians (align/gaussian_voxels.h) and voxelized GICP (AlignVgicp) on the
// synthetic scene: voxel statistics against hand-made clouds, pose recovery against the
// known transform, and bad input.
#include "align/gaussian_voxels.h"

#include <cmath>
#include <cstdint>
#include <iostream>
#include <limits>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "align/gicp.h"
#include "core/se3.h"
#include "tests/registration/synthetic_scene.h"

namespace vlma {
namespace {

constexpr double kDegToRad = M_PI / 180.0;

TEST(GaussianVoxels, OptionsValidateEveryField) {
  EXPECT_TRUE(GaussianVoxelOptions{}.Validate().ok());
  const auto expect_bad = [](GaussianVoxelOptions o, const std::string& field) {
    const Status s = o.Validate();
    ASSERT_FALSE(s.ok()) << field;
    EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
    EXPECT_NE(s.message().find(field), std::string::npos) << s.message();
  };
  GaussianVoxelOptions o;
  o.voxel = 0;
  expect_bad(o, "voxel");
  o.voxel = std::numeric_limits<double>::quiet_NaN();
  expect_bad(o, "voxel");
  o = {};
  o.min_points = 2;
  expect_bad(o, "min_points");
  o = {};
  o.covariance_epsilon = 0;
  expect_bad(o, "covariance_epsilon");
  o.covariance_epsilon = 1.5;
  expect_bad(o, "covariance_epsilon");
  EXPECT_FALSE(GaussianVoxelMap::Create({}, o).ok());
}

TEST(GaussianVoxels, MeansNormalsAndCountsOfAPlanarGrid) {
  // Points on z = 0.25 on a 0.1 m grid over [0, 2) x [0, 1): 1 m voxels hold 100 each.
  std::vector<Eigen::Vector3f> points;
  for (int i = 0; i < 20; ++i)
    for (int j = 0; j < 10; ++j) points.emplace_back(0.05f + 0.1f * i, 0.05f + 0.1f * j, 0.25f);
  points.emplace_back(5.5f, 5.5f, 5.5f);  // a lone point: voxel dropped (< min_points)
  points.emplace_back(std::numeric_limits<float>::quiet_NaN(), 0.f, 0.f);  // skipped
  GaussianVoxelOptions o;
  o.voxel = 1.0;
  auto map = GaussianVoxelMap::Create(points, o);
  ASSERT_TRUE(map.ok()) << map.status().ToString();
  ASSERT_EQ(map->size(), 2u);
  EXPECT_DOUBLE_EQ(map->voxel_size(), 1.0);
  for (size_t v = 0; v < 2; ++v) {
    EXPECT_EQ(map->counts()[v], 100u);
    EXPECT_NEAR(map->means()[v].x(), 0.5 + static_cast<double>(v), 1e-5);  // first appearance order
    EXPECT_NEAR(map->means()[v].y(), 0.5, 1e-5);
    EXPECT_NEAR(map->means()[v].z(), 0.25, 1e-5);
    EXPECT_NEAR(std::abs(map->normals()[v].z()), 1.0, 1e-5);
  }
  std::uint32_t index = 99;
  ASSERT_TRUE(map->Find(Eigen::Vector3f(1.9f, 0.1f, 0.9f), &index));
  EXPECT_EQ(index, 1u);
  EXPECT_FALSE(map->Find(Eigen::Vector3f(5.5f, 5.5f, 5.5f), &index));  // dropped voxel
  EXPECT_FALSE(map->Find(Eigen::Vector3f(-0.1f, 0.5f, 0.5f), &index));  // floor: voxel -1
  EXPECT_FALSE(GaussianVoxelMap().Find(Eigen::Vector3f::Zero(), &index));

  points.emplace_back(3e6f, 0.f, 0.f);  // beyond 2^20 voxels of 1 m
  auto far = GaussianVoxelMap::Create(points, o);
  ASSERT_FALSE(far.ok());
  EXPECT_EQ(far.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(far.status().message().find("2^20"), std::string::npos) << far.status().message();
}

TEST(Vgicp, RecoversAKnownOffsetLikeGicp) {
  const testing::SyntheticScene scene(7);
  const Pose T_target_source =
      MakePose(Eigen::Vector3d(0.35, -0.3, 0.15), 2.0 * kDegToRad, -1.5 * kDegToRad, 4.5 * kDegToRad);
  PointCloud target, source;
  target.points = scene.Sample(60000, 0.005, 107);
  source.points = scene.SampleInFrame(20000, 0.005, 207, T_target_source.inverse());
  GicpOptions g;
  g.max_correspondence_distance = 2.0;
  g.num_threads = 1;
  auto src = GicpCloud::Create(source, g);
  ASSERT_TRUE(src.ok()) << src.status().ToString();
  GaussianVoxelOptions vo;
  vo.voxel = 0.5;
  auto voxels = GaussianVoxelMap::Create(target.points, vo);
  ASSERT_TRUE(voxels.ok()) << voxels.status().ToString();
  auto r = AlignVgicp(*voxels, *src, Pose::Identity(), g);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const Pose delta = T_target_source.inverse() * r->T_target_source;
  std::cout << "[vgicp 0.5 m / 5 deg, 0.5 m voxels] " << r->iterations << " it, err "
            << TranslationNorm(delta) * 1000 << " mm / " << RotationAngleDeg(delta) << " deg\n";
  EXPECT_TRUE(r->converged);
  EXPECT_LT(TranslationNorm(delta), 0.02);
  EXPECT_LT(RotationAngleDeg(delta), 0.2);
  // Source points in voxels the map dropped (< min_points: edges, sparse corners) pair with
  // nothing: ~72 % pair on this scene at 0.5 m voxels.
  EXPECT_GT(r->inlier_ratio, 0.6);

  // Nothing of the source lies in a voxel under a 1 km guess: no correspondences.
  auto none = AlignVgicp(*voxels, *src, MakePose(Eigen::Vector3d(1000, 0, 0), 0, 0, 0), g);
  ASSERT_FALSE(none.ok());
  EXPECT_EQ(none.status().code(), StatusCode::kFailedPrecondition);
  auto empty = AlignVgicp(GaussianVoxelMap(), *src, Pose::Identity(), g);
  ASSERT_FALSE(empty.ok());
  EXPECT_NE(empty.status().message().find("target"), std::string::npos) << empty.status().message();
}

}  // namespace
}  // namespace vlma
