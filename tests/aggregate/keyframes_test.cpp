// Keyframe selection: rate limiting, the 2 m / 45 deg motion rule on camera and lidar
// poses, and option validation. Sessions are built in memory (nothing is loaded).
#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <limits>
#include <numbers>
#include <string>

#include "align/keyframes.h"
#include "core/se3.h"

namespace vlma {
namespace {

constexpr TimeNs kT0 = 1'700'000'000'000'000'000;  // a Unix-epoch-sized origin
constexpr TimeNs kMs = 1'000'000;

/// Trajectory sampled every 10 ms for `seconds`, pose = motion(t in s).
Trajectory MakeTrajectory(double seconds, const std::function<Pose(double)>& motion) {
  Trajectory traj;
  for (TimeNs dt = 0; ToSeconds(dt) <= seconds + 1e-9; dt += 10 * kMs) {
    traj.stamps.push_back(kT0 + dt);
    traj.poses.push_back(motion(ToSeconds(dt)));
  }
  return traj;
}

/// Stamped files every `period_ms` starting at `offset_ms`, until `end_s`.
std::vector<StampedFile> MakeStream(double period_ms, double offset_ms, double end_s,
                                    double jitter_ms = 0.0) {
  std::vector<StampedFile> files;
  for (int k = 0;; ++k) {
    const double jitter = jitter_ms * std::sin(1.7 * k);  // deterministic, bounded jitter
    const double t_ms = offset_ms + k * period_ms + jitter;
    if (t_ms > end_s * 1e3) break;
    files.push_back({kT0 + static_cast<TimeNs>(std::llround(t_ms * 1e6)), std::to_string(k) + ".png"});
  }
  return files;
}

Pose Straight(double t) { return MakePose(Eigen::Vector3d(t, 0, 0), 0, 0, 0); }  // 1 m/s along x
Pose Spin(double t) {  // 30 deg/s in place
  return MakePose(Eigen::Vector3d(5, 3, 1.7), 0, 0, t * 30.0 * std::numbers::pi / 180.0);
}

Session MakeSession(double seconds, const std::function<Pose(double)>& motion) {
  Session s;
  s.trajectory = MakeTrajectory(seconds, motion);
  s.images = MakeStream(100.0, 37.0, seconds);  // 10 Hz camera, 37 ms offset
  s.scans = MakeStream(100.0, 0.0, seconds);    // 10 Hz lidar
  return s;
}

TEST(SelectImagesByRate, TenHertzToFiveKeepsEverySecondImage) {
  const Session s = MakeSession(20.0, Straight);
  const auto kept = SelectImagesByRate(s, 5.0);
  ASSERT_FALSE(kept.empty());
  EXPECT_EQ(kept.front(), 0u);
  for (size_t k = 1; k < kept.size(); ++k) EXPECT_EQ(kept[k] - kept[k - 1], 2u) << k;
  EXPECT_NEAR(static_cast<double>(kept.size()), 100.0, 1.0);
}

TEST(SelectImagesByRate, JitteredStreamStillKeepsEverySecondImage) {
  Session s = MakeSession(20.0, Straight);
  s.images = MakeStream(100.0, 37.0, 19.9, /*jitter_ms=*/8.0);
  const auto kept = SelectImagesByRate(s, 5.0);
  for (size_t k = 1; k < kept.size(); ++k) EXPECT_EQ(kept[k] - kept[k - 1], 2u) << k;
}

TEST(SelectImagesByRate, NeverExceedsTheRate) {
  Session s = MakeSession(30.0, Straight);
  for (const double stream_hz : {5.4, 7.0, 13.0, 30.0}) {
    s.images = MakeStream(1000.0 / stream_hz, 5.0, 29.9, 1.0);
    for (const double rate : {1.0, 3.0, 5.0}) {
      const auto kept = SelectImagesByRate(s, rate);
      ASSERT_GE(kept.size(), 2u);
      const double span = ToSeconds(s.images[kept.back()].stamp - s.images[kept.front()].stamp);
      EXPECT_LE(static_cast<double>(kept.size()), span * rate + 1.2) << stream_hz << " " << rate;
      EXPECT_GE(static_cast<double>(kept.size()), span * rate * 0.45) << stream_hz << " " << rate;
      for (size_t k = 1; k < kept.size(); ++k) {
        EXPECT_GE(ToSeconds(s.images[kept[k]].stamp - s.images[kept[k - 1]].stamp), 0.8 / rate);
      }
    }
  }
}

TEST(SelectImagesByRate, OnlyImagesInsideTheTrajectorySpan) {
  Session s = MakeSession(10.0, Straight);
  s.images.insert(s.images.begin(), StampedFile{kT0 - 50 * kMs, "before"});
  s.images.push_back({s.trajectory.end_time() + kMs, "after"});
  const auto all = SelectImagesByRate(s, std::numeric_limits<double>::infinity());
  ASSERT_EQ(all.size(), s.images.size() - 2);
  EXPECT_EQ(all.front(), 1u);
  EXPECT_EQ(all.back(), s.images.size() - 2);
  EXPECT_TRUE(SelectImagesByRate(s, 0.0).empty());
  EXPECT_TRUE(SelectImagesByRate(s, std::nan("")).empty());
  EXPECT_TRUE(SelectImagesByRate(Session{}, 5.0).empty());
}

TEST(SelectKeyframes, StraightAtOneMetrePerSecondGivesAKeyframeEveryTwoMetres) {
  const Session s = MakeSession(30.0, Straight);
  const auto keys = SelectKeyframes(s, KeyframeOptions{});
  ASSERT_GE(keys.size(), 10u);
  EXPECT_EQ(keys.front(), 0u);
  for (size_t k = 1; k < keys.size(); ++k) {
    const double moved = ToSeconds(s.images[keys[k]].stamp - s.images[keys[k - 1]].stamp);  // 1 m/s
    EXPECT_GT(moved, 2.0 - 1e-6) << k;
    EXPECT_LE(moved, 2.2 + 1e-6) << k;  // candidates are 0.2 m apart at 5 Hz
  }
}

TEST(SelectKeyframes, PureRotationGivesAKeyframeEvery45Degrees) {
  const Session s = MakeSession(30.0, Spin);  // 900 deg
  const auto keys = SelectKeyframes(s, KeyframeOptions{});
  ASSERT_GE(keys.size(), 15u);
  for (size_t k = 1; k < keys.size(); ++k) {
    const double turned = 30.0 * ToSeconds(s.images[keys[k]].stamp - s.images[keys[k - 1]].stamp);
    EXPECT_GT(turned, 45.0 - 1e-6) << k;
    EXPECT_LE(turned, 51.0 + 1e-6) << k;  // candidates are 6 deg apart at 5 Hz
  }
}

TEST(SelectKeyframes, UsesTheCameraPoseNotTheLidarPose) {
  // The camera sits 3 m in front of the lidar: spinning the lidar in place moves the camera
  // by 2 * 3 * sin(theta / 2), which passes 2 m at theta = 38.9 deg, before 45 deg.
  Session s = MakeSession(30.0, Spin);
  Calibration calibration;
  calibration.T_lidar_camera = MakePose(Eigen::Vector3d(3, 0, 0), -std::numbers::pi / 2, 0, -std::numbers::pi / 2);
  s.calibration = calibration;
  const auto keys = SelectKeyframes(s, KeyframeOptions{});
  ASSERT_GE(keys.size(), 15u);
  for (size_t k = 1; k < keys.size(); ++k) {
    const double turned = 30.0 * ToSeconds(s.images[keys[k]].stamp - s.images[keys[k - 1]].stamp);
    EXPECT_GT(turned, 38.9) << k;
    EXPECT_LE(turned, 45.0 + 1e-6) << k;
  }
}

TEST(SelectKeyframes, StandingStillGivesOneKeyframe) {
  const Session s = MakeSession(10.0, [](double) { return Pose::Identity(); });
  EXPECT_EQ(SelectKeyframes(s, KeyframeOptions{}).size(), 1u);
  EXPECT_EQ(SelectScanKeyframes(s, KeyframeOptions{}).size(), 1u);
}

TEST(SelectScanKeyframes, LidarOnlySessionUsesScanStampsWithoutRateLimit) {
  Session s = MakeSession(30.0, Straight);
  s.images.clear();
  s.scans.insert(s.scans.begin(), StampedFile{kT0 - 20 * kMs, "before"});  // outside the span
  const auto keys = SelectScanKeyframes(s, KeyframeOptions{});
  ASSERT_GE(keys.size(), 10u);
  EXPECT_EQ(keys.front(), 1u);
  for (size_t k = 1; k < keys.size(); ++k) {
    const double moved = ToSeconds(s.scans[keys[k]].stamp - s.scans[keys[k - 1]].stamp);
    EXPECT_GT(moved, 2.0 - 1e-6) << k;
    EXPECT_LE(moved, 2.1 + 1e-6) << k;  // scans are 0.1 m apart, no 5 Hz thinning
  }
  EXPECT_TRUE(SelectKeyframes(s, KeyframeOptions{}).empty());  // no images
}

TEST(SelectByMotion, EitherThresholdTriggers) {
  std::vector<Pose> poses = {Pose::Identity(), MakePose(Eigen::Vector3d(1.5, 0, 0), 0, 0, 0),
                             MakePose(Eigen::Vector3d(2.5, 0, 0), 0, 0, 0),   // > 2 m
                             MakePose(Eigen::Vector3d(2.5, 0, 0), 0.9, 0, 0),  // > 45 deg roll
                             MakePose(Eigen::Vector3d(2.6, 0, 0), 0.9, 0, 0)};
  EXPECT_EQ(SelectByMotion(poses, 2.0, 45.0), (std::vector<size_t>{0, 2, 3}));
  EXPECT_TRUE(SelectByMotion({}, 2.0, 45.0).empty());
  // Thresholds of zero: every pose that moved at all.
  EXPECT_EQ(SelectByMotion(poses, 0.0, 0.0), (std::vector<size_t>{0, 1, 2, 3, 4}));
}

TEST(KeyframeOptions, BadOptionsNameTheField) {
  EXPECT_TRUE(KeyframeOptions{}.Validate().ok());
  KeyframeOptions unlimited;
  unlimited.max_image_rate_hz = std::numeric_limits<double>::infinity();
  EXPECT_TRUE(unlimited.Validate().ok());

  const auto expect_bad = [](const KeyframeOptions& o, const std::string& field) {
    const Status st = o.Validate();
    EXPECT_EQ(st.code(), StatusCode::kInvalidArgument) << field;
    EXPECT_NE(st.message().find(field), std::string::npos) << st.message();
    const Session s = MakeSession(5.0, Straight);
    EXPECT_TRUE(SelectKeyframes(s, o).empty());
    EXPECT_TRUE(SelectScanKeyframes(s, o).empty());
  };
  KeyframeOptions o;
  o.max_image_rate_hz = 0.0;
  expect_bad(o, "max_image_rate_hz");
  o = {};
  o.max_image_rate_hz = std::nan("");
  expect_bad(o, "max_image_rate_hz");
  o = {};
  o.min_distance = -1.0;
  expect_bad(o, "min_distance");
  o = {};
  o.min_distance = std::numeric_limits<double>::infinity();
  expect_bad(o, "min_distance");
  o = {};
  o.min_angle_deg = 181.0;
  expect_bad(o, "min_angle_deg");
}

}  // namespace
}  // namespace vlma
