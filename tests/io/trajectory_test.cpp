#include "io/trajectory.h"

#include <cmath>
#include <random>

#include <gtest/gtest.h>

#include "core/se3.h"
#include "test_util.h"

namespace vlma {
namespace {

using test::DataDir;
using test::TempDir;
using test::WriteFile;

Trajectory RandomTrajectory(size_t n, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::uniform_int_distribution<TimeNs> dt(1, 200000000);
  Trajectory t;
  TimeNs stamp = 1600000000123456789;
  for (size_t i = 0; i < n; ++i) {
    stamp += dt(rng);
    t.stamps.push_back(stamp);
    t.poses.push_back(MakePose(Eigen::Vector3d(100 * u(rng), 100 * u(rng), 10 * u(rng)),
                               Eigen::Quaterniond(u(rng), u(rng), u(rng), u(rng))));
  }
  return t;
}

void ExpectSamePoses(const Trajectory& a, const Trajectory& b, double tol = 1e-12) {
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) {
    EXPECT_TRUE(a.poses[i].isApprox(b.poses[i], tol)) << "pose " << i;
  }
}

Status TumError(const std::string& text) { return ParseTum(text, "trajectory.tum").status(); }

// ---------------------------------------------------------------- TUM

TEST(Tum, TimestampParsedExactlyToNanoseconds) {
  auto t = ParseTum("1600000000.123456789 0 0 0 0 0 0 1\n", "x.tum");
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_EQ(t->stamps[0], 1600000000123456789);
}

TEST(Tum, TimestampFormats) {
  const std::pair<const char*, TimeNs> cases[] = {
      {"0.5", 500000000},           {"12", 12000000000},       {"1e-9", 1},
      {"1.037359e-01", 103735900},  {"4.705816e+02", 470581600000},
      {"-1.5", -1500000000},        {"+2.25", 2250000000},     {"0.0000000005", 1},
      {"0.0000000004", 0},          {"1600000000.1234567894", 1600000000123456789},
      {"1600000000.1234567895", 1600000000123456790}, {"9223372036.854775807", 9223372036854775807},
  };
  for (const auto& [text, expected] : cases) {
    auto t = ParseTum(std::string(text) + " 0 0 0 0 0 0 1\n", "x.tum");
    ASSERT_TRUE(t.ok()) << text << ": " << t.status().ToString();
    EXPECT_EQ(t->stamps[0], expected) << text;
  }
}

TEST(Tum, TimestampErrors) {
  for (const char* bad : {"abc", "1.2.3", "1e", "1e+", "--1", "9223372036.854775808", "1e999", ".", "1x"}) {
    const Status s = TumError(std::string(bad) + " 0 0 0 0 0 0 1\n");
    EXPECT_FALSE(s.ok()) << bad;
    EXPECT_NE(s.message().find("trajectory.tum:1: field 'timestamp'"), std::string::npos) << s.message();
  }
}

TEST(Tum, RoundTripKeepsStampsExactly) {
  TempDir dir;
  const Trajectory t = RandomTrajectory(50, 1);
  ASSERT_TRUE(WriteTum(dir / "t.tum", t).ok());
  auto back = ReadTum(dir / "t.tum");
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->stamps, t.stamps);
  ExpectSamePoses(*back, t);
}

TEST(Tum, WritesNineDecimals) {
  TempDir dir;
  Trajectory t;
  t.stamps = {1600000000123456789, 1600000001000000001};
  t.poses = {Pose::Identity(), Pose::Identity()};
  ASSERT_TRUE(WriteTum(dir / "t.tum", t).ok());
  const std::string text = test::ReadFile(dir / "t.tum");
  EXPECT_NE(text.find("\n1600000000.123456789 0 0 0 0 0 0 1\n"), std::string::npos) << text;
  EXPECT_NE(text.find("\n1600000001.000000001 "), std::string::npos) << text;
}

TEST(Tum, ReadsSampleWithCommentsAndBlankLines) {
  auto t = ReadTum(DataDir() / "trajectory.tum");
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  ASSERT_EQ(t->size(), 5u);
  EXPECT_EQ(t->stamps[4], 1600000000400000000);
  EXPECT_NEAR(t->poses[4].translation().y(), 0.15, 1e-12);
  EXPECT_NEAR(Yaw(t->poses[4].linear()), 0.2, 1e-6);
  EXPECT_TRUE(t->Validate().ok());
}

