// Archive jobs and uploads: their lifecycles, INTERRUPTED after a restart.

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

}  // namespace
}  // namespace vlma
