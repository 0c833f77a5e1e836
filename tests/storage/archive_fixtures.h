#pragma once
// Fixtures of the storage tests (storage_test.cpp, archive_security_test.cpp): temporary
// directories, raw SQLite access, and small but complete sessions, features, vocabularies.

#include <sqlite3.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "align/spline.h"
#include "core/se3.h"
#include "storage/archive.h"
#include "storage/scan_codec.h"
#include "synthetic_scan.h"

namespace vlma::storage_test {

namespace fs = std::filesystem;


/// A unique temporary directory, removed with everything in it.
class TempDir {
 public:
  TempDir() {
    static std::atomic<int> counter{0};
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    const std::string test = info != nullptr ? std::string(info->name()) : "x";
    const auto now = std::chrono::steady_clock::now().time_since_epoch().count();
    path_ = fs::temp_directory_path() /
            ("vlma_storage_" + test + "_" + std::to_string(::getpid()) + "_" + std::to_string(counter++) + "_" +
             std::to_string(now));
    fs::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path_, ec);
  }
  const fs::path& path() const { return path_; }
  fs::path db() const { return path_ / "archive.db"; }

 private:
  fs::path path_;
};

inline std::unique_ptr<Archive> OpenOrDie(const fs::path& path, const ArchiveOptions& options = {}) {
  auto archive = Archive::Open(path, options);
  EXPECT_TRUE(archive.ok()) << archive.status().ToString();
  return archive.ok() ? std::move(archive).value() : nullptr;
}

/// Raw SQLite access for what the API must not offer (old layouts, damage, row counts).
class RawDb {
 public:
  explicit RawDb(const fs::path& path) {
    EXPECT_EQ(sqlite3_open(path.c_str(), &db_), SQLITE_OK);
    sqlite3_busy_timeout(db_, 5000);
  }
  ~RawDb() { sqlite3_close(db_); }
  void Exec(const std::string& sql) {
    char* error = nullptr;
    EXPECT_EQ(sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &error), SQLITE_OK) << (error ? error : "") << " in " << sql;
    sqlite3_free(error);
  }
  std::int64_t Int(const std::string& sql) {
    sqlite3_stmt* stmt = nullptr;
    EXPECT_EQ(sqlite3_prepare_v2(db_, sql.c_str(), -1, &stmt, nullptr), SQLITE_OK) << sqlite3_errmsg(db_);
    std::int64_t v = -1;
    if (stmt != nullptr && sqlite3_step(stmt) == SQLITE_ROW) v = sqlite3_column_int64(stmt, 0);
    sqlite3_finalize(stmt);
    return v;
  }
  void SetBlob(const std::string& sql, const std::vector<std::uint8_t>& blob) {
    sqlite3_stmt* stmt = nullptr;
    ASSERT_EQ(sqlite3_prepare_v2(db_, sql.c_str(), -1, &stmt, nullptr), SQLITE_OK) << sqlite3_errmsg(db_);
    sqlite3_bind_blob(stmt, 1, blob.data(), static_cast<int>(blob.size()), SQLITE_TRANSIENT);
    EXPECT_EQ(sqlite3_step(stmt), SQLITE_DONE) << sqlite3_errmsg(db_);
    sqlite3_finalize(stmt);
  }

 private:
  sqlite3* db_ = nullptr;
};

inline Pose PoseAt(double x, double y, double z, double yaw) { return MakePose(Eigen::Vector3d(x, y, z), 0.01, -0.02, yaw); }

/// n poses 0.1 s apart along x (with some yaw), T_world_lidar.
inline Trajectory MakeTrajectory(size_t n, TimeNs t0 = 1'700'000'000'000'000'000, double x0 = 0.0) {
  Trajectory t;
  for (size_t i = 0; i < n; ++i) {
    t.stamps.push_back(t0 + static_cast<TimeNs>(i) * 100'000'000);
    t.poses.push_back(PoseAt(x0 + 0.5 * static_cast<double>(i), 0.1 * std::sin(0.3 * static_cast<double>(i)), 0.05,
                             0.01 * static_cast<double>(i)));
  }
  return t;
}