TEST(Tum, ErrorNamesFileLineAndField) {
  const Status s = TumError("# header\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 0 abc\n");
  EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(s.message(), "trajectory.tum:3: field 'qw': not a number 'abc'");
}

TEST(Tum, RejectsNonFiniteValues) {
  for (const char* v : {"nan", "inf", "-inf", "NaN"}) {
    const Status s = TumError(std::string("1 0 ") + v + " 0 0 0 0 1\n");
    EXPECT_FALSE(s.ok());
    EXPECT_NE(s.message().find("trajectory.tum:1: field 'ty': not a finite number"), std::string::npos)
        << s.message();
  }
}

TEST(Tum, RejectsWrongColumnCount) {
  const Status s = TumError("1 0 0 0 0 0 1\n");
  EXPECT_NE(s.message().find("trajectory.tum:1: expected 8 columns"), std::string::npos) << s.message();
  EXPECT_NE(s.message().find("got 7"), std::string::npos);
  EXPECT_FALSE(TumError("1 0 0 0 0 0 0 1 9\n").ok());
}

TEST(Tum, RejectsNonUnitQuaternionAcceptsNearlyUnit) {
  const Status s = TumError("1 0 0 0 0 0 0 1\n2 0 0 0 0.5 0 0 1\n");
  EXPECT_NE(s.message().find("trajectory.tum:2: field 'quaternion': not unit length"), std::string::npos)
      << s.message();
  auto ok = ParseTum("1 0 0 0 0 0 0 1.0009\n", "x");
  ASSERT_TRUE(ok.ok()) << ok.status().ToString();
  EXPECT_TRUE(IsValidPose(ok->poses[0]));  // renormalised
  EXPECT_FALSE(TumError("1 0 0 0 0 0 0 0\n").ok());
}

TEST(Tum, RejectsNonMonotonicAndDuplicateStampsNamingBothLines) {
  const Status back = TumError("2 0 0 0 0 0 0 1\n\n1.5 0 0 0 0 0 0 1\n");
  EXPECT_NE(back.message().find("trajectory.tum:3: field 'timestamp'"), std::string::npos) << back.message();
  EXPECT_NE(back.message().find("at line 1"), std::string::npos) << back.message();
  const Status dup = TumError("1 0 0 0 0 0 0 1\n1.000000000 0 0 0 0 0 0 1\n");
  EXPECT_NE(dup.message().find("trajectory.tum:2: field 'timestamp': duplicate timestamp 1.000000000"),
            std::string::npos)
      << dup.message();
  EXPECT_NE(dup.message().find("also at line 1"), std::string::npos);
}

TEST(Tum, EmptyFileIsAnError) {
  EXPECT_NE(TumError("").message().find("no poses"), std::string::npos);
  EXPECT_NE(TumError("# only a comment\n\n").message().find("no poses"), std::string::npos);
}

TEST(Tum, LenientParseListsEveryProblem) {
  std::vector<TrajectoryIssue> issues;
  const Trajectory t = ParseTumLenient(
      "1 0 0 0 0 0 0 1\n"
      "2 nan 0 0 0 0 0 1\n"   // 2: NaN
      "3 0 0 0 0 0 0 2\n"     // 3: non-unit
      "4 0 0 0 0 0 0 1\n"
      "3.5 0 0 0 0 0 0 1\n"   // 5: goes back
      "4 0 0 0 0 0 0 1\n"     // 6: duplicate of line 4
      "5 0 0\n"               // 7: columns
      "6 0 0 0 0 0 0 1\n",
      &issues);
  EXPECT_EQ(t.size(), 3u);
  ASSERT_EQ(issues.size(), 5u);
  EXPECT_EQ(issues[0].line, 2);
  EXPECT_EQ(issues[0].field, "tx");
  EXPECT_EQ(issues[1].line, 3);
  EXPECT_EQ(issues[1].field, "quaternion");
  EXPECT_EQ(issues[2].line, 5);
  EXPECT_EQ(issues[2].field, "timestamp");
  EXPECT_EQ(issues[3].line, 6);
  EXPECT_NE(issues[3].message.find("duplicate"), std::string::npos);
  EXPECT_EQ(issues[4].line, 7);
  EXPECT_TRUE(t.Validate().ok());
  const Status s = ParseTum("2 nan 0 0 0 0 0 1\n3 0 0 0 0 0 0 2\n", "a.tum").status();
  EXPECT_NE(s.message().find("(and 1 more problems)"), std::string::npos) << s.message();
}

