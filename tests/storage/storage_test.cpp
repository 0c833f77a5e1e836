// Archive: open/create/migrate, assets, sessions (round trip of every field), validation,
// atomicity (fault injection), alignment, spatial query, jobs, uploads, persistence,
// concurrency and integrity.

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

// ---------------------------------------------------------------- open / migrate

TEST(ArchiveOpen, CreatesReopensAndRefusesBadFiles) {
  TempDir dir;
  {
    auto archive = OpenOrDie(dir.db());
    ASSERT_NE(archive, nullptr);
    EXPECT_EQ(archive->SchemaVersion(), Archive::LatestSchemaVersion());
    EXPECT_GE(Archive::LatestSchemaVersion(), 2);
    EXPECT_TRUE(archive->CheckIntegrity().ok());
  }
  EXPECT_TRUE(fs::exists(dir.db()));
  EXPECT_EQ(RawDb(dir.db()).Int("PRAGMA user_version"), Archive::LatestSchemaVersion());
  EXPECT_NE(OpenOrDie(dir.db()), nullptr);

  ArchiveOptions no_create;
  no_create.create_if_missing = false;
  auto missing = Archive::Open(dir.path() / "missing.db", no_create);
  EXPECT_EQ(missing.status().code(), StatusCode::kNotFound);
  EXPECT_FALSE(fs::exists(dir.path() / "missing.db"));
  EXPECT_EQ(Archive::Open(dir.path() / "no_dir" / "a.db").status().code(), StatusCode::kNotFound);
  EXPECT_EQ(Archive::Open(dir.path()).status().code(), StatusCode::kInvalidArgument);  // a directory

  {
    std::ofstream(dir.path() / "garbage.db") << std::string(8192, 'x');
  }
  auto garbage = Archive::Open(dir.path() / "garbage.db");
  EXPECT_EQ(garbage.status().code(), StatusCode::kDataLoss) << garbage.status().ToString();

  RawDb(dir.path() / "other.db").Exec("CREATE TABLE foo (x INTEGER)");
  auto other = Archive::Open(dir.path() / "other.db");
  EXPECT_EQ(other.status().code(), StatusCode::kFailedPrecondition) << other.status().ToString();
  EXPECT_TRUE(Contains(other.status(), "not a vlma archive"));

  ArchiveOptions bad;
  bad.busy_timeout_ms = -1;
  EXPECT_EQ(Archive::Open(dir.path() / "x.db", bad).status().code(), StatusCode::kInvalidArgument);
}

TEST(ArchiveOpen, PragmasAreSet) {
  TempDir dir;
  ArchiveOptions options;
  options.synchronous_full = true;
  auto archive = OpenOrDie(dir.db(), options);
  ASSERT_NE(archive, nullptr);
  RawDb raw(dir.db());
  EXPECT_EQ(raw.Int("SELECT journal_mode = 'wal' FROM pragma_journal_mode"), 1);
  // foreign keys: a keyframe for a missing session is refused through the archive's own
  // connection, which the cascade tests below rely on; here check the schema declares them.
  EXPECT_GT(raw.Int("SELECT count(*) FROM pragma_foreign_key_list('keyframes')"), 0);
}

TEST(ArchiveOpen, MigratesVersion1LayoutForward) {
  TempDir dir;
  const std::vector<std::uint8_t> vocabulary = MakeVocabularyBytes();
  const std::uint64_t fingerprint = Vocabulary::Deserialize(vocabulary)->fingerprint();
  std::int64_t asset_id = 0, session_id = 0;
  {
    ArchiveOptions v1;
    v1.testing_schema_version = 1;
    auto archive = OpenOrDie(dir.db(), v1);
    ASSERT_NE(archive, nullptr);
    EXPECT_EQ(archive->SchemaVersion(), 1);
    // The asset row as version 1 knew it (today's CreateAsset writes later columns).
    RawDb(dir.db()).Exec("INSERT INTO assets (name, created_at) VALUES ('old-bridge', 1)");
    asset_id = RawDb(dir.db()).Int("SELECT id FROM assets WHERE name = 'old-bridge'");
    auto id = archive->InsertSession(asset_id, MakeSession("s1"));
    ASSERT_TRUE(id.ok()) << id.status().ToString();
    session_id = *id;
    // Version 1 has no jobs table yet.
    EXPECT_FALSE(archive->CreateJob("align", session_id, "{}").ok());
  }
  {
    RawDb raw(dir.db());
    EXPECT_EQ(raw.Int("PRAGMA user_version"), 1);
    EXPECT_EQ(raw.Int("SELECT count(*) FROM sqlite_schema WHERE name = 'jobs'"), 0);
    raw.SetBlob("UPDATE assets SET vocabulary = ? WHERE id = " + std::to_string(asset_id), vocabulary);
  }
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  EXPECT_EQ(archive->SchemaVersion(), Archive::LatestSchemaVersion());
  auto asset = archive->GetAsset(asset_id);
  ASSERT_TRUE(asset.ok()) << asset.status().ToString();
  EXPECT_TRUE(asset->has_vocabulary);
  EXPECT_EQ(asset->vocabulary_fingerprint, fingerprint);  // filled by the v3 data step
  auto session = archive->GetSession(session_id);
  ASSERT_TRUE(session.ok());
  EXPECT_EQ(session->num_scans, 8u);
  EXPECT_TRUE(archive->LoadScan(session_id, 3).ok());
  EXPECT_TRUE(archive->CreateJob("align", session_id, "{}").ok());
  RawDb raw(dir.db());
  EXPECT_EQ(raw.Int("SELECT count(*) FROM sqlite_schema WHERE name = 'keyframes_ax'"), 1);
  EXPECT_EQ(asset->display_name, "");  // migration 4's columns, with their defaults
  EXPECT_EQ(raw.Int("SELECT count(*) FROM pragma_table_info('alignments') WHERE name = 'job_id'"), 1);
  EXPECT_TRUE(archive->CheckIntegrity().ok());
}

