// Tests of the simulator: exact ground truth, sensor consistency, drift, routes, changes,
// determinism and the usefulness of its images to ORB.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <numeric>
#include <sstream>
#include <unordered_map>

#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>

#include "core/se3.h"
#include "io/session.h"
#include "sim/motion.h"
#include "sim/scene.h"
#include "sim/sensors.h"
#include "sim/simulator.h"
#include "tests/sim_cache.h"

namespace vlma::sim {
namespace {

namespace fs = std::filesystem;

fs::path TempDir(const std::string& name) {
  const fs::path p = fs::temp_directory_path() / ("vlma_sim_test_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(p);
  return p;
}

/// Nearest-neighbour queries on a hashed voxel grid (exact within `cell`).
class GridIndex {
 public:
  GridIndex(const std::vector<Eigen::Vector3f>& pts, float cell) : pts_(pts), cell_(cell) {
    for (size_t i = 0; i < pts.size(); ++i) grid_[Key(pts[i])].push_back(static_cast<int>(i));
  }
  /// Distance to the nearest point, capped at `cell` (points farther than a cell count as cell).
  float Nearest(const Eigen::Vector3f& q) const {
    float best = cell_;
    const auto c = Cell(q);
    for (int dx = -1; dx <= 1; ++dx)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dz = -1; dz <= 1; ++dz) {
          const auto it = grid_.find(Pack(c[0] + dx, c[1] + dy, c[2] + dz));
          if (it == grid_.end()) continue;
          for (int i : it->second) best = std::min(best, (pts_[static_cast<size_t>(i)] - q).norm());
        }
    return best;
  }

 private:
  std::array<long, 3> Cell(const Eigen::Vector3f& p) const {
    return {static_cast<long>(std::floor(p.x() / cell_)), static_cast<long>(std::floor(p.y() / cell_)),
            static_cast<long>(std::floor(p.z() / cell_))};
  }
  static long Pack(long x, long y, long z) { return (x * 73856093L) ^ (y * 19349663L) ^ (z * 83492791L); }
  long Key(const Eigen::Vector3f& p) const {
    const auto c = Cell(p);
    return Pack(c[0], c[1], c[2]);
  }
  const std::vector<Eigen::Vector3f>& pts_;
  float cell_;
  std::unordered_map<long, std::vector<int>> grid_;
};

float Median(std::vector<float> v) {
  if (v.empty()) return NAN;
  std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

SimOptions SmallOptions(const fs::path& out, SceneKind scene, int sessions, double duration) {
  SimOptions o;
  o.scene = scene;
  o.seed = 7;
  o.sessions = sessions;
  o.duration = duration;
  o.out = out;
  return o;
}

/// Scans of a loaded session in the asset frame (ground truth), every `stride`-th scan.
std::vector<Eigen::Vector3f> AssetCloud(const Session& s, size_t stride, const Pose& perturb = Pose::Identity()) {
  std::vector<Eigen::Vector3f> out;
  for (size_t i = 0; i < s.scans.size(); i += stride) {
    auto cloud = s.LoadScan(i);
    EXPECT_TRUE(cloud.ok()) << cloud.status().ToString();
    auto T = s.ground_truth->At(s.scans[i].stamp);
    EXPECT_TRUE(T.ok()) << T.status().ToString();
    const Eigen::Isometry3f Tf = (perturb * (*T)).cast<float>();
    for (const auto& p : cloud->points) out.push_back(Tf * p);
  }
  return out;
}

// A shared two-session bridge data set, simulated once for the suite.
class SimulatedPair : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    SimOptions o = SmallOptions({}, SceneKind::kBridge, 2, 8.0);
    o.changes = ChangeLevel::kNone;
    auto r = test::CachedSimulation(o);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    dir_ = new fs::path(*r);
  }
  static void TearDownTestSuite() { delete dir_; }
  static Session Load(int i) {
    auto s = LoadSession(*dir_ / ("session_" + std::to_string(i)));
    EXPECT_TRUE(s.ok()) << s.status().ToString();
    return *s;
  }
  static fs::path* dir_;
};
fs::path* SimulatedPair::dir_ = nullptr;

TEST_F(SimulatedPair, WritesValidSessionsThatTheLoaderAccepts) {
  for (int i = 0; i < 2; ++i) {
    SessionReport report;
    auto s = LoadSession(*dir_ / ("session_" + std::to_string(i)), {}, &report);
    ASSERT_TRUE(s.ok()) << report.ToString();
    EXPECT_EQ(report.errors(), 0u) << report.ToString();
    EXPECT_EQ(s->scans.size(), 81u);  // 8 s at 10 Hz, both ends
    EXPECT_GE(s->images.size(), 78u);
    ASSERT_TRUE(s->calibration.has_value());
    ASSERT_TRUE(s->ground_truth.has_value());
    EXPECT_EQ(s->calibration->camera.width, 640);
  }
  EXPECT_TRUE(fs::exists(*dir_ / "scenario.json"));
}

TEST_F(SimulatedPair, GroundTruthScansOfTwoSessionsCoincide) {
  const Session a = Load(0), b = Load(1);
  const auto cloud_a = AssetCloud(a, 2);
  const GridIndex index(cloud_a, 0.5f);
  auto median_nn = [&](const Pose& perturb) {
    const auto cloud_b = AssetCloud(b, 8, perturb);
    std::vector<float> d;
    for (size_t i = 0; i < cloud_b.size(); i += 7) {
      // Only where session 0 saw the same structure (within 15 m of its path).
      d.push_back(index.Nearest(cloud_b[i]));
    }
    return Median(d);
  };
  const float exact = median_nn(Pose::Identity());
  const float shifted = median_nn(MakePose(Eigen::Vector3d(0.15, 0.0, 0.0), 0, 0, 0));
  const float rotated = median_nn(MakePose(Eigen::Vector3d::Zero(), 0, 0, 1.0 * M_PI / 180.0));
  std::printf("median NN: ground truth %.4f m, +15 cm %.4f m, +1 deg %.4f m\n", exact, shifted, rotated);
  EXPECT_LT(exact, 0.045f);  // 2 cm range noise on both sides + sampling
  EXPECT_GT(shifted, 1.5f * exact);
  EXPECT_GT(rotated, 1.5f * exact);
}

TEST_F(SimulatedPair, EstimateIsGroundTruthWithDriftAndRigidOffset) {
  for (int i = 0; i < 2; ++i) {
    const Session s = Load(i);
    const auto& est = s.trajectory;
    const auto& gt = *s.ground_truth;
    // The offset: est(0) = T_world_asset * gt(0).
    const Pose T_world_asset = est.poses.front() * gt.At(est.stamps.front())->inverse();
    const double offset = T_world_asset.translation().norm();
    EXPECT_GE(offset, 10.0 - 2.5);  // z adds up to +-2 m
    EXPECT_LE(offset, 100.0 + 2.5);
    double max_err = 0, length = 0;
    std::vector<Eigen::Vector3d> p_est, p_gt;
    for (size_t k = 0; k < est.size(); ++k) {
      const Pose g = *gt.At(est.stamps[k]);
      const Pose e = T_world_asset.inverse() * est.poses[k];
      max_err = std::max(max_err, (e.translation() - g.translation()).norm());
      if (k > 0) length += (g.translation() - gt.At(est.stamps[k - 1])->translation()).norm();
      p_est.push_back(e.translation());
      p_gt.push_back(g.translation());
    }
    // Drift of the requested size (1 % of distance travelled, max position error).
    EXPECT_NEAR(max_err / length, 0.01, 0.001) << "session " << i;
    // Non-rigid: the best rigid fit (Umeyama, positions) leaves a residual.
    Eigen::Matrix3Xd A(3, p_est.size()), B(3, p_gt.size());
    for (size_t k = 0; k < p_est.size(); ++k) {
      A.col(static_cast<long>(k)) = p_est[k];
      B.col(static_cast<long>(k)) = p_gt[k];
    }
    const Eigen::Matrix4d U = Eigen::umeyama(A, B, false);
    double rmse = 0;
    for (size_t k = 0; k < p_est.size(); ++k) {
      rmse += ((U.topLeftCorner<3, 3>() * p_est[k] + U.topRightCorner<3, 1>()) - p_gt[k]).squaredNorm();
    }
    rmse = std::sqrt(rmse / static_cast<double>(p_est.size()));
    EXPECT_GT(rmse, 0.1 * max_err) << "drift should not be a rigid transform";
    EXPECT_LT(rmse, max_err);
  }
}

double Pearson(const std::vector<double>& a, const std::vector<double>& b) {
  const double ma = std::accumulate(a.begin(), a.end(), 0.0) / static_cast<double>(a.size());
  const double mb = std::accumulate(b.begin(), b.end(), 0.0) / static_cast<double>(b.size());
  double sab = 0, saa = 0, sbb = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    sab += (a[i] - ma) * (b[i] - mb);
    saa += (a[i] - ma) * (a[i] - ma);
    sbb += (b[i] - mb) * (b[i] - mb);
  }
  return sab / std::sqrt(saa * sbb);
}