TEST(Tum, MissingFileIsNotFound) {
  EXPECT_EQ(ReadTum("/nonexistent/vlma/t.tum").status().code(), StatusCode::kNotFound);
}

TEST(Tum, SurvivesTruncationAndGarbage) {
  TempDir dir;
  const Trajectory t = RandomTrajectory(20, 2);
  ASSERT_TRUE(WriteTum(dir / "good.tum", t).ok());
  const std::string good = test::ReadFile(dir / "good.tum");
  for (size_t cut : {size_t{0}, size_t{1}, size_t{10}, size_t{40}, good.size() / 3, good.size() / 2, good.size() - 5}) {
    const std::string text = good.substr(0, cut);
    auto r = ParseTum(text, "cut.tum");
    if (!r.ok()) {
      EXPECT_NE(r.status().message().find("cut.tum"), std::string::npos) << r.status().message();
    } else {
      EXPECT_LE(r->size(), t.size());  // cut at a line boundary or inside the last number
      EXPECT_TRUE(r->Validate().ok());
    }
  }
  for (unsigned seed = 0; seed < 20; ++seed) {
    auto r = ParseTum(test::RandomBytes(500, seed), "garbage.tum");
    EXPECT_FALSE(r.ok());
    auto m = ParseTum(test::Mutate(good, 5, seed), "mutated.tum");
    if (m.ok()) {
      EXPECT_TRUE(m->Validate().ok());
    }
  }
}

// ---------------------------------------------------------------- Trajectory queries

Trajectory TwoPoses() {
  Trajectory t;
  t.stamps = {1000000000, 3000000000};
  t.poses = {MakePose(Eigen::Vector3d(0, 0, 0), 0, 0, 0), MakePose(Eigen::Vector3d(2, 4, -6), 0, 0, M_PI / 2)};
  return t;
}

TEST(Trajectory, AtIsExactAtSamples) {
  const Trajectory t = TwoPoses();
  for (size_t i = 0; i < t.size(); ++i) {
    auto p = t.At(t.stamps[i]);
    ASSERT_TRUE(p.ok());
    EXPECT_TRUE(p->isApprox(t.poses[i], 1e-15));
  }
}

TEST(Trajectory, AtInterpolatesHalfway) {
  auto p = TwoPoses().At(2000000000);
  ASSERT_TRUE(p.ok());
  EXPECT_TRUE(p->translation().isApprox(Eigen::Vector3d(1, 2, -3), 1e-12));
  EXPECT_NEAR(Yaw(p->linear()), M_PI / 4, 1e-12);
  EXPECT_NEAR(RotationAngleDeg(*p), 45.0, 1e-9);
  auto q = TwoPoses().At(1500000000);  // a quarter of the way
  ASSERT_TRUE(q.ok());
  EXPECT_NEAR(q->translation().x(), 0.5, 1e-12);
  EXPECT_NEAR(Yaw(q->linear()), M_PI / 8, 1e-12);
}

TEST(Trajectory, AtOutsideSpanIsOutOfRange) {
  const Trajectory t = TwoPoses();
  const auto before = t.At(999999999);
  EXPECT_EQ(before.status().code(), StatusCode::kOutOfRange);
  EXPECT_NE(before.status().message().find("t = 0.999999999 s"), std::string::npos) << before.status().message();
  EXPECT_NE(before.status().message().find("[1.000000000, 3.000000000]"), std::string::npos);
  EXPECT_EQ(t.At(3000000001).status().code(), StatusCode::kOutOfRange);
  EXPECT_EQ(Trajectory().At(0).status().code(), StatusCode::kFailedPrecondition);
}

