// Archive: ids never reused, references as foreign keys, delete rules, tokens, the audit
// log, the integrity check, online backup / restore, and a full disk (SQLITE_FULL).

#include <sqlite3.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <thread>

#include <gtest/gtest.h>

#include "archive_fixtures.h"
#include "storage/archive.h"

namespace vlma {
namespace {

using namespace storage_test;  // NOLINT(google-build-using-namespace): the shared archive fixtures

std::vector<std::uint8_t> Hash(std::uint8_t fill) { return std::vector<std::uint8_t>(32, fill); }

NewToken Token(const std::string& name, TokenRole role, std::uint8_t fill, std::vector<std::string> assets = {}) {
  NewToken t;
  t.name = name;
  t.role = role;
  t.hash = Hash(fill);
  t.assets = std::move(assets);
  return t;
}

// ---------------------------------------------------------------- ids and references

TEST(ArchiveIds, SessionAndJobIdsAreNeverReused) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const std::int64_t asset = *archive->CreateAsset("bridge");
  const std::int64_t a = *archive->InsertSession(asset, MakeSession("a", 20, 2));
  const std::int64_t b = *archive->InsertSession(asset, MakeSession("b", 20, 2));
  const std::int64_t job = *archive->CreateJob("align", b, "{}");
  ASSERT_TRUE(archive->FinishJob(job, JobState::kCancelled, "test").ok());
  ASSERT_TRUE(archive->DeleteSession(b).ok());  // the newest session (and its job) go
  const std::int64_t c = *archive->InsertSession(asset, MakeSession("c", 20, 2));
  EXPECT_GT(c, b) << "a deleted session's id was handed out again";
  const std::int64_t job2 = *archive->CreateJob("align", c, "{}");
  EXPECT_GT(job2, job) << "a deleted job's id was handed out again";
  ASSERT_TRUE(archive->FinishJob(job2, JobState::kCancelled, "test").ok());
  // Also across a reopen (the sequence lives in the file).
  archive.reset();
  archive = OpenOrDie(dir.db());
  ASSERT_TRUE(archive->DeleteSession(c).ok());
  EXPECT_GT(*archive->InsertSession(asset, MakeSession("d", 20, 2)), c);
  EXPECT_GT(a, 0);
}

TEST(ArchiveIds, MigrationToVersion5KeepsIdsDropsDanglingReferencesAndNeverReusesDeletedIds) {
  TempDir dir;
  std::int64_t root = 0, target = 0, deleted = 0;
  {
    ArchiveOptions v4;
    v4.testing_schema_version = 4;
    auto archive = OpenOrDie(dir.db(), v4);
    ASSERT_NE(archive, nullptr);
    const TwoSessions t = InsertTwoSessions(*archive);
    root = t.root;
    target = t.target;
    deleted = *archive->InsertSession(t.asset, MakeSession("gone", 20, 2, 50.0));
    // Version 4 let an alignment point at a session that was deleted later (the bug: its
    // DeleteSession did not look at references; a raw delete does what it did).
    ASSERT_TRUE(archive->StoreAlignment(target, MakeAlignment(t.target_session, deleted, 1.0, 3)).ok());
    RawDb raw(dir.db());
    raw.Exec("PRAGMA foreign_keys = ON");
    raw.Exec("DELETE FROM sessions WHERE id = " + std::to_string(deleted));
    EXPECT_EQ(raw.Int("SELECT count(*) FROM alignment_relative WHERE reference_session_id = " + std::to_string(deleted)),
              1);
  }
  ArchiveOptions v5;  // the migration step under test (later steps have their own tests)
  v5.testing_schema_version = 5;
  auto archive = OpenOrDie(dir.db(), v5);
  ASSERT_NE(archive, nullptr);
  EXPECT_EQ(archive->SchemaVersion(), 5);
  EXPECT_TRUE(archive->GetSession(root).ok());
  EXPECT_TRUE(archive->GetSession(target).ok());
  EXPECT_EQ(archive->GetSession(target)->alignment_state, AlignmentState::kAligned);
  RawDb raw(dir.db());
  EXPECT_EQ(raw.Int("SELECT count(*) FROM alignment_relative"), 0) << "the dangling relative trajectory is dropped";
  EXPECT_EQ(raw.Int("SELECT count(*) FROM alignment_matches"), 0);
  EXPECT_EQ(raw.Int("SELECT count(*) FROM sqlite_schema WHERE name = 'sessions_order'"), 1) << "indexes rebuilt";
  const std::int64_t asset = archive->GetSession(root)->asset_id;
  EXPECT_GT(*archive->InsertSession(asset, MakeSession("new", 20, 2)), deleted)
      << "the id of a session deleted before the migration (still named by a dangling row) was reused";
  EXPECT_TRUE(archive->Check(CheckDepth::kFull)->ok());
}

TEST(ArchiveReferences, AnAlignmentAgainstADeletedSessionIsNotStored) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const TwoSessions t = InsertTwoSessions(*archive);
  const std::int64_t other = *archive->InsertSession(t.asset, MakeSession("other", 20, 2, 30.0));
  ASSERT_TRUE(archive->DeleteSession(other).ok());  // deleted while "a job aligned against it"
  const Status s = archive->StoreAlignment(t.target, MakeAlignment(t.target_session, other, 1.0, 3));
  EXPECT_EQ(s.code(), StatusCode::kFailedPrecondition);
  EXPECT_TRUE(Contains(s, "reference session " + std::to_string(other))) << s.message();
  EXPECT_EQ(archive->LoadAlignment(t.target).status().code(), StatusCode::kNotFound) << "nothing stored";
  EXPECT_EQ(archive->GetSession(t.target)->alignment_state, AlignmentState::kPending);
}