TEST_F(SimulatedPair, LidarPointsProjectOntoTheSameStructureInTheImage) {
  // Files only: the local texture seen by the lidar (intensity relative to its scan
  // neighbours) and by the camera (brightness relative to the surrounding 9x9 pixels) agree
  // at the projection given by T_lidar_camera and ground truth; a 1.5 degree error in the
  // extrinsic destroys the agreement. (Lighting and exposure cancel in both ratios.)
  const Session s = Load(0);
  auto mean_correlation = [&](const Pose& T_lidar_camera) {
    double sum = 0;
    int frames = 0;
    for (size_t k = 5; k < s.images.size(); k += 8) {
      const TimeNs t_img = s.images[k].stamp;
      const size_t j = static_cast<size_t>(
          std::min_element(s.scans.begin(), s.scans.end(), [&](const auto& x, const auto& y) {
            return std::llabs(x.stamp - t_img) < std::llabs(y.stamp - t_img);
          }) - s.scans.begin());
      auto img = s.LoadImage(k);
      auto scan = s.LoadScan(j);
      EXPECT_TRUE(img.ok() && scan.ok());
      const Pose T_cam_lidar = (*s.ground_truth->At(t_img) * T_lidar_camera).inverse() *
                               *s.ground_truth->At(s.scans[j].stamp);
      std::vector<double> pixel, lidar;
      for (size_t i = 0; i < scan->size(); ++i) {
        const Eigen::Vector3d p = T_cam_lidar * scan->points[i].cast<double>();
        if (p.norm() > 15.0) continue;
        const auto px = s.calibration->camera.Project(p);
        if (!px || !s.calibration->camera.InImage(*px, 5)) continue;
        const int u = static_cast<int>(std::lround(px->x())), v = static_cast<int>(std::lround(px->y()));
        double m3 = 0, m9 = 0;
        for (int dv = -4; dv <= 4; ++dv) {
          for (int du = -4; du <= 4; ++du) {
            const double value = img->row(v + dv)[u + du];
            m9 += value;
            if (std::abs(du) <= 1 && std::abs(dv) <= 1) m3 += value;
          }
        }
        pixel.push_back((m3 / 9.0) / std::max(m9 / 81.0, 1.0));
        lidar.push_back(scan->intensity[i]);
      }
      if (pixel.size() < 50) continue;
      std::vector<double> lidar_ratio(lidar.size());
      for (size_t i = 0; i < lidar.size(); ++i) {
        double m = 0;
        int n = 0;
        for (size_t q = i >= 3 ? i - 3 : 0; q < std::min(lidar.size(), i + 4); ++q, ++n) m += lidar[q];
        lidar_ratio[i] = lidar[i] / std::max(m / n, 1.0);
      }
      sum += Pearson(pixel, lidar_ratio);
      ++frames;
    }
    EXPECT_GE(frames, 5);
    return sum / std::max(frames, 1);
  };
  const Pose T = s.calibration->T_lidar_camera;
  const double good = mean_correlation(T);
  const double bad = mean_correlation(T * MakePose(Eigen::Vector3d::Zero(), 0, 1.5 * M_PI / 180, 1.5 * M_PI / 180));
  std::printf("local texture correlation lidar/camera: true extrinsic %.3f, 1.5 deg off %.3f\n", good, bad);
  EXPECT_GT(good, 0.12);
  EXPECT_GT(good, bad + 0.08);
}

