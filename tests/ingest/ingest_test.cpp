// Ingest into the archive and alignment against the whole archive, on simulated sessions
// with ground truth: a chain of three bridge sessions where the third overlaps only the
// second must still land in the asset frame (through the second's own T_asset_session).
#include <gtest/gtest.h>

#include <unistd.h>

#include <filesystem>
#include <set>

#include "align/metrics.h"
#include "server/ingest.h"
#include "sim/simulator.h"
#include "tests/sim_cache.h"
#include "tests/test_util.h"

namespace vlma {
namespace {

namespace fs = std::filesystem;

fs::path TempDir(const std::string& name) { return test::FreshTempDir("ingest_test", name); }

/// The session's trajectory placed by its stored alignment: T_asset_session(t) T_world_lidar(t).
Trajectory InAsset(const Trajectory& own, const AlignmentRecord& a) {
  auto spline = SE3Spline::FromParameters(a.T_asset_session);
  EXPECT_TRUE(spline.ok()) << spline.status().ToString();
  return ApplyAlignment(*spline, own);
}

Result<std::int64_t> Ingest(Archive& archive, std::int64_t asset, const Session& s, const std::string& name) {
  VLMA_ASSIGN_OR_RETURN(AssetRecord a, archive.GetAsset(asset));
  std::optional<Vocabulary> vocab;
  if (a.has_vocabulary) {
    VLMA_ASSIGN_OR_RETURN(Vocabulary v, archive.GetAssetVocabulary(asset));
    vocab = std::move(v);
  }
  VLMA_ASSIGN_OR_RETURN(NewSession ns, PrepareSession(s, name, vocab ? &*vocab : nullptr, a.frame_session_id == 0, IngestOptions{}));
  return archive.InsertSession(asset, ns);
}

TEST(ArchiveAlignment, ChainOfThreeLandsInTheAssetFrame) {
  const fs::path dir = TempDir("chain");
  sim::SimOptions o;
  o.scene = sim::SceneKind::kBridge;
  o.seed = 31;
  o.sessions = 3;
  o.duration = 24;
  o.chain = true;
  auto cached = test::CachedSimulation(o);
  ASSERT_TRUE(cached.ok()) << cached.status().ToString();
  const fs::path& sim_dir = *cached;
  const Session s0 = test::LoadOrFail(sim_dir / "session_0"), s1 = test::LoadOrFail(sim_dir / "session_1"),
                s2 = test::LoadOrFail(sim_dir / "session_2");

  auto opened = Archive::Open(dir / "archive.db");
  ASSERT_TRUE(opened.ok()) << opened.status().ToString();
  Archive& archive = **opened;
  auto asset = archive.CreateAsset("bridge-a");
  ASSERT_TRUE(asset.ok());
  auto id0 = Ingest(archive, *asset, s0, "visit-0");
  ASSERT_TRUE(id0.ok()) << id0.status().ToString();
  auto id1 = Ingest(archive, *asset, s1, "visit-1");
  ASSERT_TRUE(id1.ok()) << id1.status().ToString();
  auto id2 = Ingest(archive, *asset, s2, "visit-2");
  ASSERT_TRUE(id2.ok()) << id2.status().ToString();

  // The first session defines the frame and the vocabulary; the root cannot be aligned.
  auto a = archive.GetAsset(*asset);
  ASSERT_TRUE(a.ok());
  EXPECT_EQ(a->frame_session_id, *id0);
  EXPECT_TRUE(a->has_vocabulary);
  EXPECT_EQ(AlignInArchive(archive, *id0, {}).status().code(), StatusCode::kFailedPrecondition);

  // The stored index is what the engine needs: reference images with BoW, ScanContexts.
  auto index0 = ArchivedIndex(archive, *id0, true);
  ASSERT_TRUE(index0.ok()) << index0.status().ToString();
  ASSERT_FALSE(index0->images.empty());
  EXPECT_FALSE(index0->images.front().bow.empty());
  EXPECT_FALSE(index0->images.front().features.empty());
  EXPECT_FALSE(index0->scans.empty());
  auto archived0 = ArchivedSession(archive, *id0);
  ASSERT_TRUE(archived0.ok());
  ASSERT_EQ(archived0->scans.size(), s0.scans.size());
  auto scan = archived0->LoadScan(5);
  ASSERT_TRUE(scan.ok()) << scan.status().ToString();
  EXPECT_GT(scan->size(), 1000u);

  // Session 2 before session 1 is placed: only the root is a reference, and they do not overlap.
  auto early = AlignInArchive(archive, *id2, {});
  ASSERT_TRUE(early.ok()) << early.status().ToString();
  EXPECT_EQ(early->record.state, AlignmentState::kNoOverlap) << early->record.message;

  auto r1 = AlignInArchive(archive, *id1, {});
  ASSERT_TRUE(r1.ok()) << r1.status().ToString();
  ASSERT_EQ(r1->record.state, AlignmentState::kAligned) << r1->record.message;
  ASSERT_TRUE(archive.StoreAlignment(*id1, r1->record).ok());
  auto ate1 = ComputeAlignedAte(r1->result.aligned, *s1.ground_truth, s0.trajectory, *s0.ground_truth);
  ASSERT_TRUE(ate1.ok()) << ate1.status().ToString();
  std::printf("session 1 vs root: ATE rmse %.4f m over %zu poses\n", ate1->rmse, ate1->pairs);
  EXPECT_LT(ate1->rmse, 0.10);

  // Session 2 now: references 0 and 1; its matches come from session 1 (no overlap with 0).
  auto r2 = AlignInArchive(archive, *id2, {});
  ASSERT_TRUE(r2.ok()) << r2.status().ToString();
  ASSERT_EQ(r2->record.state, AlignmentState::kAligned) << r2->record.message;
  EXPECT_EQ(std::set<std::int64_t>(r2->references.begin(), r2->references.end()), (std::set<std::int64_t>{*id0, *id1}));
  size_t accepted_from_1 = 0, accepted_from_0 = 0;
  for (const auto& m : r2->record.matches) {
    if (m.candidate.verdict != "accepted") continue;
    (m.reference_session_id == *id1 ? accepted_from_1 : accepted_from_0) += 1;
  }
  EXPECT_GE(accepted_from_1, 2u);
  EXPECT_EQ(accepted_from_0, 0u);
  ASSERT_EQ(r2->record.relative.size(), 1u);
  EXPECT_EQ(r2->record.relative.front().reference_session_id, *id1);
  ASSERT_TRUE(archive.StoreAlignment(*id2, r2->record).ok());

  // In the asset frame, session 2 agrees with where session 1 (placed there) puts it.
  auto stored1 = archive.LoadAlignment(*id1);
  ASSERT_TRUE(stored1.ok());
  const Trajectory s1_in_asset = InAsset(s1.trajectory, *stored1);
  auto ate2 = ComputeAlignedAte(r2->result.aligned, *s2.ground_truth, s1_in_asset, *s1.ground_truth);
  ASSERT_TRUE(ate2.ok()) << ate2.status().ToString();
  std::printf("session 2 vs session 1 in the asset frame: ATE rmse %.4f m over %zu poses\n", ate2->rmse, ate2->pairs);
  EXPECT_LT(ate2->rmse, 0.10);

  // Spatial history: keyframes of all three sessions carry asset-frame poses.
  const Eigen::Vector3d p = r2->result.aligned.poses.front().translation();
  auto near = archive.KeyframesNear(*asset, p, 3.0);
  ASSERT_TRUE(near.ok());
  std::set<std::int64_t> seen;
  for (const auto& k : *near) seen.insert(k.session_id);
  EXPECT_TRUE(seen.count(*id2));
  EXPECT_TRUE(seen.count(*id1)) << "session 2 starts where session 1 ends";
  EXPECT_TRUE(archive.CheckIntegrity().ok());
  fs::remove_all(dir);
}

}  // namespace
}  // namespace vlma
