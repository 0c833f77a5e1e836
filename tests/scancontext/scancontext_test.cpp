// ScanContext descriptor, distance/yaw convention, retrieval index; real KITTI scans when
// VLMA_REAL_DATA is set.

#include "align/scancontext.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "core/se3.h"
#include "io/pointcloud.h"
#include "io/trajectory.h"

namespace vlma {
namespace {

constexpr double kDeg = M_PI / 180.0;
constexpr double kSectorDeg = 6.0;  // 360 / 60

double WrapDeg(double a) {
  a = std::fmod(a, 360.0);
  if (a <= -180.0) a += 360.0;
  if (a > 180.0) a -= 360.0;
  return a;
}

// A street-like scene around a sensor at the origin, 1.73 m above flat ground: boxes
// (buildings), poles, and ground, sampled with a little noise. Deterministic per seed.
std::vector<Eigen::Vector3f> SyntheticScan(unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> uni(0.0, 1.0);
  std::normal_distribution<double> noise(0.0, 0.02);
  auto range = [&](double lo, double hi) { return lo + (hi - lo) * uni(rng); };
  const double ground = -1.73;
  std::vector<Eigen::Vector3f> pts;
  auto add = [&](double x, double y, double z) {
    pts.emplace_back(float(x + noise(rng)), float(y + noise(rng)), float(z + noise(rng)));
  };
  for (int i = 0; i < 20000; ++i) {  // ground disk
    const double r = 80.0 * std::sqrt(uni(rng)), a = range(0, 2 * M_PI);
    add(r * std::cos(a), r * std::sin(a), ground);
  }
  for (int b = 0; b < 25; ++b) {  // yawed boxes
    const double r = range(8, 70), a = range(0, 2 * M_PI);
    const double cx = r * std::cos(a), cy = r * std::sin(a);
    const double sx = range(3, 15), sy = range(3, 15), h = range(3, 20), yaw = range(0, M_PI);
    const double c = std::cos(yaw), s = std::sin(yaw);
    for (int i = 0; i < 1500; ++i) {
      double lx = range(-sx / 2, sx / 2), ly = range(-sy / 2, sy / 2), z = ground + h;
      const int face = static_cast<int>(uni(rng) * 5);
      if (face < 4) {
        z = ground + range(0, h);
        if (face == 0) lx = -sx / 2;
        if (face == 1) lx = sx / 2;
        if (face == 2) ly = -sy / 2;
        if (face == 3) ly = sy / 2;
      }
      add(cx + c * lx - s * ly, cy + s * lx + c * ly, z);
    }
  }
  for (int p = 0; p < 30; ++p) {  // poles / trunks
    const double r = range(4, 60), a = range(0, 2 * M_PI), h = range(3, 8);
    for (int i = 0; i < 200; ++i) {
      const double t = range(0, 2 * M_PI);
      add(r * std::cos(a) + 0.3 * std::cos(t), r * std::sin(a) + 0.3 * std::sin(t),
          ground + range(0, h));
    }
  }
  return pts;
}

// Expresses points given in frame a in a frame b with R_a_b = Rz(yaw), b's origin at
// t_a_b: p_b = R_a_b^T (p_a - t_a_b).
std::vector<Eigen::Vector3f> ToFrameB(const std::vector<Eigen::Vector3f>& pts_a, double yaw_rad,
                                      const Eigen::Vector3d& t_a_b = Eigen::Vector3d::Zero()) {
  const Pose T_a_b = MakePose(t_a_b, 0.0, 0.0, yaw_rad);
  const Pose T_b_a = T_a_b.inverse();
  std::vector<Eigen::Vector3f> out;
  out.reserve(pts_a.size());
  for (const auto& p : pts_a) out.push_back((T_b_a * p.cast<double>()).cast<float>());
  return out;
}

ScanContext Describe(const std::vector<Eigen::Vector3f>& pts, const ScanContextOptions& o = {}) {
  Result<ScanContext> sc = MakeScanContext(std::span<const Eigen::Vector3f>(pts), o);
  EXPECT_TRUE(sc.ok()) << sc.status().ToString();
  return sc.ok() ? *sc : ScanContext{};
}

ScanContextDistance Dist(const ScanContext& a, const ScanContext& b,
                         const ScanContextDistanceOptions& o = {}) {
  Result<ScanContextDistance> d = Distance(a, b, o);
  EXPECT_TRUE(d.ok()) << d.status().ToString();
  return d.ok() ? *d : ScanContextDistance{};
}

TEST(ScanContextOptions, ValidateRejectsBadFields) {
  EXPECT_TRUE(ScanContextOptions{}.Validate().ok());
  ScanContextOptions o;
  o.num_rings = 0;
  EXPECT_EQ(o.Validate().code(), StatusCode::kInvalidArgument);
  o = {};
  o.num_sectors = 2;
  EXPECT_EQ(o.Validate().code(), StatusCode::kInvalidArgument);
  o = {};
  o.max_radius_m = -1;
  EXPECT_EQ(o.Validate().code(), StatusCode::kInvalidArgument);
  o = {};
  o.sensor_height_m = std::nan("");
  EXPECT_EQ(o.Validate().code(), StatusCode::kInvalidArgument);
  EXPECT_FALSE(MakeScanContext(PointCloud{}, o).ok());
}

TEST(ScanContext, BinsHoldMaxHeightAndEmptyIsZero) {
  ScanContextOptions o;  // 20 x 60, 80 m, +2 m
  // One point at radius 10 m, azimuth 45 deg (ring 2, sector 7), two heights.
  const double a = 45.0 * kDeg;
  std::vector<Eigen::Vector3f> pts = {
      {float(10 * std::cos(a)), float(10 * std::sin(a)), 1.0f},
      {float(10 * std::cos(a)), float(10 * std::sin(a)), 3.0f},
      {100.0f, 0.0f, 5.0f},                                  // beyond max radius: ignored
      {std::nanf(""), 0.0f, 0.0f},                           // non-finite: ignored
      {0.0f, -5.0f, -10.0f}};                                // below ground: clamped to 0
  const ScanContext sc = Describe(pts, o);
  ASSERT_EQ(sc.num_rings(), 20);
  ASSERT_EQ(sc.num_sectors(), 60);
  EXPECT_FLOAT_EQ(sc.matrix(2, 7), 5.0f);  // 3 + 2
  EXPECT_FLOAT_EQ(sc.matrix.sum(), 5.0f);
  EXPECT_FLOAT_EQ(sc.ring_key[2], 5.0f / 60.0f);
  EXPECT_FLOAT_EQ(sc.sector_key[7], 5.0f / 20.0f);

  o.height_reference = ScanContextHeight::kLowestPoint;
  o.sensor_height_m = 0.0;
  const ScanContext low = Describe(pts, o);
  EXPECT_FLOAT_EQ(low.matrix(2, 7), 13.0f);  // 3 - (-10)
  o.ring_key = ScanContextRingKey::kOccupancy;
  const ScanContext occ = Describe(pts, o);
  EXPECT_FLOAT_EQ(occ.ring_key[2], 1.0f / 60.0f);
}

TEST(ScanContextDistance, ShapeMismatchIsInvalidArgument) {
  ScanContextOptions small;
  small.num_sectors = 30;
  const auto pts = SyntheticScan(1);
  const Result<ScanContextDistance> d = Distance(Describe(pts), Describe(pts, small));
  EXPECT_EQ(d.status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(Distance(ScanContext{}, ScanContext{}).status().code(), StatusCode::kInvalidArgument);
}

TEST(ScanContextDistance, IdenticalScanIsZero) {
  const ScanContext a = Describe(SyntheticScan(3));
  const ScanContextDistance d = Dist(a, a);
  EXPECT_NEAR(d.distance, 0.0, 1e-9);
  EXPECT_EQ(d.best_shift, 0);
  EXPECT_NEAR(d.yaw_rad, 0.0, 1e-9);
  EXPECT_GT(d.compared_columns, 50);
}

// The sign convention: b's frame rotated by yaw relative to a's (R_a_b = Rz(yaw)).
TEST(ScanContextDistance, RecoversKnownYaw) {
  const auto pts_a = SyntheticScan(7);
  const ScanContext a = Describe(pts_a);
  for (double yaw_deg : {36.0, -90.0, 174.0, 12.5, -47.3, 101.0, 3.0, -161.7}) {
    const ScanContext b = Describe(ToFrameB(pts_a, yaw_deg * kDeg));
    const ScanContextDistance d = Dist(a, b);
    const double err = WrapDeg(d.yaw_rad / kDeg - yaw_deg);
    std::printf("[scancontext] yaw %7.1f deg: distance %.4f, shift %3d, yaw estimate %7.2f deg\n",
                yaw_deg, d.distance, d.best_shift, d.yaw_rad / kDeg);
    EXPECT_LT(std::abs(err), kSectorDeg) << "yaw " << yaw_deg;
    // Off-sector yaws re-bin the scene (worst at half a sector): small, not zero.
    EXPECT_LT(d.distance, 0.2) << "yaw " << yaw_deg;
    if (std::fmod(std::abs(yaw_deg), kSectorDeg) == 0.0) {
      EXPECT_LT(d.distance, 0.02) << "whole-sector yaw " << yaw_deg;
      EXPECT_NEAR(d.best_shift * kSectorDeg, WrapDeg(yaw_deg), 1e-9);
    }
    // Swapping the arguments flips the sign.
    const ScanContextDistance back = Dist(b, a);
    EXPECT_NEAR(back.distance, d.distance, 0.02);
    EXPECT_LT(std::abs(WrapDeg(back.yaw_rad / kDeg + yaw_deg)), kSectorDeg);
  }
}

TEST(ScanContextDistance, SmallTranslationStaysClose) {
  const auto pts_a = SyntheticScan(11);
  const ScanContext a = Describe(pts_a);
  const ScanContext b = Describe(ToFrameB(pts_a, 30.0 * kDeg, {0.5, -0.3, 0.0}));
  const ScanContextDistance d = Dist(a, b);
  EXPECT_LT(d.distance, 0.15);
  EXPECT_LT(std::abs(WrapDeg(d.yaw_rad / kDeg - 30.0)), kSectorDeg);
}

TEST(ScanContextDistance, DifferentScenesAreFar) {
  double min_different = 1.0, max_same = 0.0;
  for (unsigned s = 0; s < 6; ++s) {
    const auto pts = SyntheticScan(100 + s);
    const ScanContext a = Describe(pts);
    const ScanContext a_rot = Describe(ToFrameB(pts, (17.0 + 40.0 * s) * kDeg));
    max_same = std::max(max_same, Dist(a, a_rot).distance);
    for (unsigned t = s + 1; t < 6; ++t) {
      min_different = std::min(min_different, Dist(a, Describe(SyntheticScan(100 + t))).distance);
    }
  }
  std::printf("[scancontext] synthetic: max same-place distance %.4f, min different-place %.4f\n",
              max_same, min_different);
  EXPECT_GT(min_different, 0.3);
  EXPECT_GT(min_different, 2.0 * max_same);
}

TEST(ScanContextDistance, FastSearchAgreesWithFullSearch) {
  const auto pts = SyntheticScan(21);
  const ScanContext a = Describe(pts);
  ScanContextDistanceOptions fast;
  fast.search_radius_sectors = 6;
  for (double yaw_deg : {0.0, 48.0, -120.0, 177.0}) {
    const ScanContext b = Describe(ToFrameB(pts, yaw_deg * kDeg));
    const ScanContextDistance full = Dist(a, b);
    const ScanContextDistance quick = Dist(a, b, fast);
    EXPECT_EQ(quick.best_shift, full.best_shift) << yaw_deg;
    EXPECT_DOUBLE_EQ(quick.distance, full.distance) << yaw_deg;
  }
}

TEST(ScanContextDistance, EmptyColumnPolicy) {
  // a has one occupied column, b the same plus another: the extra column is skipped by
  // default, counted as 1 with penalize_one_sided_empty.
  Eigen::MatrixXf ma = Eigen::MatrixXf::Zero(4, 8), mb = ma;
  ma.col(2) << 1, 2, 3, 4;
  mb.col(2) << 1, 2, 3, 4;
  mb.col(5) << 4, 3, 2, 1;
  const ScanContext a = ScanContextFromMatrix(ma), b = ScanContextFromMatrix(mb);
  EXPECT_NEAR(Dist(a, b).distance, 0.0, 1e-12);
  ScanContextDistanceOptions strict;
  strict.penalize_one_sided_empty = true;
  EXPECT_NEAR(Dist(a, b, strict).distance, 0.5, 1e-12);
  // Nothing comparable at all: distance 1.
  EXPECT_DOUBLE_EQ(Dist(a, ScanContextFromMatrix(Eigen::MatrixXf::Zero(4, 8))).distance, 1.0);
}

TEST(ScanContextIndex, RetrievesRotatedPlaceAndRejectsBadInput) {
  ScanContextIndex index;
  for (unsigned s = 0; s < 40; ++s) {
    ASSERT_TRUE(index.Add(1000 + s, Describe(SyntheticScan(500 + s))).ok());
  }
  EXPECT_EQ(index.size(), 40u);
  EXPECT_EQ(index.Add(1005, Describe(SyntheticScan(1))).code(), StatusCode::kAlreadyExists);
  ScanContextOptions other;
  other.num_rings = 10;
  EXPECT_EQ(index.Add(7, Describe(SyntheticScan(1), other)).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(index.Query(Describe(SyntheticScan(1), other)).status().code(),
            StatusCode::kInvalidArgument);

  ScanContextIndex::QueryOptions q;
  q.max_results = 3;
  for (unsigned s : {3u, 17u, 39u}) {
    const auto pts = ToFrameB(SyntheticScan(500 + s), -75.0 * kDeg, {0.4, 0.2, 0.0});
    const Result<std::vector<ScanContextIndex::Match>> r = index.Query(Describe(pts), q);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    ASSERT_FALSE(r->empty());
    EXPECT_EQ(r->front().id, 1000u + s);
    // Query is a, stored is b: b is the original, rotated by +75 deg relative to the query.
    EXPECT_LT(std::abs(WrapDeg(r->front().distance.yaw_rad / kDeg - 75.0)), kSectorDeg);
    for (size_t i = 1; i < r->size(); ++i) {
      EXPECT_LE((*r)[i - 1].distance.distance, (*r)[i].distance.distance);
    }
  }
  q.max_distance = 1e-6;  // nothing that close
  const auto pts = ToFrameB(SyntheticScan(503), 33.0 * kDeg, {1.0, 0.0, 0.0});
  EXPECT_TRUE(index.Query(Describe(pts), q)->empty());
  EXPECT_TRUE(ScanContextIndex{}.Query(Describe(pts))->empty());
}

// ---------------------------------------------------------------------------------------
// Real KITTI 00 scans.

struct Kitti {
  std::filesystem::path dir;
  Trajectory lidar;  // lidar poses, frame i at index i
};

std::optional<Kitti> LoadKitti() {
  const char* env = std::getenv("VLMA_REAL_DATA");
  if (!env || !*env) return std::nullopt;
  Kitti k;
  k.dir = std::filesystem::path(env) / "kitti00_lidar";
  Result<Pose> tr = ReadKittiVeloToCam(k.dir / "calib_velo_to_cam0.txt");
  EXPECT_TRUE(tr.ok()) << tr.status().ToString();
  if (!tr.ok()) return std::nullopt;
  Result<Trajectory> traj = ReadKitti(k.dir / "poses_00.txt", std::nullopt, *tr);
  EXPECT_TRUE(traj.ok()) << traj.status().ToString();
  if (!traj.ok()) return std::nullopt;
  k.lidar = std::move(traj).value();
  return k;
}

ScanContext KittiDescriptor(const Kitti& k, const char* frame) {
  Result<PointCloud> cloud = ReadKittiBin(k.dir / (std::string(frame) + ".bin"));
  EXPECT_TRUE(cloud.ok()) << cloud.status().ToString();
  if (!cloud.ok()) return {};
  const auto t0 = std::chrono::steady_clock::now();
  Result<ScanContext> sc = MakeScanContext(*cloud);
  const double ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  std::printf("[scancontext] KITTI %s: %zu points, descriptor in %.1f ms\n", frame, cloud->size(),
              ms);
  EXPECT_TRUE(sc.ok());
  return sc.ok() ? *sc : ScanContext{};
}

// Yaw of b relative to a from ground truth: R_a_b = R_w_a^T R_w_b.
double TrueYawDeg(const Kitti& k, size_t a, size_t b) {
  const Pose T_a_b = k.lidar.poses[a].inverse() * k.lidar.poses[b];
  return Yaw(T_a_b.linear()) / kDeg;
}

TEST(ScanContextKitti, ConsecutiveFramesCloseDifferentPlacesFar) {
  const std::optional<Kitti> k = LoadKitti();
  if (!k) GTEST_SKIP() << "VLMA_REAL_DATA unset: skipping real KITTI test";
  ASSERT_GT(k->lidar.size(), 199u);
  const ScanContext s94 = KittiDescriptor(*k, "000094"), s95 = KittiDescriptor(*k, "000095");
  const ScanContext s198 = KittiDescriptor(*k, "000198"), s199 = KittiDescriptor(*k, "000199");
  const ScanContextDistance d_94_95 = Dist(s94, s95), d_198_199 = Dist(s198, s199);
  const ScanContextDistance d_94_198 = Dist(s94, s198), d_95_199 = Dist(s95, s199);
  const double moved_94_95 =
      (k->lidar.poses[94].translation() - k->lidar.poses[95].translation()).norm();
  const double moved_94_198 =
      (k->lidar.poses[94].translation() - k->lidar.poses[198].translation()).norm();
  std::printf("[scancontext] KITTI d(94,95)   = %.4f (moved %.2f m), yaw est %.2f deg, true %.2f deg\n",
              d_94_95.distance, moved_94_95, d_94_95.yaw_rad / kDeg, TrueYawDeg(*k, 94, 95));
  std::printf("[scancontext] KITTI d(198,199) = %.4f, yaw est %.2f deg, true %.2f deg\n",
              d_198_199.distance, d_198_199.yaw_rad / kDeg, TrueYawDeg(*k, 198, 199));
  std::printf("[scancontext] KITTI d(94,198)  = %.4f (%.1f m apart), d(95,199) = %.4f\n",
              d_94_198.distance, moved_94_198, d_95_199.distance);

  ScanContextDistanceOptions strict;
  strict.penalize_one_sided_empty = true;
  std::printf("[scancontext] KITTI with one-sided empty columns counted as 1: d(94,95) = %.4f, "
              "d(198,199) = %.4f, d(94,198) = %.4f\n",
              Dist(s94, s95, strict).distance, Dist(s198, s199, strict).distance,
              Dist(s94, s198, strict).distance);
  ScanContextDistanceOptions fast;
  fast.search_radius_sectors = 6;
  EXPECT_EQ(Dist(s94, s95, fast).best_shift, d_94_95.best_shift);

  EXPECT_LT(d_94_95.distance, 0.5 * d_94_198.distance);
  EXPECT_LT(d_198_199.distance, 0.5 * d_95_199.distance);
  EXPECT_LT(d_94_95.distance, 0.15);  // the paper's psi accepts it
  EXPECT_LT(d_198_199.distance, 0.15);
  EXPECT_GT(d_94_198.distance, 0.15);  // ...and rejects the different place
  EXPECT_LT(std::abs(WrapDeg(d_94_95.yaw_rad / kDeg - TrueYawDeg(*k, 94, 95))), kSectorDeg);
  EXPECT_LT(std::abs(WrapDeg(d_198_199.yaw_rad / kDeg - TrueYawDeg(*k, 198, 199))), kSectorDeg);
}

TEST(ScanContextKitti, YawOfRotatedRealScan) {
  const std::optional<Kitti> k = LoadKitti();
  if (!k) GTEST_SKIP() << "VLMA_REAL_DATA unset: skipping real KITTI test";
  Result<PointCloud> c94 = ReadKittiBin(k->dir / "000094.bin");
  Result<PointCloud> c95 = ReadKittiBin(k->dir / "000095.bin");
  ASSERT_TRUE(c94.ok() && c95.ok());
  const ScanContext a = *MakeScanContext(*c94);
  for (double extra_deg : {90.0, -135.0, 20.0}) {
    // Frame b' = frame 95 rotated by extra: R_94_b' = R_94_95 * Rz(extra).
    const ScanContext b = Describe(ToFrameB(c95->points, extra_deg * kDeg));
    const ScanContextDistance d = Dist(a, b);
    const double expected = WrapDeg(TrueYawDeg(*k, 94, 95) + extra_deg);
    std::printf("[scancontext] KITTI 94 vs 95 rotated %+.0f deg: distance %.4f, yaw est %.2f, "
                "expected %.2f deg\n", extra_deg, d.distance, d.yaw_rad / kDeg, expected);
    EXPECT_LT(std::abs(WrapDeg(d.yaw_rad / kDeg - expected)), kSectorDeg);
    EXPECT_LT(d.distance, 0.2);
  }
}

}  // namespace
}  // namespace vlma