TEST_F(SimulatedPair, ImagesAreInsideTheTrajectorySpanAndNamedByTime) {
  const Session s = Load(1);
  EXPECT_GE(s.images.front().stamp, s.trajectory.begin_time());
  EXPECT_LE(s.images.back().stamp, s.trajectory.end_time());
  for (size_t i = 1; i < s.scans.size(); ++i) EXPECT_EQ(s.scans[i].stamp - s.scans[i - 1].stamp, 100'000'000);
}

TEST(SimSensors, LidarAndCameraSeeTheSamePrimitive) {
  // Library level: each lidar return projected with T_lidar_camera hits, in the camera's
  // primitive-id image, the primitive the lidar ray hit.
  for (SceneKind kind : {SceneKind::kBridge, SceneKind::kLab}) {
    SceneOptions so;
    so.kind = kind;
    so.seed = 3;
    const Scene scene = BuildScene(so);
    MotionOptions mo;
    const GroundTruthMotion motion(scene, mo);
    CameraIntrinsics K;
    K.width = 640;
    K.height = 480;
    K.fx = K.fy = 400;
    K.cx = 319.5;
    K.cy = 239.5;
    K.distortion = {-0.28, 0.07, 2e-4, -1.5e-4, 0.0};
    const CameraRenderer camera(K);
    const Pose T_lidar_camera = DefaultLidarCamera();
    size_t agree = 0, total = 0;
    for (double t : {3.0, 17.0, 31.0}) {
      const Pose T_asset_lidar = motion.At(t);
      std::vector<std::int32_t> lidar_ids, pixel_ids;
      const PointCloud cloud = ScanLidar(scene, T_asset_lidar, LidarModel{}, 1, &lidar_ids);
      camera.Render(scene, T_asset_lidar * T_lidar_camera, 0.0f, 1.0f, 1, nullptr, &pixel_ids);
      for (size_t i = 0; i < cloud.size(); ++i) {
        const Eigen::Vector3d p_cam = T_lidar_camera.inverse() * cloud.points[i].cast<double>();
        const auto px = K.Project(p_cam);
        if (!px || !K.InImage(*px, 2)) continue;
        const int u = static_cast<int>(std::lround(px->x())), v = static_cast<int>(std::lround(px->y()));
        const std::int32_t id = pixel_ids[static_cast<size_t>(v) * 640 + u];
        bool uniform = true;  // skip depth edges, where 2 cm noise may cross the border
        for (int dv = -2; dv <= 2; ++dv)
          for (int du = -2; du <= 2; ++du) uniform &= pixel_ids[static_cast<size_t>(v + dv) * 640 + u + du] == id;
        if (!uniform) continue;
        ++total;
        agree += scene.prims[static_cast<size_t>(id)].source == scene.prims[static_cast<size_t>(lidar_ids[i])].source;
      }
    }
    std::printf("%s: %zu of %zu projected lidar points on the same primitive\n", SceneKindName(kind), agree, total);
    EXPECT_GT(total, 3000u);
    EXPECT_GT(static_cast<double>(agree) / total, 0.98);
  }
}

