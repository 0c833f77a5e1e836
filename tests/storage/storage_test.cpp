// Archive: open/create/migrate, assets, persistence, concurrency, integrity and size
// (sessions, alignment and jobs have their own files in this binary).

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