inline Features MakeFeatures(size_t n, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(0.0f, 640.0f);
  std::uniform_int_distribution<int> byte(0, 255);
  Features f;
  for (size_t i = 0; i < n; ++i) {
    Keypoint k;
    k.x = u(rng);
    k.y = u(rng) * 0.75f;
    k.size = 31.0f * (1.0f + 0.2f * static_cast<float>(i % 8));
    k.angle = u(rng) * 0.5f;
    k.response = u(rng) * 1e-4f;
    k.octave = static_cast<int>(i % 8);
    f.keypoints.push_back(k);
    Descriptor d{};
    for (auto& b : d) b = static_cast<std::uint8_t>(byte(rng));
    f.descriptors.push_back(d);
  }
  return f;
}

inline BowVector MakeBow(unsigned seed) {
  BowVector bow;
  for (WordId w = seed % 3; w < 60; w += 3 + seed % 4) bow.emplace_back(w, 1.0 / (1.0 + w));
  return bow;
}

inline Eigen::MatrixXf MakeScanContextMatrix(unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(0.0f, 8.0f);
  Eigen::MatrixXf m = Eigen::MatrixXf::Zero(20, 60);
  for (Eigen::Index i = 0; i < m.size(); ++i) m.data()[i] = (i % 7 == 0) ? 0.0f : u(rng);
  return m;
}

inline std::vector<std::uint8_t> MakeVocabularyBytes(std::uint64_t seed = 1) {
  std::vector<std::vector<Descriptor>> images;
  for (unsigned i = 0; i < 4; ++i) images.push_back(MakeFeatures(40, 100 + i).descriptors);
  VocabularyOptions options;
  options.branching = 3;
  options.depth = 2;
  options.seed = seed;
  auto vocabulary = Vocabulary::Train(images, options);
  EXPECT_TRUE(vocabulary.ok()) << vocabulary.status().ToString();
  return vocabulary->Serialize();
}

inline Calibration MakeCalibration() {
  Calibration c;
  c.camera_name = "cam_left";
  c.camera.model = CameraModel::kFisheye;
  c.camera.width = 1280;
  c.camera.height = 960;
  c.camera.fx = 610.25;
  c.camera.fy = 611.5;
  c.camera.cx = 640.125;
  c.camera.cy = 479.75;
  c.camera.distortion = {0.01, -0.002, 0.0003, -0.00004, 0.0};
  c.T_lidar_camera = PoseAt(0.1, -0.05, -0.2, 1.2);
  return c;
}

/// A small scan: n points from the synthetic scan's first azimuth steps.
inline std::vector<std::uint8_t> SmallScanBlob(unsigned seed, int steps = 20) {
  auto blob = EncodeScan(SyntheticLidarScan(seed, 16, steps));
  EXPECT_TRUE(blob.ok());
  return *blob;
}