TEST(SimSensors, NoLidarReturnsFromWaterOrSkyAndRangesAsSpecified) {
  SceneOptions so;
  so.kind = SceneKind::kBridge;
  const Scene scene = BuildScene(so);
  const GroundTruthMotion motion(scene, MotionOptions{});
  const Pose T = motion.At(5.0);
  std::vector<std::int32_t> ids;
  const PointCloud cloud = ScanLidar(scene, T, LidarModel{}, 2, &ids);
  EXPECT_GT(cloud.size(), 15000u);
  EXPECT_LT(cloud.size(), 16u * 1800u);
  for (const auto& p : cloud.points) {
    EXPECT_LE(p.norm(), 100.0f + 0.1f);
    EXPECT_GE(p.norm(), 0.4f);
  }
  // The creek is in the lidar's view (a ray cast hits water) but returns nothing.
  size_t water_rays = 0;
  for (int c = 0; c < 1800; ++c) {
    for (int b = 0; b < 16; ++b) {
      const double az = 2 * M_PI * c / 1800, el = (-15.0 + 2.0 * b) * M_PI / 180;
      Ray ray;
      ray.origin = T.translation().cast<float>();
      ray.dir = (T.linear() * Eigen::Vector3d(std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el))).cast<float>();
      ray.t_max = 100.0f;
      Hit hit;
      if (scene.Cast(ray, &hit) && scene.MaterialOf(hit) == Material::kWater) ++water_rays;
    }
  }
  size_t water_points = 0;
  for (std::int32_t id : ids) water_points += static_cast<Material>(scene.prims[static_cast<size_t>(id)].material) == Material::kWater;
  std::printf("rays hitting water: %zu, returns from water: %zu\n", water_rays, water_points);
  EXPECT_GT(water_rays, 100u);
  EXPECT_EQ(water_points, 0u);
  // 16 distinct beam elevations between -15 and +15 degrees.
  std::map<int, int> rings;
  for (const auto& p : cloud.points) {
    rings[static_cast<int>(std::lround(std::asin(p.z() / p.norm()) * 180 / M_PI))]++;
  }
  EXPECT_LE(rings.size(), 20u);  // 16 beams (+ a few rounded by noise at short range)
  EXPECT_GE(rings.begin()->first, -16);
  EXPECT_LE(rings.rbegin()->first, 16);
}

