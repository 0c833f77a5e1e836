// Archive sessions: round trip of every field, time order, validation before any write,
// atomicity under injected faults, thumbnails.

#include "storage/archive.h"

#include <sqlite3.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <random>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "core/se3.h"
#include "storage/blobs.h"
#include "storage/scan_codec.h"
#include "archive_fixtures.h"
#include "synthetic_scan.h"

namespace vlma {
namespace {

namespace fs = std::filesystem;
using namespace storage_test;  // NOLINT(google-build-using-namespace): the shared archive fixtures

// ---------------------------------------------------------------- sessions

TEST(ArchiveSessions, InsertAndLoadEveryField) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const std::int64_t asset = *archive->CreateAsset("bridge");
  NewSession in = MakeSession("2026-05-01_a", 60, 12, 0.0, 200);
  in.vocabulary = MakeVocabularyBytes();
  in.defines_asset_frame = true;
  auto id = archive->InsertSession(asset, in);
  ASSERT_TRUE(id.ok()) << id.status().ToString();

  // The asset: frame + vocabulary set with the first session.
  auto a = archive->GetAsset(asset);
  EXPECT_EQ(a->frame_session_id, *id);
  EXPECT_TRUE(a->has_vocabulary);
  EXPECT_EQ(a->num_sessions, 1u);

  auto s = archive->GetSession(*id);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_EQ(s->asset_id, asset);
  EXPECT_EQ(s->name, in.name);
  EXPECT_EQ(s->metadata.asset, "bridge");
  EXPECT_EQ(s->metadata.capture_date, "2026-05-01");
  EXPECT_EQ(s->metadata.camera, "cam0");
  EXPECT_EQ(s->metadata.lidar, "vlp16");
  EXPECT_EQ(s->metadata.extra, in.metadata.extra);
  EXPECT_TRUE(s->has_calibration);
  EXPECT_EQ(s->begin_time, in.trajectory.begin_time());
  EXPECT_EQ(s->end_time, in.trajectory.end_time());
  EXPECT_EQ(s->num_poses, 60u);
  EXPECT_EQ(s->num_keyframes, 12u);
  EXPECT_EQ(s->num_reference_keyframes, 6u);
  EXPECT_EQ(s->num_scans, 12u);
  EXPECT_EQ(s->alignment_state, AlignmentState::kRoot);
  EXPECT_GT(s->created_at, 0);
  EXPECT_GT(s->bytes, 0);
  EXPECT_EQ(*archive->SessionBytes(*id), s->bytes);

  // Trajectory: stamps exact, translations bit-exact, rotations to quaternion precision.
  auto trajectory = archive->LoadTrajectory(*id);
  ASSERT_TRUE(trajectory.ok());
  EXPECT_EQ(trajectory->stamps, in.trajectory.stamps);
  for (size_t i = 0; i < in.trajectory.size(); ++i) {
    EXPECT_EQ(trajectory->poses[i].translation(), in.trajectory.poses[i].translation());
    ExpectPoseNear(trajectory->poses[i], in.trajectory.poses[i], 1e-14);
  }

  auto calibration = archive->LoadCalibration(*id);
  ASSERT_TRUE(calibration.ok());
  EXPECT_EQ(calibration->camera_name, "cam_left");
  EXPECT_EQ(calibration->camera.model, CameraModel::kFisheye);
  EXPECT_EQ(calibration->camera.width, 1280);
  EXPECT_EQ(calibration->camera.height, 960);
  EXPECT_EQ(calibration->camera.fx, 610.25);
  EXPECT_EQ(calibration->camera.fy, 611.5);
  EXPECT_EQ(calibration->camera.cx, 640.125);
  EXPECT_EQ(calibration->camera.cy, 479.75);
  EXPECT_EQ(calibration->camera.distortion, in.calibration->camera.distortion);
  ExpectPoseNear(calibration->T_lidar_camera, in.calibration->T_lidar_camera, 1e-14);

