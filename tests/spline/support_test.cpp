// Per-pose support (align/support.h): which placed poses the relative poses constrain.
#include "align/support.h"

#include <gtest/gtest.h>

#include <cmath>
#include <vector>

namespace vlma {
namespace {

constexpr TimeNs kS = 1'000'000'000;

std::vector<TimeNs> Seconds(std::initializer_list<double> s) {
  std::vector<TimeNs> out;
  for (double x : s) out.push_back(FromSeconds(x));
  return out;
}

TEST(Support, GapsToTheNearestRelativePoseDecideTheStatus) {
  // Relative poses at 10, 12, 14 and 30 s (a hole from 14 to 30 s); poses every second.
  const auto relative = Seconds({30, 12, 10, 14, 12});  // any order, repeats allowed
  std::vector<TimeNs> stamps;
  for (int t = 0; t <= 40; ++t) stamps.push_back(t * kS);
  const auto s = ComputeSupport(relative, stamps, SupportOptions{});
  ASSERT_EQ(s.size(), stamps.size());
  EXPECT_EQ(s[0].status, SupportStatus::kExtrapolated);  // 10 s before the first
  EXPECT_DOUBLE_EQ(s[0].gap_s, 10.0);
  EXPECT_EQ(s[6].status, SupportStatus::kExtrapolated);  // 4 s before the first
  EXPECT_EQ(s[7].status, SupportStatus::kSupported);     // 3 s before: the limit is inclusive
  EXPECT_EQ(s[11].status, SupportStatus::kSupported);
  EXPECT_DOUBLE_EQ(s[11].gap_s, 1.0);
  EXPECT_EQ(s[17].status, SupportStatus::kSupported);    // 3 s after 14
  EXPECT_EQ(s[18].status, SupportStatus::kUnsupported);  // inside the span, 4 s from either side
  EXPECT_EQ(s[22].status, SupportStatus::kUnsupported);
  EXPECT_DOUBLE_EQ(s[22].gap_s, 8.0);
  EXPECT_EQ(s[27].status, SupportStatus::kSupported);
  EXPECT_EQ(s[33].status, SupportStatus::kSupported);
  EXPECT_EQ(s[34].status, SupportStatus::kExtrapolated);
  for (const auto& p : s) EXPECT_TRUE(std::isnan(p.sigma_m));

  const SupportSummary sum = Summarize(s);
  EXPECT_EQ(sum.total(), stamps.size());
  EXPECT_EQ(sum.supported, 11u + 7u);  // 7..17 and 27..33
  EXPECT_EQ(sum.unsupported, 9u);      // 18..26
  EXPECT_EQ(sum.extrapolated, 7u + 7u);
  EXPECT_DOUBLE_EQ(sum.max_gap_s, 10.0);
}

TEST(Support, AKnownSigmaAboveTheLimitIsNotSupported) {
  const auto relative = Seconds({5});
  const auto stamps = Seconds({4, 5, 6});
  const std::vector<double> sigma = {0.02, std::nan(""), 0.5};
  const auto s = ComputeSupport(relative, stamps, SupportOptions{}, sigma);
  EXPECT_EQ(s[0].status, SupportStatus::kSupported);
  EXPECT_EQ(s[1].status, SupportStatus::kSupported);  // unknown sigma: the gap decides
  EXPECT_EQ(s[2].status, SupportStatus::kExtrapolated);
  EXPECT_DOUBLE_EQ(s[2].sigma_m, 0.5);
}

TEST(Support, NoRelativePosesMeansEverythingIsExtrapolated) {
  const auto s = ComputeSupport({}, Seconds({1, 2}), SupportOptions{});
  for (const auto& p : s) {
    EXPECT_EQ(p.status, SupportStatus::kExtrapolated);
    EXPECT_TRUE(std::isinf(p.gap_s));
  }
}

TEST(Support, NamesRoundTripAndBadOptionsAreNamed) {
  for (SupportStatus st : {SupportStatus::kSupported, SupportStatus::kExtrapolated, SupportStatus::kUnsupported}) {
    auto p = ParseSupportStatus(SupportStatusName(st));
    ASSERT_TRUE(p.ok());
    EXPECT_EQ(*p, st);
  }
  EXPECT_FALSE(ParseSupportStatus("aligned").ok());
  SupportOptions o;
  o.max_gap_s = 0;
  EXPECT_NE(o.Validate().message().find("max_gap_s"), std::string::npos);
  o = {};
  o.max_sigma_m = -1;
  EXPECT_NE(o.Validate().message().find("max_sigma_m"), std::string::npos);
}

}  // namespace
}  // namespace vlma