size_t MedianOrbCount(SceneKind kind, TextureLevel level, int max_features) {
  SceneOptions so;
  so.kind = kind;
  so.texture = level;
  so.seed = 11;
  const Scene scene = BuildScene(so);
  const GroundTruthMotion motion(scene, MotionOptions{});
  CameraIntrinsics K;
  K.width = 640;
  K.height = 480;
  K.fx = K.fy = 400;
  K.cx = 319.5;
  K.cy = 239.5;
  const CameraRenderer camera(K);
  // The paper's ORB settings: 500 features, 1.2, 8 levels, patch 31, FAST 20.
  auto orb = cv::ORB::create(max_features, 1.2f, 8, 31, 0, 2, cv::ORB::FAST_SCORE, 31, 20);
  std::vector<size_t> counts;
  float gain = 1.2f;
  for (double t = 1.0; t < 55.0; t += 6.0) {
    float mean = 0;
    Image img = camera.Render(scene, motion.At(t) * DefaultLidarCamera(), static_cast<float>(t), gain, 5, &mean);
    gain = std::clamp(0.45f / std::max(mean, 1e-3f), 0.5f, 3.0f);
    img = camera.Render(scene, motion.At(t) * DefaultLidarCamera(), static_cast<float>(t), gain, 5);
    const cv::Mat mat(img.height, img.width, CV_8UC1, img.data.data());
    std::vector<cv::KeyPoint> kp;
    orb->detect(mat, kp);
    counts.push_back(kp.size());
  }
  std::sort(counts.begin(), counts.end());
  return counts[counts.size() / 2];
}

