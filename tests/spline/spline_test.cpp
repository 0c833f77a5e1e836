// SE(3) cumulative cubic B-spline: curve properties, robust fit to a drifting relative
// trajectory, clamping outside the measured span, rigid mode, stored-parameter round trip.

#include "align/spline.h"

#include <cmath>
#include <cstdio>
#include <limits>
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
using testing::RotErrDeg;
using testing::SampleOptions;
using testing::Samples;
using testing::TransErrAt;

SplineFitResult Fit(const std::vector<RelativePoseMeasurement>& m, const SplineFitOptions& o = {}) {
  Result<SplineFitResult> r = FitSE3Spline(m, o);
  EXPECT_TRUE(r.ok()) << r.status().ToString();
  return r.ok() ? std::move(r).value() : SplineFitResult{};
}

bool SamePose(const Pose& a, const Pose& b) { return a.matrix() == b.matrix(); }

struct Errors {
  double rot_rms_deg = 0, trans_rms_m = 0, rot_max_deg = 0, trans_max_m = 0;
};

// Fitted curve vs truth at the given times (translation error at the model's anchor).
Errors CompareWithTruth(const SE3Spline& s, const DriftModel& model, const std::vector<double>& ts) {
  Errors e;
  for (double t : ts) {
    const Pose fit = s.Evaluate(FromSeconds(t));
    const Pose truth = model.At(t);
    const double r = RotErrDeg(fit, truth), d = TransErrAt(fit, truth, model.Anchor(t));
    e.rot_rms_deg += r * r;
    e.trans_rms_m += d * d;
    e.rot_max_deg = std::max(e.rot_max_deg, r);
    e.trans_max_m = std::max(e.trans_max_m, d);
  }
  e.rot_rms_deg = std::sqrt(e.rot_rms_deg / ts.size());
  e.trans_rms_m = std::sqrt(e.trans_rms_m / ts.size());
  return e;
}

std::vector<double> Times(const Samples& s, bool only_inliers = false) {
  std::vector<double> ts;
  for (size_t i = 0; i < s.m.size(); ++i) {
    if (!only_inliers || !s.is_outlier[i]) ts.push_back(ToSeconds(s.m[i].target_time));
  }
  return ts;
}