TEST(Trajectory, NearestIndexAndPathLength) {
  Trajectory t;
  t.stamps = {0, 10, 20, 40};
  t.poses = {MakePose(Eigen::Vector3d(0, 0, 0), 0, 0, 0), MakePose(Eigen::Vector3d(3, 4, 0), 0, 0, 0),
             MakePose(Eigen::Vector3d(3, 4, 12), 0, 0, 0), MakePose(Eigen::Vector3d(3, 4, 12), 0, 0, 0)};
  EXPECT_EQ(t.NearestIndex(-100), 0u);
  EXPECT_EQ(t.NearestIndex(4), 0u);
  EXPECT_EQ(t.NearestIndex(6), 1u);
  EXPECT_EQ(t.NearestIndex(20), 2u);
  EXPECT_EQ(t.NearestIndex(31), 3u);
  EXPECT_EQ(t.NearestIndex(1000), 3u);
  EXPECT_DOUBLE_EQ(t.PathLength(), 17.0);
}

TEST(Trajectory, ValidateFindsProblems) {
  Trajectory t = TwoPoses();
  EXPECT_TRUE(t.Validate().ok());
  t.stamps[1] = t.stamps[0];
  EXPECT_NE(t.Validate().message().find("must increase"), std::string::npos);
  t = TwoPoses();
  t.poses[1].matrix()(0, 0) = std::nan("");
  EXPECT_FALSE(t.Validate().ok());
  t = TwoPoses();
  t.poses.pop_back();
  EXPECT_FALSE(t.Validate().ok());
  EXPECT_FALSE(WriteTum("/tmp/never.tum", t).ok());
}

// ---------------------------------------------------------------- KITTI

TEST(Kitti, ReadsPosesWithTimes) {
  auto t = ReadKitti(DataDir() / "kitti_poses.txt", DataDir() / "kitti_times.txt");
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  ASSERT_EQ(t->size(), 3u);
  EXPECT_EQ(t->stamps[1], 103735900);
  EXPECT_EQ(t->stamps[2], 207338100);
  EXPECT_NEAR(t->poses[2].translation().z(), 1.71, 1e-12);
  EXPECT_TRUE(t->Validate().ok());
}

TEST(Kitti, DefaultTimesAreTenHertz) {
  auto t = ReadKitti(DataDir() / "kitti_poses.txt");
  ASSERT_TRUE(t.ok());
  EXPECT_EQ(t->stamps, (std::vector<TimeNs>{0, 100000000, 200000000}));
}

TEST(Kitti, LidarConversionKnownAnswer) {
  // Tr maps lidar (x forward, y left, z up) into cam0 (x right, y down, z forward).
  Pose Tr = Pose::Identity();
  Tr.linear() << 0, -1, 0, 0, 0, -1, 1, 0, 0;
  Tr.translation() = Eigen::Vector3d(0.1, -0.2, 0.3);
  TempDir dir;
  // Camera moved 2 m forward (cam z) and turned left by 90 deg (about cam -y).
  const Pose P = MakePose(Eigen::Vector3d(0, 0, 2), Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2, -Eigen::Vector3d::UnitY())));
  Trajectory cam;
  cam.stamps = {0, 1};
  cam.poses = {Pose::Identity(), P};
  ASSERT_TRUE(WriteKitti(dir / "p.txt", cam).ok());
  auto lidar = ReadKitti(dir / "p.txt", std::nullopt, Tr);
  ASSERT_TRUE(lidar.ok()) << lidar.status().ToString();
  const Pose expected = Tr.inverse() * P * Tr;
  EXPECT_TRUE(lidar->poses[1].isApprox(expected, 1e-12));
  EXPECT_TRUE(lidar->poses[0].isApprox(Pose::Identity(), 1e-12));
  // In the lidar frame: the turn is a +90 deg yaw about z...
  EXPECT_NEAR(Yaw(lidar->poses[1].linear()), M_PI / 2, 1e-9);
  // ...and the lidar origin c (= Tr * 0, in cam0) moved to P * c, seen in lidar axes.
  const Eigen::Vector3d c = Tr.translation();
  const Eigen::Vector3d moved = Tr.linear().transpose() * (P * c - c);
  EXPECT_TRUE(lidar->poses[1].translation().isApprox(moved, 1e-12));
}

TEST(Kitti, RoundTrip) {
  TempDir dir;
  const Trajectory t = RandomTrajectory(10, 3);
  ASSERT_TRUE(WriteKitti(dir / "k.txt", t).ok());
  auto back = ReadKitti(dir / "k.txt");
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  ExpectSamePoses(*back, t, 1e-12);
}