TEST(ArchiveOpen, FailedMigrationLeavesTheFileUntouched) {
  TempDir dir;
  {
    ArchiveOptions v1;
    v1.testing_schema_version = 1;
    auto archive = OpenOrDie(dir.db(), v1);
    ASSERT_NE(archive, nullptr);
  }
  RawDb(dir.db()).Exec("INSERT INTO assets (name, created_at) VALUES ('a', 1)");
  RawDb(dir.db()).SetBlob("UPDATE assets SET vocabulary = ?", {1, 2, 3, 4});  // migration 3 cannot read it
  auto failed = Archive::Open(dir.db());
  ASSERT_FALSE(failed.ok());
  EXPECT_TRUE(Contains(failed.status(), "migration 3")) << failed.status().ToString();
  RawDb raw(dir.db());
  EXPECT_EQ(raw.Int("PRAGMA user_version"), 1);  // migrations 2 to 4 rolled back together
  EXPECT_EQ(raw.Int("SELECT count(*) FROM sqlite_schema WHERE name = 'jobs'"), 0);
}

TEST(ArchiveOpen, RefusesANewerSchemaNamingBothVersions) {
  TempDir dir;
  { ASSERT_NE(OpenOrDie(dir.db()), nullptr); }
  const int newer = Archive::LatestSchemaVersion() + 1;
  RawDb(dir.db()).Exec("PRAGMA user_version = " + std::to_string(newer));
  auto archive = Archive::Open(dir.db());
  ASSERT_FALSE(archive.ok());
  EXPECT_EQ(archive.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_TRUE(Contains(archive.status(), std::to_string(newer))) << archive.status().message();
  EXPECT_TRUE(Contains(archive.status(), std::to_string(Archive::LatestSchemaVersion()))) << archive.status().message();
  EXPECT_EQ(RawDb(dir.db()).Int("PRAGMA user_version"), newer);
}

// ---------------------------------------------------------------- assets

TEST(ArchiveAssets, CrudNamesAndVocabulary) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  auto b = archive->CreateAsset("bridge-7", "Bridge 7 (A7, km 12)", "Prestressed concrete, 3 spans.\nPiers P1-P4.");
  auto a = archive->CreateAsset("Lab_A.2");
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(archive->CreateAsset("long-text", std::string(257, 'd')).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(archive->CreateAsset("long-text", "", std::string(16385, 'd')).status().code(),
            StatusCode::kInvalidArgument);
  EXPECT_NE(*a, *b);
  auto dup = archive->CreateAsset("bridge-7");
  EXPECT_EQ(dup.status().code(), StatusCode::kAlreadyExists);
  EXPECT_TRUE(Contains(dup.status(), "bridge-7"));

  for (const std::string& bad : {std::string(), std::string(129, 'a'), std::string("a b"), std::string("x/y"),
                                 std::string("caf\xc3\xa9"), std::string("semi;colon")}) {
    auto r = archive->CreateAsset(bad);
    EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument) << "'" << bad << "'";
    EXPECT_TRUE(Contains(r.status(), "asset name")) << r.status().message();
  }
  EXPECT_TRUE(archive->CreateAsset(std::string(128, 'z')).ok());

  auto got = archive->GetAsset(*b);
  ASSERT_TRUE(got.ok());
  EXPECT_EQ(got->name, "bridge-7");
  EXPECT_EQ(got->display_name, "Bridge 7 (A7, km 12)");
  EXPECT_EQ(got->description, "Prestressed concrete, 3 spans.\nPiers P1-P4.");
  EXPECT_EQ(archive->FindAsset("Lab_A.2")->display_name, "");
  EXPECT_GT(got->created_at, 1'600'000'000'000'000'000);
  EXPECT_EQ(got->frame_session_id, 0);
  EXPECT_FALSE(got->has_vocabulary);
  EXPECT_EQ(got->num_sessions, 0u);
  EXPECT_EQ(archive->FindAsset("Lab_A.2")->id, *a);
  EXPECT_EQ(archive->FindAsset("nope").status().code(), StatusCode::kNotFound);
  auto unknown = archive->GetAsset(987654);
  EXPECT_EQ(unknown.status().code(), StatusCode::kNotFound);
  EXPECT_TRUE(Contains(unknown.status(), "987654"));

  auto list = archive->ListAssets();
  ASSERT_TRUE(list.ok());
  ASSERT_EQ(list->size(), 3u);
  EXPECT_EQ((*list)[0].name, "Lab_A.2");  // by name (byte order: upper case first)
  EXPECT_EQ((*list)[1].name, "bridge-7");

  EXPECT_EQ(archive->GetAssetVocabulary(*b).status().code(), StatusCode::kNotFound);
  const std::vector<std::uint8_t> garbage = {1, 2, 3};
  EXPECT_EQ(archive->SetAssetVocabulary(*b, garbage).code(), StatusCode::kInvalidArgument);
  const std::vector<std::uint8_t> vocabulary = MakeVocabularyBytes();
  EXPECT_EQ(archive->SetAssetVocabulary(424242, vocabulary).code(), StatusCode::kNotFound);
  ASSERT_TRUE(archive->SetAssetVocabulary(*b, vocabulary).ok());
  EXPECT_EQ(archive->SetAssetVocabulary(*b, vocabulary).code(), StatusCode::kFailedPrecondition);
  auto loaded = archive->GetAssetVocabulary(*b);
  ASSERT_TRUE(loaded.ok()) << loaded.status().ToString();
  EXPECT_EQ(loaded->Serialize(), vocabulary);
  EXPECT_EQ(archive->GetAsset(*b)->vocabulary_fingerprint, loaded->fingerprint());
}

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

