// The per-pose uncertainty of an alignment: every placed pose carries a symmetric positive
// semi-definite covariance, poses far from any accepted relative pose are less certain than
// supported ones, the uncertainty covers the true error, and `vlma align` writes it as
// aligned_covariance.csv at the stamps of aligned_trajectory.tum.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>

#include <Eigen/Eigenvalues>

#include "align/metrics.h"
#include "align/pipeline.h"
#include "io/covariance.h"
#include "io/session.h"
#include "io/trajectory.h"
#include "sim/simulator.h"
#include "tests/pipeline/bridge_set.h"
#include "tests/sim_cache.h"
#include "tests/test_util.h"

namespace vlma {
namespace {

namespace fs = std::filesystem;

// The bridge set (tests/pipeline/bridge_set.h): session 2 walks the middle 45 % of the
// route of session 0, so aligning 0 to 2 leaves poses beyond the relative poses at both ends.
fs::path BridgeSet() {
  auto r = test::CachedSimulation(test::BridgeSetOptions());
  EXPECT_TRUE(r.ok()) << r.status().ToString();
  return r.ok() ? *r : fs::path();
}

class AlignmentUncertainty : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    const fs::path dir = BridgeSet();
    ASSERT_FALSE(dir.empty());
    dir_ = new fs::path(dir);
    ref_ = new Session(test::LoadOrFail(dir / "session_2"));
    tgt_ = new Session(test::LoadOrFail(dir / "session_0"));
    // Without the support-filling stages (ScanContext fallback, consistency admission) the
    // relative poses stop short of the target's ends (pipeline_test.cpp,
    // PosesBeyondTheReferenceAreFlaggedNotSilentlyAligned): poses far beyond them.
    PipelineOptions o;
    o.lpr_fallback = false;
    o.consistency_admission = false;
    auto r = AlignSessions(*ref_, *tgt_, o);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    result_ = new AlignmentResult(std::move(r).value());
  }
  static void TearDownTestSuite() {
    delete result_;
    delete tgt_;
    delete ref_;
    delete dir_;
  }
  static fs::path* dir_;
  static Session *ref_, *tgt_;
  static AlignmentResult* result_;
};
fs::path* AlignmentUncertainty::dir_ = nullptr;
Session* AlignmentUncertainty::ref_ = nullptr;
Session* AlignmentUncertainty::tgt_ = nullptr;
AlignmentResult* AlignmentUncertainty::result_ = nullptr;

TEST_F(AlignmentUncertainty, EveryPlacedPoseHasASymmetricPositiveSemiDefiniteCovariance) {
  const AlignmentResult& r = *result_;
  ASSERT_EQ(r.status, AlignmentResult::Status::kAligned) << r.message;
  ASSERT_TRUE(r.uncertainty.valid);
  ASSERT_EQ(r.covariance.size(), r.aligned.size());
  for (size_t i = 0; i < r.covariance.size(); ++i) {
    const Eigen::Matrix<double, 6, 6>& c = r.covariance[i];
    ASSERT_TRUE(c.allFinite()) << i;
    EXPECT_LE((c - c.transpose()).cwiseAbs().maxCoeff(), 1e-12 * c.cwiseAbs().maxCoeff()) << i;
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 6, 6>> eig(c);
    EXPECT_GE(eig.eigenvalues().minCoeff(), -1e-9 * eig.eigenvalues().maxCoeff()) << i;
    EXPECT_GT(c(0, 0), 0.0) << i;
    EXPECT_GT(c(3, 3), 0.0) << i;
    // The support's sigma is the covariance's.
    EXPECT_NEAR(r.support[i].sigma_m, PositionSigmaM(c), 1e-12) << i;
  }
  std::printf("uncertainty: registration sigma %.3f m %.3f deg, median pose sigma %.3f m, max %.3f m, %.1f ms\n",
              r.uncertainty.registration_sigma_m, r.uncertainty.registration_sigma_deg, r.uncertainty.median_sigma_m,
              r.uncertainty.max_sigma_m, r.uncertainty.time_ms);
}

TEST_F(AlignmentUncertainty, PosesFarFromAnyRelativePoseAreLessCertain) {
  const AlignmentResult& r = *result_;
  ASSERT_EQ(r.covariance.size(), r.aligned.size());
  std::vector<double> supported;
  for (size_t i = 0; i < r.aligned.size(); ++i) {
    if (r.support[i].status == SupportStatus::kSupported && r.support[i].gap_s < 1.0) {
      supported.push_back(PositionSigmaM(r.covariance[i]));
    }
  }
  ASSERT_FALSE(supported.empty());
  std::sort(supported.begin(), supported.end());
  const double median_supported = supported[supported.size() / 2];
  // The first and last poses lie beyond the relative poses (the reference covers the
  // middle of the route): the farthest of them are much less certain.
  double max_gap = 0;
  for (const PoseSupport& p : r.support) max_gap = std::max(max_gap, p.gap_s);
  ASSERT_GT(max_gap, 2.0) << "the partial reference should leave poses far beyond the relative poses";
  const double far_gap = std::max(2.0, 0.5 * max_gap);
  size_t far = 0;
  for (size_t i = 0; i < r.aligned.size(); ++i) {
    if (r.support[i].gap_s < far_gap) continue;
    ++far;
    EXPECT_GT(PositionSigmaM(r.covariance[i]), 2.0 * median_supported)
        << "pose " << i << " is " << r.support[i].gap_s << " s from the nearest relative pose";
  }
  EXPECT_GT(far, 0u) << "the partial reference should leave poses far beyond the relative poses";
  EXPECT_GT(PositionSigmaM(r.covariance.front()), PositionSigmaM(r.covariance[r.covariance.size() / 2]));
  EXPECT_GT(PositionSigmaM(r.covariance.back()), PositionSigmaM(r.covariance[r.covariance.size() / 2]));
}