TEST(Kitti, Errors) {
  TempDir dir;
  const std::string row = "1 0 0 0 0 1 0 0 0 0 1 0\n";
  WriteFile(dir / "short.txt", row + "1 0 0 0 0 1 0 0 0 0 1\n");
  auto s = ReadKitti(dir / "short.txt").status();
  EXPECT_NE(s.message().find("short.txt:2: expected 12 numbers"), std::string::npos) << s.message();
  WriteFile(dir / "nan.txt", "1 0 0 0 0 1 nan 0 0 0 1 0\n");
  s = ReadKitti(dir / "nan.txt").status();
  EXPECT_NE(s.message().find("nan.txt:1: field 'm12': not a finite number"), std::string::npos) << s.message();
  WriteFile(dir / "rot.txt", "2 0 0 0 0 1 0 0 0 0 1 0\n");
  s = ReadKitti(dir / "rot.txt").status();
  EXPECT_NE(s.message().find("rot.txt:1: field 'rotation'"), std::string::npos) << s.message();
  WriteFile(dir / "ok.txt", row + row);
  WriteFile(dir / "times1.txt", "0\n");
  s = ReadKitti(dir / "ok.txt", dir / "times1.txt").status();
  EXPECT_NE(s.message().find("has 1 timestamps but"), std::string::npos) << s.message();
  WriteFile(dir / "times_back.txt", "1\n0.5\n");
  s = ReadKitti(dir / "ok.txt", dir / "times_back.txt").status();
  EXPECT_NE(s.message().find("times_back.txt:2: field 'timestamp'"), std::string::npos) << s.message();
  WriteFile(dir / "empty.txt", "");
  EXPECT_NE(ReadKitti(dir / "empty.txt").status().message().find("no poses"), std::string::npos);
  EXPECT_EQ(ReadKitti(dir / "missing.txt").status().code(), StatusCode::kNotFound);
  for (unsigned seed = 0; seed < 10; ++seed) {
    WriteFile(dir / "garbage.txt", test::RandomBytes(300, seed));
    EXPECT_FALSE(ReadKitti(dir / "garbage.txt").ok());
  }
}

TEST(Kitti, ReadsVeloToCam) {
  auto tr = ReadKittiVeloToCam(DataDir() / "kitti_calib.txt");
  ASSERT_TRUE(tr.ok()) << tr.status().ToString();
  EXPECT_TRUE(IsValidPose(*tr));
  EXPECT_NEAR(tr->translation().z(), -0.27, 1e-12);
  EXPECT_NEAR(tr->linear()(2, 0), 1.0, 1e-4);  // lidar x (forward) -> camera z
  TempDir dir;
  WriteFile(dir / "raw.txt", "calib_time: 09-Jan-2012 14:00:00\nTr_velo_to_cam: 0 -1 0 0.1 0 0 -1 0.2 1 0 0 0.3\n");
  auto raw = ReadKittiVeloToCam(dir / "raw.txt");
  ASSERT_TRUE(raw.ok()) << raw.status().ToString();
  EXPECT_NEAR(raw->translation().y(), 0.2, 1e-15);
  WriteFile(dir / "none.txt", "P0: 1 2 3\n");
  EXPECT_NE(ReadKittiVeloToCam(dir / "none.txt").status().message().find("no 'Tr:'"), std::string::npos);
  WriteFile(dir / "bad.txt", "Tr: 0 -1 0 0.1 0 0 -1 0.2 1 0 zero 0.3\n");
  const Status s = ReadKittiVeloToCam(dir / "bad.txt").status();
  EXPECT_NE(s.message().find("bad.txt:1: field 'Tr22': not a number 'zero'"), std::string::npos) << s.message();
}

// ---------------------------------------------------------------- EuRoC

TEST(Euroc, ReadsSampleWithWxyzQuaternions) {
  auto t = ReadEuroc(DataDir() / "trajectory_euroc.csv");
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  ASSERT_EQ(t->size(), 3u);
  EXPECT_EQ(t->stamps[1], 1500000000005000000);
  EXPECT_NEAR(t->poses[0].translation().x(), 2.5, 1e-15);
  // q = (w 0.999998, x 0, y 0, z 0.002): a yaw of ~0.004 rad. Read as xyzw it would be ~180 deg.
  EXPECT_NEAR(Yaw(t->poses[2].linear()), 0.004, 1e-5);
}