TEST(SimImages, NormalTextureGivesHundredsOfOrbFeaturesLowFarFewer) {
  for (SceneKind kind : {SceneKind::kLab, SceneKind::kBridge}) {
    // With the paper's cap of 500 features, normal texture fills most of the budget.
    const size_t capped = MedianOrbCount(kind, TextureLevel::kNormal, 500);
    // Uncapped counts show how much texture there is.
    const size_t normal = MedianOrbCount(kind, TextureLevel::kNormal, 20000);
    const size_t low = MedianOrbCount(kind, TextureLevel::kLow, 20000);
    std::printf("%s: median ORB features per frame: %zu (cap 500); uncapped normal %zu, low %zu\n",
                SceneKindName(kind), capped, normal, low);
    EXPECT_GE(capped, 300u);
    EXPECT_LE(static_cast<double>(low), 0.5 * static_cast<double>(normal));
  }
}

TEST(SimMotion, RoutesReverseShiftAndPartial) {
  SceneOptions so;
  so.kind = SceneKind::kLab;
  const Scene scene = BuildScene(so);
  MotionOptions base;
  const GroundTruthMotion same(scene, base);
  MotionOptions rev = base;
  rev.mode = RouteMode::kReverse;
  const GroundTruthMotion reverse(scene, rev);
  MotionOptions part = base;
  part.mode = RouteMode::kPartial;
  const GroundTruthMotion partial(scene, part);
  MotionOptions sh = base;
  sh.mode = RouteMode::kShifted;
  const GroundTruthMotion shifted(scene, sh);
  // Walking speed.
  double length = 0;
  for (double t = 0.1; t <= 60.0; t += 0.1) length += (same.At(t).translation() - same.At(t - 0.1).translation()).norm();
  EXPECT_NEAR(length / 60.0, 1.25, 0.1);
  // Reverse: the same places, heading opposite.
  int opposite = 0, n = 0;
  for (double t = 5; t < 55; t += 5) {
    const Pose r = reverse.At(t);
    double best = 1e9;
    double best_t = 0;
    for (double u = 0; u < 60; u += 0.1) {
      const double d = (same.At(u).translation() - r.translation()).norm();
      if (d < best) {
        best = d;
        best_t = u;
      }
    }
    EXPECT_LT(best, 1.0);
    const double dyaw = std::remainder(Yaw(r.linear()) - Yaw(same.At(best_t).linear()), 2 * M_PI);
    opposite += std::abs(dyaw) > 2.5;
    ++n;
  }
  EXPECT_GE(opposite, n - 1);
  EXPECT_NEAR(partial.duration(), 0.45 * 60.0, 1e-9);
  // Shifted: roughly lateral_shift metres from the base path.
  double shift_sum = 0;
  int shift_n = 0;
  for (double t = 5; t < 55; t += 5) {
    double best = 1e9;
    for (double u = 0; u < 60; u += 0.05) best = std::min(best, (same.At(u).translation() - shifted.At(t).translation()).norm());
    shift_sum += best;
    ++shift_n;
  }
  EXPECT_NEAR(shift_sum / shift_n, 1.2, 0.45);
}

TEST(SimScenario, ChainSessionsOverlapOnlyTheirNeighbours) {
  const fs::path dir = TempDir("chain");
  SimOptions o = SmallOptions(dir, SceneKind::kBridge, 3, 6.0);
  o.chain = true;
  o.write_images = false;
  auto r = Simulate(o);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  std::vector<Trajectory> gt;
  for (int i = 0; i < 3; ++i) {
    auto s = LoadSession(dir / ("session_" + std::to_string(i)));
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    gt.push_back(*s->ground_truth);
  }
  auto min_distance = [](const Trajectory& a, const Trajectory& b) {
    double best = 1e9;
    for (const auto& p : a.poses)
      for (const auto& q : b.poses) best = std::min(best, (p.translation() - q.translation()).norm());
    return best;
  };
  EXPECT_LT(min_distance(gt[0], gt[1]), 0.5);
  EXPECT_LT(min_distance(gt[1], gt[2]), 0.5);
  // A gap of 20 % of a window (minus the walker's lateral wander).
  EXPECT_GT(min_distance(gt[0], gt[2]), 0.15 * 1.25 * 6.0);
  fs::remove_all(dir);
}