TEST(ArchiveReferences, DeletingAReferencedSessionNamesTheUsersUnlessCascaded) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const TwoSessions t = InsertTwoSessions(*archive);
  const NewSession mid = MakeSession("middle", 40, 2, 40.0);
  const std::int64_t middle = *archive->InsertSession(t.asset, mid);
  ASSERT_TRUE(archive->StoreAlignment(middle, MakeAlignment(mid, t.root, 1.0, 2)).ok());
  ASSERT_TRUE(archive->StoreAlignment(t.target, MakeAlignment(t.target_session, middle, 2.0, 3)).ok());

  const Status refused = archive->DeleteSession(middle);
  EXPECT_EQ(refused.code(), StatusCode::kFailedPrecondition);
  EXPECT_TRUE(Contains(refused, "session " + std::to_string(t.target) + " ('target') was aligned against session " +
                                    std::to_string(middle) + " ('middle')"))
      << refused.message();
  EXPECT_TRUE(archive->GetSession(middle).ok()) << "nothing deleted";

  // A running job of the asset may use a placed session as a reference.
  const std::int64_t job = *archive->CreateJob("align", t.target, "{}");
  ASSERT_TRUE(archive->StartJob(job).ok());
  const Status busy = archive->DeleteSession(middle, true);
  EXPECT_EQ(busy.code(), StatusCode::kFailedPrecondition);
  EXPECT_TRUE(Contains(busy, "job " + std::to_string(job))) << busy.message();
  ASSERT_TRUE(archive->FinishJob(job, JobState::kCancelled, "test").ok());

  ASSERT_TRUE(archive->DeleteSession(middle, true).ok());  // the explicit cascade
  auto kept = archive->LoadAlignment(t.target);
  ASSERT_TRUE(kept.ok()) << kept.status().ToString();
  EXPECT_TRUE(kept->relative.empty());
  EXPECT_TRUE(kept->matches.empty());
  EXPECT_EQ(archive->GetSession(t.target)->alignment_state, AlignmentState::kAligned);
  EXPECT_TRUE(archive->Check(CheckDepth::kQuick)->ok());
}