TEST_F(AlignmentUncertainty, CoversMostTrueErrors) {
  // A loose check on one pair (the calibration over many pairs is the bench's,
  // bench/covariance_calibration.py): most poses' true errors lie within the 95 % bound,
  // and the bound is not absurdly wide either (sigma within 20x the error scale).
  const AlignmentResult& r = *result_;
  auto ate = ComputeAlignedAte(r.aligned, *tgt_->ground_truth, ref_->trajectory, *ref_->ground_truth);
  ASSERT_TRUE(ate.ok()) << ate.status().ToString();
  PoseCovariances c{r.aligned.stamps, r.covariance};
  auto cov = ComputeCovarianceCoverage(*ate, c);
  ASSERT_TRUE(cov.ok()) << cov.status().ToString();
  std::printf("coverage on one pair: position %.3f rotation %.3f over %zu poses, NEES %.2f, ATE rmse %.3f m\n",
              cov->position, cov->rotation, cov->poses, cov->position_nees, ate->rmse);
  EXPECT_GE(cov->position, 0.7);
  EXPECT_GT(cov->position_nees, 1.0 / 400.0);
}

TEST(CovarianceCoverage, CountsErrorsInsideTheBound) {
  // Two poses with unit position covariance: errors of Mahalanobis^2 4 (inside 7.815) and 9
  // (outside); rotation errors zero.
  AlignedAteStats ate;
  AtePose a, b;
  a.stamp = 100;
  a.position_error = {2.0, 0.0, 0.0};
  b.stamp = 200;
  b.position_error = {0.0, 3.0, 0.0};
  ate.poses = {a, b};
  PoseCovariances c;
  c.stamps = {100, 200};
  c.covariance.assign(2, Eigen::Matrix<double, 6, 6>::Identity());
  auto cov = ComputeCovarianceCoverage(ate, c);
  ASSERT_TRUE(cov.ok()) << cov.status().ToString();
  EXPECT_EQ(cov->poses, 2u);
  EXPECT_DOUBLE_EQ(cov->position, 0.5);
  EXPECT_DOUBLE_EQ(cov->rotation, 1.0);
  EXPECT_DOUBLE_EQ(cov->position_axis[0], 0.5);  // a: |2| > 1.96; b: 0
  EXPECT_DOUBLE_EQ(cov->position_axis[1], 0.5);  // b: |3| > 1.96
  EXPECT_DOUBLE_EQ(cov->position_axis[2], 1.0);
  EXPECT_NEAR(cov->position_nees, (4.0 + 9.0) / 6.0, 1e-12);
  // A covariance that is not positive definite puts the pose outside.
  c.covariance[0].setZero();
  cov = ComputeCovarianceCoverage(ate, c);
  ASSERT_TRUE(cov.ok());
  EXPECT_DOUBLE_EQ(cov->position, 0.0);
  // No covariance near the evaluated stamps: an error naming the problem.
  c.stamps = {10'000'000'000, 20'000'000'000};
  EXPECT_FALSE(ComputeCovarianceCoverage(ate, c).ok());
}

TEST_F(AlignmentUncertainty, VlmaAlignWritesTheCovarianceBesideTheTrajectory) {
  const char* bin = std::getenv("VLMA_BIN_DIR");
  if (!bin || !fs::exists(fs::path(bin) / "vlma")) GTEST_SKIP() << "vlma binary not found ($VLMA_BIN_DIR)";
  const fs::path out = fs::temp_directory_path() / ("vlma_uncertainty_" + std::to_string(::getpid()));
  fs::remove_all(out);
  const std::string cmd = std::string(bin) + "/vlma align --reference " + (*dir_ / "session_2").string() +
                          " --target " + (*dir_ / "session_0").string() + " --out " + out.string() +
                          " --no-map --quiet > " + (out.string() + ".log") + " 2>&1";
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  auto trajectory = ReadTum(out / "aligned_trajectory.tum");
  ASSERT_TRUE(trajectory.ok()) << trajectory.status().ToString();
  auto cov = ReadCovarianceCsv(out / "aligned_covariance.csv");
  ASSERT_TRUE(cov.ok()) << cov.status().ToString();
  ASSERT_EQ(cov->stamps.size(), trajectory->size());
  for (size_t i = 0; i < cov->stamps.size(); ++i) {
    // TUM stamps are seconds with 9 decimals: the same nanosecond.
    EXPECT_NEAR(static_cast<double>(cov->stamps[i] - trajectory->stamps[i]), 0.0, 1.0) << i;
    EXPECT_GT(cov->covariance[i](0, 0), 0.0) << i;
  }
  // --no-covariance leaves none behind (also not one of an earlier run).
  const std::string no_cov = std::string(bin) + "/vlma align --reference " + (*dir_ / "session_2").string() +
                             " --target " + (*dir_ / "session_0").string() + " --out " + out.string() +
                             " --no-map --quiet --no-covariance > " + (out.string() + ".log") + " 2>&1";
  ASSERT_EQ(std::system(no_cov.c_str()), 0) << no_cov;
  EXPECT_FALSE(fs::exists(out / "aligned_covariance.csv"));
  fs::remove_all(out);
  fs::remove(out.string() + ".log");
}

}  // namespace
}  // namespace vlma
