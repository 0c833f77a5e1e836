// ScanCache, AggregateScans (eq. 4.4) and BuildMap on a simulated lidar-only session with
// exact ground truth, plus small hand-made sessions for cropping, skipping and errors.
#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <numbers>
#include <string>
#include <thread>
#include <vector>

#include "align/aggregate.h"
#include "align/voxel.h"
#include "core/se3.h"
#include "io/session.h"
#include "sim/simulator.h"
#include "tests/sim_cache.h"
#include "tests/test_util.h"

namespace vlma {
namespace {

namespace fs = std::filesystem;

fs::path TempDir(const std::string& name) { return test::FreshTempDir("aggregate_test", name); }

double Median(std::vector<double> v) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

/// Distances between corresponding points (same order, same size) after mapping `a` by T.
std::vector<double> PointwiseDistances(const PointCloud& a, const Pose& T, const PointCloud& b) {
  std::vector<double> d;
  d.reserve(a.size());
  for (size_t i = 0; i < std::min(a.size(), b.size()); ++i) {
    d.push_back((T * a.points[i].cast<double>() - b.points[i].cast<double>()).norm());
  }
  return d;
}

bool InsideBox(const Eigen::Vector3f& p, double half) {
  return std::abs(p.x()) < half && std::abs(p.y()) < half && std::abs(p.z()) < half;
}

double Ms(std::chrono::steady_clock::duration d) {
  return std::chrono::duration<double, std::milli>(d).count();
}

AggregateOptions NoVoxel() {
  AggregateOptions o;
  o.voxel = 0.0;
  return o;
}

// One simulated bridge session (6 s, 61 scans at 10 Hz, 1 % drift), shared by the suite.
class SimulatedSession : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    sim::SimOptions o;
    o.scene = sim::SceneKind::kBridge;
    o.seed = 11;
    o.sessions = 1;
    o.duration = 6.0;
    o.write_images = false;
    o.changes = sim::ChangeLevel::kNone;
    const auto start = std::chrono::steady_clock::now();
    auto r = test::CachedSimulation(o);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    dir_ = new fs::path(*r);
    std::printf("[ timing ] simulate (or find cached) 6 s lidar-only session: %.0f ms\n",
                Ms(std::chrono::steady_clock::now() - start));
    auto s = LoadSession(*dir_ / "session_0");
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    est_ = new Session(std::move(s).value());
    ASSERT_TRUE(est_->ground_truth.has_value());
    gt_ = new Session(*est_);
    gt_->trajectory = *est_->ground_truth;  // T_asset_lidar
  }
  static void TearDownTestSuite() {
    delete dir_;
    delete est_;
    delete gt_;
  }
  static TimeNs MiddleTime() { return est_->scans[est_->scans.size() / 2].stamp; }

  static fs::path* dir_;
  static Session* est_;  ///< estimated trajectory (drifting, own world frame)
  static Session* gt_;   ///< the same scans with the true trajectory (asset frame)
};
fs::path* SimulatedSession::dir_ = nullptr;
Session* SimulatedSession::est_ = nullptr;
Session* SimulatedSession::gt_ = nullptr;

