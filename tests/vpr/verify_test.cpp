#include "align/verify.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <numbers>
#include <numeric>
#include <random>

#include "core/se3.h"
#include "test_util.h"

namespace vlma {
namespace {

CameraIntrinsics PinholeRadtan() {
  CameraIntrinsics c;
  c.model = CameraModel::kPinhole;
  c.width = 640;
  c.height = 480;
  c.fx = 500;
  c.fy = 505;
  c.cx = 322;
  c.cy = 238;
  c.distortion = {-0.25, 0.08, 0.001, -0.0005, 0.0};
  return c;
}

CameraIntrinsics Fisheye() {
  CameraIntrinsics c;
  c.model = CameraModel::kFisheye;
  c.width = 752;
  c.height = 480;
  c.fx = 290;
  c.fy = 291;
  c.cx = 376;
  c.cy = 242;
  c.distortion = {-0.012, 0.015, -0.006, 0.0008, 0.0};
  return c;
}

/// Two views of random 3-D points. Matches i <-> i; the first `outlier_fraction` of them get
/// a random pixel in b instead of the true projection.
struct TwoViews {
  Features a;
  Features b;
  std::vector<FeatureMatch> matches;
  size_t num_true = 0;
};

TwoViews MakeTwoViews(const CameraIntrinsics& ca, const CameraIntrinsics& cb, const Pose& T_a_b,
                      size_t n, double outlier_fraction, double noise_px, double max_angle_deg,
                      double half_width, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> lateral(-half_width, half_width);
  std::uniform_real_distribution<double> depth(3.0, 15.0);
  std::normal_distribution<double> noise(0.0, noise_px);
  const Pose T_b_a = T_a_b.inverse();
  const double max_angle = max_angle_deg * std::numbers::pi / 180.0;
  auto within = [&](const Eigen::Vector3d& p) {
    return std::acos(p.normalized().z()) <= max_angle;
  };
  TwoViews views;
  const size_t num_outliers = static_cast<size_t>(std::round(outlier_fraction * n));
  while (views.a.size() < n) {
    const Eigen::Vector3d p_a(lateral(rng), lateral(rng) * 0.75, depth(rng));
    const Eigen::Vector3d p_b = T_b_a * p_a;
    if (!within(p_a) || !within(p_b)) continue;
    auto ua = ca.Project(p_a);
    auto ub = cb.Project(p_b);
    if (!ua || !ub || !ca.InImage(*ua, 2) || !cb.InImage(*ub, 2)) continue;
    Eigen::Vector2d pa = *ua + Eigen::Vector2d(noise(rng), noise(rng));
    Eigen::Vector2d pb = *ub + Eigen::Vector2d(noise(rng), noise(rng));
    if (views.a.size() < num_outliers) {
      std::uniform_real_distribution<double> ux(0, cb.width - 1);
      std::uniform_real_distribution<double> uy(0, cb.height - 1);
      pb = Eigen::Vector2d(ux(rng), uy(rng));
    }
    const auto i = static_cast<std::uint32_t>(views.a.size());
    views.a.keypoints.push_back({static_cast<float>(pa.x()), static_cast<float>(pa.y()), 31, 0, 1, 0});
    views.b.keypoints.push_back({static_cast<float>(pb.x()), static_cast<float>(pb.y()), 31, 0, 1, 0});
    const Descriptor d = testing::RandomDescriptor(rng);
    views.a.descriptors.push_back(d);
    views.b.descriptors.push_back(testing::FlipBits(d, static_cast<int>(rng() % 20), rng));
    views.matches.push_back({i, i, 0});
  }
  views.num_true = n - num_outliers;
  return views;
}

Pose TruePose() {
  return MakePose(Eigen::Vector3d(0.8, -0.1, 0.3), 3.0 * std::numbers::pi / 180,
                  -5.0 * std::numbers::pi / 180, 10.0 * std::numbers::pi / 180);
}

double RotationErrorDeg(const Pose& estimate, const Pose& truth) {
  return Eigen::AngleAxisd(estimate.linear().transpose() * truth.linear()).angle() * 180 /
         std::numbers::pi;
}

double DirectionErrorDeg(const Pose& estimate, const Pose& truth) {
  const double c = estimate.translation().normalized().dot(truth.translation().normalized());
  return std::acos(std::clamp(c, -1.0, 1.0)) * 180 / std::numbers::pi;
}

/// True matches found among the inliers (matches with index >= num_outliers are true).
size_t TrueInliers(const VerificationResult& r, const TwoViews& v) {
  const size_t num_outliers = v.matches.size() - v.num_true;
  size_t count = 0;
  for (const FeatureMatch& m : r.inliers) count += m.index_a >= num_outliers ? 1 : 0;
  return count;
}

void ExpectRecovers(const CameraIntrinsics& ca, const CameraIntrinsics& cb, const char* name,
                    double max_angle_deg, double half_width) {
  const Pose truth = TruePose();
  const TwoViews v = MakeTwoViews(ca, cb, truth, 300, 0.3, 0.5, max_angle_deg, half_width, 17);
  auto r = VerifyMatches(v.a, ca, v.b, cb, v.matches);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const double rot = RotationErrorDeg(r->T_a_b, truth);
  const double dir = DirectionErrorDeg(r->T_a_b, truth);
  const double true_fraction = static_cast<double>(v.num_true) / v.matches.size();
  std::printf("[verify %s] %s: matches %zu usable %zu inliers %zu ratio %.3f (true %.2f), "
              "true inliers %zu/%zu, rot err %.4f deg, dir err %.3f deg, mean err %.2f px, %.2f ms\n",
              name, VerifyOutcomeName(r->outcome), r->num_matches, r->num_usable, r->num_inliers,
              r->inlier_ratio, true_fraction, TrueInliers(*r, v), v.num_true, rot, dir,
              r->mean_inlier_error_px, r->time_ms);
  EXPECT_TRUE(r->verified);
  EXPECT_GE(r->num_usable, v.num_true);  // random outlier pixels may lie beyond the ray limit
  EXPECT_LT(rot, 0.5);
  EXPECT_LT(dir, 3.0);
  EXPECT_NEAR(r->T_a_b.translation().norm(), 1.0, 1e-9);
  EXPECT_GE(r->inlier_ratio, true_fraction - 0.01);
  EXPECT_LE(r->inlier_ratio, true_fraction + 0.05);  // a few outliers land near their epipolar line
  EXPECT_GE(TrueInliers(*r, v), v.num_true * 99 / 100);
  // E is consistent with the pose: x_a^T E x_b ~ 0 for a true match.
  const FeatureMatch& m = v.matches.back();
  const Eigen::Vector2d xa = ca.PixelToNormalized({v.a.keypoints[m.index_a].x, v.a.keypoints[m.index_a].y});
  const Eigen::Vector2d xb = cb.PixelToNormalized({v.b.keypoints[m.index_b].x, v.b.keypoints[m.index_b].y});
  EXPECT_LT(std::abs(xa.homogeneous().dot(r->E_a_b * xb.homogeneous())), 5e-3);
}

TEST(VerifyMatches, PinholeRadtanWithOutliers) {
  ExpectRecovers(PinholeRadtan(), PinholeRadtan(), "pinhole", 89, 5);
}

TEST(VerifyMatches, FisheyeWithOutliers) {
  ExpectRecovers(Fisheye(), Fisheye(), "fisheye", 75, 25);
}

TEST(VerifyMatches, MixedCameras) {
  ExpectRecovers(PinholeRadtan(), Fisheye(), "pinhole-fisheye", 75, 5);
}

TEST(VerifyMatches, RaysBeyondTheLimitAreLeftOut) {
  // A fisheye seeing more than 180 deg: its corners look backwards (theta ~ 150 deg).
  CameraIntrinsics wide = Fisheye();
  wide.fx = wide.fy = 150;
  const Pose truth = TruePose();
  TwoViews v = MakeTwoViews(wide, wide, truth, 200, 0.0, 0.5, 70, 40, 14);
  for (int k = 0; k < 10; ++k) {
    const float x = k % 2 == 0 ? 2.0f : static_cast<float>(wide.width - 3);
    const float y = k % 4 < 2 ? 2.0f : static_cast<float>(wide.height - 3);
    const auto i = static_cast<std::uint32_t>(v.a.size());
    v.a.keypoints.push_back({x, y, 31, 0, 1, 0});
    v.b.keypoints.push_back({x, y, 31, 0, 1, 0});
    v.a.descriptors.emplace_back();
    v.b.descriptors.emplace_back();
    v.matches.push_back({i, i, 0});
  }
  const double corner = std::hypot(wide.width - 3 - wide.cx, wide.height - 3 - wide.cy) / wide.fx;
  ASSERT_GT(corner, std::numbers::pi / 2);  // the corner rays really are behind the camera
  auto r = VerifyMatches(v.a, wide, v.b, wide, v.matches);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->num_usable, 200u);
  EXPECT_TRUE(r->verified);
  EXPECT_LT(RotationErrorDeg(r->T_a_b, truth), 0.5);
}

TEST(VerifyMatches, ExactDataGivesExactPose) {
  const CameraIntrinsics c = PinholeRadtan();
  const Pose truth = TruePose();
  const TwoViews v = MakeTwoViews(c, c, truth, 100, 0.0, 0.0, 89, 5, 5);
  auto r = VerifyMatches(v.a, c, v.b, c, v.matches);
  ASSERT_TRUE(r.ok());
  EXPECT_TRUE(r->verified);
  EXPECT_EQ(r->num_inliers, 100u);
  EXPECT_LT(RotationErrorDeg(r->T_a_b, truth), 0.01);
  EXPECT_LT(DirectionErrorDeg(r->T_a_b, truth), 0.05);
  EXPECT_LT(r->mean_inlier_error_px, 0.05);
}

TEST(VerifyMatches, SwappedCamerasGiveTheInverseRotation) {
  const CameraIntrinsics c = PinholeRadtan();
  const Pose truth = TruePose();
  const TwoViews v = MakeTwoViews(c, c, truth, 200, 0.2, 0.5, 89, 5, 6);
  std::vector<FeatureMatch> swapped;
  for (const auto& m : v.matches) swapped.push_back({m.index_b, m.index_a, m.distance});
  auto r = VerifyMatches(v.b, c, v.a, c, swapped);
  ASSERT_TRUE(r.ok());
  EXPECT_TRUE(r->verified);
  EXPECT_LT(RotationErrorDeg(r->T_a_b, truth.inverse()), 0.5);
  EXPECT_LT(DirectionErrorDeg(r->T_a_b, truth.inverse()), 3.0);
}

TEST(VerifyMatches, RandomMatchesAreRejected) {
  const CameraIntrinsics c = PinholeRadtan();
  const TwoViews v = MakeTwoViews(c, c, TruePose(), 150, 1.0, 0.5, 89, 5, 8);
  auto r = VerifyMatches(v.a, c, v.b, c, v.matches);
  ASSERT_TRUE(r.ok());
  std::printf("[verify random] %s: inliers %zu / %zu (ratio %.3f)\n", VerifyOutcomeName(r->outcome),
              r->num_inliers, r->num_matches, r->inlier_ratio);
  EXPECT_FALSE(r->verified);
  EXPECT_TRUE(r->outcome == VerifyOutcome::kLowInlierRatio ||
              r->outcome == VerifyOutcome::kTooFewInliers);
  EXPECT_LT(r->inlier_ratio, 0.3);
}

TEST(VerifyMatches, TooFewMatches) {
  const CameraIntrinsics c = PinholeRadtan();
  const TwoViews v = MakeTwoViews(c, c, TruePose(), 6, 0.0, 0.0, 89, 5, 9);
  auto r = VerifyMatches(v.a, c, v.b, c, v.matches);
  ASSERT_TRUE(r.ok());
  EXPECT_FALSE(r->verified);
  EXPECT_EQ(r->outcome, VerifyOutcome::kTooFewMatches);
  EXPECT_EQ(r->num_matches, 6u);
}

TEST(VerifyMatches, RejectsInvalidInput) {
  const CameraIntrinsics c = PinholeRadtan();
  const TwoViews v = MakeTwoViews(c, c, TruePose(), 20, 0.0, 0.0, 89, 5, 10);
  CameraIntrinsics bad = c;
  bad.fx = 0;
  EXPECT_EQ(VerifyMatches(v.a, bad, v.b, c, v.matches).status().code(), StatusCode::kInvalidArgument);
  std::vector<FeatureMatch> out_of_range = v.matches;
  out_of_range[3].index_b = 1000;
  EXPECT_EQ(VerifyMatches(v.a, c, v.b, c, out_of_range).status().code(), StatusCode::kInvalidArgument);
  VerifyOptions options;
  options.threshold_px = 0;
  EXPECT_EQ(VerifyMatches(v.a, c, v.b, c, v.matches, options).status().code(),
            StatusCode::kInvalidArgument);
  Features uneven = v.a;
  uneven.descriptors.pop_back();
  EXPECT_EQ(VerifyPair(uneven, c, v.b, c).status().code(), StatusCode::kInvalidArgument);
}

TEST(VerifyOptions, DefaultsAreThePapers) {
  const VerifyOptions o;
  EXPECT_EQ(o.min_matches, 7u);
  EXPECT_EQ(o.ransac_iterations, 100);
  EXPECT_DOUBLE_EQ(o.threshold_px, 10.0);
  EXPECT_DOUBLE_EQ(o.min_inlier_ratio, 0.5);
  EXPECT_DOUBLE_EQ(o.match.ratio, 0.8);
  EXPECT_TRUE(o.match.cross_check);
  EXPECT_TRUE(o.Validate().ok());
}

TEST(VerifyPair, DescriptorMatchingThenGeometry) {
  const CameraIntrinsics c = PinholeRadtan();
  const Pose truth = TruePose();
  TwoViews v = MakeTwoViews(c, c, truth, 250, 0.0, 0.5, 89, 5, 12);
  // Shuffle b so matching has to find the correspondences, and add clutter to both sides.
  std::mt19937_64 rng(13);
  std::vector<std::uint32_t> perm(v.b.size());
  std::iota(perm.begin(), perm.end(), 0);
  std::shuffle(perm.begin(), perm.end(), rng);
  Features b;
  for (std::uint32_t i : perm) {
    b.keypoints.push_back(v.b.keypoints[i]);
    b.descriptors.push_back(v.b.descriptors[i]);
  }
  for (int k = 0; k < 100; ++k) {
    v.a.keypoints.push_back({static_cast<float>(rng() % 600), static_cast<float>(rng() % 440), 31, 0, 1, 0});
    v.a.descriptors.push_back(testing::RandomDescriptor(rng));
    b.keypoints.push_back({static_cast<float>(rng() % 600), static_cast<float>(rng() % 440), 31, 0, 1, 0});
    b.descriptors.push_back(testing::RandomDescriptor(rng));
  }
  auto r = VerifyPair(v.a, c, b, c);
  ASSERT_TRUE(r.ok());
  std::printf("[verify pair] matches %zu inliers %zu ratio %.3f, match %.2f ms, model %.2f ms\n",
              r->num_matches, r->num_inliers, r->inlier_ratio, r->match_time_ms, r->model_time_ms);
  EXPECT_TRUE(r->verified);
  EXPECT_EQ(r->num_matches, 250u);
  EXPECT_EQ(r->num_inliers, 250u);
  EXPECT_LT(RotationErrorDeg(r->T_a_b, truth), 0.5);
  for (const FeatureMatch& m : r->inliers) EXPECT_EQ(perm[m.index_b], m.index_a);
}

TEST(MatchFeatures, RatioTestAndCrossCheck) {
  std::mt19937_64 rng(1);
  Features a;
  Features b;
  for (int i = 0; i < 50; ++i) {
    const Descriptor d = testing::RandomDescriptor(rng);
    a.descriptors.push_back(d);
    b.descriptors.push_back(testing::FlipBits(d, 10, rng));
  }
  a.keypoints.resize(a.descriptors.size());
  b.keypoints.resize(b.descriptors.size());
  auto matches = MatchFeatures(a, b);
  ASSERT_EQ(matches.size(), 50u);
  for (size_t i = 0; i < matches.size(); ++i) {
    EXPECT_EQ(matches[i].index_a, i);
    EXPECT_EQ(matches[i].index_b, i);
    EXPECT_EQ(matches[i].distance, 10);
  }
  // An ambiguous twin in b (distance 11 vs 10): ratio test drops a[0].
  b.descriptors.push_back(testing::FlipBits(a.descriptors[0], 11, rng));
  b.keypoints.emplace_back();
  matches = MatchFeatures(a, b);
  EXPECT_EQ(matches.size(), 49u);
  EXPECT_NE(matches.front().index_a, 0u);
  MatchOptions no_ratio;
  no_ratio.ratio = 1.0;
  EXPECT_EQ(MatchFeatures(a, b, no_ratio).size(), 50u);
  // Two a's wanting the same b: cross-check keeps only the closer one.
  Features a2 = a;
  a2.descriptors.push_back(testing::FlipBits(b.descriptors[5], 30, rng));
  a2.keypoints.emplace_back();
  MatchOptions loose;
  loose.ratio = 1.0;
  auto crossed = MatchFeatures(a2, b, loose);
  size_t to_b5 = 0;
  for (const auto& m : crossed) to_b5 += m.index_b == 5 ? 1 : 0;
  EXPECT_EQ(to_b5, 1u);
  loose.cross_check = false;
  auto uncrossed = MatchFeatures(a2, b, loose);
  to_b5 = 0;
  for (const auto& m : uncrossed) to_b5 += m.index_b == 5 ? 1 : 0;
  EXPECT_EQ(to_b5, 2u);
  // Distance cap.
  MatchOptions capped;
  capped.max_distance = 9;
  EXPECT_TRUE(MatchFeatures(a, b, capped).empty());
  EXPECT_TRUE(MatchFeatures(Features{}, b).empty());
}

}  // namespace
}  // namespace vlma