  KeyframeSelect all;
  all.with_features = true;
  all.with_thumbnails = true;
  auto keyframes = archive->LoadKeyframes(*id, all);
  ASSERT_TRUE(keyframes.ok()) << keyframes.status().ToString();
  ASSERT_EQ(keyframes->size(), in.keyframes.size());
  for (size_t i = 0; i < in.keyframes.size(); ++i) {
    const KeyframeRecord& e = in.keyframes[i];
    const KeyframeRecord& g = (*keyframes)[i];
    EXPECT_EQ(g.index, static_cast<std::int64_t>(i));
    EXPECT_EQ(g.stamp, e.stamp);
    ExpectPoseNear(g.T_world_lidar, e.T_world_lidar, 1e-14);
    EXPECT_EQ(g.reference, e.reference);
    ASSERT_EQ(g.features.size(), e.features.size());
    for (size_t f = 0; f < e.features.size(); ++f) {
      const Keypoint &x = g.features.keypoints[f], &y = e.features.keypoints[f];
      EXPECT_TRUE(x.x == y.x && x.y == y.y && x.size == y.size && x.angle == y.angle && x.response == y.response &&
                  x.octave == y.octave);
    }
    EXPECT_EQ(g.features.descriptors, e.features.descriptors);
    EXPECT_EQ(g.bow, e.bow);
    ASSERT_EQ(g.scancontext.has_value(), e.scancontext.has_value());
    if (e.scancontext) {
      EXPECT_EQ(g.scancontext->matrix, e.scancontext->matrix);
      EXPECT_EQ(g.scancontext->ring_key, e.scancontext->ring_key);  // rebuilt on load
      EXPECT_EQ(g.scancontext->sector_key, e.scancontext->sector_key);
    }
    EXPECT_EQ(g.thumbnail_jpeg, e.thumbnail_jpeg);
    ASSERT_TRUE(g.T_asset_lidar.has_value());  // root: asset frame = its world frame
    ExpectPoseNear(*g.T_asset_lidar, e.T_world_lidar, 1e-14);
  }

  // Selections: reference only, large columns off by default.
  auto refs = archive->LoadKeyframes(*id, KeyframeSelect{.reference_only = true});
  ASSERT_TRUE(refs.ok());
  ASSERT_EQ(refs->size(), 6u);
  for (const KeyframeRecord& k : *refs) {
    EXPECT_TRUE(k.reference);
    EXPECT_TRUE(k.features.empty());
    EXPECT_TRUE(k.thumbnail_jpeg.empty());
    EXPECT_FALSE(k.bow.empty());
    EXPECT_TRUE(k.scancontext.has_value());
  }
  auto lean = archive->LoadKeyframes(*id, KeyframeSelect{.with_bow = false, .with_scancontext = false});
  ASSERT_TRUE(lean.ok());
  EXPECT_TRUE((*lean)[0].bow.empty());
  EXPECT_FALSE((*lean)[0].scancontext.has_value());

  // Scans: stamps exact, points within quantisation, blobs unchanged.
  auto stamps = archive->ScanStamps(*id);
  ASSERT_TRUE(stamps.ok());
  ASSERT_EQ(stamps->size(), in.scans.size());
  for (size_t i = 0; i < in.scans.size(); ++i) EXPECT_EQ((*stamps)[i], in.scans[i].stamp);
  const PointCloud original = SyntheticLidarScan(5, 16, 200);
  auto scan = archive->LoadScan(*id, 5);
  ASSERT_TRUE(scan.ok()) << scan.status().ToString();
  ASSERT_EQ(scan->size(), original.size());
  for (size_t i = 0; i < original.size(); ++i) {
    ASSERT_LE((scan->points[i] - original.points[i]).cwiseAbs().maxCoeff(), 0.001f + 1e-5f) << i;
  }
  EXPECT_EQ(scan->intensity, original.intensity);
  EXPECT_EQ(*archive->LoadScanBlob(*id, 7), in.scans[7].data);
  const std::vector<std::int64_t> indices = {11, 0, 5};
  auto scans = archive->LoadScans(*id, indices);
  ASSERT_TRUE(scans.ok());
  ASSERT_EQ(scans->size(), 3u);
  EXPECT_EQ((*scans)[2].points, scan->points);
  auto out_of_range = archive->LoadScan(*id, 12);
  EXPECT_EQ(out_of_range.status().code(), StatusCode::kNotFound);
  EXPECT_TRUE(Contains(out_of_range.status(), "12"));
  EXPECT_EQ(archive->LoadScan(*id + 100, 0).status().code(), StatusCode::kNotFound);
  EXPECT_EQ(archive->LoadKeyframes(*id + 100).status().code(), StatusCode::kNotFound);
  EXPECT_EQ(archive->LoadTrajectory(*id + 100).status().code(), StatusCode::kNotFound);
  EXPECT_EQ(archive->ScanStamps(*id + 100).status().code(), StatusCode::kNotFound);

