// ComputeDensity and PointToPointError on synthetic clouds with known answers.

#include <cmath>
#include <cstdint>
#include <limits>
#include <numbers>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "align/metrics.h"
#include "core/se3.h"

namespace vlma {
namespace {

constexpr double kPi = std::numbers::pi;

/// (2 half + 1)^2 grid points with spacing s in the plane z = 0, then moved by T.
PointCloud GridPlane(int half, double s, const Pose& T) {
  PointCloud cloud;
  for (int i = -half; i <= half; ++i) {
    for (int j = -half; j <= half; ++j) {
      cloud.points.push_back((T * Eigen::Vector3d(i * s, j * s, 0.0)).cast<float>());
    }
  }
  return cloud;
}

/// Exact mean neighbour count (self included) on the grid of GridPlane(half, ...) when a
/// neighbour is any grid offset (di, dj) with di^2 + dj^2 <= r2 (integer lattice units).
double GridMeanNeighbors(int half, int r2) {
  const int reach = static_cast<int>(std::sqrt(static_cast<double>(r2))) + 1;
  std::uint64_t total = 0;
  for (int a = -half; a <= half; ++a) {
    for (int b = -half; b <= half; ++b) {
      for (int di = -reach; di <= reach; ++di) {
        for (int dj = -reach; dj <= reach; ++dj) {
          if (di * di + dj * dj > r2) continue;
          if (std::abs(a + di) > half || std::abs(b + dj) > half) continue;
          ++total;
        }
      }
    }
  }
  const double n = (2.0 * half + 1) * (2.0 * half + 1);
  return static_cast<double>(total) / n;
}

PointCloud RandomCloud(size_t n, double extent, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-extent, extent);
  PointCloud cloud;
  for (size_t i = 0; i < n; ++i) {
    cloud.points.emplace_back(static_cast<float>(u(rng)), static_cast<float>(u(rng)),
                              static_cast<float>(u(rng)));
  }
  return cloud;
}

// ------------------------------------------------------------------------------- density

TEST(DensityTest, RegularGridPlaneMatchesLatticeCountAndAnalyticDensity) {
  // Spacing 4 cm, R = 21 cm: (R/s)^2 = 27.5625, so neighbours are lattice offsets with
  // di^2 + dj^2 <= 27 and no lattice point lies near the sphere boundary. The plane is tilted
  // and moved: density must not depend on the orientation.
  const double s = 0.04;
  const double R = 0.21;
  const int half = 200;  // 401 x 401 points, 16 m x 16 m
  const Pose T = MakePose(Eigen::Vector3d(12.0, -7.0, 3.0), 0.3, -0.2, 0.9);
  const PointCloud plane = GridPlane(half, s, T);

  Result<DensityStats> d = ComputeDensity(plane, R);
  ASSERT_TRUE(d.ok()) << d.status().ToString();
  EXPECT_EQ(d->points, plane.size());
  EXPECT_EQ(d->skipped_non_finite, 0u);
  EXPECT_DOUBLE_EQ(d->radius, R);

  const double expected_n = GridMeanNeighbors(half, 27);
  EXPECT_NEAR(d->mean_neighbors, expected_n, 1e-9);
  EXPECT_NEAR(d->asd, expected_n / (kPi * R * R), 1e-9);
  EXPECT_NEAR(d->avd, expected_n / (4.0 / 3.0 * kPi * R * R * R), 1e-9);

  // Continuum answer for a plane of spacing s: 1 / s^2 points per m^2.
  EXPECT_NEAR(d->asd, 1.0 / (s * s), 0.05 / (s * s));
}

TEST(DensityTest, InteriorPointCountsItselfAndItsLatticeNeighbours) {
  // 3 x 3 grid, spacing 1, R = 1.2: the centre sees all 5 points of its "plus", corners see
  // 3 (self + 2 edges), edge midpoints see 4. Mean = (5 + 4*4 + 4*3) / 9.
  const PointCloud grid = GridPlane(1, 1.0, Pose::Identity());
  Result<DensityStats> d = ComputeDensity(grid, 1.2);
  ASSERT_TRUE(d.ok()) << d.status().ToString();
  EXPECT_NEAR(d->mean_neighbors, 33.0 / 9.0, 1e-12);
}

TEST(DensityTest, SinglePointCountsItself) {
  PointCloud one;
  one.points.emplace_back(1.0f, 2.0f, 3.0f);
  Result<DensityStats> d = ComputeDensity(one, 0.2);
  ASSERT_TRUE(d.ok()) << d.status().ToString();
  EXPECT_DOUBLE_EQ(d->mean_neighbors, 1.0);
  EXPECT_NEAR(d->asd, 1.0 / (kPi * 0.04), 1e-12);
}

TEST(DensityTest, VolumeOverSurfaceIsThreeOverFourR) {
  const PointCloud cloud = RandomCloud(5000, 1.0, 7);
  for (double R : {0.1, 0.2, 0.35}) {
    Result<DensityStats> d = ComputeDensity(cloud, R);
    ASSERT_TRUE(d.ok()) << d.status().ToString();
    EXPECT_NEAR(d->avd / d->asd, 3.0 / (4.0 * R), 1e-12) << "R = " << R;
  }
  Result<DensityStats> d = ComputeDensity(cloud);  // default R = 0.2 m
  ASSERT_TRUE(d.ok());
  EXPECT_NEAR(d->avd / d->asd, 3.75, 1e-12);
}

TEST(DensityTest, MatchesBruteForceOnRandomCloud) {
  const PointCloud cloud = RandomCloud(3000, 1.0, 11);
  const double R = 0.25;
  std::uint64_t total = 0;
  for (const Eigen::Vector3f& p : cloud.points) {
    for (const Eigen::Vector3f& q : cloud.points) {
      if ((p.cast<double>() - q.cast<double>()).squaredNorm() <= R * R) ++total;
    }
  }
  const double expected = static_cast<double>(total) / static_cast<double>(cloud.size());
  Result<DensityStats> d = ComputeDensity(cloud, R);
  ASSERT_TRUE(d.ok()) << d.status().ToString();
  // Float vs double may disagree only for pairs within ~1e-7 m of the sphere.
  EXPECT_NEAR(d->mean_neighbors, expected, 1e-3);
}

TEST(DensityTest, NonFinitePointsAreSkippedAndCounted) {
  PointCloud cloud = GridPlane(1, 1.0, Pose::Identity());
  cloud.points.emplace_back(std::numeric_limits<float>::quiet_NaN(), 0.0f, 0.0f);
  cloud.points.emplace_back(0.0f, std::numeric_limits<float>::infinity(), 0.0f);
  Result<DensityStats> d = ComputeDensity(cloud, 1.2);
  ASSERT_TRUE(d.ok()) << d.status().ToString();
  EXPECT_EQ(d->points, 9u);
  EXPECT_EQ(d->skipped_non_finite, 2u);
  EXPECT_NEAR(d->mean_neighbors, 33.0 / 9.0, 1e-12);
}

TEST(DensityTest, InvalidInputIsInvalidArgument) {
  const PointCloud cloud = RandomCloud(10, 1.0, 1);
  for (double R : {0.0, -0.2, std::numeric_limits<double>::quiet_NaN(),
                   std::numeric_limits<double>::infinity()}) {
    Result<DensityStats> d = ComputeDensity(cloud, R);
    ASSERT_FALSE(d.ok()) << "R = " << R;
    EXPECT_EQ(d.status().code(), StatusCode::kInvalidArgument);
    EXPECT_NE(d.status().message().find("radius"), std::string::npos);
  }
  Result<DensityStats> empty = ComputeDensity(PointCloud{}, 0.2);
  ASSERT_FALSE(empty.ok());
  EXPECT_EQ(empty.status().code(), StatusCode::kInvalidArgument);
}

// ------------------------------------------------------------------- point-to-point error

/// 3-D grid with 0.5 m spacing: nearest neighbours stay unique under small shifts.
PointCloud Grid3d(int n, double s) {
  PointCloud cloud;
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < n; ++j) {
      for (int k = 0; k < n; ++k) {
        cloud.points.emplace_back(static_cast<float>(i * s), static_cast<float>(j * s),
                                  static_cast<float>(k * s));
      }
    }
  }
  return cloud;
}