// ---------------------------------------------------------------- alignment

void ExpectAlignmentEq(const AlignmentRecord& g, const AlignmentRecord& e) {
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

TEST(ArchiveAlignment, StoreReplaceLoad) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const TwoSessions t = InsertTwoSessions(*archive);
  EXPECT_EQ(archive->LoadAlignment(t.target).status().code(), StatusCode::kNotFound);
  EXPECT_EQ(archive->LoadAlignment(777).status().code(), StatusCode::kNotFound);

  const AlignmentRecord first = MakeAlignment(t.target_session, t.root, 1.0, 5);
  ASSERT_TRUE(archive->StoreAlignment(t.target, first).ok());
  auto loaded = archive->LoadAlignment(t.target);
  ASSERT_TRUE(loaded.ok()) << loaded.status().ToString();
  ExpectAlignmentEq(*loaded, first);
  EXPECT_EQ(archive->GetSession(t.target)->alignment_state, AlignmentState::kAligned);
  EXPECT_EQ(archive->GetSession(t.target)->alignment_message, first.message);
  auto keyframes = archive->LoadKeyframes(t.target);
  ASSERT_TRUE((*keyframes)[3].T_asset_lidar.has_value());
  ExpectPoseNear(*(*keyframes)[3].T_asset_lidar, first.keyframe_poses[3].T_asset_lidar, 1e-13);
  const std::int64_t bytes_first = *archive->SessionBytes(t.target);
  EXPECT_GT(bytes_first, archive->GetSession(t.target)->bytes);

  // Re-run: fewer matches, poses for only two keyframes; nothing of the first remains.
  AlignmentRecord second = MakeAlignment(t.target_session, t.root, 2.0, 2);
  second.method = "vlma-rigid";
  second.relative.clear();
  second.quality.figures = {{"only", 1.0}};
  second.keyframe_poses.resize(2);
  ASSERT_TRUE(archive->StoreAlignment(t.target, second).ok());
  loaded = archive->LoadAlignment(t.target);
  ASSERT_TRUE(loaded.ok());
  ExpectAlignmentEq(*loaded, second);
  RawDb raw(dir.db());
  const std::string sid = std::to_string(t.target);
  EXPECT_EQ(raw.Int("SELECT count(*) FROM alignment_matches WHERE session_id = " + sid), 2);
  EXPECT_EQ(raw.Int("SELECT count(*) FROM alignment_relative WHERE session_id = " + sid), 0);
  keyframes = archive->LoadKeyframes(t.target);
  EXPECT_TRUE((*keyframes)[1].T_asset_lidar.has_value());
  EXPECT_FALSE((*keyframes)[2].T_asset_lidar.has_value());
  EXPECT_LT(*archive->SessionBytes(t.target), bytes_first);

  // No overlap: state recorded, keyframe poses cleared.
  AlignmentRecord none;
  none.state = AlignmentState::kNoOverlap;
  none.message = "no consistent relative poses";
  none.method = "vlma";
  ASSERT_TRUE(archive->StoreAlignment(t.target, none).ok());
  EXPECT_EQ(archive->LoadAlignment(t.target)->state, AlignmentState::kNoOverlap);
  EXPECT_EQ(archive->GetSession(t.target)->alignment_state, AlignmentState::kNoOverlap);
  EXPECT_EQ(raw.Int("SELECT count(*) FROM keyframes WHERE asset_pose IS NOT NULL AND session_id = " + sid), 0);
}

TEST(ArchiveAlignment, PoseSupportIsOptionalAndCheckedOnLoad) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const TwoSessions t = InsertTwoSessions(*archive);
  AlignmentRecord a = MakeAlignment(t.target_session, t.root, 1.0, 3);
  ASSERT_TRUE(archive->StoreAlignment(t.target, a).ok());
  const std::string sid = std::to_string(t.target);
  // Stored before migration 6 (NULL): loads with no support, the rest intact.
  RawDb(dir.db()).Exec("UPDATE alignments SET support = NULL WHERE session_id = " + sid);
  auto loaded = archive->LoadAlignment(t.target);
  ASSERT_TRUE(loaded.ok()) << loaded.status().ToString();
  EXPECT_TRUE(loaded->support.empty());
  EXPECT_EQ(loaded->T_asset_session_samples.size(), a.T_asset_session_samples.size());
  // A blob of the wrong length or with a bad status is DATA_LOSS naming it.
  a.support.pop_back();
  RawDb(dir.db()).SetBlob("UPDATE alignments SET support = ? WHERE session_id = " + sid, EncodePoseSupport(a.support));
  EXPECT_EQ(archive->LoadAlignment(t.target).status().code(), StatusCode::kDataLoss);
  Blob bad = EncodePoseSupport(MakeAlignment(t.target_session, t.root, 1.0, 3).support);
  bad[8] = 7;  // the first status byte
  RawDb(dir.db()).SetBlob("UPDATE alignments SET support = ? WHERE session_id = " + sid, bad);
  auto corrupt = archive->LoadAlignment(t.target);
  EXPECT_EQ(corrupt.status().code(), StatusCode::kDataLoss);
  EXPECT_TRUE(Contains(corrupt.status(), "pose support")) << corrupt.status().ToString();
}