  // A lidar-only session without keyframes or scans.
  NewSession lidar_only;
  lidar_only.name = "lidar-only";
  lidar_only.trajectory = MakeTrajectory(3);
  auto lid = archive->InsertSession(asset, lidar_only);
  ASSERT_TRUE(lid.ok()) << lid.status().ToString();
  EXPECT_FALSE(archive->GetSession(*lid)->has_calibration);
  EXPECT_EQ(archive->GetSession(*lid)->alignment_state, AlignmentState::kPending);
  EXPECT_EQ(archive->LoadCalibration(*lid).status().code(), StatusCode::kNotFound);
  EXPECT_TRUE(archive->LoadKeyframes(*lid)->empty());
  EXPECT_TRUE(archive->ScanStamps(*lid)->empty());
}

TEST(ArchiveSessions, ListInTimeOrderAndConflicts) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const std::int64_t asset = *archive->CreateAsset("lab");
  const std::int64_t other = *archive->CreateAsset("other");
  const std::vector<std::pair<std::string, std::string>> sessions = {
      {"c", "2026-03-01"}, {"a", "2025-11-20"}, {"d", "2026-03-01"}, {"b", "2026-01-15"}};
  for (const auto& [name, date] : sessions) {
    NewSession s = MakeSession(name, 10, 1);
    s.metadata.capture_date = date;
    ASSERT_TRUE(archive->InsertSession(asset, s).ok());
  }
  ASSERT_TRUE(archive->InsertSession(other, MakeSession("a", 10, 1)).ok());  // names are per asset
  auto list = archive->ListSessions(asset);
  ASSERT_TRUE(list.ok());
  std::vector<std::string> names;
  for (const SessionRecord& s : *list) names.push_back(s.name);
  EXPECT_EQ(names, (std::vector<std::string>{"a", "b", "c", "d"}));  // c before d: created first
  EXPECT_EQ((*list)[0].metadata.extra.at("operator"), "ada");
  EXPECT_EQ(archive->ListSessions(999).status().code(), StatusCode::kNotFound);

  auto dup = archive->InsertSession(asset, MakeSession("b", 10, 1));
  EXPECT_EQ(dup.status().code(), StatusCode::kAlreadyExists);
  EXPECT_EQ(archive->InsertSession(12345, MakeSession("z", 10, 1)).status().code(), StatusCode::kNotFound);

  NewSession root = MakeSession("root", 10, 1);
  root.defines_asset_frame = true;
  root.vocabulary = MakeVocabularyBytes();
  ASSERT_TRUE(archive->InsertSession(asset, root).ok());
  root.name = "root2";
  EXPECT_EQ(archive->InsertSession(asset, root).status().code(), StatusCode::kFailedPrecondition);
  root.defines_asset_frame = false;
  EXPECT_EQ(archive->InsertSession(asset, root).status().code(), StatusCode::kFailedPrecondition);  // vocabulary
  EXPECT_EQ(archive->ListSessions(asset)->size(), 5u);
}