TEST_F(SimulatedSession, EstimatedMiddleFrameAggregateMatchesTheTrueAggregate) {
  ScanCache est_cache(*est_), gt_cache(*gt_);
  auto est = AggregateScans(est_cache, MiddleTime(), NoVoxel(), AggregateFrame::kMiddleScan);
  auto gt = AggregateScans(gt_cache, MiddleTime(), NoVoxel(), AggregateFrame::kWorld);
  ASSERT_TRUE(est.ok()) << est.status().ToString();
  ASSERT_TRUE(gt.ok()) << gt.status().ToString();
  EXPECT_EQ(est->scans_used, 37u);
  EXPECT_EQ(est->middle_scan, gt->middle_scan);
  ASSERT_EQ(est->cloud.size(), gt->cloud.size());
  ASSERT_GT(est->cloud.size(), 10000u);

  auto T_asset_middle = est_->ground_truth->At(est->middle_stamp);
  ASSERT_TRUE(T_asset_middle.ok());
  const auto d = PointwiseDistances(est->cloud, *T_asset_middle, gt->cloud);
  const double median = Median(d);
  std::printf("[ result ] estimated vs true aggregate (37 scans): median %.4f m, max %.4f m\n", median,
              *std::max_element(d.begin(), d.end()));
  // 1 % drift: the relative poses at the window ends are off by a few cm / ~0.2 deg, which
  // moves points 10-20 m away by a few cm.
  EXPECT_LT(median, 0.06);

  // Every point's error is explained by its scan's relative-pose drift
  // E_i = inv(inv(G_m) G_i) * inv(E_m) E_i: |error| <= |t(E_i)| + angle(E_i) * |p_lidar|.
  const Pose E_m = est->T_world_middle;
  size_t k = 0;
  for (size_t i = est->first_scan; i <= est->last_scan; ++i) {
    auto scan = est_cache.Get(i);
    ASSERT_TRUE(scan.ok());
    const Pose G_mi = T_asset_middle->inverse() * *est_->ground_truth->At(est_->scans[i].stamp);
    const Pose E_mi = E_m.inverse() * *est_->trajectory.At(est_->scans[i].stamp);
    const Pose drift = G_mi.inverse() * E_mi;
    const double angle = RotationAngleDeg(drift) * std::numbers::pi / 180.0;
    for (const auto& p : (*scan)->points) {
      ASSERT_LT(k, d.size());
      ASSERT_LE(d[k], TranslationNorm(drift) + angle * p.norm() + 1e-3) << "scan " << i;
      ++k;
    }
  }
  EXPECT_EQ(k, d.size());

  // The residual is the trajectory's drift, so it shrinks with the radius (exact at R = 0).
  for (const int radius : {0, 3}) {
    AggregateOptions small = NoVoxel();
    small.radius = radius;
    auto e = AggregateScans(est_cache, MiddleTime(), small, AggregateFrame::kMiddleScan);
    auto g = AggregateScans(gt_cache, MiddleTime(), small, AggregateFrame::kWorld);
    ASSERT_TRUE(e.ok() && g.ok());
    ASSERT_EQ(e->cloud.size(), g->cloud.size());
    const double m = Median(PointwiseDistances(e->cloud, *T_asset_middle, g->cloud));
    EXPECT_LT(m, radius == 0 ? 1e-4 : 0.01) << radius;
  }

  // The check is not vacuous: the estimated world frame is far from the asset frame.
  auto est_world = AggregateScans(est_cache, MiddleTime(), NoVoxel(), AggregateFrame::kWorld);
  ASSERT_TRUE(est_world.ok());
  EXPECT_GT(Median(PointwiseDistances(est_world->cloud, Pose::Identity(), gt->cloud)), 5.0);
}

TEST_F(SimulatedSession, WorldFrameEqualsMiddleFrameMovedByTheMiddlePose) {
  ScanCache cache(*est_);
  auto middle = AggregateScans(cache, MiddleTime(), NoVoxel(), AggregateFrame::kMiddleScan);
  auto world = AggregateScans(cache, MiddleTime(), NoVoxel(), AggregateFrame::kWorld);
  ASSERT_TRUE(middle.ok() && world.ok());
  EXPECT_EQ(middle->frame, AggregateFrame::kMiddleScan);
  EXPECT_EQ(world->frame, AggregateFrame::kWorld);
  EXPECT_TRUE(middle->T_world_middle.isApprox(world->T_world_middle));
  auto T = est_->trajectory.At(middle->middle_stamp);
  ASSERT_TRUE(T.ok());
  EXPECT_TRUE(middle->T_world_middle.isApprox(*T));
  ASSERT_EQ(middle->cloud.size(), world->cloud.size());
  const auto d = PointwiseDistances(middle->cloud, middle->T_world_middle, world->cloud);
  EXPECT_LT(*std::max_element(d.begin(), d.end()), 1e-3);  // float rounding at ~100 m
  EXPECT_EQ(middle->cloud.has_intensity(), world->cloud.has_intensity());
}

