// End-to-end tests of the alignment pipeline on simulated sessions with ground truth.
#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>

#include "align/candidates.h"
#include "align/metrics.h"
#include "align/pipeline.h"
#include "io/session.h"
#include "sim/simulator.h"
#include "tests/pipeline/bridge_set.h"
#include "tests/sim_cache.h"
#include "tests/test_util.h"

namespace vlma {
namespace {

namespace fs = std::filesystem;


double Ate(const AlignmentResult& r, const Session& ref, const Session& tgt) {
  auto ate = ComputeAlignedAte(r.aligned, *tgt.ground_truth, ref.trajectory, *ref.ground_truth);
  EXPECT_TRUE(ate.ok()) << ate.status().ToString();
  return ate.ok() ? ate->rmse : 1e9;
}

// Bridge: session 0, session 1 walked in reverse, session 2 the middle 45 % of the route,
// session 3 of a different structure.
class BridgeSessions : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    auto r = test::CachedSimulation(test::BridgeSetOptions());
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    dir_ = new fs::path(*r);
  }
  static void TearDownTestSuite() { delete dir_; }
  static fs::path* dir_;
};
fs::path* BridgeSessions::dir_ = nullptr;

TEST_F(BridgeSessions, ReverseRouteAlignsNonRigidlyWithinTenCentimetres) {
  const Session ref = test::LoadOrFail(*dir_ / "session_0"), tgt = test::LoadOrFail(*dir_ / "session_1");
  PipelineOptions o;
  auto r = AlignSessions(ref, tgt, o);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->status, AlignmentResult::Status::kAligned) << r->message;
  const double nonrigid = Ate(*r, ref, tgt);
  o.method = Method::kVlmaRigid;
  auto rigid = AlignSessions(ref, tgt, o);
  ASSERT_TRUE(rigid.ok());
  ASSERT_EQ(rigid->status, AlignmentResult::Status::kAligned);
  const double rigid_ate = Ate(*rigid, ref, tgt);
  std::printf("reverse route: ATE rmse vlma %.4f m, vlma-rigid %.4f m (%zu relative poses)\n", nonrigid, rigid_ate,
              r->relative.size());
  EXPECT_LE(nonrigid, 0.10);
  EXPECT_LE(nonrigid, rigid_ate + 0.005);
  // Every stage reports.
  EXPECT_GE(r->stages.size(), 6u);
  for (const auto& s : r->stages) EXPECT_GE(s.time_ms, 0.0) << s.name;
  // Every placed pose says how well it is supported.
  ASSERT_EQ(r->support.size(), r->aligned.size());
  EXPECT_EQ(r->support_summary.total(), r->aligned.size());
  EXPECT_GT(r->support_summary.supported_fraction(), 0.8);
}