/// A session with `num_poses` poses, keyframes every 5th pose (every other one a reference
/// keyframe with ScanContext and thumbnail), and `num_scans` scans.
inline NewSession MakeSession(const std::string& name, size_t num_poses = 40, size_t num_scans = 8, double x0 = 0.0,
                       int scan_steps = 20) {
  NewSession s;
  s.name = name;
  s.metadata.asset = "bridge";
  s.metadata.capture_date = "2026-05-01";
  s.metadata.camera = "cam0";
  s.metadata.lidar = "vlp16";
  s.metadata.extra = {{"operator", "ada"}, {"weather", "rain"}};
  s.calibration = MakeCalibration();
  s.trajectory = MakeTrajectory(num_poses, 1'700'000'000'000'000'000, x0);
  for (size_t i = 0; i < num_poses; i += 5) {
    KeyframeRecord k;
    k.stamp = s.trajectory.stamps[i];
    k.T_world_lidar = s.trajectory.poses[i];
    k.reference = (i / 5) % 2 == 0;
    k.features = MakeFeatures(30 + i, static_cast<unsigned>(i));
    k.bow = MakeBow(static_cast<unsigned>(i));
    if (k.reference) {
      k.scancontext = ScanContextFromMatrix(MakeScanContextMatrix(static_cast<unsigned>(i)));
      k.thumbnail_jpeg = {0xFF, 0xD8, 0xFF, static_cast<std::uint8_t>(i), 0xFF, 0xD9};
    }
    s.keyframes.push_back(std::move(k));
  }
  for (size_t i = 0; i < num_scans; ++i) {
    s.scans.push_back({s.trajectory.stamps[0] + static_cast<TimeNs>(i) * 100'000'000,
                       SmallScanBlob(static_cast<unsigned>(i), scan_steps)});
  }
  return s;
}

inline void ExpectPoseNear(const Pose& a, const Pose& b, double tol = 1e-12) {
  EXPECT_LE((a.matrix() - b.matrix()).cwiseAbs().maxCoeff(), tol) << a.matrix() << "\nvs\n" << b.matrix();
}

/// "<prefix><a>_<b>" (appends instead of operator+ chains: GCC 12 -Wrestrict false positive).
inline std::string IndexedName(const char* prefix, int a, int b) {
  std::string name(prefix);
  name.append(std::to_string(a)).append("_").append(std::to_string(b));
  return name;
}

inline bool Contains(const Status& s, const std::string& what) { return s.message().find(what) != std::string::npos; }

/// A full alignment of `session` (keyframe poses shifted by `dx`).
inline AlignmentRecord MakeAlignment(const NewSession& session, std::int64_t reference_id, double dx, size_t num_matches) {
  AlignmentRecord a;
  a.state = AlignmentState::kAligned;
  a.message = "aligned with " + std::to_string(num_matches) + " matches";
  a.method = "vlma";
  const TimeNs t0 = session.trajectory.begin_time(), t1 = session.trajectory.end_time();
  const TimeNs dt = (t1 - t0) / 3;
  for (int k = 0; k < 6; ++k) {
    a.T_asset_session.knot_times.push_back(t0 + (k - 1) * dt);
    a.T_asset_session.control_poses.push_back(PoseAt(dx + 0.01 * k, 0.2, 0.0, 0.05));
  }
  a.T_asset_session.valid_begin = t0;
  a.T_asset_session.valid_end = t0 + 3 * dt;  // within [knot 1, knot M-2]
  auto spline = SE3Spline::FromParameters(a.T_asset_session);
  EXPECT_TRUE(spline.ok()) << spline.status().ToString();
  a.T_asset_session_samples.stamps = session.trajectory.stamps;
  for (TimeNs t : session.trajectory.stamps) a.T_asset_session_samples.poses.push_back(spline->Evaluate(t));
  for (size_t i = 0; i < session.trajectory.size(); ++i) {
    PoseSupport s;
    s.status = static_cast<SupportStatus>(i % 3);
    s.gap_s = i % 5 == 4 ? std::numeric_limits<double>::infinity() : 0.5 * static_cast<double>(i);
    if (i % 2 == 0) s.sigma_m = 0.01 * static_cast<double>(i);
    a.support.push_back(s);
  }
  RelativeTrajectory rel;
  rel.reference_session_id = reference_id;
  rel.T_reference_session.stamps = {t0, t0 + dt};
  rel.T_reference_session.poses = {PoseAt(dx, 0.2, 0, 0.05), PoseAt(dx + 0.01, 0.2, 0, 0.05)};
  a.relative.push_back(rel);
  for (size_t i = 0; i < num_matches; ++i) {
    StoredMatch m;
    m.reference_session_id = reference_id;
    MatchCandidate& c = m.candidate;
    c.target_time = t0 + static_cast<TimeNs>(i) * 1000;
    c.reference_time = t0 + static_cast<TimeNs>(i) * 2000;
    c.bow_score = 0.1 * static_cast<double>(i);
    c.lidar_retrieved = i % 2 == 1;
    c.verify_run = true;
    c.verified = i % 3 != 0;
    c.matches = 100 + i;
    c.inliers = 50 + i;
    c.inlier_ratio = 0.5;
    c.lpr_run = true;
    c.sc_distance = 0.12;
    c.sc_yaw_deg = -12.5;
    c.lpr_pass = true;
    c.registered = true;
    c.T_ref_target = PoseAt(dx, 0.1 * static_cast<double>(i), 0, 0.02);
    c.T_frame_target = PoseAt(dx + 1.0, 0.1 * static_cast<double>(i), 0.5, -0.02);
    c.reference = i % 2;
    c.reference_id = reference_id;
    c.gicp_iterations = 17;
    c.fitness_mean = 0.09;
    c.fitness_inlier_ratio = 0.97;
    c.fitness_pass = true;
    c.best_for_target = i % 2 == 0;
    c.filter_inlier = true;
    c.verdict = i % 2 == 0 ? "accepted" : "thinned";
    c.depth_votes = 40 + i;
    c.depth_agreeing = 30 + i;
    c.depth_guess = i % 2 == 1;
    c.guess_correction_m = 0.25 * static_cast<double>(i);
    a.matches.push_back(m);
  }
  a.quality.num_relative_poses = static_cast<int>(num_matches);
  a.quality.spline_rmse_m = 0.031;
  a.quality.spline_iterations = 12;
  a.quality.total_ms = 1234.5;
  a.quality.figures = {{"vpr_ms", 120.0}, {"gicp_ms", 800.25}};
  a.job_id = 77;
  for (size_t i = 0; i < session.keyframes.size(); ++i) {
    Pose T = session.keyframes[i].T_world_lidar;
    T.translation().x() += dx;
    a.keyframe_poses.push_back({static_cast<std::int64_t>(i), T});
  }
  return a;
}