TEST_F(SimulatedSession, MiddleIsTheNearestScanAndTheMiddleScanIsUnmoved) {
  ScanCache cache(*est_);
  const size_t m = est_->scans.size() / 2;
  AggregateOptions o = NoVoxel();
  o.radius = 0;
  // 40 ms after scan m and 60 ms before scan m + 1 (10 Hz): m is nearest.
  auto agg = AggregateScans(cache, est_->scans[m].stamp + 40'000'000, o, AggregateFrame::kMiddleScan);
  ASSERT_TRUE(agg.ok()) << agg.status().ToString();
  EXPECT_EQ(agg->middle_scan, m);
  EXPECT_EQ(agg->middle_stamp, est_->scans[m].stamp);
  EXPECT_EQ(agg->scans_used, 1u);
  auto scan = cache.Get(m);
  ASSERT_TRUE(scan.ok());
  ASSERT_EQ(agg->cloud.size(), (*scan)->size());
  const auto d = PointwiseDistances(agg->cloud, Pose::Identity(), **scan);
  EXPECT_LT(*std::max_element(d.begin(), d.end()), 1e-4);
  auto later = AggregateScans(cache, est_->scans[m].stamp + 60'000'000, o, AggregateFrame::kMiddleScan);
  ASSERT_TRUE(later.ok());
  EXPECT_EQ(later->middle_scan, m + 1);
}

TEST_F(SimulatedSession, VoxelDownsamplesTheAggregate) {
  ScanCache cache(*est_);
  const auto start = std::chrono::steady_clock::now();
  auto agg = AggregateScans(cache, MiddleTime(), AggregateOptions{}, AggregateFrame::kMiddleScan);
  const double cold_ms = Ms(std::chrono::steady_clock::now() - start);
  ASSERT_TRUE(agg.ok()) << agg.status().ToString();
  const auto warm_start = std::chrono::steady_clock::now();
  auto warm = AggregateScans(cache, MiddleTime(), AggregateOptions{}, AggregateFrame::kMiddleScan);
  const double warm_ms = Ms(std::chrono::steady_clock::now() - warm_start);
  ASSERT_TRUE(warm.ok());
  std::printf("[ timing ] aggregate of %zu scans (%zu -> %zu points at 0.1 m): cold cache %.1f ms, "
              "warm cache %.1f ms; cache load time %.1f ms\n",
              agg->scans_used, agg->points_before_voxel, agg->cloud.size(), cold_ms, warm_ms,
              cache.stats().load_seconds * 1e3);
  EXPECT_EQ(agg->scans_used, 37u);
  EXPECT_GT(agg->points_before_voxel, agg->cloud.size());
  EXPECT_GT(agg->cloud.size(), 1000u);
  EXPECT_GT(agg->seconds, 0.0);
  auto again = VoxelDownsample(agg->cloud, 0.1);  // already one point per voxel
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(again->size(), agg->cloud.size());
  EXPECT_EQ(warm->cloud.points, agg->cloud.points);

  // The same as one VoxelDownsample of the merged cloud.
  auto merged = AggregateScans(cache, MiddleTime(), NoVoxel(), AggregateFrame::kMiddleScan);
  ASSERT_TRUE(merged.ok());
  EXPECT_EQ(merged->cloud.size(), agg->points_before_voxel);
  const auto vd_start = std::chrono::steady_clock::now();
  auto reference = VoxelDownsample(merged->cloud, 0.1);
  std::printf("[ timing ] for comparison: VoxelDownsample of the merged %zu points: %.1f ms\n",
              merged->cloud.size(), Ms(std::chrono::steady_clock::now() - vd_start));
  ASSERT_TRUE(reference.ok());
  EXPECT_EQ(reference->points, agg->cloud.points);
  EXPECT_EQ(reference->intensity, agg->cloud.intensity);
}