TEST(ArchiveAlignment, ValidationAndRootRules) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const TwoSessions t = InsertTwoSessions(*archive);
  const AlignmentRecord good = MakeAlignment(t.target_session, t.root, 1.0, 3);
  ASSERT_TRUE(archive->StoreAlignment(t.target, good).ok());

  auto expect = [&](const AlignmentRecord& a, std::int64_t session, StatusCode code, const std::string& what) {
    const Status s = archive->StoreAlignment(session, a);
    EXPECT_EQ(s.code(), code) << s.ToString();
    EXPECT_TRUE(Contains(s, what)) << "expected '" << what << "' in " << s.message();
    auto still = archive->LoadAlignment(t.target);  // the earlier alignment is intact
    ASSERT_TRUE(still.ok());
    ExpectAlignmentEq(*still, good);
  };
  AlignmentRecord a = good;
  a.state = AlignmentState::kPending;
  expect(a, t.target, StatusCode::kInvalidArgument, "pending");
  a = good;
  a.T_asset_session = {};
  expect(a, t.target, StatusCode::kInvalidArgument, "T_asset_session");
  a = good;
  a.T_asset_session.knot_times[2] += 1;  // not uniform
  expect(a, t.target, StatusCode::kInvalidArgument, "T_asset_session");
  a = good;
  a.matches[1].candidate.sc_distance = std::numeric_limits<double>::quiet_NaN();
  expect(a, t.target, StatusCode::kInvalidArgument, "matches[1].sc_distance");
  a = good;
  a.quality.figures["bad"] = std::numeric_limits<double>::infinity();
  expect(a, t.target, StatusCode::kInvalidArgument, "figures");
  a = good;
  a.support.pop_back();  // one per sample, or none
  expect(a, t.target, StatusCode::kInvalidArgument, "support");
  a = good;
  a.support[2].gap_s = std::numeric_limits<double>::quiet_NaN();
  expect(a, t.target, StatusCode::kInvalidArgument, "support[2].gap_s");
  a = good;
  a.state = AlignmentState::kFailed;
  expect(a, t.target, StatusCode::kInvalidArgument, "keyframe_poses");
  a = good;
  a.keyframe_poses[1].keyframe_index = a.keyframe_poses[0].keyframe_index;
  expect(a, t.target, StatusCode::kInvalidArgument, "repeated");
  a = good;
  a.keyframe_poses.back().keyframe_index = 99;  // fails after rows were written: rolled back
  expect(a, t.target, StatusCode::kNotFound, "keyframe 99");
  expect(good, 4242, StatusCode::kNotFound, "4242");
  a = good;
  a.state = AlignmentState::kRoot;
  expect(a, t.target, StatusCode::kFailedPrecondition, "cannot be root");
  expect(good, t.root, StatusCode::kFailedPrecondition, "must stay root");

  // The root may store its own (root) record.
  AlignmentRecord root;
  root.state = AlignmentState::kRoot;
  root.method = "root";
  root.T_asset_session.knot_times = {t.root_session.trajectory.begin_time()};
  root.T_asset_session.control_poses = {Pose::Identity()};
  root.T_asset_session.valid_begin = root.T_asset_session.valid_end = t.root_session.trajectory.begin_time();
  EXPECT_TRUE(archive->StoreAlignment(t.root, root).ok());
}

TEST(ArchiveAlignment, FaultDuringReplaceKeepsTheOldAlignment) {
  TempDir dir;
  TwoSessions t;
  AlignmentRecord first;
  {
    auto archive = OpenOrDie(dir.db());
    t = InsertTwoSessions(*archive);
    first = MakeAlignment(t.target_session, t.root, 1.0, 6);
    ASSERT_TRUE(archive->StoreAlignment(t.target, first).ok());
  }
  ArchiveOptions faulty;
  faulty.testing_fail_after_rows = 5;  // alignment row + relative + 3 of the 6 matches
  auto archive = OpenOrDie(dir.db(), faulty);
  const Status s = archive->StoreAlignment(t.target, MakeAlignment(t.target_session, t.root, 9.0, 6));
  EXPECT_EQ(s.code(), StatusCode::kInternal);
  auto loaded = archive->LoadAlignment(t.target);
  ASSERT_TRUE(loaded.ok());
  ExpectAlignmentEq(*loaded, first);
  EXPECT_EQ(archive->GetSession(t.target)->alignment_message, first.message);
}

TEST(ArchiveAlignment, DeleteSessionCascadesAndProtectsTheFrame) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const TwoSessions t = InsertTwoSessions(*archive);
  ASSERT_TRUE(archive->StoreAlignment(t.target, MakeAlignment(t.target_session, t.root, 1.0, 3)).ok());
  const Status refused = archive->DeleteSession(t.root);
  EXPECT_EQ(refused.code(), StatusCode::kFailedPrecondition);
  EXPECT_TRUE(Contains(refused, "aligned in it")) << refused.message();

  const std::int64_t job = *archive->CreateJob("align", t.target, "{}");
  EXPECT_EQ(archive->DeleteSession(t.target).code(), StatusCode::kFailedPrecondition);  // queued job
  ASSERT_TRUE(archive->FinishJob(job, JobState::kCancelled, "user").ok());
  ASSERT_TRUE(archive->DeleteSession(t.target).ok());
  RawDb raw(dir.db());
  const std::string sid = std::to_string(t.target);
  for (const char* table : {"keyframes", "scans", "alignments", "alignment_matches", "alignment_relative",
                            "alignment_figures", "session_extra", "jobs"}) {
    EXPECT_EQ(raw.Int(std::string("SELECT count(*) FROM ") + table + " WHERE session_id = " + sid), 0) << table;
  }
  EXPECT_EQ(archive->GetSession(t.target).status().code(), StatusCode::kNotFound);
  EXPECT_EQ(archive->DeleteSession(t.target).code(), StatusCode::kNotFound);

  ASSERT_TRUE(archive->DeleteSession(t.root).ok());
  EXPECT_EQ(archive->GetAsset(t.asset)->frame_session_id, 0);
  EXPECT_EQ(archive->GetAsset(t.asset)->num_sessions, 0u);
  EXPECT_TRUE(archive->CheckIntegrity().ok());
}

