// Lidar depth at matched features -> translation of the initial guess (align/depth_guess.h).
#include "align/depth_guess.h"

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "core/se3.h"

namespace vlma {
namespace {

/// A corridor in the world frame: floor z = 0, walls y = +-3, end wall x = 12; grid of 5 cm.
PointCloud Corridor() {
  PointCloud c;
  for (double u = 0; u <= 12; u += 0.05) {
    for (double v = -3; v <= 3; v += 0.05) c.points.emplace_back(u, v, 0);
    for (double h = 0; h <= 3; h += 0.05) {
      c.points.emplace_back(u, -3, h);
      c.points.emplace_back(u, 3, h);
    }
  }
  for (double v = -3; v <= 3; v += 0.05) {
    for (double h = 0; h <= 3; h += 0.05) c.points.emplace_back(12, v, h);
  }
  return c;
}

PointCloud Transformed(const PointCloud& c, const Pose& T) {
  PointCloud out;
  const Eigen::Isometry3f Tf = T.cast<float>();
  for (const auto& p : c.points) out.points.push_back(Tf * p);
  return out;
}

/// Lidar -> camera: camera looks along the lidar's x axis (z forward, x right, y down).
Pose T_lidar_camera() {
  Pose T = Pose::Identity();
  T.linear() << 0, 0, 1, -1, 0, 0, 0, -1, 0;
  T.translation() << 0.1, 0, -0.1;
  return T;
}

struct Scene {
  PointCloud cloud_a, cloud_b;
  Pose T_A_B, T_A_ca, T_B_cb;
  std::vector<Eigen::Vector2d> xa, xb;
};

/// Two lidar poses in the corridor, features = corridor points seen by both cameras.
Scene MakeScene(double outlier_fraction, unsigned seed) {
  Scene s;
  const PointCloud world = Corridor();
  const Pose T_W_A = MakePose(Eigen::Vector3d(1.0, 0.3, 1.2), 0.0, 0.0, 0.1);
  const Pose T_W_B = MakePose(Eigen::Vector3d(3.1, -0.6, 1.3), 0.02, -0.01, -0.3);
  s.T_A_B = T_W_A.inverse() * T_W_B;
  s.T_A_ca = T_lidar_camera();
  s.T_B_cb = T_lidar_camera();
  s.cloud_a = Transformed(world, T_W_A.inverse());
  s.cloud_b = Transformed(world, T_W_B.inverse());
  const Pose T_ca_W = (T_W_A * s.T_A_ca).inverse(), T_cb_W = (T_W_B * s.T_B_cb).inverse();
  std::mt19937 rng(seed);
  std::uniform_int_distribution<size_t> pick(0, world.size() - 1);
  std::normal_distribution<double> noise(0, 0.5 / 400);  // 0.5 px at f = 400
  while (s.xa.size() < 150) {
    const Eigen::Vector3d p = world.points[pick(rng)].cast<double>();
    const Eigen::Vector3d a = T_ca_W * p, b = T_cb_W * p;
    if (a.z() < 1 || b.z() < 1 || std::abs(a.x() / a.z()) > 0.8 || std::abs(b.x() / b.z()) > 0.8) continue;
    s.xa.emplace_back(a.x() / a.z() + noise(rng), a.y() / a.z() + noise(rng));
    s.xb.emplace_back(b.x() / b.z() + noise(rng), b.y() / b.z() + noise(rng));
  }
  // Wrong matches: b's coordinates of a random other feature.
  const size_t bad = static_cast<size_t>(outlier_fraction * static_cast<double>(s.xa.size()));
  std::vector<Eigen::Vector2d> shuffled = s.xb;
  std::shuffle(shuffled.begin(), shuffled.end(), rng);
  for (size_t k = 0; k < bad; ++k) s.xb[k] = shuffled[k];
  return s;
}

TEST(DepthGuess, RecoversTheTranslationGivenTheRotation) {
  const Scene s = MakeScene(0.0, 1);
  Pose R = s.T_A_B;
  R.translation().setZero();
  auto g = GuessTranslationFromDepth(R, s.cloud_a, s.T_A_ca, s.xa, s.cloud_b, s.T_B_cb, s.xb, 400.0);
  ASSERT_TRUE(g.ok()) << g.status().ToString();
  EXPECT_TRUE(g->ok);
  EXPECT_GT(g->votes, 100u);
  const double err = (g->T_A_B.translation() - s.T_A_B.translation()).norm();
  std::printf("depth guess: %zu votes, %zu agree, translation error %.3f m of %.2f m\n", g->votes, g->agreeing, err,
              s.T_A_B.translation().norm());
  EXPECT_LT(err, 0.05);
  EXPECT_TRUE(g->T_A_B.linear().isApprox(R.linear()));
}

TEST(DepthGuess, SurvivesThirtyPercentWrongMatches) {
  for (unsigned seed = 1; seed <= 5; ++seed) {
    const Scene s = MakeScene(0.3, seed);
    Pose R = s.T_A_B;
    R.translation().setZero();
    auto g = GuessTranslationFromDepth(R, s.cloud_a, s.T_A_ca, s.xa, s.cloud_b, s.T_B_cb, s.xb, 400.0);
    ASSERT_TRUE(g.ok());
    EXPECT_TRUE(g->ok) << "seed " << seed;
    EXPECT_LT((g->T_A_B.translation() - s.T_A_B.translation()).norm(), 0.1) << "seed " << seed;
  }
}

TEST(DepthGuess, WithoutLidarDepthItSaysSoAndKeepsZeroTranslation) {
  const Scene s = MakeScene(0.0, 2);
  auto g = GuessTranslationFromDepth(s.T_A_B, PointCloud{}, s.T_A_ca, s.xa, s.cloud_b, s.T_B_cb, s.xb, 400.0);
  ASSERT_TRUE(g.ok());
  EXPECT_FALSE(g->ok);
  EXPECT_EQ(g->votes, 0u);
  EXPECT_EQ(g->depth_a, 0u);
  EXPECT_GT(g->depth_b, 100u);
  EXPECT_TRUE(g->T_A_B.translation().isZero());
}

TEST(DepthGuess, AllWrongMatchesAreNotAGuess) {
  const Scene s = MakeScene(1.0, 3);
  auto g = GuessTranslationFromDepth(s.T_A_B, s.cloud_a, s.T_A_ca, s.xa, s.cloud_b, s.T_B_cb, s.xb, 400.0);
  ASSERT_TRUE(g.ok());
  EXPECT_FALSE(g->ok) << g->agreeing << " of " << g->votes << " agree";
}

TEST(DepthGuess, DepthIsTheNearestSurfaceOnTheRay) {
  PointCloud c;
  c.points = {{0, 0, 10}, {0.001f, 0, 5}, {3, 0, 4}};  // camera frame = cloud frame
  const std::vector<Eigen::Vector2d> xy = {{0, 0}, {0.75, 0}, {-0.5, 0}};
  const auto d = DepthAtFeatures(c, Pose::Identity(), xy, 0.01, 0.5, 60);
  ASSERT_EQ(d.size(), 3u);
  EXPECT_FLOAT_EQ(d[0], 5.0f);
  EXPECT_FLOAT_EQ(d[1], 4.0f);
  EXPECT_TRUE(std::isnan(d[2]));
}

TEST(DepthGuess, BadInputIsNamed) {
  DepthGuessOptions o;
  o.min_agreement = 0;
  EXPECT_NE(o.Validate().message().find("min_agreement"), std::string::npos);
  const std::vector<Eigen::Vector2d> one = {{0, 0}}, two = {{0, 0}, {0.1, 0}};
  auto g = GuessTranslationFromDepth(Pose::Identity(), {}, Pose::Identity(), one, {}, Pose::Identity(), two, 400.0);
  ASSERT_FALSE(g.ok());
  EXPECT_NE(g.status().message().find("differ in length"), std::string::npos);
  EXPECT_FALSE(
      GuessTranslationFromDepth(Pose::Identity(), {}, Pose::Identity(), one, {}, Pose::Identity(), one, 0.0).ok());
}

}  // namespace
}  // namespace vlma