TEST_F(SimulatedSession, CachedScansHaveNoPointsInTheEgoBox) {
  ScanCache cache(*est_);
  for (size_t i = 0; i < est_->scans.size(); i += 10) {
    auto scan = cache.Get(i);
    ASSERT_TRUE(scan.ok()) << scan.status().ToString();
    for (const auto& p : (*scan)->points) ASSERT_FALSE(InsideBox(p, 1.0)) << i;
  }
}

TEST_F(SimulatedSession, RadiusIsClippedAtTheSessionEnds) {
  ScanCache cache(*est_);
  const size_t n = est_->scans.size();
  auto first = AggregateScans(cache, est_->scans.front().stamp, NoVoxel(), AggregateFrame::kMiddleScan);
  ASSERT_TRUE(first.ok()) << first.status().ToString();
  EXPECT_EQ(first->middle_scan, 0u);
  EXPECT_EQ(first->first_scan, 0u);
  EXPECT_EQ(first->last_scan, 18u);
  EXPECT_EQ(first->scans_used, 19u);
  EXPECT_EQ(first->scans_skipped, 0u);

  auto last = AggregateScans(cache, est_->scans.back().stamp + 20'000'000, NoVoxel(),
                             AggregateFrame::kMiddleScan);
  ASSERT_TRUE(last.ok()) << last.status().ToString();
  EXPECT_EQ(last->middle_scan, n - 1);
  EXPECT_EQ(last->first_scan, n - 19);
  EXPECT_EQ(last->last_scan, n - 1);
  EXPECT_EQ(last->scans_used, 19u);

  AggregateOptions big = NoVoxel();
  big.radius = 1000;
  auto all = AggregateScans(cache, MiddleTime(), big, AggregateFrame::kWorld);
  ASSERT_TRUE(all.ok());
  EXPECT_EQ(all->scans_used, n);
}

TEST_F(SimulatedSession, TimesFarFromEveryScanAreOutOfRange) {
  ScanCache cache(*est_);
  auto far = AggregateScans(cache, est_->scans.back().stamp + 5'000'000'000, AggregateOptions{},
                            AggregateFrame::kMiddleScan);
  EXPECT_EQ(far.status().code(), StatusCode::kOutOfRange) << far.status().ToString();
  AggregateOptions any;
  any.max_time_offset_s = std::numeric_limits<double>::infinity();
  any.radius = 2;
  auto clamped = AggregateScans(cache, est_->scans.back().stamp + 5'000'000'000, any,
                                AggregateFrame::kMiddleScan);
  ASSERT_TRUE(clamped.ok());
  EXPECT_EQ(clamped->middle_scan, est_->scans.size() - 1);
}

TEST_F(SimulatedSession, ScansOutsideTheTrajectoryAreSkippedAndCounted) {
  Session trimmed = *est_;
  trimmed.trajectory.stamps.erase(trimmed.trajectory.stamps.begin(), trimmed.trajectory.stamps.begin() + 3);
  trimmed.trajectory.poses.erase(trimmed.trajectory.poses.begin(), trimmed.trajectory.poses.begin() + 3);
  ScanCache cache(trimmed);
  AggregateOptions o = NoVoxel();
  o.radius = 5;
  // Scan 0 is outside the span: the nearest scan inside it (3) is the middle.
  auto agg = AggregateScans(cache, trimmed.scans[0].stamp, o, AggregateFrame::kMiddleScan);
  ASSERT_TRUE(agg.ok()) << agg.status().ToString();
  EXPECT_EQ(agg->middle_scan, 3u);
  EXPECT_EQ(agg->first_scan, 0u);
  EXPECT_EQ(agg->last_scan, 8u);
  EXPECT_EQ(agg->scans_skipped, 3u);
  EXPECT_EQ(agg->scans_used, 6u);

  BuildMapStats stats;
  auto map = BuildMap(cache, {0, 1, 2, 3, 4}, 0.2, nullptr, &stats);
  ASSERT_TRUE(map.ok());
  EXPECT_EQ(stats.scans_used, 2u);
  EXPECT_EQ(stats.scans_skipped, 3u);
}

