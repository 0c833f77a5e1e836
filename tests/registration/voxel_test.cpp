#include "align/voxel.h"

#include <cmath>
#include <limits>
#include <map>
#include <tuple>

#include <gtest/gtest.h>

namespace vlma {
namespace {

/// 3 points in each voxel of a 4 x 5 x 6 grid of 0.5 m voxels spanning negative and
/// positive coordinates, at known offsets inside the voxel (never on a boundary).
PointCloud KnownGrid(bool with_intensity) {
  PointCloud cloud;
  const double size = 0.5;
  const double offsets[3][3] = {{0.1, 0.2, 0.3}, {0.4, 0.1, 0.2}, {0.25, 0.45, 0.1}};
  for (int x = -2; x < 2; ++x)
    for (int y = -3; y < 2; ++y)
      for (int z = -1; z < 5; ++z)
        for (const auto& o : offsets) {
          cloud.points.emplace_back(float(x * size + o[0]), float(y * size + o[1]),
                                    float(z * size + o[2]));
          if (with_intensity) cloud.intensity.push_back(float(x + y + z) + float(o[0]) * 10);
        }
  return cloud;
}

TEST(VoxelDownsample, OneCentroidPerOccupiedVoxel) {
  const PointCloud cloud = KnownGrid(true);
  ASSERT_EQ(cloud.size(), 4u * 5u * 6u * 3u);
  auto result = VoxelDownsample(cloud, 0.5);
  ASSERT_TRUE(result.ok()) << result.status().ToString();
  const PointCloud& out = *result;
  ASSERT_EQ(out.size(), 120u);
  ASSERT_EQ(out.intensity.size(), 120u);
  // Centroid offset = mean of the three offsets = (0.25, 0.25, 0.2).
  std::map<std::tuple<int, int, int>, int> seen;
  for (size_t i = 0; i < out.size(); ++i) {
    const Eigen::Vector3f& p = out.points[i];
    const int vx = int(std::floor(p.x() / 0.5)), vy = int(std::floor(p.y() / 0.5)),
              vz = int(std::floor(p.z() / 0.5));
    EXPECT_NEAR(p.x() - vx * 0.5, 0.25, 1e-5);
    EXPECT_NEAR(p.y() - vy * 0.5, 0.25, 1e-5);
    EXPECT_NEAR(p.z() - vz * 0.5, 0.2, 1e-5);
    EXPECT_NEAR(out.intensity[i], float(vx + vy + vz) + 2.5f, 1e-4);
    ++seen[{vx, vy, vz}];
  }
  EXPECT_EQ(seen.size(), 120u);
  // First-appearance order: the first voxel is the first input point's.
  EXPECT_NEAR(out.points[0].x(), -1.0 + 0.25, 1e-5);
}

TEST(VoxelDownsample, CountsForCoarserAndFinerVoxels) {
  const PointCloud cloud = KnownGrid(false);
  // 1 m voxels: x in [-1, 1) -> 2, y in [-1.5, 1) -> 3 ([-2,-1), [-1,0), [0,1)), z in [-0.5, 2.5) -> 4.
  auto coarse = VoxelDownsample(cloud, 1.0);
  ASSERT_TRUE(coarse.ok());
  EXPECT_EQ(coarse->size(), 2u * 3u * 4u);
  EXPECT_TRUE(coarse->intensity.empty());
  // Tiny voxels keep every distinct point.
  auto fine = VoxelDownsample(cloud, 0.01);
  ASSERT_TRUE(fine.ok());
  EXPECT_EQ(fine->size(), cloud.size());
}

TEST(VoxelDownsample, SkipsNonFiniteAndRejectsBadInput) {
  PointCloud cloud = KnownGrid(false);
  cloud.points.emplace_back(std::numeric_limits<float>::quiet_NaN(), 0.f, 0.f);
  auto result = VoxelDownsample(cloud, 0.5);
  ASSERT_TRUE(result.ok());
  EXPECT_EQ(result->size(), 120u);

  for (const double bad : {0.0, -1.0, std::numeric_limits<double>::infinity(),
                           std::numeric_limits<double>::quiet_NaN()}) {
    auto r = VoxelDownsample(cloud, bad);
    ASSERT_FALSE(r.ok());
    EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
    EXPECT_NE(r.status().message().find("voxel_size"), std::string::npos);
  }
  PointCloud mismatched = KnownGrid(false);
  mismatched.intensity = {1.0f, 2.0f};
  auto r = VoxelDownsample(mismatched, 0.5);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("intensity"), std::string::npos);

  PointCloud far;
  far.points.emplace_back(1e5f, 0.f, 0.f);
  EXPECT_EQ(VoxelDownsample(far, 0.01).status().code(), StatusCode::kInvalidArgument);
  EXPECT_TRUE(VoxelDownsample(far, 1.0).ok());
  EXPECT_TRUE(VoxelDownsample(PointCloud{}, 0.1)->empty());
}

TEST(CropCloud, RemovesEgoBoxAndFarPoints) {
  PointCloud cloud;
  cloud.points = {{0.5f, 0.5f, 0.0f},   // inside the ego box
                  {1.5f, 0.0f, 0.0f},   // kept
                  {0.0f, 0.0f, -1.5f},  // kept (below the box)
                  {30.0f, 0.0f, 0.0f},  // beyond max range
                  {0.0f, 19.9f, 0.0f},  // kept
                  {-0.9f, -0.9f, 0.9f}};  // inside
  cloud.intensity = {1, 2, 3, 4, 5, 6};
  CropOptions options;
  options.max_range = 20.0;
  auto result = CropCloud(cloud, options);
  ASSERT_TRUE(result.ok()) << result.status().ToString();
  ASSERT_EQ(result->size(), 3u);
  EXPECT_EQ(result->points[0], Eigen::Vector3f(1.5f, 0.0f, 0.0f));
  EXPECT_EQ(result->intensity, (std::vector<float>{2, 3, 5}));

  options.ego_half_extent = Eigen::Vector3d::Zero();
  options.max_range = std::numeric_limits<double>::infinity();
  EXPECT_EQ(CropCloud(cloud, options)->size(), cloud.size());
}

TEST(CropCloud, RejectsBadOptions) {
  CropOptions options;
  options.ego_half_extent.y() = -1.0;
  auto r = CropCloud(PointCloud{}, options);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("ego_half_extent[1]"), std::string::npos);
  options = CropOptions{};
  options.max_range = 0.0;
  r = CropCloud(PointCloud{}, options);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("max_range"), std::string::npos);
}

}  // namespace
}  // namespace vlma