TEST(SplineFitOptions, Validate) {
  EXPECT_TRUE(SplineFitOptions{}.Validate().ok());
  SplineFitOptions o;
  o.rotation_sigma_deg = 0;
  EXPECT_EQ(o.Validate().code(), StatusCode::kInvalidArgument);
  o = {};
  o.knot_spacing_s = -1;
  EXPECT_EQ(o.Validate().code(), StatusCode::kInvalidArgument);
  o = {};
  o.loss_scale = 0;
  EXPECT_EQ(o.Validate().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(FitSE3Spline({}).status().code(), StatusCode::kInvalidArgument);
}

TEST(SE3Spline, DefaultIsIdentityEverywhere) {
  const SE3Spline s;
  for (TimeNs t : {std::numeric_limits<TimeNs>::min(), TimeNs{0}, std::numeric_limits<TimeNs>::max()}) {
    EXPECT_TRUE(s.Evaluate(t).isApprox(Pose::Identity()));
  }
}

TEST(SE3Spline, FromParametersValidates) {
  SE3SplineParameters p;
  p.control_poses.assign(4, Pose::Identity());
  p.knot_times = {-10, 0, 10, 20};
  p.valid_begin = 0;
  p.valid_end = 10;
  EXPECT_TRUE(SE3Spline::FromParameters(p).ok());
  SE3SplineParameters bad = p;
  bad.knot_times = {-10, 0, 11, 20};
  EXPECT_EQ(SE3Spline::FromParameters(bad).status().code(), StatusCode::kInvalidArgument);
  bad = p;
  bad.valid_end = 15;  // beyond knot_times[M-2]
  EXPECT_EQ(SE3Spline::FromParameters(bad).status().code(), StatusCode::kInvalidArgument);
  bad = p;
  bad.control_poses.resize(3);
  bad.knot_times.resize(3);
  EXPECT_EQ(SE3Spline::FromParameters(bad).status().code(), StatusCode::kInvalidArgument);
  bad = p;
  bad.control_poses[2].matrix()(0, 1) = 3.0;
  EXPECT_EQ(SE3Spline::FromParameters(bad).status().code(), StatusCode::kInvalidArgument);
}

TEST(SE3Spline, CurveProperties) {
  // Equal control poses -> that pose everywhere; at u = 0 the value is the (C2) cubic
  // B-spline average of the first three control poses in the Lie algebra sense.
  SE3SplineParameters p;
  const Pose C = MakePose(Eigen::Vector3d(3, -2, 1), 0.1, -0.2, 1.3);
  p.control_poses.assign(6, C);
  for (int k = 0; k < 6; ++k) p.knot_times.push_back(FromSeconds(k - 1.0));
  p.valid_begin = 0;
  p.valid_end = FromSeconds(3.0);
  const SE3Spline s = *SE3Spline::FromParameters(p);
  for (double t : {0.0, 0.37, 1.0, 2.5, 3.0}) {
    EXPECT_TRUE(s.Evaluate(FromSeconds(t)).isApprox(C, 1e-12)) << t;
  }
  // Control poses on a one-parameter subgroup (constant twist): the curve stays on it and
  // passes through C_k at knot time tau_k (uniform cubic B-splines reproduce linear data).
  const Vector6d xi = (Vector6d() << 0.5, -0.2, 0.1, 0.02, -0.01, 0.05).finished();
  for (int k = 0; k < 6; ++k) p.control_poses[k] = ExpSE3(xi * (k - 1.0));
  const SE3Spline line = *SE3Spline::FromParameters(p);
  for (double t : {0.0, 0.5, 1.0, 2.25, 3.0}) {
    EXPECT_TRUE(line.Evaluate(FromSeconds(t)).isApprox(ExpSE3(xi * t), 1e-9)) << t;
  }
  // Continuity across knots.
  const Pose before = line.Evaluate(FromSeconds(1.0) - 1), after = line.Evaluate(FromSeconds(1.0));
  EXPECT_LT(RotErrDeg(before, after), 1e-6);
  EXPECT_LT((before.translation() - after.translation()).norm(), 1e-6);
}

TEST(SplineFit, FitsDriftingTrajectoryBelowNoise) {
  const DriftModel model;  // yaw 0 -> 3 deg, 0.5 m over 60 s, 12-15 m map offset
  // Noise level (RMS norm of the per-measurement noise): 0.2 deg * sqrt(3), 0.05 m * sqrt(3).
  const double noise_rot = 0.2 * std::sqrt(3.0), noise_trans = 0.05 * std::sqrt(3.0);
  Errors worst_samples, worst_between;
  for (unsigned seed = 0; seed < 5; ++seed) {
    SampleOptions so;  // 60 samples, 0.2 deg and 0.05 m per axis
    const Samples s = MakeSamples(model, so, 42 + seed);
    const SplineFitResult fit = Fit(s.m);
    const SplineFitSummary& sum = fit.summary;
    EXPECT_TRUE(sum.converged) << sum.message;
    EXPECT_GE(sum.num_control_poses, 4);
    EXPECT_GT(sum.num_residuals, 6 * 60);
    EXPECT_LE(sum.final_cost, sum.initial_cost);
    EXPECT_GT(sum.time_ms, 0.0);
    EXPECT_EQ(fit.rotation_residual_deg.size(), s.m.size());

    const Errors at = CompareWithTruth(fit.spline, model, Times(s));
    std::vector<double> between;
    for (double t = 0.25; t < 60.0; t += 0.5) between.push_back(t);
    const Errors mid = CompareWithTruth(fit.spline, model, between);
    if (seed == 0) {
      std::printf("[spline] drift fit: %d measurements, %d control poses, %.2f s spacing, "
                  "%d iterations, cost %.1f -> %.1f, %.1f ms\n",
                  sum.num_measurements, sum.num_control_poses, sum.knot_spacing_s,
                  sum.iterations, sum.initial_cost, sum.final_cost, sum.time_ms);
    }
    std::printf("[spline] seed %u: error at samples rms %.3f deg / %.3f m (max %.3f / %.3f), "
                "between samples rms %.3f deg / %.3f m; noise level %.3f deg / %.3f m\n",
                seed, at.rot_rms_deg, at.trans_rms_m, at.rot_max_deg, at.trans_max_m,
                mid.rot_rms_deg, mid.trans_rms_m, noise_rot, noise_trans);
    EXPECT_LT(at.rot_rms_deg, noise_rot);
    EXPECT_LT(at.trans_rms_m, noise_trans);
    EXPECT_LT(mid.rot_rms_deg, noise_rot);
    EXPECT_LT(mid.trans_rms_m, noise_trans);
  }
}

TEST(SplineFit, ClampedOutsideTheMeasuredSpan) {
  const Samples s = MakeSamples(DriftModel{}, SampleOptions{}, 3);
  const SplineFitResult fit = Fit(s.m);
  const SE3Spline& sp = fit.spline;
  TimeNs first = s.m.front().target_time, last = s.m.back().target_time;
  for (const auto& m : s.m) {
    first = std::min(first, m.target_time);
    last = std::max(last, m.target_time);
  }
  EXPECT_EQ(sp.valid_begin(), first);
  EXPECT_EQ(sp.valid_end(), last);
  const Pose at_first = sp.Evaluate(first), at_last = sp.Evaluate(last);
  EXPECT_TRUE(IsValidPose(at_first));
  EXPECT_TRUE(IsValidPose(at_last));
  for (TimeNs t : {first - 1, first - FromSeconds(10.0), std::numeric_limits<TimeNs>::min()}) {
    EXPECT_TRUE(SamePose(sp.Evaluate(t), at_first));
  }
  for (TimeNs t : {last + 1, last + FromSeconds(100.0), std::numeric_limits<TimeNs>::max()}) {
    EXPECT_TRUE(SamePose(sp.Evaluate(t), at_last));
  }
  // Dense sweep across the whole span and past the last knot: always a valid pose.
  for (TimeNs t = first - FromSeconds(5.0); t <= last + FromSeconds(5.0); t += FromSeconds(0.01)) {
    ASSERT_TRUE(IsValidPose(sp.Evaluate(t))) << t;
  }
}

TEST(SplineFit, SingleMeasurementIsConstant) {
  RelativePoseMeasurement m;
  m.target_time = FromSeconds(17.0);
  m.T_ref_target = MakePose(Eigen::Vector3d(10, 12, -1), 0.02, 0.01, 0.7);
  m.anchor_target = Eigen::Vector3d(30, 5, 1);
  const SplineFitResult fit = Fit({m});
  EXPECT_TRUE(fit.spline.is_constant());
  EXPECT_TRUE(fit.summary.degenerate_to_constant);
  for (double t : {-100.0, 17.0, 500.0}) {
    EXPECT_TRUE(fit.spline.Evaluate(FromSeconds(t)).isApprox(m.T_ref_target, 1e-9)) << t;
  }
  // Several measurements at one time: also constant.
  const SplineFitResult twice = Fit({m, m});
  EXPECT_TRUE(twice.spline.is_constant());
}

TEST(SplineFit, TwoMeasurementsGiveAValidSpline) {
  RelativePoseMeasurement a, b;
  a.target_time = FromSeconds(0.0);
  b.target_time = FromSeconds(5.0);
  a.T_ref_target = MakePose(Eigen::Vector3d(1, 0, 0), 0, 0, 0.0);
  b.T_ref_target = MakePose(Eigen::Vector3d(1.2, 0, 0), 0, 0, 0.02);
  const SplineFitResult fit = Fit({a, b});
  EXPECT_FALSE(fit.spline.is_constant());
  EXPECT_LT(RotErrDeg(fit.spline.Evaluate(a.target_time), a.T_ref_target), 0.05);
  EXPECT_LT(RotErrDeg(fit.spline.Evaluate(b.target_time), b.T_ref_target), 0.05);
  EXPECT_NEAR(fit.spline.Evaluate(FromSeconds(2.5)).translation().x(), 1.1, 0.01);
}

TEST(SplineFit, RigidModeEqualsKnownTransform) {
  DriftModel still;
  still.yaw_drift_deg = 0.0;
  still.translation_drift.setZero();
  SampleOptions clean;
  clean.rot_sigma_deg = 0.0;
  clean.trans_sigma_m = 0.0;
  SplineFitOptions rigid;
  rigid.mode = SplineMode::kRigid;
  const SplineFitResult exact = Fit(MakeSamples(still, clean, 1).m, rigid);
  EXPECT_TRUE(exact.spline.is_constant());
  EXPECT_FALSE(exact.summary.degenerate_to_constant);
  EXPECT_LT(RotErrDeg(exact.spline.Evaluate(0), still.base), 1e-7);
  EXPECT_LT((exact.spline.Evaluate(0).translation() - still.base.translation()).norm(), 1e-7);

  const Samples noisy = MakeSamples(still, SampleOptions{}, 2);
  const SplineFitResult fit = Fit(noisy.m, rigid);
  const double rot = RotErrDeg(fit.spline.Evaluate(0), still.base);
  const double trans = TransErrAt(fit.spline.Evaluate(0), still.base, still.Anchor(30.0));
  std::printf("[spline] rigid from 60 noisy samples: %.4f deg, %.4f m (noise 0.2 deg, 0.05 m per "
              "axis)\n", rot, trans);
  EXPECT_LT(rot, 0.1);
  EXPECT_LT(trans, 0.05);
}

TEST(SplineFit, RobustLossHandlesTwentyPercentOutliers) {
  const DriftModel model;
  SplineFitOptions none;
  none.loss = SplineLoss::kNone;
  SplineFitOptions huber;
  huber.loss = SplineLoss::kHuber;
  huber.loss_scale = 2.0;
  for (unsigned seed = 0; seed < 5; ++seed) {
    SampleOptions so;
    so.outlier_fraction = 0.2;
    const Samples s = MakeSamples(model, so, 7 + seed);
    const Errors robust = CompareWithTruth(Fit(s.m).spline, model, Times(s, true));
    const Errors hub = CompareWithTruth(Fit(s.m, huber).spline, model, Times(s, true));
    const Errors plain = CompareWithTruth(Fit(s.m, none).spline, model, Times(s, true));
    std::printf("[spline] seed %u, 20%% gross outliers, error at inlier samples (rms deg / m): "
                "Cauchy %.3f / %.3f, Huber %.3f / %.3f, no loss %.3f / %.3f\n",
                seed, robust.rot_rms_deg, robust.trans_rms_m, hub.rot_rms_deg, hub.trans_rms_m,
                plain.rot_rms_deg, plain.trans_rms_m);
    // Default (Cauchy): stays below the noise level of a single measurement.
    EXPECT_LT(robust.rot_rms_deg, 0.2 * std::sqrt(3.0));
    EXPECT_LT(robust.trans_rms_m, 0.05 * std::sqrt(3.0));
    EXPECT_GT(plain.rot_rms_deg + plain.trans_rms_m,
              5.0 * (robust.rot_rms_deg + robust.trans_rms_m));
  }
}

TEST(SplineFit, RoundTripThroughStoredParameters) {
  const Samples s = MakeSamples(DriftModel{}, SampleOptions{}, 11);
  const SplineFitResult fit = Fit(s.m);
  const SE3SplineParameters stored = fit.spline.parameters();
  EXPECT_EQ(stored.knot_times.size(), stored.control_poses.size());
  EXPECT_EQ(stored.knot_times.size(), static_cast<size_t>(fit.summary.num_control_poses));
  const Result<SE3Spline> back = SE3Spline::FromParameters(stored);
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  for (TimeNs t = FromSeconds(-3.0); t < FromSeconds(63.0); t += FromSeconds(0.1)) {
    ASSERT_TRUE(SamePose(back->Evaluate(t), fit.spline.Evaluate(t))) << t;
  }
  // Constant splines round-trip too.
  const SE3Spline c = SE3Spline::Constant(MakePose(Eigen::Vector3d(1, 2, 3), 0.1, 0.2, 0.3), 5, 9);
  const Result<SE3Spline> c2 = SE3Spline::FromParameters(c.parameters());
  ASSERT_TRUE(c2.ok());
  EXPECT_TRUE(SamePose(c2->Evaluate(7), c.Evaluate(7)));
}

TEST(SplineFit, ReproducesASplineItsOwnShape) {
  // Noise-free samples of a spline with the knots the fit will choose: recovered exactly.
  SE3SplineParameters p;
  const TimeNs dt = FromSeconds(4.0);
  std::mt19937 rng(5);
  std::normal_distribution<double> g(0.0, 1.0);
  Pose C = MakePose(Eigen::Vector3d(8, -3, 0.5), 0.0, 0.0, 0.4);
  for (int k = 0; k < 8; ++k) {
    p.knot_times.push_back((k - 1) * dt);
    p.control_poses.push_back(C);
    Vector6d xi;
    xi << 0.1 * g(rng), 0.1 * g(rng), 0.02 * g(rng), 0.002 * g(rng), 0.002 * g(rng), 0.01 * g(rng);
    C = C * ExpSE3(xi);
  }
  p.valid_begin = 0;
  p.valid_end = 5 * dt;
  const SE3Spline truth = *SE3Spline::FromParameters(p);
  std::vector<RelativePoseMeasurement> m;
  for (int i = 0; i <= 100; ++i) {
    RelativePoseMeasurement r;
    r.target_time = p.valid_end * i / 100;
    r.T_ref_target = truth.Evaluate(r.target_time);
    r.anchor_target = Eigen::Vector3d(20.0 * std::cos(0.05 * i), 20.0 * std::sin(0.05 * i), 0.0);
    m.push_back(r);
  }
  SplineFitOptions o;
  o.knot_spacing_s = 4.0;
  o.smoothness = SplineSmoothness::kNone;
  o.loss = SplineLoss::kNone;
  const SplineFitResult fit = Fit(m, o);
  ASSERT_EQ(fit.spline.parameters().knot_times, p.knot_times);
  double worst = 0;
  for (const auto& r : m) {
    const Pose e = fit.spline.Evaluate(r.target_time);
    worst = std::max(worst, RotErrDeg(e, r.T_ref_target) + TransErrAt(e, r.T_ref_target, r.anchor_target));
  }
  EXPECT_LT(worst, 1e-5);
}

}  // namespace
}  // namespace vlma
