// Tests on real recorded data (never copied into the repository). They run only when
// VLMA_REAL_DATA points at the real data folder (e.g. ../shared/data/real) and skip otherwise.

#include <algorithm>
#include <cmath>
#include <vector>

#include <gtest/gtest.h>

#include "core/se3.h"
#include "io/image.h"
#include "io/pointcloud.h"
#include "io/trajectory.h"
#include "test_util.h"

namespace vlma {
namespace {

TEST(RealData, KittiVelodyneScan) {
  VLMA_REAL_DATA_OR_SKIP(root);
  const auto path = root / "kitti00_lidar" / "000094.bin";
  CloudReadInfo info;
  auto cloud = ReadKittiBin(path, &info);
  ASSERT_TRUE(cloud.ok()) << cloud.status().ToString();
  EXPECT_EQ(cloud->size() + info.dropped_non_finite, std::filesystem::file_size(path) / 16);
  EXPECT_GT(cloud->size(), 110000u);
  EXPECT_LT(cloud->size(), 135000u);
  ASSERT_TRUE(cloud->has_intensity());
  double max_range = 0;
  std::vector<float> z;
  for (size_t i = 0; i < cloud->size(); ++i) {
    const Eigen::Vector3f& p = cloud->points[i];
    max_range = std::max(max_range, static_cast<double>(p.head<2>().norm()));
    z.push_back(p.z());
    ASSERT_GE(cloud->intensity[i], 0.f);  // KITTI reflectance is in [0, 1]
    ASSERT_LE(cloud->intensity[i], 1.f);
  }
  EXPECT_GT(max_range, 40.0);  // HDL-64: up to ~120 m, typically ~80 m in a street
  EXPECT_LT(max_range, 130.0);
  std::sort(z.begin(), z.end());
  EXPECT_NEAR(z[z.size() / 2], -1.4, 0.6);   // roof-mounted at ~1.73 m: most returns near the ground
  EXPECT_GT(z[z.size() / 100], -3.5);
  EXPECT_LT(z[z.size() * 99 / 100], 4.0);
  EXPECT_GT(z.front(), -30.f);
  EXPECT_LT(z.back(), 30.f);
}

TEST(RealData, GicpPairPly) {
  VLMA_REAL_DATA_OR_SKIP(root);
  for (const char* name : {"source.ply", "target.ply"}) {
    auto cloud = ReadPly(root / "gicp_pair" / name);
    ASSERT_TRUE(cloud.ok()) << cloud.status().ToString();
    EXPECT_GT(cloud->size(), 60000u) << name;
    EXPECT_LT(cloud->size(), 80000u) << name;
    EXPECT_TRUE(cloud->has_intensity()) << name;  // "scalar_intensity"
    Eigen::Vector3f lo = cloud->points[0], hi = cloud->points[0];
    for (const auto& p : cloud->points) {
      lo = lo.cwiseMin(p);
      hi = hi.cwiseMax(p);
    }
    EXPECT_LT((hi - lo).maxCoeff(), 500.f) << name;
    EXPECT_GT((hi - lo).maxCoeff(), 10.f) << name;
  }
}

TEST(RealData, PlyRoundTripOfRealScan) {
  VLMA_REAL_DATA_OR_SKIP(root);
  auto cloud = ReadPly(root / "gicp_pair" / "source.ply");
  ASSERT_TRUE(cloud.ok());
  test::TempDir dir;
  ASSERT_TRUE(WritePcd(dir / "s.pcd", *cloud, PcdEncoding::kBinaryCompressed).ok());
  auto back = ReadPcd(dir / "s.pcd");
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  ASSERT_EQ(back->size(), cloud->size());
  EXPECT_EQ(back->points, cloud->points);
  EXPECT_LT(std::filesystem::file_size(dir / "s.pcd"), std::filesystem::file_size(root / "gicp_pair" / "source.ply"));
}

TEST(RealData, KittiGroundTruthWithTimes) {
  VLMA_REAL_DATA_OR_SKIP(root);
  const auto dir = root / "trajectories" / "kitti00";
  auto t = ReadKitti(dir / "KITTI_00_gt.txt", dir / "KITTI_00_gt_times.txt");
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_EQ(t->size(), 4541u);
  EXPECT_TRUE(t->Validate().ok());
  EXPECT_EQ(t->stamps[0], 0);
  EXPECT_EQ(t->stamps[1], 103735900);  // "1.037359e-01", exactly
  EXPECT_NEAR(ToSeconds(t->end_time()), 470.58, 0.01);
  EXPECT_NEAR(t->PathLength(), 3724, 30);  // KITTI 00 is ~3.7 km
  auto mid = t->At((t->stamps[100] + t->stamps[101]) / 2);
  ASSERT_TRUE(mid.ok());
  EXPECT_LT((mid->translation() - t->poses[100].translation()).norm(), 1.0);
  auto orb = ReadTrajectory(dir / "KITTI_00_ORB.txt");
  ASSERT_TRUE(orb.ok()) << orb.status().ToString();
  EXPECT_EQ(orb->size(), 4541u);
}

TEST(RealData, KittiLidarPoses) {
  VLMA_REAL_DATA_OR_SKIP(root);
  const auto dir = root / "kitti00_lidar";
  auto tr = ReadKittiVeloToCam(dir / "calib_velo_to_cam0.txt");
  ASSERT_TRUE(tr.ok()) << tr.status().ToString();
  EXPECT_TRUE(IsValidPose(*tr));
  EXPECT_NEAR((tr->linear() * Eigen::Vector3d::UnitX()).z(), 1.0, 1e-3);  // lidar forward = camera z
  auto cam = ReadKitti(dir / "poses_00.txt");
  auto lidar = ReadKitti(dir / "poses_00.txt", std::nullopt, *tr);
  ASSERT_TRUE(cam.ok() && lidar.ok()) << lidar.status().ToString();
  ASSERT_EQ(lidar->size(), 4541u);
  EXPECT_TRUE(lidar->Validate().ok());
  // The car drives forward: camera z in cam0 poses, lidar x in lidar poses.
  const Eigen::Vector3d step = lidar->poses[1].translation() - lidar->poses[0].translation();
  EXPECT_GT(step.x(), 0.7);
  EXPECT_LT(std::abs(step.y()), 0.15);
  EXPECT_LT(std::abs(step.z()), 0.15);
  EXPECT_NEAR(lidar->PathLength(), cam->PathLength(), 0.02 * cam->PathLength());
  for (size_t i : {size_t{94}, size_t{198}, size_t{4000}}) {
    const Pose expected = tr->inverse() * cam->poses[i] * *tr;
    EXPECT_TRUE(lidar->poses[i].isApprox(expected, 1e-9)) << i;
  }
}

TEST(RealData, ImageHeadersMatchDecodedSizes) {
  VLMA_REAL_DATA_OR_SKIP(root);
  const std::pair<const char*, ImageSize> cases[] = {{"images/leuven/leuvenA.jpg", {751, 563}},
                                                     {"images/indoor_loop/1.png", {640, 480}}};
  for (const auto& [name, expected] : cases) {
    auto size = ProbeImageSize(root / name);
    ASSERT_TRUE(size.ok()) << size.status().ToString();
    EXPECT_EQ(size->width, expected.width) << name;
    EXPECT_EQ(size->height, expected.height) << name;
    for (bool gray : {true, false}) {
      auto image = ReadImage(root / name, gray);
      ASSERT_TRUE(image.ok()) << image.status().ToString();
      EXPECT_EQ(image->width, size->width) << name;
      EXPECT_EQ(image->height, size->height) << name;
      EXPECT_EQ(image->channels, gray ? 1 : 3);
    }
  }
}

}  // namespace
}  // namespace vlma