TEST_F(SimulatedSession, CacheCountsHitsMissesAndEvictions) {
  ScanCacheOptions co;
  co.capacity = 3;
  ScanCache cache(*est_, co);
  auto a = cache.Get(5);
  auto b = cache.Get(5);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->get(), b->get());  // the same shared cloud: not reloaded
  ScanCacheStats s = cache.stats();
  EXPECT_EQ(s.misses, 1u);
  EXPECT_EQ(s.hits, 1u);
  EXPECT_EQ(s.cached, 1u);

  for (size_t i : {6u, 7u, 8u}) ASSERT_TRUE(cache.Get(i).ok());  // evicts 5 (least recent)
  s = cache.stats();
  EXPECT_EQ(s.evictions, 1u);
  EXPECT_EQ(s.cached, 3u);
  ASSERT_TRUE(cache.Get(6).ok());  // still cached
  EXPECT_EQ(cache.stats().hits, 2u);
  ASSERT_TRUE(cache.Get(5).ok());  // reloaded
  EXPECT_EQ(cache.stats().misses, 5u);
  EXPECT_EQ(a->get()->size(), cache.Get(5)->get()->size());  // evicted cloud still valid

  cache.ResetStats();
  ASSERT_TRUE(cache.GetUncached(20).ok());
  EXPECT_EQ(cache.stats().misses, 1u);
  EXPECT_EQ(cache.stats().cached, 3u);   // not inserted
  EXPECT_EQ(cache.stats().evictions, 0u);
  ASSERT_TRUE(cache.GetUncached(5).ok());  // a hit when already cached
  EXPECT_EQ(cache.stats().hits, 1u);

  cache.Clear();
  EXPECT_EQ(cache.stats().cached, 0u);
  EXPECT_EQ(cache.Get(est_->scans.size()).status().code(), StatusCode::kOutOfRange);
}

TEST_F(SimulatedSession, ParallelGetsFromTwoThreadsGiveIdenticalClouds) {
  ScanCacheOptions co;
  co.capacity = 8;  // small: the threads keep evicting each other's scans
  ScanCache cache(*est_, co);
  const size_t n = est_->scans.size();
  std::vector<ScanCache::CloudPtr> got[2];
  bool ok[2] = {true, true};
  auto worker = [&](int w) {
    got[w].resize(n);
    for (size_t k = 0; k < n; ++k) {
      const size_t i = w == 0 ? k : n - 1 - k;
      for (int repeat = 0; repeat < 2; ++repeat) {
        auto r = cache.Get(i);
        if (!r.ok()) {
          ok[w] = false;
          return;
        }
        got[w][i] = *r;
      }
    }
  };
  std::thread t0(worker, 0), t1(worker, 1);
  t0.join();
  t1.join();
  ASSERT_TRUE(ok[0] && ok[1]);
  const ScanCacheStats s = cache.stats();
  EXPECT_EQ(s.hits + s.misses, 4 * n);
  EXPECT_GE(s.hits, 2 * n);  // every repeat is a hit
  for (size_t i = 0; i < n; ++i) {
    auto raw = est_->LoadScan(i);
    ASSERT_TRUE(raw.ok());
    auto reference = CropCloud(*raw, CropOptions{});
    ASSERT_TRUE(reference.ok());
    for (int w = 0; w < 2; ++w) {
      ASSERT_EQ(got[w][i]->points, reference->points) << i;
      ASSERT_EQ(got[w][i]->intensity, reference->intensity) << i;
    }
  }

  // Two threads aggregating at the same time from one cache.
  ScanCache shared(*est_);
  Result<Aggregate> aggs[2] = {Internal("not run"), Internal("not run")};
  std::thread a0([&] { aggs[0] = AggregateScans(shared, MiddleTime(), AggregateOptions{}, AggregateFrame::kWorld); });
  std::thread a1([&] { aggs[1] = AggregateScans(shared, MiddleTime(), AggregateOptions{}, AggregateFrame::kWorld); });
  a0.join();
  a1.join();
  ASSERT_TRUE(aggs[0].ok() && aggs[1].ok());
  EXPECT_EQ(aggs[0]->cloud.points, aggs[1]->cloud.points);
  EXPECT_EQ(shared.stats().misses, 37u);  // each scan read once
}