TEST(ArchiveReferences, TheRootOfAlignedSessionsCannotGoAndTheMessageNamesTheAsset) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const TwoSessions t = InsertTwoSessions(*archive);
  ASSERT_TRUE(archive->StoreAlignment(t.target, MakeAlignment(t.target_session, t.root, 1.0, 1)).ok());
  const Status s = archive->DeleteSession(t.root, true);
  EXPECT_EQ(s.code(), StatusCode::kFailedPrecondition);
  EXPECT_TRUE(Contains(s, "defines the frame of asset 'bridge'")) << s.message();
  EXPECT_TRUE(Contains(s, "session " + std::to_string(t.target) + " ('target')")) << s.message();
  EXPECT_FALSE(Contains(s, "asset " + std::to_string(t.asset))) << "internal asset id in: " << s.message();
}

// ---------------------------------------------------------------- tokens, audit

TEST(ArchiveTokens, CreateFindRevokeAndReuseTheName) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  auto id = archive->CreateToken(Token("ci", TokenRole::kUploader, 1, {"b-bridge", "a-lab", "a-lab"}));
  ASSERT_TRUE(id.ok()) << id.status().ToString();
  auto found = archive->FindTokenByHash(Hash(1));
  ASSERT_TRUE(found.ok());
  EXPECT_EQ(found->name, "ci");
  EXPECT_EQ(found->role, TokenRole::kUploader);
  EXPECT_EQ(found->assets, (std::vector<std::string>{"a-lab", "b-bridge"}));  // sorted, unique
  EXPECT_GT(found->created_at, 0);
  EXPECT_EQ(found->revoked_at, 0);
  EXPECT_EQ(archive->FindTokenByHash(Hash(2)).status().code(), StatusCode::kNotFound);

  EXPECT_EQ(archive->CreateToken(Token("ci", TokenRole::kAdmin, 3)).status().code(), StatusCode::kAlreadyExists);
  EXPECT_EQ(archive->CreateToken(Token("other", TokenRole::kAdmin, 1)).status().code(), StatusCode::kAlreadyExists)
      << "two tokens with one hash";
  EXPECT_EQ(archive->CreateToken(Token("bad name", TokenRole::kAdmin, 4)).status().code(),
            StatusCode::kInvalidArgument);
  NewToken short_hash = Token("short", TokenRole::kAdmin, 5);
  short_hash.hash.resize(16);
  EXPECT_EQ(archive->CreateToken(short_hash).status().code(), StatusCode::kInvalidArgument);

  ASSERT_TRUE(archive->TouchToken(*id, 12345).ok());
  EXPECT_EQ(archive->FindTokenByHash(Hash(1))->last_used_at, 12345);
  auto revoked = archive->RevokeToken("ci");
  ASSERT_TRUE(revoked.ok());
  EXPECT_GT(revoked->revoked_at, 0);
  EXPECT_GT(archive->FindTokenByHash(Hash(1))->revoked_at, 0) << "revoked tokens stay findable (to say so)";
  EXPECT_EQ(archive->RevokeToken("ci").status().code(), StatusCode::kNotFound);
  ASSERT_TRUE(archive->CreateToken(Token("ci", TokenRole::kReader, 6)).ok()) << "a revoked name is free again";
  EXPECT_EQ(archive->ListTokens()->size(), 2u);
}

TEST(ArchiveAudit, AppendListFilterAndPage) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  for (int i = 0; i < 5; ++i) {
    AuditRecord e;
    e.token = "admin";
    e.method = "/vlma.v1.AlignmentService/DeleteSession";
    e.target = "session " + std::to_string(i);
    e.asset = i % 2 == 0 ? "bridge" : "lab";
    e.code = i;
    e.message = std::string(5000, 'x');
    e.peer = "ipv4:127.0.0.1:1";
    ASSERT_TRUE(archive->AppendAudit(e).ok());
  }
  auto all = archive->ListAudit({});
  ASSERT_TRUE(all.ok());
  ASSERT_EQ(all->size(), 5u);
  EXPECT_EQ(all->front().target, "session 4");  // newest first
  EXPECT_EQ(all->front().message.size(), 1024u);
  EXPECT_GT(all->front().time, 0);
  AuditFilter bridge;
  bridge.asset = "bridge";
  EXPECT_EQ(archive->ListAudit(bridge)->size(), 3u);
  AuditFilter page;
  page.limit = 2;
  page.before_id = (*all)[1].id;
  auto older = archive->ListAudit(page);
  ASSERT_EQ(older->size(), 2u);
  EXPECT_EQ((*older)[0].target, "session 2");
}