TEST(ArchiveAlignment, KeyframesNear) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const TwoSessions t = InsertTwoSessions(*archive);
  // Root keyframes (5 poses apart, 0.5 m per pose) sit at x = 0, 2.5, 5, ...; the target's
  // alignment puts its keyframes at x = 0.3, 2.8, ... (its world is 100 m away).
  AlignmentRecord a = MakeAlignment(t.target_session, t.root, -100.0 + 0.3, 1);
  ASSERT_TRUE(archive->StoreAlignment(t.target, a).ok());
  // Another asset with a keyframe at the same place must not show up.
  const std::int64_t other = *archive->CreateAsset("elsewhere");
  NewSession o = MakeSession("o", 40, 1);
  o.defines_asset_frame = true;
  ASSERT_TRUE(archive->InsertSession(other, o).ok());

  const Eigen::Vector3d p(5.1, 0.0, 0.05);
  auto near = archive->KeyframesNear(t.asset, p, 1.0);
  ASSERT_TRUE(near.ok()) << near.status().ToString();
  std::vector<std::tuple<std::int64_t, std::int64_t, double>> expected;
  for (const auto& [session, keyframes] : {std::pair(t.root, archive->LoadKeyframes(t.root)),
                                           std::pair(t.target, archive->LoadKeyframes(t.target))}) {
    for (const KeyframeRecord& k : *keyframes) {
      const double d = (k.T_asset_lidar->translation() - p).norm();
      if (d <= 1.0) expected.emplace_back(session, k.index, d);
    }
  }
  std::sort(expected.begin(), expected.end(), [](auto& x, auto& y) { return std::get<2>(x) < std::get<2>(y); });
  ASSERT_EQ(near->size(), expected.size());
  ASSERT_GE(near->size(), 2u);  // root at x = 5 and target at x = 5.3
  for (size_t i = 0; i < expected.size(); ++i) {
    EXPECT_EQ((*near)[i].session_id, std::get<0>(expected[i]));
    EXPECT_EQ((*near)[i].keyframe_index, std::get<1>(expected[i]));
    EXPECT_DOUBLE_EQ((*near)[i].distance_m, std::get<2>(expected[i]));
    EXPECT_LE((*near)[i].distance_m, 1.0);
  }
  EXPECT_EQ((*near)[0].session_id, t.root);
  EXPECT_EQ((*near)[0].keyframe_index, 2);
  EXPECT_TRUE(archive->KeyframesNear(t.asset, Eigen::Vector3d(0, 500, 0), 10.0)->empty());
  EXPECT_EQ(archive->KeyframesNear(t.asset, p, 0.0).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(archive->KeyframesNear(t.asset, Eigen::Vector3d(NAN, 0, 0), 1.0).status().code(),
            StatusCode::kInvalidArgument);
  EXPECT_EQ(archive->KeyframesNear(999, p, 1.0).status().code(), StatusCode::kNotFound);
}

// ---------------------------------------------------------------- jobs, uploads