TEST_F(SimulatedSession, BuildMapEqualsOneVoxelDownsampleOfTheWholeSession) {
  ScanCache cache(*est_);
  std::vector<size_t> all(est_->scans.size());
  for (size_t i = 0; i < all.size(); ++i) all[i] = i;
  BuildMapStats stats;
  auto map = BuildMap(cache, all, 0.2, nullptr, &stats);
  ASSERT_TRUE(map.ok()) << map.status().ToString();
  std::printf("[ timing ] BuildMap of %zu scans (%zu -> %zu points at 0.2 m): %.1f ms\n",
              stats.scans_used, stats.points_in, stats.points_out, stats.seconds * 1e3);
  EXPECT_EQ(stats.scans_used, all.size());
  EXPECT_EQ(stats.points_out, map->size());
  EXPECT_EQ(cache.stats().cached, 0u);  // a whole-session pass leaves the LRU alone

  PointCloud concatenated;
  for (size_t i : all) {
    auto scan = cache.Get(i);
    ASSERT_TRUE(scan.ok());
    auto T = est_->trajectory.At(est_->scans[i].stamp);
    ASSERT_TRUE(T.ok());
    for (const auto& p : (*scan)->points) concatenated.points.push_back((*T * p.cast<double>()).cast<float>());
    concatenated.intensity.insert(concatenated.intensity.end(), (*scan)->intensity.begin(),
                                  (*scan)->intensity.end());
  }
  EXPECT_EQ(stats.points_in, concatenated.size());
  auto reference = VoxelDownsample(concatenated, 0.2);
  ASSERT_TRUE(reference.ok());
  ASSERT_EQ(map->size(), reference->size());
  const auto d = PointwiseDistances(*map, Pose::Identity(), *reference);
  EXPECT_LT(*std::max_element(d.begin(), d.end()), 1e-4);
  EXPECT_EQ(map->has_intensity(), reference->has_intensity());

  auto raw = BuildMap(cache, {0, 1, 2}, 0.0);  // voxel 0: plain concatenation
  ASSERT_TRUE(raw.ok());
  EXPECT_EQ(raw->size(), (*cache.Get(0))->size() + (*cache.Get(1))->size() + (*cache.Get(2))->size());
}

TEST_F(SimulatedSession, BuildMapWithPoseOverrideUsesThosePoses) {
  ScanCache est_cache(*est_), gt_cache(*gt_);
  std::vector<size_t> some;
  for (size_t i = 0; i < est_->scans.size(); i += 4) some.push_back(i);
  std::vector<size_t> asked;
  const std::function<Pose(size_t)> truth = [&](size_t i) {
    asked.push_back(i);
    return *est_->ground_truth->At(est_->scans[i].stamp);
  };
  auto overridden = BuildMap(est_cache, some, 0.25, &truth);
  auto from_gt = BuildMap(gt_cache, some, 0.25);
  ASSERT_TRUE(overridden.ok() && from_gt.ok());
  EXPECT_EQ(asked, some);  // once per scan, in order
  ASSERT_EQ(overridden->size(), from_gt->size());
  EXPECT_EQ(overridden->points, from_gt->points);
}