PointCloud Shifted(const PointCloud& cloud, const Eigen::Vector3f& offset) {
  PointCloud out = cloud;
  for (Eigen::Vector3f& p : out.points) p += offset;
  return out;
}

TEST(PointToPointTest, SelfIsZero) {
  const PointCloud ref = Grid3d(10, 0.5);
  Result<double> e = PointToPointError(ref, ref);
  ASSERT_TRUE(e.ok()) << e.status().ToString();
  EXPECT_DOUBLE_EQ(*e, 0.0);
}

TEST(PointToPointTest, ShiftedCloudGivesTheOffset) {
  const PointCloud ref = Grid3d(12, 0.5);
  // |offset| = 0.05 m, far below half the spacing: every point's nearest is its original.
  const PointCloud target = Shifted(ref, Eigen::Vector3f(0.03f, -0.04f, 0.0f));
  PointToPointInfo info;
  Result<double> e = PointToPointError(target, ref, std::numeric_limits<double>::infinity(), &info);
  ASSERT_TRUE(e.ok()) << e.status().ToString();
  EXPECT_NEAR(*e, 0.05, 1e-6);
  EXPECT_EQ(info.used, target.size());
  EXPECT_EQ(info.skipped_far, 0u);
  EXPECT_NEAR(info.mean, *e, 1e-15);
  EXPECT_NEAR(info.rmse, 0.05, 1e-6);
  EXPECT_NEAR(info.median, 0.05, 1e-6);
  EXPECT_NEAR(info.max, 0.05, 1e-6);
}

