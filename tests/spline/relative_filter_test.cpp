// Robust relative-pose filter: outlier rejection under drift, no loss of inliers,
// no-consensus reporting, invariance to the world origins.

#include "align/relative_filter.h"

#include <chrono>
#include <cstdio>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "core/se3.h"
#include "relative_synthetic.h"

namespace vlma {
namespace {

using testing::DriftModel;
using testing::kDeg;
using testing::MakeSamples;
using testing::SampleOptions;
using testing::Samples;

struct Outcome {
  int outliers = 0, outliers_rejected = 0, inliers = 0, inliers_kept = 0;
};

Outcome Score(const Samples& s, const RelativeFilterResult& r) {
  Outcome o;
  for (size_t i = 0; i < s.m.size(); ++i) {
    if (s.is_outlier[i]) {
      ++o.outliers;
      o.outliers_rejected += !r.inlier[i];
    } else {
      ++o.inliers;
      o.inliers_kept += r.inlier[i];
    }
  }
  return o;
}

RelativeFilterResult RunFilter(const std::vector<RelativePoseMeasurement>& m,
                         const RelativeFilterOptions& o = {}) {
  Result<RelativeFilterResult> r = FilterRelativePoses(m, o);
  EXPECT_TRUE(r.ok()) << r.status().ToString();
  return r.ok() ? *r : RelativeFilterResult{};
}

// The paper's filter, for comparison: mean pose (mean translation, mean rotation log),
// drop poses further than 10 deg or 5 m from it.
int PaperFilterMistakes(const Samples& s) {
  Eigen::Vector3d t = Eigen::Vector3d::Zero(), w = Eigen::Vector3d::Zero();
  for (const auto& m : s.m) {
    t += m.T_ref_target.translation();
    w += LogSO3(m.T_ref_target.linear());
  }
  t /= double(s.m.size());
  w /= double(s.m.size());
  const Eigen::Matrix3d R = ExpSO3(w);
  int mistakes = 0;
  for (size_t i = 0; i < s.m.size(); ++i) {
    const bool keep = LogSO3(R.transpose() * s.m[i].T_ref_target.linear()).norm() / kDeg <= 10.0 &&
                      (s.m[i].T_ref_target.translation() - t).norm() <= 5.0;
    mistakes += keep == s.is_outlier[i];
  }
  return mistakes;
}

TEST(RelativeFilterOptions, Validate) {
  EXPECT_TRUE(RelativeFilterOptions{}.Validate().ok());
  RelativeFilterOptions o;
  o.rotation_tolerance_deg = 0;
  EXPECT_EQ(o.Validate().code(), StatusCode::kInvalidArgument);
  o = {};
  o.min_inlier_fraction = 1.5;
  EXPECT_EQ(o.Validate().code(), StatusCode::kInvalidArgument);
  o = {};
  o.translation_drift_m_per_s = -1;
  EXPECT_EQ(o.Validate().code(), StatusCode::kInvalidArgument);
}

TEST(RelativeFilter, InvalidMeasurementNamesIndex) {
  Samples s = MakeSamples(DriftModel{}, SampleOptions{}, 1);
  s.m[7].weight = 0.0;
  Result<RelativeFilterResult> r = FilterRelativePoses(s.m);
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(r.status().message().find("7"), std::string::npos);
  s.m[7].weight = 1.0;
  s.m[3].T_ref_target.matrix()(0, 0) = std::nan("");
  EXPECT_EQ(FilterRelativePoses(s.m).status().code(), StatusCode::kInvalidArgument);
}

TEST(RelativeFilter, EmptyInputHasNoConsensus) {
  const RelativeFilterResult r = RunFilter({});
  EXPECT_FALSE(r.has_consensus);
  EXPECT_FALSE(r.reason.empty());
  EXPECT_TRUE(r.inlier.empty());
}

TEST(RelativeFilter, NoOutliersNothingRejected) {
  for (unsigned seed = 0; seed < 10; ++seed) {
    const Samples s = MakeSamples(DriftModel{}, SampleOptions{}, seed);
    const RelativeFilterResult r = RunFilter(s.m);
    ASSERT_TRUE(r.has_consensus) << r.reason;
    EXPECT_EQ(r.num_inliers, static_cast<int>(s.m.size())) << "seed " << seed;
    // Never fewer poses out than inliers in.
    EXPECT_EQ(SelectInliers(s.m, r.inlier).size(), s.m.size());
  }
}

TEST(RelativeFilter, SmallInputsAreKept) {
  // Two and three consistent poses: all kept (no padding, no loss).
  for (int n : {2, 3}) {
    SampleOptions o;
    o.count = n;
    const Samples s = MakeSamples(DriftModel{}, o, 5);
    const RelativeFilterResult r = RunFilter(s.m);
    ASSERT_TRUE(r.has_consensus) << r.reason;
    EXPECT_EQ(r.num_inliers, n);
  }
  // A single pose cannot be cross-checked: no consensus with the default min_inliers = 2,
  // accepted with min_inliers = 1.
  SampleOptions o;
  o.count = 1;
  const Samples s = MakeSamples(DriftModel{}, o, 5);
  EXPECT_FALSE(RunFilter(s.m).has_consensus);
  RelativeFilterOptions one;
  one.min_inliers = 1;
  EXPECT_EQ(RunFilter(s.m, one).num_inliers, 1);
}

void CheckOutlierFraction(double fraction, const DriftModel& model, int count) {
  int total_outliers = 0, total_rejected = 0, total_inliers = 0, total_kept = 0;
  int paper_mistakes = 0;
  double worst_keep = 1.0;
  for (unsigned seed = 0; seed < 20; ++seed) {
    SampleOptions so;
    so.count = count;
    so.outlier_fraction = fraction;
    const Samples s = MakeSamples(model, so, 1000 + seed);
    const RelativeFilterResult r = RunFilter(s.m);
    ASSERT_TRUE(r.has_consensus) << r.reason;
    const Outcome o = Score(s, r);
    EXPECT_EQ(o.outliers_rejected, o.outliers) << "seed " << seed;
    EXPECT_GE(o.inliers_kept, 0.95 * o.inliers) << "seed " << seed;
    EXPECT_EQ(SelectInliers(s.m, r.inlier).size(), static_cast<size_t>(r.num_inliers));
    total_outliers += o.outliers;
    total_rejected += o.outliers_rejected;
    total_inliers += o.inliers;
    total_kept += o.inliers_kept;
    worst_keep = std::min(worst_keep, double(o.inliers_kept) / o.inliers);
    paper_mistakes += PaperFilterMistakes(s);
  }
  std::printf("[filter] %2.0f%% outliers, %d samples over %.0f s (drift %.1f deg, %.2f m): "
              "rejected %d/%d outliers, kept %d/%d inliers (worst run %.1f%%); paper's mean "
              "filter: %d wrong decisions\n",
              100 * fraction, count, model.span_s, model.yaw_drift_deg,
              model.translation_drift.norm(), total_rejected, total_outliers, total_kept,
              total_inliers, 100 * worst_keep, paper_mistakes);
}

TEST(RelativeFilter, Rejects30PercentOutliersUnderDrift) {
  DriftModel model;
  model.span_s = 120.0;
  CheckOutlierFraction(0.3, model, 100);
}

TEST(RelativeFilter, Rejects40PercentOutliersUnderDrift) {
  DriftModel model;
  model.span_s = 120.0;
  CheckOutlierFraction(0.4, model, 100);
}

TEST(RelativeFilter, LargeDriftBeyondThePapersBox) {
  // 24 deg and 12 m of drift over 10 minutes: a mean +- (10 deg, 5 m) box cannot hold it,
  // the windowed consensus follows it.
  DriftModel model;
  model.span_s = 600.0;
  model.yaw_drift_deg = 24.0;
  model.translation_drift = {9.0, 8.0, 1.0};
  model.path_period_s = 600.0;
  CheckOutlierFraction(0.0, model, 200);
  CheckOutlierFraction(0.3, model, 200);
}

TEST(RelativeFilter, RejectsAConsistentWrongCluster) {
  // 20 % of the poses agree on one wrong transform (a repeated-structure mismatch: 25 deg
  // and 8 m off), another 20 % are random gross outliers. The true majority wins.
  DriftModel model;
  model.span_s = 120.0;
  for (unsigned seed = 0; seed < 10; ++seed) {
    SampleOptions so;
    so.count = 100;
    so.outlier_fraction = 0.4;
    Samples s = MakeSamples(model, so, 300 + seed);
    const Pose wrong = MakePose(Eigen::Vector3d(8.0, 0.0, 0.0), 0.0, 0.0, 25.0 * kDeg);
    int clustered = 0;
    for (size_t i = 0; i < s.m.size() && clustered < 20; ++i) {
      if (!s.is_outlier[i]) continue;
      const double t = ToSeconds(s.m[i].target_time);
      s.m[i].T_ref_target = testing::PerturbAt(model.At(t), s.m[i].anchor_target, wrong);
      ++clustered;
    }
    const RelativeFilterResult r = RunFilter(s.m);
    ASSERT_TRUE(r.has_consensus) << r.reason;
    const Outcome o = Score(s, r);
    EXPECT_EQ(o.outliers_rejected, o.outliers) << "seed " << seed;
    EXPECT_GE(o.inliers_kept, 0.95 * o.inliers) << "seed " << seed;
  }
}

TEST(RelativeFilter, ScalesToThousandsOfPoses) {
  DriftModel model;
  model.span_s = 1200.0;
  model.yaw_drift_deg = 10.0;
  model.translation_drift = {4.0, 3.0, 0.0};
  model.path_period_s = 1200.0;
  SampleOptions so;
  so.count = 2000;
  so.outlier_fraction = 0.3;
  const Samples s = MakeSamples(model, so, 2024);
  const auto t0 = std::chrono::steady_clock::now();
  const RelativeFilterResult r = RunFilter(s.m);
  const double ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  const Outcome o = Score(s, r);
  std::printf("[filter] %zu poses, 30%% outliers: %.0f ms, rejected %d/%d, kept %d/%d\n",
              s.m.size(), ms, o.outliers_rejected, o.outliers, o.inliers_kept, o.inliers);
  EXPECT_EQ(o.outliers_rejected, o.outliers);
  EXPECT_GE(o.inliers_kept, 0.95 * o.inliers);
}

TEST(RelativeFilter, AllDisagreeingHasNoConsensus) {
  std::mt19937 rng(3);
  std::normal_distribution<double> g(0.0, 1.0);
  std::vector<RelativePoseMeasurement> m;
  for (int i = 0; i < 30; ++i) {
    RelativePoseMeasurement r;
    r.target_time = FromSeconds(2.0 * i);
    r.anchor_target = Eigen::Vector3d(g(rng), g(rng), 0) * 20.0;
    r.T_ref_target.linear() = ExpSO3(Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized() *
                                     (0.5 + 2.5 * std::abs(std::sin(i + 0.3))));
    r.T_ref_target.translation() = Eigen::Vector3d(g(rng), g(rng), g(rng)) * 40.0;
    m.push_back(r);
  }
  const RelativeFilterResult r = RunFilter(m);
  EXPECT_FALSE(r.has_consensus);
  EXPECT_EQ(r.num_inliers, 0);
  EXPECT_EQ(r.inlier, std::vector<bool>(m.size(), false));
  EXPECT_FALSE(r.reason.empty());
  std::printf("[filter] all-disagreeing: %s\n", r.reason.c_str());
  EXPECT_TRUE(SelectInliers(m, r.inlier).empty());
}

TEST(RelativeFilter, InvariantToWorldOrigins) {
  SampleOptions so;
  so.outlier_fraction = 0.3;
  so.count = 80;
  const Samples s = MakeSamples(DriftModel{}, so, 77);
  const RelativeFilterResult r = RunFilter(s.m);
  // Move both world origins 2 km away and rotate them: T' = G_ref T G_tgt^{-1}, p' = G_tgt p.
  const Pose G_ref = MakePose(Eigen::Vector3d(2000, -1500, 30), 0.01, -0.02, 1.0);
  const Pose G_tgt = MakePose(Eigen::Vector3d(-1800, 900, -12), 0.0, 0.03, -2.0);
  std::vector<RelativePoseMeasurement> moved = s.m;
  for (auto& m : moved) {
    m.T_ref_target = G_ref * m.T_ref_target * G_tgt.inverse();
    m.anchor_target = G_tgt * m.anchor_target;
  }
  const RelativeFilterResult r2 = RunFilter(moved);
  EXPECT_EQ(r.inlier, r2.inlier);
  EXPECT_EQ(Score(s, r2).outliers_rejected, Score(s, r2).outliers);
}

TEST(RelativeFilter, DiagnosticsAreFilled) {
  SampleOptions so;
  so.outlier_fraction = 0.2;
  const Samples s = MakeSamples(DriftModel{}, so, 9);
  const RelativeFilterResult r = RunFilter(s.m);
  ASSERT_TRUE(r.has_consensus);
  EXPECT_GE(r.seed_index, 0);
  EXPECT_GE(r.seed_support_count, r.num_inliers / 2);
  EXPECT_EQ(r.rotation_deviation_deg.size(), s.m.size());
  EXPECT_LT(r.inlier_rms_rotation_deg, 1.0);
  EXPECT_LT(r.inlier_rms_translation_m, 0.5);
  // The rigid consensus is near the middle of the drift.
  const Pose mid = DriftModel{}.At(30.0);
  EXPECT_LT(testing::RotErrDeg(r.consensus, mid), 1.0);
  EXPECT_LT(testing::TransErrAt(r.consensus, mid, Eigen::Vector3d::Zero()), 1.0);
  std::printf("[filter] diagnostics: seed #%d support %d, %d inliers, %d mask updates, inlier rms "
              "%.3f deg / %.3f m\n",
              r.seed_index, r.seed_support_count, r.num_inliers, r.refinement_iterations,
              r.inlier_rms_rotation_deg, r.inlier_rms_translation_m);
}

}  // namespace
}  // namespace vlma
