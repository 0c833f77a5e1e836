// Tests of the per-place timeline (align/changes/timeline.h): the weighted trend on exact
// lines, and a chain of 4 simulated sessions where one spall deepens 1 cm per visit (placed
// by their ground truth, the asset frame), with and without registration uncertainty.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>

#include "align/changes/timeline.h"
#include "sim/scene.h"
#include "sim/simulator.h"
#include "tests/sim_cache.h"
#include "tests/test_util.h"

namespace vlma::changes {
namespace {

namespace fs = std::filesystem;

TEST(TimelineTrend, ExactLineAndItsUncertainty) {
  const std::vector<double> t = {0.0, 0.25, 0.5, 0.75}, v = {0.01, 0.0075, 0.005, 0.0025}, s(4, 0.001);
  const TimelineTrend f = FitTrend(t, v, s);
  ASSERT_TRUE(f.fitted);
  EXPECT_NEAR(f.rate_m_per_year, -0.01, 1e-12);
  EXPECT_NEAR(f.offset_m, 0.01, 1e-12);
  EXPECT_NEAR(f.reduced_chi2, 0.0, 1e-12);
  // sigma_b = sqrt(sum w / det) for equal weights: sigma / sqrt(sum (t - mean)^2).
  EXPECT_NEAR(f.rate_sigma_m_per_year, 0.001 / std::sqrt(0.3125), 1e-9);
  EXPECT_TRUE(f.significant);
  // Scatter beyond the sigmas inflates the rate's uncertainty; a flat noisy series is not a trend.
  const std::vector<double> flat = {0.0, 0.004, -0.004, 0.001};
  const TimelineTrend g = FitTrend(t, flat, s);
  ASSERT_TRUE(g.fitted);
  EXPECT_GT(g.reduced_chi2, 1.0);
  EXPECT_FALSE(g.significant);
  // One time only or a single entry: no trend.
  EXPECT_FALSE(FitTrend(std::vector<double>{0.0, 0.0}, std::vector<double>{0.0, 1.0}, std::vector<double>{1.0, 1.0}).fitted);
  EXPECT_FALSE(FitTrend(std::vector<double>{0.0}, std::vector<double>{0.0}, std::vector<double>{1.0}).fitted);
}

/// Four lidar-only lab sessions 30 days apart; the growing spall is 0, 1, 2, 3 cm deep.
class GrowingSpall : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    sim::SimOptions o;
    o.scene = sim::SceneKind::kLab;
    o.seed = 4;
    o.sessions = 4;
    o.duration = 10.0;
    o.changes = sim::ChangeLevel::kNone;
    o.growing_spall_m = 0.01;
    o.write_images = false;
    auto dir = test::CachedSimulation(o);
    ASSERT_TRUE(dir.ok()) << dir.status().ToString();
    sim::SceneOptions so;
    so.kind = o.scene;
    so.seed = o.seed;
    so.route_length = o.speed * o.duration;
    so.sessions = o.sessions;
    so.changes = o.changes;
    so.growing_spall_m = o.growing_spall_m;
    so.session = 3;
    const sim::Scene scene = sim::BuildScene(so);
    for (const auto& d : scene.damage_truth) {
      if (d.growing) spall_ = new sim::DamageTruth(d);
    }
    ASSERT_NE(spall_, nullptr) << "the simulator placed no growing spall";
    sessions_ = new std::vector<Session>;
    for (int i = 0; i < o.sessions; ++i) sessions_->push_back(test::LoadOrFail(*dir / ("session_" + std::to_string(i))));
  }
  static void TearDownTestSuite() {
    delete spall_;
    delete sessions_;
    spall_ = nullptr;
    sessions_ = nullptr;
  }
  /// Ground-truth poses; sessions after the first get an isotropic position sigma.
  static std::vector<TimelineSessionInput> Inputs(double registration_sigma = 0.0) {
    std::vector<TimelineSessionInput> in;
    for (size_t i = 0; i < sessions_->size(); ++i) {
      const Session& s = (*sessions_)[i];
      TimelineSessionInput t{&s, *s.ground_truth, {}, s.trajectory.stamps.front()};
      if (registration_sigma > 0 && i > 0) {
        Matrix6d cov = Matrix6d::Zero();
        cov.topLeftCorner<3, 3>().diagonal().setConstant(registration_sigma * registration_sigma);
        t.covariance.assign(t.T_frame_lidar.size(), cov);
      }
      in.push_back(std::move(t));
    }
    return in;
  }
  static Eigen::Vector3d Centre() { return spall_->center.cast<double>(); }
  static double TrueRatePerYear() {
    const auto& s = *sessions_;
    const double years = static_cast<double>(s[3].trajectory.stamps.front() - s[0].trajectory.stamps.front()) /
                         (365.25 * 86400.0 * 1e9);
    return -0.03 / years;  // 3 cm deeper (a loss: negative) over the chain
  }
  static sim::DamageTruth* spall_;
  static std::vector<Session>* sessions_;
};
sim::DamageTruth* GrowingSpall::spall_ = nullptr;
std::vector<Session>* GrowingSpall::sessions_ = nullptr;