TEST(PointToPointTest, FarPointsAreIgnoredAndCounted) {
  const PointCloud ref = Grid3d(8, 0.5);
  PointCloud target = Shifted(ref, Eigen::Vector3f(0.0f, 0.0f, 0.1f));
  const size_t near_count = target.size();
  for (int i = 0; i < 25; ++i) target.points.emplace_back(100.0f + i, 0.0f, 0.0f);

  PointToPointInfo info;
  Result<double> e = PointToPointError(target, ref, 1.0, &info);
  ASSERT_TRUE(e.ok()) << e.status().ToString();
  EXPECT_NEAR(*e, 0.1, 1e-6);
  EXPECT_EQ(info.used, near_count);
  EXPECT_EQ(info.skipped_far, 25u);

  // Without the bound, the far points count (distance >= 96.5 m each).
  Result<double> all = PointToPointError(target, ref);
  ASSERT_TRUE(all.ok());
  EXPECT_GT(*all, 1.0);
}

TEST(PointToPointTest, LargeCoordinatesKeepPrecision) {
  // UTM-like coordinates: float KD-tree queries are made relative to the reference centroid.
  PointCloud ref = Grid3d(6, 0.5);
  for (Eigen::Vector3f& p : ref.points) p += Eigen::Vector3f(4000.0f, -2000.0f, 100.0f);
  const PointCloud target = Shifted(ref, Eigen::Vector3f(0.0f, 0.0f, 0.0625f));
  Result<double> e = PointToPointError(target, ref);
  ASSERT_TRUE(e.ok());
  EXPECT_NEAR(*e, 0.0625, 1e-3);
}

TEST(PointToPointTest, InvalidInputIsInvalidArgument) {
  const PointCloud ref = Grid3d(3, 0.5);
  const auto expect_invalid = [](const Result<double>& r) {
    ASSERT_FALSE(r.ok());
    EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
    EXPECT_FALSE(r.status().message().empty());
  };
  expect_invalid(PointToPointError(PointCloud{}, ref));
  expect_invalid(PointToPointError(ref, PointCloud{}));
  expect_invalid(PointToPointError(ref, ref, 0.0));
  expect_invalid(PointToPointError(ref, ref, std::numeric_limits<double>::quiet_NaN()));
  // Nothing within max_distance.
  expect_invalid(PointToPointError(Shifted(ref, Eigen::Vector3f(50.0f, 0.0f, 0.0f)), ref, 1.0));
}

}  // namespace
}  // namespace vlma
