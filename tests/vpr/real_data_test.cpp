// Real recorded images ($VLMA_REAL_DATA/images): ORB counts, essential matrix on the Leuven
// facade pair, BoW retrieval and verification on the indoor loop. Skipped when unset.

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <iterator>
#include <sstream>
#include <string>

#include "align/features.h"
#include "align/image_database.h"
#include "align/verify.h"
#include "align/vocabulary.h"
#include "io/image.h"
#include "test_util.h"

namespace vlma {
namespace {

using Clock = std::chrono::steady_clock;
double MsSince(Clock::time_point t) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
}

#define VLMA_REQUIRE_REAL_DATA(root)                                              \
  const std::filesystem::path root = testing::RealDataDir();                      \
  if (root.empty()) GTEST_SKIP() << "VLMA_REAL_DATA unset: real-data test skipped"

struct LoadedFeatures {
  Image image;
  Features features;
  double orb_ms = 0;
};

LoadedFeatures Load(const std::filesystem::path& path) {
  LoadedFeatures out;
  auto image = ReadImage(path, /*grayscale=*/false);  // colour: exercises the conversion
  EXPECT_TRUE(image.ok()) << image.status().ToString();
  if (!image.ok()) return out;
  out.image = std::move(image).value();
  const auto start = Clock::now();
  auto features = ExtractOrb(out.image);
  out.orb_ms = MsSince(start);
  EXPECT_TRUE(features.ok()) << features.status().ToString();
  if (features.ok()) out.features = std::move(features).value();
  return out;
}

/// Nominal pinhole model for the indoor sequence (its calibration is not shipped): f = 520 px,
/// principal point at the image centre, no distortion.
CameraIntrinsics IndoorCamera() {
  CameraIntrinsics c;
  c.width = 640;
  c.height = 480;
  c.fx = c.fy = 520;
  c.cx = 319.5;
  c.cy = 239.5;
  return c;
}

std::vector<LoadedFeatures> LoadIndoor(const std::filesystem::path& root) {
  std::vector<LoadedFeatures> images;
  for (int i = 1; i <= 10; ++i) {
    images.push_back(Load(root / "images/indoor_loop" / (std::to_string(i) + ".png")));
  }
  return images;
}

TEST(RealData, OrbOnIndoorImagesYieldsHundredsOfFeatures) {
  VLMA_REQUIRE_REAL_DATA(root);
  double total_ms = 0;
  for (int i = 1; i <= 10; ++i) {
    const LoadedFeatures f = Load(root / "images/indoor_loop" / (std::to_string(i) + ".png"));
    ASSERT_EQ(f.image.width, 640);
    ASSERT_EQ(f.image.channels, 3);
    std::printf("[orb] indoor %2d: %zu features, %.2f ms\n", i, f.features.size(), f.orb_ms);
    total_ms += f.orb_ms;
    EXPECT_GE(f.features.size(), 400u);
    EXPECT_LE(f.features.size(), 500u);  // OrbOptions.max_features
  }
  std::printf("[orb] indoor mean %.2f ms per 640x480 image\n", total_ms / 10);
}

TEST(RealData, LeuvenEssentialMatrix) {
  VLMA_REQUIRE_REAL_DATA(root);
  const std::filesystem::path dir = root / "images/leuven";
  // The file names the two images, then gives K row by row; keep the numeric tokens.
  std::ifstream k_file(dir / "essential_mat_data.txt");
  ASSERT_TRUE(k_file) << "missing essential_mat_data.txt";
  std::vector<double> K;
  for (std::string token; k_file >> token;) {
    try {
      size_t used = 0;
      const double v = std::stod(token, &used);
      if (used == token.size()) K.push_back(v);
    } catch (const std::exception&) {
    }
  }
  ASSERT_EQ(K.size(), 9u) << "expected a 3x3 camera matrix in essential_mat_data.txt";
  const LoadedFeatures a = Load(dir / "leuvenA.jpg");
  const LoadedFeatures b = Load(dir / "leuvenB.jpg");
  CameraIntrinsics camera;
  camera.width = a.image.width;
  camera.height = a.image.height;
  camera.fx = K[0];
  camera.cx = K[2];
  camera.fy = K[4];
  camera.cy = K[5];
  ASSERT_TRUE(camera.Validate().ok());

  auto r = VerifyPair(a.features, camera, b.features, camera);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const Eigen::AngleAxisd rotation(r->T_a_b.linear());
  std::printf("[leuven] features %zu / %zu (orb %.1f / %.1f ms); %s: matches %zu, inliers %zu "
              "(%zu within the pose threshold), ratio %.3f, mean err %.2f px, rotation %.2f deg, "
              "t_a_b (%.3f %.3f %.3f); match %.2f ms, model %.2f ms\n",
              a.features.size(), b.features.size(), a.orb_ms, b.orb_ms,
              VerifyOutcomeName(r->outcome), r->num_matches, r->num_inliers, r->num_pose_inliers,
              r->inlier_ratio, r->mean_inlier_error_px, rotation.angle() * 180 / 3.14159265358979,
              r->T_a_b.translation().x(), r->T_a_b.translation().y(), r->T_a_b.translation().z(),
              r->match_time_ms, r->model_time_ms);
  // With the paper's 500 features this wide-baseline facade pair keeps only ~25 matches after
  // the ratio test and cross-check (measured: 25 matches, 20 inliers, ratio 0.80).
  EXPECT_TRUE(r->verified);
  EXPECT_GE(r->num_inliers, 15u);
  EXPECT_GE(r->inlier_ratio, 0.6);
  EXPECT_LT(r->mean_inlier_error_px, 3.0);

  // Reference pose from 4000 features at a 2 px threshold (measured: ~230 inliers, 0.6 px):
  // the 500-feature pose must agree with it.
  OrbOptions many;
  many.max_features = 4000;
  auto fa = ExtractOrb(a.image, many);
  auto fb = ExtractOrb(b.image, many);
  ASSERT_TRUE(fa.ok() && fb.ok());
  VerifyOptions tight;
  tight.threshold_px = 2.0;
  tight.pose_threshold_px = 2.0;
  auto ref = VerifyPair(*fa, camera, *fb, camera, tight);
  ASSERT_TRUE(ref.ok());
  const double rot_diff = Eigen::AngleAxisd(r->T_a_b.linear().transpose() * ref->T_a_b.linear())
                              .angle() * 180 / 3.14159265358979;
  const double dir_diff =
      std::acos(std::clamp(r->T_a_b.translation().dot(ref->T_a_b.translation()), -1.0, 1.0)) *
      180 / 3.14159265358979;
  std::printf("[leuven] reference (4000 ORB, 2 px): matches %zu, inliers %zu, ratio %.3f, mean "
              "err %.2f px; 500-feature pose differs by %.2f deg (rotation), %.2f deg "
              "(translation direction)\n", ref->num_matches, ref->num_inliers, ref->inlier_ratio,
              ref->mean_inlier_error_px, rot_diff, dir_diff);
  EXPECT_TRUE(ref->verified);
  EXPECT_GE(ref->num_inliers, 150u);
  EXPECT_LT(rot_diff, 1.5);
  EXPECT_LT(dir_diff, 5.0);
}

// Graffiti wall, strong viewpoint change, true homography 1 -> 3: how many of the paper's
// matches (ratio 0.8 + cross-check) are geometrically right.
TEST(RealData, GrafMatchesAgreeWithTheTrueHomography) {
  VLMA_REQUIRE_REAL_DATA(root);
  const std::filesystem::path dir = root / "images/graf";
  std::ifstream xml(dir / "H1to3p.xml");
  ASSERT_TRUE(xml) << "missing H1to3p.xml";
  const std::string text((std::istreambuf_iterator<char>(xml)), std::istreambuf_iterator<char>());
  const size_t data = text.find("<data>");
  ASSERT_NE(data, std::string::npos);
  std::istringstream numbers(text.substr(data + 6));
  Eigen::Matrix3d H;
  for (int i = 0; i < 9; ++i) ASSERT_TRUE(numbers >> H(i / 3, i % 3));

  const LoadedFeatures a = Load(dir / "graf1.png");
  const LoadedFeatures b = Load(dir / "graf3.png");
  const auto start = Clock::now();
  const std::vector<FeatureMatch> matches = MatchFeatures(a.features, b.features);
  const double match_ms = MsSince(start);
  size_t correct = 0;
  for (const FeatureMatch& m : matches) {
    const Keypoint& ka = a.features.keypoints[m.index_a];
    const Keypoint& kb = b.features.keypoints[m.index_b];
    const Eigen::Vector3d p = H * Eigen::Vector3d(ka.x, ka.y, 1.0);
    if ((p.hnormalized() - Eigen::Vector2d(kb.x, kb.y)).norm() < 5.0) ++correct;
  }
  const double precision = matches.empty() ? 0.0 : static_cast<double>(correct) / matches.size();
  std::printf("[graf] features %zu / %zu, matches %zu (%.2f ms), within 5 px of the true "
              "homography %zu (precision %.3f)\n", a.features.size(), b.features.size(),
              matches.size(), match_ms, correct, precision);
  // Measured: 73 matches, 61 within 5 px (precision 0.84).
  EXPECT_GE(matches.size(), 40u);
  EXPECT_GE(precision, 0.7);
}

TEST(RealData, IndoorLoopRetrieval) {
  VLMA_REQUIRE_REAL_DATA(root);
  const std::vector<LoadedFeatures> images = LoadIndoor(root);
  ASSERT_EQ(images.size(), 10u);

  std::vector<std::vector<Descriptor>> training;
  for (int i = 0; i < 9; ++i) training.push_back(images[i].features.descriptors);
  auto start = Clock::now();
  auto vocabulary = Vocabulary::Train(training);
  const double train_ms = MsSince(start);
  ASSERT_TRUE(vocabulary.ok()) << vocabulary.status().ToString();

  ImageDatabase database(vocabulary->num_words());
  std::vector<BowVector> bows;
  double transform_ms = 0;
  for (const auto& image : images) {
    start = Clock::now();
    bows.push_back(vocabulary->Transform(image.features.descriptors));
    transform_ms += MsSince(start);
  }
  for (std::uint32_t i = 0; i < 9; ++i) ASSERT_TRUE(database.Add(i + 1, bows[i]).ok());
  std::printf("[bow] vocabulary: %zu words from %llu descriptors of 9 images, trained in %.1f ms; "
              "Transform %.3f ms per image\n",
              vocabulary->num_words(),
              static_cast<unsigned long long>(vocabulary->info().num_training_descriptors),
              train_ms, transform_ms / 10);

  // Query with image 10 (not in the database): image 1 is the revisit.
  QueryStats stats;
  const auto results = database.Query(bows[9], 0, {}, &stats);
  ASSERT_FALSE(results.empty());
  std::printf("[bow] query 10 (%.3f ms, %zu postings):", stats.time_ms, stats.postings_visited);
  for (const auto& r : results) std::printf(" %llu:%.3f", static_cast<unsigned long long>(r.id), r.score);
  std::printf("\n");
  EXPECT_EQ(results[0].id, 1u);

  // Best match other than itself for every database image. 5 and 6 (same desk, dice, bear)
  // pick each other; image 8's best is not 6 or 7 under the paper's settings (not asserted).
  std::printf("[bow] best other image:");
  for (std::uint32_t i = 1; i <= 9; ++i) {
    const auto others = database.Query(bows[i - 1], 1, [i](EntryId id) { return id != i; });
    ASSERT_EQ(others.size(), 1u);
    std::printf(" %u->%llu(%.3f)", i, static_cast<unsigned long long>(others[0].id), others[0].score);
    if (i == 5 || i == 6) {
      EXPECT_EQ(others[0].id, i == 5 ? 6u : 5u);
    }
  }
  std::printf("\n");

  // A 9-image vocabulary is small: the margin of the revisit is thin and depends on the
  // training seed. Measured: image 1 first for 9 of seeds 1..10.
  int first_hits = 0;
  std::printf("[bow] query 10, top-1 per vocabulary seed:");
  for (std::uint64_t seed = 1; seed <= 10; ++seed) {
    VocabularyOptions options;
    options.seed = seed;
    auto v = Vocabulary::Train(training, options);
    ASSERT_TRUE(v.ok());
    ImageDatabase db(v->num_words());
    for (std::uint32_t i = 0; i < 9; ++i) {
      ASSERT_TRUE(db.Add(i + 1, v->Transform(images[i].features.descriptors)).ok());
    }
    const auto top = db.Query(v->Transform(images[9].features.descriptors), 1);
    ASSERT_EQ(top.size(), 1u);
    first_hits += top[0].id == 1 ? 1 : 0;
    std::printf(" %llu:%.3f", static_cast<unsigned long long>(top[0].id), top[0].score);
  }
  std::printf(" -> image 1 first for %d/10 seeds\n", first_hits);
  EXPECT_GE(first_hits, 8);

  // Every image finds itself first with score 1.
  for (std::uint32_t i = 0; i < 9; ++i) {
    const auto self = database.Query(bows[i], 1);
    ASSERT_EQ(self.size(), 1u);
    EXPECT_EQ(self[0].id, i + 1);
    EXPECT_NEAR(self[0].score, 1.0, 1e-12);
  }
}

// Geometric verification of all 45 pairs. By inspection only (1, 10) and (5, 6) show the
// same scene part; under the paper's settings (500 ORB, ratio 0.8 + cross-check) they are
// the only pairs with more than ~20 matches.
TEST(RealData, IndoorLoopVerification) {
  VLMA_REQUIRE_REAL_DATA(root);
  const std::vector<LoadedFeatures> images = LoadIndoor(root);
  const CameraIntrinsics camera = IndoorCamera();
  VerifyOptions paper_rule;  // the paper's acceptance test alone (no inlier floor)
  paper_rule.min_inliers = 0;
  std::printf("[verify] indoor pairs, inliers/matches (* verified, + verified by the paper's "
              "rule alone):\n");
  double verify_ms = 0;
  int pairs = 0;
  int paper_false_positives = 0;
  for (int i = 0; i < 10; ++i) {
    std::printf("  %2d:", i + 1);
    for (int j = 0; j < 10; ++j) {
      if (j <= i) {
        std::printf("          ");
        continue;
      }
      auto r = VerifyPair(images[i].features, camera, images[j].features, camera);
      auto p = VerifyPair(images[i].features, camera, images[j].features, camera, paper_rule);
      ASSERT_TRUE(r.ok() && p.ok());
      verify_ms += r->time_ms;
      ++pairs;
      const bool overlapping = (i == 0 && j == 9) || (i == 4 && j == 5);
      if (!overlapping && p->verified) ++paper_false_positives;
      std::printf(" %3zu/%3zu%s%s", r->num_inliers, r->num_matches, r->verified ? "*" : " ",
                  p->verified ? "+" : " ");
      EXPECT_EQ(r->verified, overlapping) << "pair " << i + 1 << "-" << j + 1;
    }
    std::printf("\n");
  }
  std::printf("[verify] mean %.2f ms per pair (matching + model); the paper's rule alone accepts "
              "%d of 43 non-overlapping pairs\n", verify_ms / pairs, paper_false_positives);

  auto loop = VerifyPair(images[9].features, camera, images[0].features, camera);
  ASSERT_TRUE(loop.ok());
  std::printf("[verify] 10-1: matches %zu, inliers %zu, ratio %.3f, mean err %.2f px, rotation "
              "%.2f deg\n", loop->num_matches, loop->num_inliers, loop->inlier_ratio,
              loop->mean_inlier_error_px,
              Eigen::AngleAxisd(loop->T_a_b.linear()).angle() * 180 / 3.14159265358979);
  EXPECT_TRUE(loop->verified);
  EXPECT_GE(loop->num_inliers, 35u);
  EXPECT_GE(loop->inlier_ratio, 0.8);
}

}  // namespace
}  // namespace vlma