/// Inserting `s` fails with `code` naming `field`, and the archive holds no new row.
void ExpectRejected(Archive& archive, RawDb& raw, std::int64_t asset, const NewSession& s, StatusCode code,
                    const std::string& field) {
  const std::int64_t sessions = raw.Int("SELECT count(*) FROM sessions");
  const std::int64_t keyframes = raw.Int("SELECT count(*) FROM keyframes");
  const std::int64_t scans = raw.Int("SELECT count(*) FROM scans");
  auto r = archive.InsertSession(asset, s);
  ASSERT_FALSE(r.ok()) << field;
  EXPECT_EQ(r.status().code(), code) << r.status().ToString();
  EXPECT_TRUE(Contains(r.status(), field)) << "expected '" << field << "' in: " << r.status().message();
  EXPECT_EQ(raw.Int("SELECT count(*) FROM sessions"), sessions);
  EXPECT_EQ(raw.Int("SELECT count(*) FROM keyframes"), keyframes);
  EXPECT_EQ(raw.Int("SELECT count(*) FROM scans"), scans);
}

TEST(ArchiveSessions, InvalidValuesAreRejectedBeforeAnyWrite) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  RawDb raw(dir.db());
  const std::int64_t asset = *archive->CreateAsset("tunnel");
  const NewSession good = MakeSession("good", 20, 3);
  constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  const auto invalid = StatusCode::kInvalidArgument;

  NewSession s = good;
  s.name = "bad name";
  ExpectRejected(*archive, raw, asset, s, invalid, "NewSession.name");
  s = good;
  s.trajectory.poses[7].translation().x() = kNaN;
  ExpectRejected(*archive, raw, asset, s, invalid, "NewSession.trajectory");
  s = good;
  std::swap(s.trajectory.stamps[3], s.trajectory.stamps[4]);
  ExpectRejected(*archive, raw, asset, s, invalid, "NewSession.trajectory");
  s = good;
  s.trajectory = {};
  ExpectRejected(*archive, raw, asset, s, invalid, "NewSession.trajectory");
  s = good;
  s.keyframes[2].features.descriptors.pop_back();
  ExpectRejected(*archive, raw, asset, s, invalid, "NewSession.keyframes[2].features");
  s = good;
  s.keyframes[1].T_world_lidar.linear() *= 2.0;
  ExpectRejected(*archive, raw, asset, s, invalid, "NewSession.keyframes[1].T_world_lidar");
  s = good;
  s.keyframes[3].stamp = s.keyframes[2].stamp - 1;
  ExpectRejected(*archive, raw, asset, s, invalid, "NewSession.keyframes[3].stamp");
  s = good;
  std::swap(s.keyframes[0].bow[0], s.keyframes[0].bow[1]);
  ExpectRejected(*archive, raw, asset, s, invalid, "NewSession.keyframes[0].bow");
  s = good;
  s.keyframes[0].scancontext->matrix(0, 0) = std::numeric_limits<float>::infinity();
  ExpectRejected(*archive, raw, asset, s, invalid, "NewSession.keyframes[0].scancontext");
  s = good;
  s.scans[2].stamp = s.scans[1].stamp;
  ExpectRejected(*archive, raw, asset, s, invalid, "NewSession.scans[2].stamp");
  s = good;
  s.calibration->camera.fx = -1.0;
  ExpectRejected(*archive, raw, asset, s, invalid, "NewSession.calibration");
  s = good;
  s.vocabulary = std::vector<std::uint8_t>{9, 9, 9};
  ExpectRejected(*archive, raw, asset, s, invalid, "NewSession.vocabulary");

  // The 500th scan blob is damaged: nothing of the session is written.
  s = MakeSession("many-scans", 20, 0);
  const std::vector<std::uint8_t> tiny = SmallScanBlob(1, 1);
  for (int i = 0; i < 600; ++i) s.scans.push_back({s.trajectory.stamps[0] + i * 1'000'000LL, tiny});
  s.scans[499].data.back() ^= 0x01;
  ExpectRejected(*archive, raw, asset, s, invalid, "NewSession.scans[499].data");

  EXPECT_TRUE(archive->InsertSession(asset, good).ok());
  EXPECT_EQ(raw.Int("SELECT count(*) FROM sessions"), 1);
}