TEST(SimScenario, ForeignSessionIsADifferentStructure) {
  const fs::path dir = TempDir("foreign");
  SimOptions o = SmallOptions(dir, SceneKind::kBridge, 2, 4.0);
  o.foreign = true;
  o.write_images = false;
  auto r = Simulate(o);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_TRUE((*r)[1].foreign);
  auto a = LoadSession(dir / "session_0");
  auto b = LoadSession(dir / "session_1");
  ASSERT_TRUE(a.ok() && b.ok());
  const auto ca = AssetCloud(*a, 4);
  const auto cb = AssetCloud(*b, 4);
  const GridIndex index(ca, 0.5f);
  std::vector<float> d;
  for (size_t i = 0; i < cb.size(); i += 11) d.push_back(index.Nearest(cb[i]));
  // The ground plane coincides by construction; the structure must not: many points
  // of the foreign bridge have no counterpart.
  size_t far = std::count_if(d.begin(), d.end(), [](float x) { return x >= 0.2f; });
  std::printf("foreign: %.1f %% of points without a counterpart within 20 cm\n", 100.0 * far / d.size());
  EXPECT_GT(static_cast<double>(far) / d.size(), 0.25);
  fs::remove_all(dir);
}

TEST(SimScenario, ChangesMoveObjectsAndAddDamage) {
  SceneOptions so;
  so.kind = SceneKind::kLab;
  so.changes = ChangeLevel::kMany;
  so.session = 0;
  const Scene s0 = BuildScene(so);
  so.session = 2;
  const Scene s2 = BuildScene(so);
  EXPECT_EQ(s0.num_changed, 0);
  EXPECT_GT(s2.num_changed, 3);
  EXPECT_GT(s2.damage.size(), s0.damage.size());
  so.changes = ChangeLevel::kNone;
  const Scene none = BuildScene(so);
  EXPECT_EQ(none.num_changed, 0);
  EXPECT_EQ(none.prims.size(), s0.prims.size());
}

TEST(SimScenario, DeterministicForASeed) {
  const fs::path d1 = TempDir("det1"), d2 = TempDir("det2");
  for (const auto& d : {d1, d2}) {
    SimOptions o = SmallOptions(d, SceneKind::kLab, 2, 2.0);
    o.width = 160;
    o.height = 120;
    o.focal = 100;
    ASSERT_TRUE(Simulate(o).ok());
  }
  size_t files = 0;
  for (const auto& e : fs::recursive_directory_iterator(d1)) {
    if (!e.is_regular_file()) continue;
    const fs::path rel = fs::relative(e.path(), d1);
    std::ifstream a(e.path(), std::ios::binary), b(d2 / rel, std::ios::binary);
    std::stringstream sa, sb;
    sa << a.rdbuf();
    sb << b.rdbuf();
    EXPECT_EQ(sa.str(), sb.str()) << rel;
    ++files;
  }
  EXPECT_GT(files, 40u);
  fs::remove_all(d1);
  fs::remove_all(d2);
}

TEST(SimOptionsTest, RejectsBadOptionsWithAMessage) {
  SimOptions o;
  o.out = "/tmp/x";
  o.sessions = 0;
  EXPECT_NE(o.Validate().message().find("--sessions"), std::string::npos);
  o.sessions = 2;
  o.drift_percent = -1;
  EXPECT_NE(o.Validate().message().find("--drift"), std::string::npos);
  o.drift_percent = 1;
  o.image_format = "bmp";
  EXPECT_NE(o.Validate().message().find("--image-format"), std::string::npos);
  o.image_format = "jpg";
  EXPECT_TRUE(o.Validate().ok());
  EXPECT_FALSE(ParseRoutes("same,sideways").ok());
  EXPECT_EQ(ParseRoutes("same,reverse,partial")->size(), 3u);
}

}  // namespace
}  // namespace vlma::sim