TEST_F(GrowingSpall, FindsTheDeepeningTrendWithin20Percent) {
  const auto in = Inputs();
  auto r = ComputeTimeline(in, Centre(), TimelineOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->entries.size(), 4u);
  EXPECT_GE(r->cores, 10);
  EXPECT_GT(r->normal.dot(spall_->normal.cast<double>()), 0.9);
  for (size_t k = 0; k < 4; ++k) {
    const TimelineEntry& e = r->entries[k];
    EXPECT_EQ(e.session, k);
    ASSERT_TRUE(e.observed) << "session " << k << ": " << e.note;
    EXPECT_NEAR(e.distance_m, -0.01 * static_cast<double>(k), 0.003) << "session " << k;
    if (k > 0) {
      EXPECT_TRUE(e.significant) << "session " << k << " lod " << e.lod_m;
    }
  }
  EXPECT_TRUE(r->entries[0].reference);
  ASSERT_TRUE(r->trend.fitted);
  EXPECT_EQ(r->trend.sessions, 4);
  const double truth = TrueRatePerYear();
  EXPECT_NEAR(r->trend.rate_m_per_year, truth, 0.2 * std::abs(truth))
      << "rate " << 1000 * r->trend.rate_m_per_year << " mm/year, truth " << 1000 * truth;
  EXPECT_TRUE(r->trend.significant);
  std::printf("timeline: rate %.1f +- %.1f mm/year (truth %.1f), %d cores, %.0f ms\n", 1000 * r->trend.rate_m_per_year,
              1000 * r->trend.rate_sigma_m_per_year, 1000 * truth, r->cores, r->total_ms);
}

TEST_F(GrowingSpall, ChangesUnderTheLevelOfDetectionAreNotSignificant) {
  // 1 cm of registration sigma along every normal: LoD95 >= 1.96 cm, so the 1 cm visit is
  // under it and the 3 cm one above.
  const auto in = Inputs(0.01);
  auto r = ComputeTimeline(in, Centre(), TimelineOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->entries.size(), 4u);
  for (const auto& e : r->entries) ASSERT_TRUE(e.observed) << e.note;
  EXPECT_GT(r->entries[1].lod_m, 0.0196);
  EXPECT_NEAR(r->entries[1].registration_sigma_m, 0.01, 0.002);
  EXPECT_FALSE(r->entries[1].significant) << r->entries[1].distance_m << " +- " << r->entries[1].lod_m;
  EXPECT_TRUE(r->entries[3].significant) << r->entries[3].distance_m << " +- " << r->entries[3].lod_m;
  ASSERT_TRUE(r->trend.fitted);
  EXPECT_GT(r->trend.rate_sigma_m_per_year, 0.0);
}

TEST_F(GrowingSpall, AnIntactPlaceHasNoSignificantChangeNorTrend) {
  // Below the spall on the same wall (its disc spans 1.1-1.7 m above the ground).
  const Eigen::Vector3d below = Centre() - Eigen::Vector3d(0, 0, 0.65);
  const auto in = Inputs();
  auto r = ComputeTimeline(in, below, TimelineOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  int observed = 0;
  for (const auto& e : r->entries) {
    observed += e.observed;
    EXPECT_FALSE(e.significant) << "session " << e.session << ": " << e.distance_m << " +- " << e.lod_m;
    EXPECT_LT(std::abs(e.distance_m), 0.005);
  }
  EXPECT_EQ(observed, 4);
  ASSERT_TRUE(r->trend.fitted);
  EXPECT_FALSE(r->trend.significant) << 1000 * r->trend.rate_m_per_year << " mm/year";
}

TEST_F(GrowingSpall, APlaceNoSessionSawIsNotObserved) {
  const auto in = Inputs();
  auto r = ComputeTimeline(in, Centre() + Eigen::Vector3d(500, 0, 0), TimelineOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  for (const auto& e : r->entries) {
    EXPECT_FALSE(e.observed);
    EXPECT_FALSE(e.note.empty());
  }
  EXPECT_FALSE(r->trend.fitted);
  EXPECT_EQ(r->cores, 0);
}

TEST(Timeline, RefusesBadInputWithAMessage) {
  TimelineOptions o;
  o.radius_m = -1;
  EXPECT_EQ(o.Validate().code(), StatusCode::kInvalidArgument);
  std::vector<TimelineSessionInput> none;
  auto r = ComputeTimeline(none, Eigen::Vector3d(NAN, 0, 0), TimelineOptions{});
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(r.status().message().find("finite"), std::string::npos) << r.status().message();
  std::vector<TimelineSessionInput> missing(1);
  r = ComputeTimeline(missing, Eigen::Vector3d::Zero(), TimelineOptions{});
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
  Session s;
  TimelineSessionInput bad{&s, {}, std::vector<Matrix6d>(2, Matrix6d::Zero()), 0};
  r = ComputeTimeline(std::span<const TimelineSessionInput>(&bad, 1), Eigen::Vector3d::Zero(), TimelineOptions{});
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(r.status().message().find("covariances"), std::string::npos) << r.status().message();
}

}  // namespace
}  // namespace vlma::changes
