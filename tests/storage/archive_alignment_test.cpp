// Archive alignments: store / replace / load, pose support, validation and root rules,
// faults during a replace, delete cascades, the spatial keyframe query, placement stamps.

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

// ---------------------------------------------------------------- alignment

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

}  // namespace
}  // namespace vlma