// A target that walks beyond the reference (the reference covers the middle 45 % of the
// route): poses the relative poses do not reach are placed but flagged, never silently
// aligned; the supported ones are right. Flags follow the accepted relative poses:
// supported within max_gap_s of one, extrapolated outside their span.
size_t CheckSupportFlags(const Session& ref, const Session& tgt, const PipelineOptions& o, const char* label,
                         AlignmentResult* out = nullptr) {
  auto r = AlignSessions(ref, tgt, o);
  EXPECT_TRUE(r.ok()) << r.status().ToString();
  if (!r.ok()) return 0;
  EXPECT_EQ(r->status, AlignmentResult::Status::kAligned) << r->message;
  EXPECT_EQ(r->support.size(), r->aligned.size());
  if (r->relative.empty() || r->support.size() != r->aligned.size()) return 0;
  const SupportSummary& s = r->support_summary;
  std::printf("target beyond a partial reference, %s: %zu supported, %zu extrapolated, %zu unsupported (%s)\n", label,
              s.supported, s.extrapolated, s.unsupported, r->message.c_str());
  TimeNs first = r->relative.front().target_time, last = first;
  for (const auto& m : r->relative) first = std::min(first, m.target_time), last = std::max(last, m.target_time);
  for (size_t i = 0; i < r->support.size(); ++i) {
    const TimeNs t = r->aligned.stamps[i];
    const SupportStatus st = r->support[i].status;
    EXPECT_TRUE(st != SupportStatus::kSupported || r->support[i].gap_s <= o.support.max_gap_s) << i;
    EXPECT_TRUE(st != SupportStatus::kExtrapolated || t < first || t > last) << i;
  }
  auto ate = ComputeAlignedAte(r->aligned, *tgt.ground_truth, ref.trajectory, *ref.ground_truth);
  EXPECT_TRUE(ate.ok()) << ate.status().ToString();
  if (!ate.ok()) return 0;
  size_t checked = 0;
  for (const AtePose& e : ate->poses) {
    const size_t i = static_cast<size_t>(
        std::lower_bound(r->aligned.stamps.begin(), r->aligned.stamps.end(), e.stamp) - r->aligned.stamps.begin());
    EXPECT_LT(i, r->support.size());
    if (i >= r->support.size() || r->support[i].status != SupportStatus::kSupported) continue;
    ++checked;
    EXPECT_LE(e.error_m, 0.20) << label << ": supported pose at " << ToSeconds(e.stamp - tgt.trajectory.begin_time())
                               << " s";
  }
  EXPECT_GT(checked, 0u);
  EXPECT_TRUE(s.extrapolated == 0 || r->message.find("extrapolated") != std::string::npos) << r->message;
  if (out) *out = *r;
  return s.supported;
}

TEST_F(BridgeSessions, PosesBeyondTheReferenceAreFlaggedNotSilentlyAligned) {
  const Session ref = test::LoadOrFail(*dir_ / "session_2"), tgt = test::LoadOrFail(*dir_ / "session_0");
  // Without the support-filling stages the relative poses stop short of the target's ends:
  // those poses must be flagged.
  PipelineOptions plain;
  plain.lpr_fallback = false;
  plain.consistency_admission = false;
  AlignmentResult r;
  const size_t plain_supported = CheckSupportFlags(ref, tgt, plain, "no fallback", &r);
  ASSERT_FALSE(r.support.empty());
  EXPECT_EQ(r.support.front().status, SupportStatus::kExtrapolated);
  EXPECT_EQ(r.support.back().status, SupportStatus::kExtrapolated);
  EXPECT_GT(r.support_summary.extrapolated, 0u);
  // The defaults (ScanContext fallback, consistency admission) support at least as many
  // poses, every supported one still within 0.20 m.
  EXPECT_GE(CheckSupportFlags(ref, tgt, PipelineOptions{}, "defaults"), plain_supported);
}

TEST_F(BridgeSessions, ForeignStructureIsNoOverlap) {
  const Session ref = test::LoadOrFail(*dir_ / "session_0"), tgt = test::LoadOrFail(*dir_ / "session_3");
  auto r = AlignSessions(ref, tgt, PipelineOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->status, AlignmentResult::Status::kNoOverlap) << r->message;
  EXPECT_TRUE(r->aligned.empty());
}

TEST_F(BridgeSessions, WholeMapGicpFailsAtLargeOffsetsAndSaysSo) {
  const Session ref = test::LoadOrFail(*dir_ / "session_0"), tgt = test::LoadOrFail(*dir_ / "session_1");
  const double offset = (ref.trajectory.poses.front() * ref.ground_truth->poses.front().inverse()).inverse().translation().norm();
  PipelineOptions o;
  o.method = Method::kGicp;
  auto r = AlignSessions(ref, tgt, o);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  std::printf("whole-map GICP at an offset of %.1f m: %s\n", offset, r->message.c_str());
  // The naive baseline cannot bridge the simulator's offsets; it must not return its wrong fit.
  EXPECT_EQ(r->status, AlignmentResult::Status::kNoOverlap) << r->message;
  EXPECT_TRUE(r->aligned.empty());
  ASSERT_EQ(r->candidates.size(), 1u);
  EXPECT_FALSE(r->candidates[0].fitness_pass);
}

