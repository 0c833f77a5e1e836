// ComputeApe and ComputeAlignedAte on synthetic trajectories with known answers.

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include <gtest/gtest.h>

#include "align/metrics.h"
#include "core/se3.h"

namespace vlma {
namespace {

constexpr TimeNs kT0 = 1'700'000'000'000'000'000;  // a realistic Unix epoch, ns
constexpr TimeNs kMs = 1'000'000;

/// A non-planar, non-collinear 3-D path: n poses at 10 Hz, heading along the path.
Trajectory CurvedPath(size_t n, TimeNs t0 = kT0) {
  Trajectory traj;
  for (size_t i = 0; i < n; ++i) {
    const double s = 0.1 * static_cast<double>(i);
    const Eigen::Vector3d p(4.0 * s, 6.0 * std::sin(0.3 * s), 0.5 * std::cos(0.2 * s));
    traj.stamps.push_back(t0 + static_cast<TimeNs>(i) * 100 * kMs);
    traj.poses.push_back(MakePose(p, 0.0, 0.0, 0.3 * s));
  }
  return traj;
}

Trajectory Translated(const Trajectory& traj, const Eigen::Vector3d& offset) {
  Trajectory out = traj;
  for (Pose& T : out.poses) T.translation() += offset;
  return out;
}

Trajectory Transformed(const Pose& G, const Trajectory& traj) {
  Trajectory out = traj;
  for (Pose& T : out.poses) T = G * T;
  return out;
}

// --------------------------------------------------------------------------------- APE

TEST(ApeTest, IdenticalTrajectoriesGiveZero) {
  const Trajectory ref = CurvedPath(50);
  Result<ApeStats> ape = ComputeApe(ref, ref);
  ASSERT_TRUE(ape.ok()) << ape.status().ToString();
  EXPECT_EQ(ape->pairs, 50u);
  EXPECT_DOUBLE_EQ(ape->rmse, 0.0);
  EXPECT_EQ(ape->alignment, "none");
}

TEST(ApeTest, ConstantOffsetGivesTheOffset) {
  const Trajectory ref = CurvedPath(100);
  const Trajectory est = Translated(ref, Eigen::Vector3d(0.06, 0.0, -0.08));  // |d| = 0.1 m
  Result<ApeStats> ape = ComputeApe(est, ref, {});
  ASSERT_TRUE(ape.ok()) << ape.status().ToString();
  EXPECT_EQ(ape->pairs, 100u);
  EXPECT_NEAR(ape->rmse, 0.1, 1e-9);
  EXPECT_NEAR(ape->mean, 0.1, 1e-9);
  EXPECT_NEAR(ape->median, 0.1, 1e-9);
  EXPECT_NEAR(ape->min, 0.1, 1e-9);
  EXPECT_NEAR(ape->max, 0.1, 1e-9);
  EXPECT_NEAR(ape->std, 0.0, 1e-9);
  EXPECT_EQ(ape->alignment, "none");
  EXPECT_TRUE(ape->alignment_transform.isApprox(Pose::Identity()));
}

TEST(ApeTest, Se3AlignmentRemovesARigidOffset) {
  const Trajectory ref = CurvedPath(100);
  const Pose G = MakePose(Eigen::Vector3d(30.0, -12.0, 2.0), 0.05, -0.1, 0.8);
  const Trajectory est = Transformed(G, Translated(ref, Eigen::Vector3d(0.06, 0.0, -0.08)));

  Result<ApeStats> raw = ComputeApe(est, ref, {});
  ASSERT_TRUE(raw.ok());
  EXPECT_GT(raw->rmse, 10.0);

  ApeOptions options;
  options.alignment = ApeOptions::Alignment::kSE3;
  Result<ApeStats> ape = ComputeApe(est, ref, options);
  ASSERT_TRUE(ape.ok()) << ape.status().ToString();
  EXPECT_EQ(ape->alignment, "se3_umeyama");
  EXPECT_EQ(ape->pairs, 100u);
  EXPECT_LT(ape->rmse, 1e-9);
  EXPECT_LT(ape->max, 1e-9);
  // The applied transform maps the estimate onto the reference: inv(G) then the offset back.
  const Pose expected = Pose(Eigen::Translation3d(-0.06, 0.0, 0.08)) * G.inverse();
  EXPECT_TRUE(ape->alignment_transform.isApprox(expected, 1e-9));
}

TEST(ApeTest, StatisticsFollowEvo) {
  // Errors 1, 2, 3, 4 m along x on four poses.
  Trajectory ref = CurvedPath(4);
  Trajectory est = ref;
  for (size_t i = 0; i < 4; ++i) est.poses[i].translation().x() += static_cast<double>(i + 1);
  Result<ApeStats> ape = ComputeApe(est, ref);
  ASSERT_TRUE(ape.ok()) << ape.status().ToString();
  EXPECT_NEAR(ape->mean, 2.5, 1e-12);
  EXPECT_NEAR(ape->median, 2.5, 1e-12);        // mean of the two middle values
  EXPECT_NEAR(ape->std, std::sqrt(1.25), 1e-12);  // population std
  EXPECT_NEAR(ape->rmse, std::sqrt(7.5), 1e-12);
  EXPECT_NEAR(ape->min, 1.0, 1e-12);
  EXPECT_NEAR(ape->max, 4.0, 1e-12);

  // Odd count: errors 1, 2, 10 -> median 2.
  ref = CurvedPath(3);
  est = ref;
  const double e[] = {10.0, 1.0, 2.0};
  for (size_t i = 0; i < 3; ++i) est.poses[i].translation().y() += e[i];
  ape = ComputeApe(est, ref);
  ASSERT_TRUE(ape.ok());
  EXPECT_NEAR(ape->median, 2.0, 1e-12);
  EXPECT_NEAR(ape->mean, 13.0 / 3.0, 1e-12);
}

TEST(ApeTest, TimestampToleranceIsRespected) {
  // Reference at 10 Hz. Estimate poses are offset in time by 5 ms, exactly 10 ms (paired:
  // the tolerance is inclusive, like evo), 10 ms + 1 ns and 20 ms (not paired). Unpaired
  // poses carry a 100 m error that would show if they were paired.
  const Trajectory ref = CurvedPath(40);
  Trajectory est;
  const TimeNs offsets[] = {5 * kMs, 10 * kMs, 10 * kMs + 1, 20 * kMs, -5 * kMs, -10 * kMs - 1};
  const bool paired[] = {true, true, false, false, true, false};
  size_t expected_pairs = 0;
  for (size_t i = 0; i < ref.size(); ++i) {
    const size_t k = i % 6;
    est.stamps.push_back(ref.stamps[i] + offsets[k]);
    Pose T = ref.poses[i];
    T.translation().z() += paired[k] ? 0.1 : 100.0;
    est.poses.push_back(T);
    if (paired[k]) ++expected_pairs;
  }
  Result<ApeStats> ape = ComputeApe(est, ref);
  ASSERT_TRUE(ape.ok()) << ape.status().ToString();
  EXPECT_EQ(ape->pairs, expected_pairs);
  EXPECT_NEAR(ape->max, 0.1, 1e-9);
  EXPECT_NEAR(ape->rmse, 0.1, 1e-9);

  // A wider tolerance pairs everything.
  ApeOptions wide;
  wide.max_time_difference_s = 0.025;
  ape = ComputeApe(est, ref, wide);
  ASSERT_TRUE(ape.ok());
  EXPECT_EQ(ape->pairs, ref.size());
}

TEST(ApeTest, PairsWithTheNearestReferenceStamp) {
  // Estimate at 4 ms after a reference stamp of a 100 Hz reference: the nearest reference
  // pose is the earlier one (6 ms to the next), and its error is the one reported.
  Trajectory ref;
  for (int i = 0; i < 20; ++i) {
    ref.stamps.push_back(kT0 + i * 10 * kMs);
    ref.poses.push_back(MakePose(Eigen::Vector3d(i, 0.0, 0.0), 0.0, 0.0, 0.0));
  }
  Trajectory est;
  est.stamps = {kT0 + 54 * kMs};
  est.poses = {MakePose(Eigen::Vector3d(5.0, 0.0, 0.0), 0.0, 0.0, 0.0)};
  Result<ApeStats> ape = ComputeApe(est, ref);
  ASSERT_TRUE(ape.ok());
  EXPECT_EQ(ape->pairs, 1u);
  EXPECT_DOUBLE_EQ(ape->rmse, 0.0);
}

TEST(ApeTest, ErrorsAreInvalidArgumentWithAMessage) {
  const Trajectory ref = CurvedPath(20);
  const auto expect_invalid = [](const Result<ApeStats>& r, const char* what) {
    ASSERT_FALSE(r.ok()) << what;
    EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument) << what;
    EXPECT_FALSE(r.status().message().empty()) << what;
  };
  expect_invalid(ComputeApe(Trajectory{}, ref), "empty estimate");
  expect_invalid(ComputeApe(ref, Trajectory{}), "empty reference");