// ---------------------------------------------------------------- check

TEST(ArchiveCheck, ASoundArchivePassesAndDamageIsListed) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const TwoSessions t = InsertTwoSessions(*archive);
  ASSERT_TRUE(archive->SetAssetVocabulary(t.asset, MakeVocabularyBytes()).ok());
  ASSERT_TRUE(archive->StoreAlignment(t.target, MakeAlignment(t.target_session, t.root, 1.0, 2)).ok());
  for (CheckDepth depth : {CheckDepth::kQuick, CheckDepth::kFull}) {
    auto report = archive->Check(depth);
    ASSERT_TRUE(report.ok()) << report.status().ToString();
    EXPECT_TRUE(report->ok()) << report->problems.front();
    EXPECT_EQ(report->sessions, 2u);
    EXPECT_EQ(report->scans, 4u);
    EXPECT_EQ(report->alignments, 1u);
    EXPECT_EQ(report->blobs_checked > 0, depth == CheckDepth::kFull);
  }
  {
    RawDb raw(dir.db());
    // Flip one payload byte of a scan (its CRC catches it) and break the frame session.
    raw.Exec("UPDATE scans SET data = substr(data, 1, 60) || X'FF' || substr(data, 62) WHERE session_id = " +
             std::to_string(t.target) + " AND idx = 1");
    raw.Exec("UPDATE sessions SET alignment_state = 0 WHERE id = " + std::to_string(t.root));
  }
  auto quick = archive->Check(CheckDepth::kQuick);
  ASSERT_TRUE(quick.ok());
  EXPECT_EQ(quick->problem_count, 1u);  // the frame session; blobs are the full check's
  EXPECT_TRUE(quick->problems[0].find("frame session") != std::string::npos) << quick->problems[0];
  auto full = archive->Check(CheckDepth::kFull);
  ASSERT_TRUE(full.ok());
  ASSERT_EQ(full->problem_count, 2u);
  EXPECT_TRUE(full->problems[1].find("scan 1") != std::string::npos && full->problems[1].find("CRC") != std::string::npos)
      << full->problems[1];
}

// ---------------------------------------------------------------- backup, restore