TEST_F(BridgeSessions, WholeMapGicpAlignsWhenTheMapsCoincide) {
  const Session ref = test::LoadOrFail(*dir_ / "session_0");
  PipelineOptions o;
  o.method = Method::kGicp;
  auto r = AlignSessions(ref, ref, o);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->status, AlignmentResult::Status::kAligned) << r->message;
  EXPECT_LT(r->candidates[0].T_ref_target.translation().norm(), 0.05);
  EXPECT_LT(r->candidates[0].fitness_mean, 0.05);
}

// Fair baselines: each method is timed only on what it uses, so vma builds no ScanContext
// index (it never queries one) and vlma without lidar retrieval builds none either.
TEST_F(BridgeSessions, MethodsIndexOnlyWhatTheyUse) {
  const Session ref = test::LoadOrFail(*dir_ / "session_0"), tgt = test::LoadOrFail(*dir_ / "session_1");
  const auto has_stage = [](const AlignmentResult& r, const std::string& name) {
    for (const auto& s : r.stages) {
      if (s.name == name) return true;
    }
    return false;
  };
  PipelineOptions o;
  o.method = Method::kVma;
  auto vma = AlignSessions(ref, tgt, o);
  ASSERT_TRUE(vma.ok()) << vma.status().ToString();
  EXPECT_TRUE(has_stage(*vma, "target features"));
  EXPECT_FALSE(has_stage(*vma, "reference scancontext"));
  EXPECT_FALSE(has_stage(*vma, "target scancontext"));
  EXPECT_FALSE(has_stage(*vma, "lpr_retrieval"));
  o.method = Method::kVlma;
  o.lidar_retrieval = false;
  o.scancontext_filter = false;
  o.geometric_verification = false;
  o.registration_stride_s = 1e3;  // one registration: this test is about the index
  auto vlma = AlignSessions(ref, tgt, o);
  ASSERT_TRUE(vlma.ok()) << vlma.status().ToString();
  EXPECT_FALSE(has_stage(*vlma, "target scancontext"));
  EXPECT_FALSE(has_stage(*vlma, "lpr_retrieval"));
}

TEST_F(BridgeSessions, VisionMethodsNeedImagesLidarOnlyWorksWithLma) {
  sim::SimOptions o;
  o.scene = sim::SceneKind::kBridge;
  o.seed = 21;
  o.sessions = 2;
  o.duration = 12;
  o.write_images = false;
  auto cached = test::CachedSimulation(o);
  ASSERT_TRUE(cached.ok()) << cached.status().ToString();
  const fs::path dir = *cached;
  const Session ref = test::LoadOrFail(dir / "session_0"), tgt = test::LoadOrFail(dir / "session_1");
  PipelineOptions p;
  auto bad = AlignSessions(ref, tgt, p);
  EXPECT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("lma"), std::string::npos) << bad.status().message();
  p.method = Method::kLma;
  auto r = AlignSessions(ref, tgt, p);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->status, AlignmentResult::Status::kAligned) << r->message;
  const double ate = Ate(*r, ref, tgt);
  std::printf("lma on lidar-only sessions: ATE rmse %.4f m\n", ate);
  EXPECT_LT(ate, 0.15);
}