struct TwoSessions {
  std::int64_t asset = 0, root = 0, target = 0;
  NewSession root_session, target_session;
};

inline TwoSessions InsertTwoSessions(Archive& archive) {
  TwoSessions t;
  t.asset = *archive.CreateAsset("bridge");
  t.root_session = MakeSession("root", 40, 2);
  t.root_session.defines_asset_frame = true;
  t.target_session = MakeSession("target", 40, 2, 100.0);
  t.root = *archive.InsertSession(t.asset, t.root_session);
  t.target = *archive.InsertSession(t.asset, t.target_session);
  return t;
}

/// Every field of two alignment records equal (trajectories to 1e-12).
inline void ExpectAlignmentEq(const AlignmentRecord& g, const AlignmentRecord& e) {
  EXPECT_EQ(g.state, e.state);
  EXPECT_EQ(g.message, e.message);
  EXPECT_EQ(g.method, e.method);
  EXPECT_EQ(g.job_id, e.job_id);
  EXPECT_EQ(g.T_asset_session.knot_times, e.T_asset_session.knot_times);
  EXPECT_EQ(g.T_asset_session.valid_begin, e.T_asset_session.valid_begin);
  EXPECT_EQ(g.T_asset_session.valid_end, e.T_asset_session.valid_end);
  ASSERT_EQ(g.T_asset_session.control_poses.size(), e.T_asset_session.control_poses.size());
  for (size_t i = 0; i < e.T_asset_session.control_poses.size(); ++i) {
    ExpectPoseNear(g.T_asset_session.control_poses[i], e.T_asset_session.control_poses[i], 1e-14);
  }
  EXPECT_TRUE(SE3Spline::FromParameters(g.T_asset_session).ok());
  EXPECT_EQ(g.T_asset_session_samples.stamps, e.T_asset_session_samples.stamps);
  ASSERT_EQ(g.support.size(), e.support.size());
  for (size_t i = 0; i < e.support.size(); ++i) {
    EXPECT_EQ(g.support[i].status, e.support[i].status) << i;
    EXPECT_EQ(static_cast<float>(g.support[i].gap_s), static_cast<float>(e.support[i].gap_s)) << i;
    EXPECT_EQ(std::isnan(g.support[i].sigma_m), std::isnan(e.support[i].sigma_m)) << i;
    if (!std::isnan(e.support[i].sigma_m)) {
      EXPECT_FLOAT_EQ(g.support[i].sigma_m, e.support[i].sigma_m) << i;
    }
  }
  ASSERT_EQ(g.relative.size(), e.relative.size());
  for (size_t i = 0; i < e.relative.size(); ++i) {
    EXPECT_EQ(g.relative[i].reference_session_id, e.relative[i].reference_session_id);
    EXPECT_EQ(g.relative[i].T_reference_session.stamps, e.relative[i].T_reference_session.stamps);
  }
  ASSERT_EQ(g.matches.size(), e.matches.size());
  for (size_t i = 0; i < e.matches.size(); ++i) {
    const MatchCandidate &x = g.matches[i].candidate, &y = e.matches[i].candidate;
    EXPECT_EQ(g.matches[i].reference_session_id, e.matches[i].reference_session_id);
    EXPECT_TRUE(x.target_time == y.target_time && x.reference_time == y.reference_time && x.bow_score == y.bow_score &&
                x.lidar_retrieved == y.lidar_retrieved && x.verify_run == y.verify_run && x.verified == y.verified &&
                x.matches == y.matches && x.inliers == y.inliers && x.inlier_ratio == y.inlier_ratio &&
                x.lpr_run == y.lpr_run && x.sc_distance == y.sc_distance && x.sc_yaw_deg == y.sc_yaw_deg &&
                x.lpr_pass == y.lpr_pass && x.registered == y.registered && x.gicp_iterations == y.gicp_iterations &&
                x.fitness_mean == y.fitness_mean && x.fitness_inlier_ratio == y.fitness_inlier_ratio &&
                x.fitness_pass == y.fitness_pass && x.best_for_target == y.best_for_target &&
                x.filter_inlier == y.filter_inlier && x.verdict == y.verdict && x.reference == y.reference &&
                x.reference_id == y.reference_id && x.depth_votes == y.depth_votes &&
                x.depth_agreeing == y.depth_agreeing && x.depth_guess == y.depth_guess &&
                x.guess_correction_m == y.guess_correction_m)
        << "match " << i;
    ExpectPoseNear(x.T_ref_target, y.T_ref_target, 1e-14);
    ExpectPoseNear(x.T_frame_target, y.T_frame_target, 1e-14);
  }
  EXPECT_EQ(g.quality.num_relative_poses, e.quality.num_relative_poses);
  EXPECT_EQ(g.quality.spline_rmse_m, e.quality.spline_rmse_m);
  EXPECT_EQ(g.quality.spline_iterations, e.quality.spline_iterations);
  EXPECT_EQ(g.quality.total_ms, e.quality.total_ms);
  EXPECT_EQ(g.quality.figures, e.quality.figures);
  ASSERT_EQ(g.keyframe_poses.size(), e.keyframe_poses.size());
  for (size_t i = 0; i < e.keyframe_poses.size(); ++i) {
    EXPECT_EQ(g.keyframe_poses[i].keyframe_index, e.keyframe_poses[i].keyframe_index);
    ExpectPoseNear(g.keyframe_poses[i].T_asset_lidar, e.keyframe_poses[i].T_asset_lidar, 1e-13);
  }
  EXPECT_GT(g.created_at, 0);
}

}  // namespace vlma::storage_test