TEST(ArchiveJobs, LifecycleAndInterruptedAfterRestart) {
  TempDir dir;
  std::int64_t done = 0, running = 0, queued = 0, session = 0;
  {
    auto archive = OpenOrDie(dir.db());
    ASSERT_NE(archive, nullptr);
    const std::int64_t asset = *archive->CreateAsset("a");
    session = *archive->InsertSession(asset, MakeSession("s", 10, 1));
    EXPECT_EQ(archive->CreateJob("align", 555, "{}").status().code(), StatusCode::kNotFound);
    EXPECT_EQ(archive->CreateJob("bad kind", session, "{}").status().code(), StatusCode::kInvalidArgument);
    done = *archive->CreateJob("align", session, R"({"method":"vlma"})");
    running = *archive->CreateJob("align", session, "{}");
    queued = *archive->CreateJob("align", session, "{}");

    auto job = archive->GetJob(done);
    ASSERT_TRUE(job.ok());
    EXPECT_EQ(job->state, JobState::kQueued);
    EXPECT_EQ(job->kind, "align");
    EXPECT_EQ(job->params, R"({"method":"vlma"})");
    EXPECT_GT(job->created_at, 0);
    EXPECT_EQ(job->started_at, 0);
    EXPECT_EQ(archive->UpdateJobProgress(done, "vpr", 10).code(), StatusCode::kFailedPrecondition);
    ASSERT_TRUE(archive->StartJob(done).ok());
    EXPECT_EQ(archive->StartJob(done).code(), StatusCode::kFailedPrecondition);  // only one worker wins
    EXPECT_EQ(archive->UpdateJobProgress(done, "vpr", 101).code(), StatusCode::kInvalidArgument);
    ASSERT_TRUE(archive->UpdateJobProgress(done, "register", 42.5).ok());
    job = archive->GetJob(done);
    EXPECT_EQ(job->state, JobState::kRunning);
    EXPECT_EQ(job->stage, "register");
    EXPECT_EQ(job->percent, 42.5);
    EXPECT_GT(job->started_at, 0);
    EXPECT_EQ(archive->FinishJob(done, JobState::kRunning, "").code(), StatusCode::kInvalidArgument);
    ASSERT_TRUE(archive->FinishJob(done, JobState::kSucceeded, "aligned").ok());
    job = archive->GetJob(done);
    EXPECT_EQ(job->state, JobState::kSucceeded);
    EXPECT_EQ(job->percent, 100.0);
    EXPECT_EQ(job->message, "aligned");
    EXPECT_GE(job->finished_at, job->started_at);
    EXPECT_EQ(archive->FinishJob(done, JobState::kFailed, "x").code(), StatusCode::kFailedPrecondition);
    EXPECT_EQ(archive->RequeueJob(done).code(), StatusCode::kFailedPrecondition);
    EXPECT_EQ(archive->FinishJob(queued, JobState::kFailed, "x").code(), StatusCode::kFailedPrecondition);

    ASSERT_TRUE(archive->StartJob(running).ok());
    ASSERT_TRUE(archive->UpdateJobProgress(running, "gicp", 60).ok());
    EXPECT_EQ(archive->GetJob(12345).status().code(), StatusCode::kNotFound);
    EXPECT_TRUE(Contains(archive->GetJob(12345).status(), "12345"));
  }  // "crash": the archive closes with a running job
  auto archive = OpenOrDie(dir.db());
  auto interrupted = archive->MarkRunningJobsInterrupted();
  ASSERT_TRUE(interrupted.ok());
  EXPECT_EQ(*interrupted, 1u);
  EXPECT_EQ(*archive->MarkRunningJobsInterrupted(), 0u);
  auto job = archive->GetJob(running);
  EXPECT_EQ(job->state, JobState::kInterrupted);
  EXPECT_EQ(job->stage, "gicp");
  EXPECT_NE(job->message.find("interrupted"), std::string::npos) << job->message;
  EXPECT_EQ(archive->GetJob(queued)->state, JobState::kQueued);

  auto by_state = archive->ListJobs(JobFilter{.state = JobState::kInterrupted});
  ASSERT_EQ(by_state->size(), 1u);
  EXPECT_EQ((*by_state)[0].id, running);
  EXPECT_EQ(archive->ListJobs(JobFilter{.session_id = session})->size(), 3u);
  EXPECT_EQ(archive->ListJobs(JobFilter{.session_id = session + 1})->size(), 0u);
  auto all = archive->ListJobs();
  ASSERT_EQ(all->size(), 3u);
  EXPECT_EQ((*all)[0].id, done);

  ASSERT_TRUE(archive->RequeueJob(running).ok());
  job = archive->GetJob(running);
  EXPECT_EQ(job->state, JobState::kQueued);
  EXPECT_EQ(job->percent, 0.0);
  EXPECT_EQ(job->started_at, 0);
  ASSERT_TRUE(archive->FinishJob(queued, JobState::kCancelled, "user").ok());
  EXPECT_EQ(archive->GetJob(queued)->state, JobState::kCancelled);

  EXPECT_STREQ(JobStateName(JobState::kInterrupted), "interrupted");
  EXPECT_EQ(*ParseJobState("cancelled"), JobState::kCancelled);
  EXPECT_EQ(ParseJobState("nope").status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(*ParseAlignmentState(AlignmentStateName(AlignmentState::kNoOverlap)), AlignmentState::kNoOverlap);
}

TEST(ArchiveUploads, Lifecycle) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  UploadRecord u;
  u.id = "tok-123";
  u.asset_name = "bridge";
  u.total_bytes = 1000;
  u.sha256_hex = std::string(32, 'A') + std::string(32, '0');
  ASSERT_TRUE(archive->CreateUpload(u).ok());
  EXPECT_EQ(archive->CreateUpload(u).code(), StatusCode::kAlreadyExists);
  UploadRecord bad = u;
  bad.id = "other";
  bad.sha256_hex = "xyz";
  EXPECT_EQ(archive->CreateUpload(bad).code(), StatusCode::kInvalidArgument);
  bad.sha256_hex = std::string(63, 'a') + "g";
  EXPECT_EQ(archive->CreateUpload(bad).code(), StatusCode::kInvalidArgument);
  bad = u;
  bad.id = "../etc";
  EXPECT_EQ(archive->CreateUpload(bad).code(), StatusCode::kInvalidArgument);

  auto got = archive->GetUpload("tok-123");
  ASSERT_TRUE(got.ok());
  EXPECT_EQ(got->asset_name, "bridge");
  EXPECT_EQ(got->total_bytes, 1000u);
  EXPECT_EQ(got->sha256_hex, std::string(32, 'a') + std::string(32, '0'));  // lower case
  EXPECT_EQ(got->received_bytes, 0u);
  EXPECT_EQ(got->state, UploadState::kOpen);
  EXPECT_GT(got->created_at, 0);
  EXPECT_EQ(archive->GetUpload("nope").status().code(), StatusCode::kNotFound);

  ASSERT_TRUE(archive->UpdateUploadReceived("tok-123", 400).ok());
  EXPECT_EQ(archive->GetUpload("tok-123")->received_bytes, 400u);
  EXPECT_EQ(archive->UpdateUploadReceived("tok-123", 1001).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(archive->SetUploadState("tok-123", UploadState::kCommitted).code(), StatusCode::kFailedPrecondition);
  ASSERT_TRUE(archive->UpdateUploadReceived("tok-123", 1000).ok());
  ASSERT_TRUE(archive->SetUploadState("tok-123", UploadState::kCommitted).ok());
  EXPECT_EQ(archive->GetUpload("tok-123")->state, UploadState::kCommitted);
  EXPECT_EQ(archive->UpdateUploadReceived("tok-123", 10).code(), StatusCode::kFailedPrecondition);
  EXPECT_EQ(archive->SetUploadState("tok-123", UploadState::kAborted).code(), StatusCode::kFailedPrecondition);

  u.id = "tok-456";
  ASSERT_TRUE(archive->CreateUpload(u).ok());
  ASSERT_TRUE(archive->SetUploadState("tok-456", UploadState::kAborted).ok());
  EXPECT_EQ(archive->ListUploads()->size(), 2u);
  auto aborted = archive->ListUploads(UploadState::kAborted);
  ASSERT_EQ(aborted->size(), 1u);
  EXPECT_EQ((*aborted)[0].id, "tok-456");
  EXPECT_EQ(archive->UpdateUploadReceived("missing", 1).code(), StatusCode::kNotFound);
}

// ---------------------------------------------------------------- persistence, concurrency, integrity

TEST(ArchivePersistence, EverythingSurvivesCloseAndReopen) {
  TempDir dir;
  TwoSessions t;
  AlignmentRecord alignment;
  std::int64_t job = 0;
  {
    auto archive = OpenOrDie(dir.db());
    t = InsertTwoSessions(*archive);
    alignment = MakeAlignment(t.target_session, t.root, 1.0, 4);
    ASSERT_TRUE(archive->StoreAlignment(t.target, alignment).ok());
    job = *archive->CreateJob("align", t.target, "{}");
    UploadRecord u;
    u.id = "u1";
    u.asset_name = "bridge";
    u.total_bytes = 5;
    u.sha256_hex = std::string(64, 'f');
    ASSERT_TRUE(archive->CreateUpload(u).ok());
  }
  EXPECT_FALSE(fs::exists(dir.db().string() + "-wal"));  // checkpointed on close
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  EXPECT_EQ(archive->FindAsset("bridge")->frame_session_id, t.root);
  EXPECT_EQ(archive->ListSessions(t.asset)->size(), 2u);
  EXPECT_EQ(archive->LoadTrajectory(t.target)->stamps, t.target_session.trajectory.stamps);
  EXPECT_EQ(*archive->LoadScanBlob(t.root, 1), t.root_session.scans[1].data);
  ExpectAlignmentEq(*archive->LoadAlignment(t.target), alignment);
  EXPECT_EQ(archive->GetJob(job)->state, JobState::kQueued);
  EXPECT_EQ(archive->GetUpload("u1")->total_bytes, 5u);
  EXPECT_TRUE(archive->CheckIntegrity().ok());
}

TEST(ArchiveConcurrency, FourThreadsInsertAndRead) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const std::int64_t asset = *archive->CreateAsset("shared");
  const std::int64_t seed_session = *archive->InsertSession(asset, MakeSession("seed", 20, 4));
  constexpr int kPerWriter = 6;
  std::atomic<int> failures{0};
  std::atomic<int> reads{0};
  std::atomic<bool> writers_done{false};
  std::vector<std::string> errors(4);
  auto writer = [&](int w) {
    for (int i = 0; i < kPerWriter; ++i) {
      auto id = archive->InsertSession(asset, MakeSession(IndexedName("w", w, i), 20, 4));
      if (!id.ok()) {
        ++failures;
        errors[static_cast<size_t>(w)] = id.status().ToString();
        continue;
      }
      if (!archive->CreateJob("align", *id, "{}").ok()) ++failures;
    }
  };
  auto reader = [&](int r) {
    while (!writers_done.load()) {
      auto list = archive->ListSessions(asset);
      auto scan = archive->LoadScan(seed_session, r % 4);
      auto keyframes = archive->LoadKeyframes(seed_session, KeyframeSelect{.with_features = true});
      auto jobs = archive->ListJobs();
      if (!list.ok() || !scan.ok() || !keyframes.ok() || !jobs.ok() || list->empty() || keyframes->size() != 4) {
        ++failures;
        errors[static_cast<size_t>(r)] = !list.ok() ? list.status().ToString() : "read mismatch";
      }
      ++reads;
    }
  };
  std::vector<std::thread> threads;
  threads.emplace_back(writer, 0);
  threads.emplace_back(writer, 1);
  threads.emplace_back(reader, 2);
  threads.emplace_back(reader, 3);
  threads[0].join();
  threads[1].join();
  writers_done = true;
  threads[2].join();
  threads[3].join();
  for (const std::string& e : errors) EXPECT_TRUE(e.empty()) << e;
  EXPECT_EQ(failures.load(), 0);
  EXPECT_GT(reads.load(), 0);
  EXPECT_EQ(archive->ListSessions(asset)->size(), static_cast<size_t>(1 + 2 * kPerWriter));
  EXPECT_EQ(archive->ListJobs()->size(), static_cast<size_t>(2 * kPerWriter));
  EXPECT_TRUE(archive->CheckIntegrity().ok());
}