TEST(PipelineOptionsTest, BadOptionsAreRejectedWithTheirName) {
  PipelineOptions o;
  o.num_threads = 0;
  EXPECT_NE(o.Validate().message().find("num_threads"), std::string::npos);
  o.num_threads = 2;
  o.vpr_candidates = 0;
  EXPECT_NE(o.Validate().message().find("vpr_candidates"), std::string::npos);
  o.vpr_candidates = 1;
  o.aggregate_memory_mb = 0;
  EXPECT_NE(o.Validate().message().find("aggregate_memory_mb"), std::string::npos);
  o.aggregate_memory_mb = 320;
  o.place_snap_s = -1;
  EXPECT_NE(o.Validate().message().find("place_snap_s"), std::string::npos);
  o.place_snap_s = 1;
  o.registration_voxels.voxel = 0;
  EXPECT_NE(o.Validate().message().find("registration_voxels"), std::string::npos);
  o.registration_voxels.voxel = 0.45;
  EXPECT_TRUE(o.Validate().ok()) << o.Validate().message();
  EXPECT_FALSE(ParseMethod("icp").ok());
  EXPECT_EQ(*ParseMethod("vlma-rigid"), Method::kVlmaRigid);
}

// Registrations only where the spline needs support: a slot's lidar-retrieved candidate is
// registered only when no visual candidate of that slot passed registration.
TEST(ThinSupported, KeepsLidarCandidatesOnlyInSlotsWithoutARegisteredVisualOne) {
  PipelineOptions o;
  o.registration_stride_s = 2.0;
  constexpr TimeNs kBegin = 1'000'000'000'000;
  const auto at = [](double s) { return kBegin + FromSeconds(s); };
  AlignmentResult res;
  const auto add = [&](double t, bool lidar, bool passed) {
    MatchCandidate c;
    c.target_time = at(t);
    c.lidar_retrieved = lidar;
    c.fitness_pass = passed;
    res.candidates.push_back(c);
    return res.candidates.size() - 1;
  };
  add(0.5, false, true);                  // slot 0: visual passed
  const size_t l0 = add(1.5, true, false);  // slot 0 lidar: not needed
  add(2.5, false, false);                 // slot 1: visual failed
  const size_t l1 = add(3.0, true, false);  // slot 1 lidar: needed
  const size_t l2 = add(5.0, true, false);  // slot 2: no visual at all: needed
  const std::vector<size_t> needed = stages::ThinSupported({l0, l1, l2}, kBegin, o, res);
  EXPECT_EQ(needed, (std::vector<size_t>{l1, l2}));
  EXPECT_EQ(res.candidates[l0].verdict, "thinned");
  EXPECT_NE(res.candidates[l1].verdict, "thinned");
  EXPECT_EQ(stages::RegistrationSlot(at(3.99), kBegin, o), 1);
  EXPECT_EQ(stages::RegistrationSlot(at(4.0), kBegin, o), 2);
}

/// No false alignments: a session of a different structure is refused, for many seeds
/// and both scenes.
TEST(PipelineForeign, NoOverlapOverTenSeeds) {
  int refused = 0, total = 0;
  for (int i = 0; i < 10; ++i) {
    sim::SimOptions o;
    o.scene = i % 2 == 0 ? sim::SceneKind::kBridge : sim::SceneKind::kLab;
    o.seed = 100 + static_cast<std::uint64_t>(i);
    o.sessions = 2;
    o.duration = 10;
    o.foreign = true;
    o.width = 480;
    o.height = 360;
    o.focal = 300;
    auto cached = test::CachedSimulation(o);
    ASSERT_TRUE(cached.ok()) << cached.status().ToString();
    const fs::path dir = *cached;
    const Session ref = test::LoadOrFail(dir / "session_0"), tgt = test::LoadOrFail(dir / "session_1");
    auto r = AlignSessions(ref, tgt, PipelineOptions{});
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    ++total;
    refused += r->status == AlignmentResult::Status::kNoOverlap;
    EXPECT_EQ(r->status, AlignmentResult::Status::kNoOverlap)
        << sim::SceneKindName(o.scene) << " seed " << o.seed << ": " << r->message;
  }
  std::printf("foreign sessions refused: %d of %d\n", refused, total);
}

}  // namespace
}  // namespace vlma