TEST_F(SimulatedSession, BadOptionsAreInvalidArgumentsNamingTheField) {
  ScanCache cache(*est_);
  const auto expect_bad = [&](const AggregateOptions& o, const std::string& field) {
    EXPECT_EQ(o.Validate().code(), StatusCode::kInvalidArgument) << field;
    auto r = AggregateScans(cache, MiddleTime(), o, AggregateFrame::kMiddleScan);
    EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument) << field;
    EXPECT_NE(r.status().message().find(field), std::string::npos) << r.status().message();
  };
  EXPECT_TRUE(AggregateOptions{}.Validate().ok());
  AggregateOptions o;
  o.radius = -1;
  expect_bad(o, "radius");
  o = {};
  o.radius = 20000;
  expect_bad(o, "radius");
  o = {};
  o.voxel = -0.1;
  expect_bad(o, "voxel");
  o = {};
  o.voxel = std::nan("");
  expect_bad(o, "voxel");
  o = {};
  o.crop.max_range = 0.0;
  expect_bad(o, "AggregateOptions.crop");
  o = {};
  o.crop.ego_half_extent.y() = -1.0;
  expect_bad(o, "ego_half_extent");
  o = {};
  o.max_time_offset_s = -1.0;
  expect_bad(o, "max_time_offset_s");

  ScanCacheOptions co;
  co.capacity = 0;
  ScanCache zero(*est_, co);
  auto r = zero.Get(0);
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(r.status().message().find("capacity"), std::string::npos) << r.status().message();
  auto agg = AggregateScans(zero, MiddleTime(), AggregateOptions{}, AggregateFrame::kMiddleScan);
  EXPECT_NE(agg.status().message().find("ScanCacheOptions.capacity"), std::string::npos);
  co = {};
  co.scan_voxel = -1.0;
  EXPECT_NE(co.Validate().message().find("scan_voxel"), std::string::npos);
  co = {};
  co.crop.max_range = -5.0;
  EXPECT_NE(co.Validate().message().find("ScanCacheOptions.crop"), std::string::npos);

  auto map = BuildMap(cache, {0}, std::nan(""));
  EXPECT_EQ(map.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(map.status().message().find("voxel"), std::string::npos);
  EXPECT_EQ(BuildMap(cache, {est_->scans.size()}, 0.1).status().code(), StatusCode::kOutOfRange);
  const std::function<Pose(size_t)> broken = [](size_t) {
    Pose T = Pose::Identity();
    T.translation().x() = std::nan("");
    return T;
  };
  auto bad_pose = BuildMap(cache, {0}, 0.1, &broken);
  EXPECT_EQ(bad_pose.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(bad_pose.status().message().find("pose_override"), std::string::npos);
}

// ---------------------------------------------------------------------------------------
// Hand-made sessions.

/// A session of `n` identical scans (a 0.5 m grid on x, y in [-3, 3] at z = 0 and 0.5) at
/// 10 Hz with a trajectory moving 1 m/s along x.
Session MakeGridSession(const fs::path& dir, size_t n) {
  Session s;
  s.root = dir;
  PointCloud grid;
  for (double x = -3; x <= 3 + 1e-9; x += 0.5)
    for (double y = -3; y <= 3 + 1e-9; y += 0.5)
      for (double z : {0.0, 0.5}) {
        grid.points.emplace_back(static_cast<float>(x), static_cast<float>(y), static_cast<float>(z));
        grid.intensity.push_back(static_cast<float>(x + y));
      }
  constexpr TimeNs kT0 = 1'700'000'000'000'000'000;
  for (size_t i = 0; i < n; ++i) {
    const TimeNs t = kT0 + static_cast<TimeNs>(i) * 100'000'000;
    const fs::path file = dir / (std::to_string(t) + ".bin");
    EXPECT_TRUE(WriteKittiBin(file, grid).ok());
    s.scans.push_back({t, file});
    s.trajectory.stamps.push_back(t);
    s.trajectory.poses.push_back(MakePose(Eigen::Vector3d(0.1 * static_cast<double>(i), 0, 0), 0, 0, 0));
  }
  return s;
}

TEST(ScanCacheCrop, RemovesEveryPointInsideTheOneMetreBox) {
  const fs::path dir = TempDir("grid");
  const Session s = MakeGridSession(dir, 5);
  auto raw = s.LoadScan(0);
  ASSERT_TRUE(raw.ok());
  const auto inside = static_cast<size_t>(
      std::count_if(raw->points.begin(), raw->points.end(), [](const auto& p) { return InsideBox(p, 1.0); }));
  ASSERT_GT(inside, 0u);  // x, y in {-0.5, 0, 0.5}, z in {0, 0.5}: 18 points
  ScanCache cache(s);
  auto cropped = cache.Get(0);
  ASSERT_TRUE(cropped.ok()) << cropped.status().ToString();
  EXPECT_EQ((*cropped)->size(), raw->size() - inside);
  EXPECT_EQ((*cropped)->intensity.size(), (*cropped)->size());
  for (const auto& p : (*cropped)->points) EXPECT_FALSE(InsideBox(p, 1.0));

  ScanCacheOptions none;
  none.crop.ego_half_extent.setZero();
  ScanCache keep_all(s, none);
  EXPECT_EQ((*keep_all.Get(0))->size(), raw->size());

  ScanCacheOptions reduced;
  reduced.scan_voxel = 1.0;
  ScanCache coarse(s, reduced);
  EXPECT_LT((*coarse.Get(0))->size(), (*cropped)->size());
  fs::remove_all(dir);
}

TEST(AggregateCrop, AStricterAggregateCropIsAppliedOnTopOfTheCache) {
  const fs::path dir = TempDir("grid_crop");
  const Session s = MakeGridSession(dir, 5);
  ScanCache cache(s);
  AggregateOptions o;
  o.voxel = 0.0;
  o.radius = 0;
  o.crop.ego_half_extent = Eigen::Vector3d::Constant(2.0);
  auto agg = AggregateScans(cache, s.scans[2].stamp, o, AggregateFrame::kMiddleScan);
  ASSERT_TRUE(agg.ok()) << agg.status().ToString();
  ASSERT_FALSE(agg->cloud.empty());
  for (const auto& p : agg->cloud.points) EXPECT_FALSE(InsideBox(p, 2.0));
  // Eq. 4.4 on a 0.1 m/s-per-scan trajectory: scan 2 +- 1 lands 0.1 m either side.
  o.crop = CropOptions{};
  o.radius = 1;
  auto three = AggregateScans(cache, s.scans[2].stamp, o, AggregateFrame::kMiddleScan);
  ASSERT_TRUE(three.ok());
  const size_t per_scan = (*cache.Get(2))->size();
  ASSERT_EQ(three->cloud.size(), 3 * per_scan);
  EXPECT_TRUE(three->cloud.points[0].isApprox((*cache.Get(1))->points[0] - Eigen::Vector3f(0.1f, 0, 0)));
  EXPECT_TRUE(three->cloud.points[2 * per_scan].isApprox((*cache.Get(3))->points[0] + Eigen::Vector3f(0.1f, 0, 0)));
  EXPECT_EQ(three->cloud.intensity.size(), three->cloud.size());
  fs::remove_all(dir);
}

TEST(ScanCacheErrors, LoadErrorsAreReportedAndNotCached) {
  const fs::path dir = TempDir("broken");
  Session s = MakeGridSession(dir, 3);
  fs::remove(s.scans[1].path);
  ScanCache cache(s);
  auto missing = cache.Get(1);
  ASSERT_FALSE(missing.ok());
  EXPECT_NE(missing.status().message().find("scan 1"), std::string::npos) << missing.status().message();
  EXPECT_EQ(cache.stats().load_errors, 1u);
  EXPECT_EQ(cache.stats().cached, 0u);
  EXPECT_FALSE(cache.Get(1).ok());
  EXPECT_EQ(cache.stats().misses, 2u);  // retried, not served from the cache
  auto agg = AggregateScans(cache, s.scans[0].stamp, AggregateOptions{}, AggregateFrame::kMiddleScan);
  EXPECT_FALSE(agg.ok());
  EXPECT_NE(agg.status().message().find("AggregateScans"), std::string::npos);

  Session no_trajectory = s;
  no_trajectory.trajectory = Trajectory{};
  ScanCache empty(no_trajectory);
  EXPECT_EQ(AggregateScans(empty, s.scans[0].stamp, AggregateOptions{}, AggregateFrame::kWorld).status().code(),
            StatusCode::kFailedPrecondition);
  fs::remove_all(dir);
}

}  // namespace
}  // namespace vlma