TEST(ArchiveConcurrency, TwoConnectionsOnOneFileWaitForEachOther) {
  TempDir dir;
  auto first = OpenOrDie(dir.db());
  auto second = OpenOrDie(dir.db());
  ASSERT_TRUE(first && second);
  const std::int64_t asset = *first->CreateAsset("a");
  std::atomic<int> failures{0};
  auto writer = [&](Archive* archive, int w) {
    for (int i = 0; i < 5; ++i) {
      if (!archive->InsertSession(asset, MakeSession(IndexedName("c", w, i), 20, 3)).ok()) {
        ++failures;
      }
      if (!archive->ListSessions(asset).ok()) ++failures;
    }
  };
  std::thread a(writer, first.get(), 0), b(writer, second.get(), 1);
  a.join();
  b.join();
  EXPECT_EQ(failures.load(), 0);
  EXPECT_EQ(second->ListSessions(asset)->size(), 10u);
}

TEST(ArchiveIntegrity, DamagedBlobsAndDamagedFile) {
  TempDir dir;
  std::int64_t session = 0;
  {
    auto archive = OpenOrDie(dir.db());
    const std::int64_t asset = *archive->CreateAsset("a");
    session = *archive->InsertSession(asset, MakeSession("s", 20, 3));
    EXPECT_TRUE(archive->CheckIntegrity().ok());
  }
  {
    RawDb raw(dir.db());
    raw.Exec("UPDATE scans SET data = substr(data, 1, 30) WHERE idx = 1");
    raw.Exec("UPDATE sessions SET trajectory = x'00010203'");
  }
  {
    auto archive = OpenOrDie(dir.db());
    auto scan = archive->LoadScan(session, 1);
    EXPECT_EQ(scan.status().code(), StatusCode::kDataLoss);
    EXPECT_TRUE(Contains(scan.status(), "scan 1")) << scan.status().message();
    EXPECT_TRUE(archive->LoadScan(session, 2).ok());
    EXPECT_EQ(archive->LoadTrajectory(session).status().code(), StatusCode::kDataLoss);
    EXPECT_TRUE(archive->CheckIntegrity().ok());  // the SQLite file itself is fine
  }
  // Scribble over the root page of the scans table (Open does not read it): SQLite's own
  // b-tree structure breaks and only the integrity check can tell.
  std::int64_t root_page = 0, page_size = 0;
  {
    RawDb raw(dir.db());
    root_page = raw.Int("SELECT rootpage FROM sqlite_schema WHERE name = 'scans'");
    page_size = raw.Int("PRAGMA page_size");
  }
  ASSERT_GT(root_page, 1);
  {
    std::fstream f(dir.db(), std::ios::in | std::ios::out | std::ios::binary);
    for (std::int64_t pos = (root_page - 1) * page_size; pos < root_page * page_size; pos += 16) {
      f.seekp(pos);
      f.write("garbage!garbage!", 16);
    }
    ASSERT_TRUE(f.good());
  }
  auto archive = Archive::Open(dir.db());
  ASSERT_TRUE(archive.ok()) << archive.status().ToString();
  const Status s = (*archive)->CheckIntegrity();
  EXPECT_EQ(s.code(), StatusCode::kDataLoss) << s.ToString();
  EXPECT_TRUE(Contains(s, "integrity check")) << s.message();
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

TEST(ArchiveAlignment, PlacementStampsFollowEveryStoredAlignment) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const std::int64_t asset = *archive->CreateAsset("a");
  NewSession root = MakeSession("root", 20, 1);
  root.defines_asset_frame = true;
  const std::int64_t r = *archive->InsertSession(asset, root);
  const std::int64_t s = *archive->InsertSession(asset, MakeSession("second", 20, 1, 3.0));
  auto stamps = archive->ListPlacementStamps(asset);
  ASSERT_TRUE(stamps.ok()) << stamps.status().ToString();
  ASSERT_EQ(stamps->size(), 2u);
  EXPECT_EQ((*stamps)[0].session_id, r);
  EXPECT_EQ((*stamps)[0].state, AlignmentState::kRoot);
  EXPECT_EQ((*stamps)[1].state, AlignmentState::kPending);
  EXPECT_EQ((*stamps)[1].alignment_created_at, 0);
  AlignmentRecord a;
  a.state = AlignmentState::kAligned;
  a.method = "vlma";
  a.job_id = 7;
  a.T_asset_session = SE3Spline::Constant(Pose::Identity(), 0, 1).parameters();
  ASSERT_TRUE(archive->StoreAlignment(s, a).ok());
  const PlacementStamp first = (*archive->ListPlacementStamps(asset))[1];
  EXPECT_EQ(first.state, AlignmentState::kAligned);
  EXPECT_EQ(first.alignment_job_id, 7);
  EXPECT_GT(first.alignment_created_at, 0);
  ASSERT_TRUE(archive->StoreAlignment(s, a).ok());
  EXPECT_NE((*archive->ListPlacementStamps(asset))[1].alignment_created_at, first.alignment_created_at)
      << "a new alignment of the same session is told apart";
  EXPECT_EQ(archive->ListPlacementStamps(999).status().code(), StatusCode::kNotFound);
}