TEST(ArchiveBackup, ACopyTakenWhileAnotherConnectionWritesRestoresIdentically) {
  TempDir dir;
  auto archive = OpenOrDie(dir.db());
  ASSERT_NE(archive, nullptr);
  const TwoSessions t = InsertTwoSessions(*archive);
  ASSERT_TRUE(archive->StoreAlignment(t.target, MakeAlignment(t.target_session, t.root, 1.0, 2)).ok());
  // A writer on another connection keeps committing while the backup runs.
  std::atomic<bool> stop{false};
  std::atomic<int> written{0};
  std::thread writer([&] {
    auto other = OpenOrDie(dir.db());
    for (int i = 0; !stop && i < 200; ++i) {
      if (other->InsertSession(t.asset, MakeSession(IndexedName("w", i, 0), 10, 1, 200.0 + i)).ok()) ++written;
    }
  });
  while (written < 2) std::this_thread::sleep_for(std::chrono::milliseconds(5));
  const fs::path out = dir.path() / "backup.db";
  const Status b = Archive::Backup(dir.db(), out);
  stop = true;
  writer.join();
  ASSERT_TRUE(b.ok()) << b.ToString();
  EXPECT_FALSE(fs::exists(out.string() + "-wal")) << "the backup is one file";
  EXPECT_EQ(Archive::Backup(dir.db(), out).code(), StatusCode::kAlreadyExists);

  const fs::path restored = dir.path() / "restored" / "archive.db";
  ASSERT_TRUE(Archive::Restore(out, restored).ok());
  EXPECT_EQ(Archive::Restore(out, restored).code(), StatusCode::kAlreadyExists);
  auto copy = OpenOrDie(restored);
  ASSERT_NE(copy, nullptr);
  // A consistent snapshot: every session the copy has is complete and equal to the source's.
  auto sessions = copy->ListSessions(t.asset);
  ASSERT_TRUE(sessions.ok());
  EXPECT_GE(sessions->size(), 4u);
  for (const SessionRecord& s : *sessions) {
    auto src = archive->GetSession(s.id);
    ASSERT_TRUE(src.ok());
    EXPECT_EQ(src->name, s.name);
    EXPECT_EQ(src->bytes, s.bytes);
    EXPECT_EQ(copy->ScanStamps(s.id)->size(), s.num_scans);
  }
  auto a = copy->LoadAlignment(t.target);
  ASSERT_TRUE(a.ok());
  EXPECT_EQ(a->relative.size(), 1u);
  EXPECT_TRUE(copy->Check(CheckDepth::kFull)->ok());
}

TEST(ArchiveBackup, RefusesFilesThatAreNotArchivesAndDamagedBackups) {
  TempDir dir;
  { std::ofstream(dir.path() / "plain.txt") << "not a database"; }
  EXPECT_NE(Archive::Backup(dir.path() / "plain.txt", dir.path() / "b1.db").code(), StatusCode::kOk);
  EXPECT_EQ(Archive::Backup(dir.path() / "missing.db", dir.path() / "b2.db").code(), StatusCode::kNotFound);
  {
    RawDb other(dir.path() / "other.db");
    other.Exec("CREATE TABLE t (x)");
  }
  EXPECT_EQ(Archive::Backup(dir.path() / "other.db", dir.path() / "b3.db").code(), StatusCode::kFailedPrecondition);
  EXPECT_EQ(Archive::Restore(dir.path() / "other.db", dir.path() / "r" / "archive.db").code(),
            StatusCode::kFailedPrecondition);
  EXPECT_FALSE(fs::exists(dir.path() / "r" / "archive.db"));
}

// ---------------------------------------------------------------- a full disk

TEST(ArchiveDiskFull, AFullDatabaseRefusesTheWholeSessionAndAcceptsItOnceThereIsSpace) {
  TempDir dir;
  std::int64_t asset = 0;
  {
    auto archive = OpenOrDie(dir.db());
    asset = *archive->CreateAsset("bridge");
    ASSERT_TRUE(archive->InsertSession(asset, MakeSession("first", 40, 4)).ok());
  }
  const std::int64_t pages = RawDb(dir.db()).Int("PRAGMA page_count");
  ArchiveOptions full;
  full.testing_max_page_count = pages + 2;  // room for a few pages, not for a session
  {
    auto archive = OpenOrDie(dir.db(), full);
    ASSERT_NE(archive, nullptr);
    auto refused = archive->InsertSession(asset, MakeSession("second", 200, 60, 0.0, 120));
    EXPECT_EQ(refused.status().code(), StatusCode::kResourceExhausted);
    EXPECT_TRUE(IsDiskFull(refused.status())) << refused.status().ToString();
    EXPECT_EQ(refused.status().message().find('/'), std::string::npos) << "no server path in the message";
    EXPECT_EQ(archive->ListSessions(asset)->size(), 1u) << "nothing of it stored";
    EXPECT_TRUE(archive->Check(CheckDepth::kQuick)->ok());
  }
  auto archive = OpenOrDie(dir.db());
  ASSERT_TRUE(archive->InsertSession(asset, MakeSession("second", 200, 60, 0.0, 120)).ok());
}

}  // namespace
}  // namespace vlma