TEST(Euroc, RoundTrip) {
  TempDir dir;
  const Trajectory t = RandomTrajectory(30, 4);
  ASSERT_TRUE(WriteEuroc(dir / "e.csv", t).ok());
  auto back = ReadEuroc(dir / "e.csv");
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->stamps, t.stamps);
  ExpectSamePoses(*back, t);
}

TEST(Euroc, Errors) {
  TempDir dir;
  WriteFile(dir / "e.csv", "#t,x,y,z,w,x,y,z\n100,0,0,0,1,0,0,0\n200,0,0,0,one,0,0,0\n");
  Status s = ReadEuroc(dir / "e.csv").status();
  EXPECT_NE(s.message().find("e.csv:3: field 'qw': not a number 'one'"), std::string::npos) << s.message();
  WriteFile(dir / "cols.csv", "100,0,0,0,1,0,0\n");
  s = ReadEuroc(dir / "cols.csv").status();
  EXPECT_NE(s.message().find("cols.csv:1: expected at least 8 columns"), std::string::npos) << s.message();
  WriteFile(dir / "dup.csv", "100,0,0,0,1,0,0,0\n100,0,0,0,1,0,0,0\n");
  s = ReadEuroc(dir / "dup.csv").status();
  EXPECT_NE(s.message().find("dup.csv:2: field 'timestamp': duplicate"), std::string::npos) << s.message();
  WriteFile(dir / "quat.csv", "100,0,0,0,0.9,0,0,0\n");
  EXPECT_NE(ReadEuroc(dir / "quat.csv").status().message().find("field 'quaternion'"), std::string::npos);
}

TEST(Euroc, SurvivesTruncationAndGarbage) {
  TempDir dir;
  ASSERT_TRUE(WriteEuroc(dir / "good.csv", RandomTrajectory(20, 6)).ok());
  const std::string good = test::ReadFile(dir / "good.csv");
  for (size_t cut = 0; cut < good.size(); cut += 23) {
    WriteFile(dir / "cut.csv", good.substr(0, cut));
    auto r = ReadEuroc(dir / "cut.csv");
    if (r.ok()) {
      EXPECT_TRUE(r->Validate().ok());
    } else {
      EXPECT_NE(r.status().message().find("cut.csv"), std::string::npos) << r.status().message();
    }
  }
  for (unsigned seed = 0; seed < 20; ++seed) {
    WriteFile(dir / "garbage.csv", test::RandomBytes(400, seed));
    EXPECT_FALSE(ReadEuroc(dir / "garbage.csv").ok());
    WriteFile(dir / "garbage.txt", test::RandomBytes(400, seed));
    EXPECT_FALSE(ReadKittiVeloToCam(dir / "garbage.txt").ok());
    EXPECT_FALSE(ReadTrajectory(dir / "garbage.txt").ok());
    WriteFile(dir / "mutated.csv", test::Mutate(good, 4, seed));
    auto m = ReadEuroc(dir / "mutated.csv");
    if (m.ok()) {
      EXPECT_TRUE(m->Validate().ok());
    }
  }
}

// ---------------------------------------------------------------- dispatch

TEST(ReadTrajectory, DispatchesOnExtensionAndColumns) {
  TempDir dir;
  const Trajectory t = RandomTrajectory(5, 5);
  ASSERT_TRUE(WriteTum(dir / "a.tum", t).ok());
  ASSERT_TRUE(WriteTum(dir / "a_tum.txt", t).ok());
  ASSERT_TRUE(WriteKitti(dir / "a_kitti.txt", t).ok());
  ASSERT_TRUE(WriteEuroc(dir / "a.csv", t).ok());
  for (const char* name : {"a.tum", "a_tum.txt", "a.csv"}) {
    auto r = ReadTrajectory(dir / name);
    ASSERT_TRUE(r.ok()) << name << ": " << r.status().ToString();
    EXPECT_EQ(r->stamps, t.stamps) << name;
    ExpectSamePoses(*r, t);
  }
  auto k = ReadTrajectory(dir / "a_kitti.txt");
  ASSERT_TRUE(k.ok()) << k.status().ToString();
  ExpectSamePoses(*k, t);
  WriteFile(dir / "odd.txt", "1 2 3 4 5\n");
  EXPECT_NE(ReadTrajectory(dir / "odd.txt").status().message().find("5 columns"), std::string::npos);
  WriteFile(dir / "a.json", "{}");
  EXPECT_EQ(ReadTrajectory(dir / "a.json").status().code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace vlma