TEST(ArchiveSessions, FailureMidTransactionLeavesNothing) {
  TempDir dir;
  std::int64_t asset = 0;
  NewSession s = MakeSession("faulty", 40, 0);  // 8 keyframes
  const std::vector<std::uint8_t> tiny = SmallScanBlob(1, 1);
  for (int i = 0; i < 600; ++i) s.scans.push_back({s.trajectory.stamps[0] + i * 1'000'000LL, tiny});
  s.defines_asset_frame = true;
  s.vocabulary = MakeVocabularyBytes();
  {
    auto archive = OpenOrDie(dir.db());
    asset = *archive->CreateAsset("asset");
  }
  {
    ArchiveOptions faulty;
    faulty.testing_fail_after_rows = 1 + 8 + 499;  // session row + keyframes + 499 scans: scan 500 fails
    auto archive = OpenOrDie(dir.db(), faulty);
    ASSERT_NE(archive, nullptr);
    auto r = archive->InsertSession(asset, s);
    ASSERT_FALSE(r.ok());
    EXPECT_EQ(r.status().code(), StatusCode::kInternal);
    EXPECT_TRUE(Contains(r.status(), "fault injection")) << r.status().message();
    EXPECT_TRUE(archive->ListSessions(asset)->empty());
    auto a = archive->GetAsset(asset);
    EXPECT_EQ(a->frame_session_id, 0);
    EXPECT_FALSE(a->has_vocabulary);
  }
  RawDb raw(dir.db());
  for (const char* table : {"sessions", "session_extra", "keyframes", "scans"}) {
    EXPECT_EQ(raw.Int(std::string("SELECT count(*) FROM ") + table), 0) << table;
  }
  auto archive = OpenOrDie(dir.db());
  auto id = archive->InsertSession(asset, s);  // the same session goes in cleanly afterwards
  ASSERT_TRUE(id.ok()) << id.status().ToString();
  EXPECT_EQ(archive->GetSession(*id)->num_scans, 600u);
  EXPECT_EQ(archive->GetAsset(asset)->frame_session_id, *id);
  EXPECT_TRUE(archive->CheckIntegrity().ok());
}

TEST(ArchiveSessions, ThumbnailNearestInTime) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const std::int64_t asset = *archive->CreateAsset("a");
  const NewSession s = MakeSession("s", 40, 2);  // reference keyframes (with thumbnails) at poses 0, 10, 20, 30
  const std::int64_t id = *archive->InsertSession(asset, s);
  const TimeNs t0 = s.trajectory.stamps[0];
  // Pose 14 (a query keyframe at 15 has none): the nearest thumbnail is pose 10's.
  auto near = archive->LoadThumbnailNear(id, t0 + 14 * 100'000'000LL);
  ASSERT_TRUE(near.ok()) << near.status().ToString();
  EXPECT_EQ(near->stamp, s.trajectory.stamps[10]);
  EXPECT_EQ(near->keyframe_index, 2);
  const auto& expected = s.keyframes[2].thumbnail_jpeg;
  EXPECT_EQ(near->jpeg, expected);
  EXPECT_EQ(archive->LoadThumbnailNear(id, t0 + 1'000'000'000'000LL)->stamp, s.trajectory.stamps[30]);
  // Lidar-only sessions have none; unknown sessions are named.
  NewSession lidar = MakeSession("lidar-only", 20, 2);
  for (KeyframeRecord& k : lidar.keyframes) k.thumbnail_jpeg.clear();
  const std::int64_t lid = *archive->InsertSession(asset, lidar);
  auto none = archive->LoadThumbnailNear(lid, t0);
  EXPECT_EQ(none.status().code(), StatusCode::kNotFound);
  EXPECT_TRUE(Contains(none.status(), "no keyframe thumbnails")) << none.status().message();
  EXPECT_EQ(archive->LoadThumbnailNear(9999, t0).status().code(), StatusCode::kNotFound);
}

}  // namespace
}  // namespace vlma