  // No pairs: the estimate lives one hour later.
  expect_invalid(ComputeApe(CurvedPath(20, kT0 + 3600LL * 1'000'000'000), ref), "no pairs");

  ApeOptions bad;
  bad.max_time_difference_s = -0.01;
  expect_invalid(ComputeApe(ref, ref, bad), "negative tolerance");
  bad.max_time_difference_s = std::numeric_limits<double>::quiet_NaN();
  expect_invalid(ComputeApe(ref, ref, bad), "NaN tolerance");

  Trajectory broken = ref;
  broken.stamps[5] = broken.stamps[4];
  expect_invalid(ComputeApe(broken, ref), "non-increasing stamps");

  ApeOptions se3;
  se3.alignment = ApeOptions::Alignment::kSE3;
  expect_invalid(ComputeApe(CurvedPath(2), CurvedPath(2), se3), "two pairs");
  Trajectory line;
  for (int i = 0; i < 10; ++i) {
    line.stamps.push_back(kT0 + i * 100 * kMs);
    line.poses.push_back(MakePose(Eigen::Vector3d(i, 2.0 * i, 0.0), 0.0, 0.0, 0.0));
  }
  expect_invalid(ComputeApe(line, line, se3), "collinear");
}

// ------------------------------------------------------------------- aligned-target ATE

/// Reference path in the asset frame, parameterised by arc-ish coordinate x (m).
Eigen::Vector3d RefPoint(double x) { return {x, 3.0 * std::sin(x / 20.0), 0.01 * x}; }
/// Horizontal unit normal of the reference path at x.
Eigen::Vector3d RefNormal(double x) {
  const Eigen::Vector3d tangent(1.0, 0.15 * std::cos(x / 20.0), 0.0);
  return Eigen::Vector3d(-tangent.y(), tangent.x(), 0.0).normalized();
}
Pose PoseOnPath(const Eigen::Vector3d& p, double x) {
  return MakePose(p, 0.0, 0.0, std::atan2(0.15 * std::cos(x / 20.0), 1.0));
}

/// Smooth drift of the reference SLAM estimate after t seconds, and the rigid offset
/// between the reference session's world frame and the asset frame.
Pose Drift(double t) {
  return MakePose(Eigen::Vector3d(0.005 * t, 0.003 * t, 0.001 * t), 0.0, 0.0002 * t, 0.0005 * t);
}
const Pose kRefWorldFromAsset = MakePose(Eigen::Vector3d(100.0, -50.0, 3.0), 0.0, 0.0, 0.7);

struct AteScene {
  Trajectory reference_truth;     // T_asset_ref, 20 Hz
  Trajectory reference_estimate;  // T_refworld_ref, 10 Hz, stamps jittered by 2 ms
  Trajectory target_truth;        // T_asset_target, 10 Hz, another session's clock
  std::vector<Pose> corrections;  // C_k for every reference estimate sample
  std::vector<Eigen::Vector3d> ref_true_positions;  // same order
};

/// Reference drives x in [0, 120] m at 2 m/s. The target drives x in [10, 150] m at 1.5 m
/// laterally (along the normal, so the nearest reference sample is unambiguous) except for a
/// detour 12 m out for x in [60, 70]; beyond x ~ 125 it leaves the reference path.
AteScene MakeScene(bool drift) {
  AteScene s;
  for (int i = 0; i <= 1200; ++i) {  // 20 Hz for 60 s
    const double t = 0.05 * i;
    const double x = 2.0 * t;
    s.reference_truth.stamps.push_back(kT0 + i * 50 * kMs);
    s.reference_truth.poses.push_back(PoseOnPath(RefPoint(x), x));
  }
  for (int k = 0; k < 600; ++k) {  // 10 Hz, pairs with every other truth sample
    const size_t i = static_cast<size_t>(2 * k);
    const double t = 0.1 * k;
    const Pose C = (drift ? Drift(t) : Pose::Identity()) * kRefWorldFromAsset;
    s.reference_estimate.stamps.push_back(s.reference_truth.stamps[i] + (k % 2 ? 2 : -2) * kMs);
    s.reference_estimate.poses.push_back(C * s.reference_truth.poses[i]);
    s.corrections.push_back(C);
    s.ref_true_positions.push_back(s.reference_truth.poses[i].translation());
  }
  const TimeNs target_t0 = kT0 + 86400LL * 1'000'000'000;  // recorded a day later
  for (int m = 0; m < 350; ++m) {
    const double x = 10.05 + 0.4 * m;  // 0.05 m past a reference sample (spacing 0.2 m)
    const double lateral = (x >= 60.0 && x <= 70.0) ? 12.0 : 1.5;
    const Eigen::Vector3d p = RefPoint(x) + lateral * RefNormal(x) + Eigen::Vector3d(0, 0, 0.3);
    s.target_truth.stamps.push_back(target_t0 + m * 100 * kMs);
    s.target_truth.poses.push_back(PoseOnPath(p, x));
  }
  return s;
}

struct ExactAnswer {
  Trajectory aligned;  // C_j * T_asset_target for evaluated poses, garbage for skipped ones
  size_t evaluated = 0;
  size_t far = 0;
};

/// Brute-force reference answer; also checks that the nearest reference sample is never a
/// near-tie (so the KD-tree cannot legitimately pick another one).
ExactAnswer ExactAlignedTarget(const AteScene& s, double max_distance) {
  ExactAnswer a;
  for (size_t m = 0; m < s.target_truth.size(); ++m) {
    const Eigen::Vector3d p = s.target_truth.poses[m].translation();
    double best = std::numeric_limits<double>::infinity();
    double second = best;
    size_t j = 0;
    for (size_t k = 0; k < s.ref_true_positions.size(); ++k) {
      const double d = (s.ref_true_positions[k] - p).norm();
      if (d < best) {
        second = best;
        best = d;
        j = k;
      } else if (d < second) {
        second = d;
      }
    }
    a.aligned.stamps.push_back(s.target_truth.stamps[m] + 3 * kMs);  // within tolerance
    if (best > max_distance) {
      ++a.far;
      a.aligned.poses.push_back(MakePose(Eigen::Vector3d(1e4, 0, 0), 0, 0, 0));
      continue;
    }
    EXPECT_GT(second - best, 1e-4) << "ambiguous nearest reference sample for target pose " << m;
    ++a.evaluated;
    a.aligned.poses.push_back(s.corrections[j] * s.target_truth.poses[m]);
  }
  return a;
}

TEST(AlignedAteTest, ExactAnswerGivesZero) {
  const AteScene s = MakeScene(/*drift=*/true);
  const ExactAnswer exact = ExactAlignedTarget(s, 5.0);
  ASSERT_GT(exact.evaluated, 200u);
  ASSERT_GT(exact.far, 20u);

  Result<AlignedAteStats> ate = ComputeAlignedAte(exact.aligned, s.target_truth,
                                                  s.reference_estimate, s.reference_truth, {});
  ASSERT_TRUE(ate.ok()) << ate.status().ToString();
  EXPECT_EQ(ate->pairs, exact.evaluated);
  EXPECT_EQ(ate->skipped_far, exact.far);
  EXPECT_EQ(ate->skipped_unpaired, 0u);
  EXPECT_EQ(ate->reference_pairs, s.reference_estimate.size());
  EXPECT_EQ(ate->alignment, "reference_local");
  EXPECT_LT(ate->rmse, 1e-9);
  EXPECT_LT(ate->max, 1e-9);
}

TEST(AlignedAteTest, DriftMattersWhenComparingWithTheRigidFrameOnly) {
  // The naive "truth" kRefWorldFromAsset * T_asset_target ignores the reference's drift and
  // is off by decimetres to metres; the metric must not report zero for it.
  const AteScene s = MakeScene(/*drift=*/true);
  Trajectory naive = Transformed(kRefWorldFromAsset, s.target_truth);
  Result<AlignedAteStats> ate =
      ComputeAlignedAte(naive, s.target_truth, s.reference_estimate, s.reference_truth, {});
  ASSERT_TRUE(ate.ok()) << ate.status().ToString();
  EXPECT_GT(ate->rmse, 0.1);
}

TEST(AlignedAteTest, WithoutDriftTheTruthIsTheRigidFrame) {
  const AteScene s = MakeScene(/*drift=*/false);
  const Trajectory aligned = Transformed(kRefWorldFromAsset, s.target_truth);
  Result<AlignedAteStats> ate =
      ComputeAlignedAte(aligned, s.target_truth, s.reference_estimate, s.reference_truth, {});
  ASSERT_TRUE(ate.ok()) << ate.status().ToString();
  EXPECT_LT(ate->rmse, 1e-9);
}

TEST(AlignedAteTest, InjectedErrorIsMeasured) {
  const AteScene s = MakeScene(/*drift=*/true);
  ExactAnswer exact = ExactAlignedTarget(s, 5.0);
  for (size_t m = 0; m < exact.aligned.size(); ++m) {
    const double a = 0.37 * static_cast<double>(m);  // direction varies, length 0.2 m
    exact.aligned.poses[m].translation() +=
        0.2 * Eigen::Vector3d(std::cos(a) * 0.6, std::sin(a) * 0.6, 0.8);
  }
  Result<AlignedAteStats> ate = ComputeAlignedAte(exact.aligned, s.target_truth,
                                                  s.reference_estimate, s.reference_truth, {});
  ASSERT_TRUE(ate.ok()) << ate.status().ToString();
  EXPECT_NEAR(ate->rmse, 0.2, 1e-9);
  EXPECT_NEAR(ate->mean, 0.2, 1e-9);
  EXPECT_NEAR(ate->std, 0.0, 1e-6);
  EXPECT_EQ(ate->pairs, exact.evaluated);
}

TEST(AlignedAteTest, FarAndUnpairedPosesAreSkippedAndCounted) {
  const AteScene s = MakeScene(/*drift=*/true);
  ExactAnswer exact = ExactAlignedTarget(s, 5.0);
  // Move every 10th aligned stamp 50 ms off (midway between target truth samples).
  size_t moved_evaluated = 0;
  for (size_t m = 0; m < exact.aligned.size(); m += 10) {
    exact.aligned.stamps[m] += 47 * kMs;
    if (exact.aligned.poses[m].translation().x() < 1e3) ++moved_evaluated;
  }
  Result<AlignedAteStats> ate = ComputeAlignedAte(exact.aligned, s.target_truth,
                                                  s.reference_estimate, s.reference_truth, {});
  ASSERT_TRUE(ate.ok()) << ate.status().ToString();
  EXPECT_EQ(ate->skipped_unpaired, (exact.aligned.size() + 9) / 10);
  EXPECT_EQ(ate->pairs, exact.evaluated - moved_evaluated);
  EXPECT_EQ(ate->pairs + ate->skipped_far + ate->skipped_unpaired, exact.aligned.size());
  EXPECT_LT(ate->rmse, 1e-9);  // the skipped poses carry garbage and must not count

  // A larger radius brings the detour (12 m out) back in; the end of the run stays out.
  AlignedAteOptions wide;
  wide.max_distance = 13.0;
  const ExactAnswer exact_wide = ExactAlignedTarget(s, 13.0);
  ate = ComputeAlignedAte(exact_wide.aligned, s.target_truth, s.reference_estimate,
                          s.reference_truth, wide);
  ASSERT_TRUE(ate.ok()) << ate.status().ToString();
  EXPECT_EQ(ate->skipped_far, exact_wide.far);
  EXPECT_LT(ate->skipped_far, exact.far);
  EXPECT_LT(ate->rmse, 1e-9);
}

// A reference that walks a loop and passes its start again at the end, drifting in between:
// at the overlap its two passes disagree by the drift, and a target aligned to either pass
// is right. The metric evaluates each pass, takes the one that agrees, and flags the pose.
struct LoopScene {
  Trajectory reference_truth, reference_estimate, target_truth;
  Trajectory aligned_to_last_pass;  ///< exact answer w.r.t. the later pass where there are two
  size_t overlap_poses = 0;         ///< target poses near both passes
};

LoopScene MakeLoop() {
  LoopScene s;
  constexpr double kRadius = 10.0;  // 1 m/s: a lap in 62.8 s
  const auto circle = [](double r, double angle) {
    return MakePose(Eigen::Vector3d(r * std::cos(angle), r * std::sin(angle), 0.0), 0.0, 0.0, angle + M_PI / 2);
  };
  std::vector<Pose> corrections;
  std::vector<double> times;
  for (int i = 0; i <= 700; ++i) {  // 10 Hz for 70 s: 1.11 laps
    const double t = 0.1 * i;
    const TimeNs stamp = kT0 + i * 100 * kMs;
    const Pose truth = circle(kRadius, t / kRadius);
    const Pose C = MakePose(Eigen::Vector3d(0.01 * t, -0.004 * t, 0.0), 0.0, 0.0, 0.0005 * t) * kRefWorldFromAsset;
    s.reference_truth.stamps.push_back(stamp);
    s.reference_truth.poses.push_back(truth);
    s.reference_estimate.stamps.push_back(stamp);
    s.reference_estimate.poses.push_back(C * truth);
    corrections.push_back(C);
    times.push_back(t);
  }
  const TimeNs target_t0 = kT0 + 86400LL * 1'000'000'000;
  for (int m = 0; m < 300; ++m) {  // one lap 1 m outside the reference's
    const double angle = 2.0 * M_PI * m / 300.0;
    const Pose truth = circle(kRadius + 1.0, angle);
    s.target_truth.stamps.push_back(target_t0 + m * 200 * kMs);
    s.target_truth.poses.push_back(truth);
    // Brute force: the reference samples within (nearest distance + 1 m), split into passes
    // at time gaps over 10 s; the answer uses the nearest sample of the last pass.
    std::vector<double> d(times.size());
    for (size_t k = 0; k < times.size(); ++k) d[k] = (s.reference_truth.poses[k].translation() - truth.translation()).norm();
    const double d_best = *std::min_element(d.begin(), d.end());
    int passes = 0;
    size_t last_best = 0;
    double last_k_time = -1e9;
    for (size_t k = 0; k < times.size(); ++k) {
      if (d[k] > d_best + 1.0) continue;
      if (times[k] - last_k_time > 10.0) {
        ++passes;
        last_best = k;
      } else if (d[k] < d[last_best]) {
        last_best = k;
      }
      last_k_time = times[k];
    }
    s.overlap_poses += passes > 1;
    s.aligned_to_last_pass.stamps.push_back(s.target_truth.stamps.back());
    s.aligned_to_last_pass.poses.push_back(corrections[last_best] * truth);
  }
  return s;
}

TEST(AlignedAteTest, AReferencePassingAPlaceTwiceIsEvaluatedAgainstEachPass) {
  const LoopScene s = MakeLoop();
  ASSERT_GT(s.overlap_poses, 10u);
  auto ate = ComputeAlignedAte(s.aligned_to_last_pass, s.target_truth, s.reference_estimate, s.reference_truth, {});
  ASSERT_TRUE(ate.ok()) << ate.status().ToString();
  EXPECT_EQ(ate->pairs, 300u);
  EXPECT_LT(ate->max, 1e-9);  // every pose is exact with respect to one of its passes
  EXPECT_LT(ate->rotation_max_deg, 1e-6);
  // The overlap is flagged: two passes 0.7 m of drift apart.
  EXPECT_EQ(ate->ambiguous_poses, s.overlap_poses);
  EXPECT_EQ(ate->unambiguous.pairs + ate->ambiguous.pairs, ate->pairs);
  size_t two = 0;
  for (const AtePose& p : ate->poses) {
    EXPECT_GE(p.passes, 1);
    if (p.passes < 2) continue;
    ++two;
    EXPECT_TRUE(p.ambiguous);
    EXPECT_GT(p.pass_spread_m, 0.5);
    EXPECT_NEAR(p.reference_distance_m, 1.0, 0.01);
  }
  EXPECT_EQ(two, s.overlap_poses);
  // The old definition (the nearest sample's pass) calls some of those exact poses wrong by
  // the drift between the passes.
  EXPECT_GT(ate->nearest_pass.max, 0.5);

  // An error is still an error: 0.1 m off everywhere is 0.1 m on every unambiguous pose.
  Trajectory off = s.aligned_to_last_pass;
  for (Pose& T : off.poses) T.translation().z() += 0.1;
  ate = ComputeAlignedAte(off, s.target_truth, s.reference_estimate, s.reference_truth, {});
  ASSERT_TRUE(ate.ok()) << ate.status().ToString();
  EXPECT_NEAR(ate->unambiguous.rmse, 0.1, 1e-6);
  EXPECT_NEAR(ate->ambiguous.rmse, 0.1, 1e-6);  // vertical: no pass is closer

  // A rotation error is measured as such.
  Trajectory turned = s.aligned_to_last_pass;
  for (Pose& T : turned.poses) T.linear() = T.linear() * Eigen::AngleAxisd(0.5 * M_PI / 180, Eigen::Vector3d::UnitX()).toRotationMatrix();
  ate = ComputeAlignedAte(turned, s.target_truth, s.reference_estimate, s.reference_truth, {});
  ASSERT_TRUE(ate.ok());
  EXPECT_NEAR(ate->rotation_rmse_deg, 0.5, 1e-6);
  EXPECT_NEAR(ate->rotation_max_deg, 0.5, 1e-6);
}

TEST(AlignedAteTest, OnePassGivesTheNearestSamplesTruthAndNoAmbiguity) {
  const AteScene s = MakeScene(/*drift=*/true);
  const ExactAnswer exact = ExactAlignedTarget(s, 5.0);
  auto ate = ComputeAlignedAte(exact.aligned, s.target_truth, s.reference_estimate, s.reference_truth, {});
  ASSERT_TRUE(ate.ok()) << ate.status().ToString();
  EXPECT_EQ(ate->ambiguous_poses, 0u);
  EXPECT_EQ(ate->unambiguous.pairs, ate->pairs);
  EXPECT_LT(ate->nearest_pass.max, 1e-9);
  for (const AtePose& p : ate->poses) EXPECT_EQ(p.passes, 1);
}

TEST(AlignedAteTest, ErrorsAreInvalidArgument) {
  const AteScene s = MakeScene(/*drift=*/true);
  const ExactAnswer exact = ExactAlignedTarget(s, 5.0);
  const auto expect_invalid = [](const Result<AlignedAteStats>& r, const char* what) {
    ASSERT_FALSE(r.ok()) << what;
    EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument) << what;
    EXPECT_FALSE(r.status().message().empty()) << what;
  };
  expect_invalid(ComputeAlignedAte(Trajectory{}, s.target_truth, s.reference_estimate,
                                   s.reference_truth, {}), "empty aligned");
  expect_invalid(ComputeAlignedAte(exact.aligned, s.target_truth, s.reference_estimate,
                                   Trajectory{}, {}), "empty reference truth");

  // Reference estimate and truth on different clocks: nothing pairs.
  Trajectory shifted_truth = s.reference_truth;
  for (TimeNs& t : shifted_truth.stamps) t += 25 * kMs;
  expect_invalid(ComputeAlignedAte(exact.aligned, s.target_truth, s.reference_estimate,
                                   shifted_truth, {}), "reference unpaired");

  // Every target pose far from the reference.
  Trajectory far_truth = s.target_truth;
  for (Pose& T : far_truth.poses) T.translation().z() += 100.0;
  Result<AlignedAteStats> far =
      ComputeAlignedAte(exact.aligned, far_truth, s.reference_estimate, s.reference_truth, {});
  expect_invalid(far, "all far");
  EXPECT_NE(far.status().message().find("farther"), std::string::npos);

  AlignedAteOptions bad;
  bad.max_distance = 0.0;
  expect_invalid(ComputeAlignedAte(exact.aligned, s.target_truth, s.reference_estimate,
                                   s.reference_truth, bad), "zero max_distance");
  bad = {};
  bad.max_time_difference_s = -1.0;
  expect_invalid(ComputeAlignedAte(exact.aligned, s.target_truth, s.reference_estimate,
                                   s.reference_truth, bad), "negative tolerance");
  bad = {};
  bad.pass_min_gap_s = 0.0;
  expect_invalid(ComputeAlignedAte(exact.aligned, s.target_truth, s.reference_estimate,
                                   s.reference_truth, bad), "zero pass gap");
  bad = {};
  bad.ambiguity_tolerance_m = -1.0;
  expect_invalid(ComputeAlignedAte(exact.aligned, s.target_truth, s.reference_estimate,
                                   s.reference_truth, bad), "negative ambiguity tolerance");
}

}  // namespace
}  // namespace vlma