TEST(ArchiveSize, RealisticScansPerSessionAndFileSize) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const std::uint64_t empty_size = *archive->SizeBytes();
  EXPECT_GT(empty_size, 0u);
  const std::int64_t asset = *archive->CreateAsset("a");
  NewSession s = MakeSession("big", 20, 0);
  size_t scan_bytes = 0;
  for (int i = 0; i < 10; ++i) {
    auto blob = EncodeScan(SyntheticLidarScan(static_cast<unsigned>(i)));
    ASSERT_TRUE(blob.ok());
    scan_bytes += blob->size();
    s.scans.push_back({s.trajectory.stamps[0] + i * 100'000'000LL, std::move(blob).value()});
  }
  const std::int64_t id = *archive->InsertSession(asset, s);
  const std::uint64_t size = *archive->SizeBytes();
  EXPECT_GT(size, empty_size + scan_bytes);
  EXPECT_GE(archive->GetSession(id)->bytes, static_cast<std::int64_t>(scan_bytes));
  const double per_scan = static_cast<double>(scan_bytes) / 10.0;
  RecordProperty("bytes_per_scan_24k_points", static_cast<int>(per_scan));
  std::cout << "[archive] 10 scans of 24000 points: " << per_scan << " bytes/scan (" << per_scan / 24000.0
            << " B/point); archive file " << size << " bytes\n";
}

}  // namespace
}  // namespace vlma
