#pragma once
// Two small simulated bridge sessions (3 s each, 160 x 120 images at 10 Hz, 30 lidar scans),
// simulated once per build tree (tests/sim_cache.h) and shared by the access and bad-input
// tests: enough to ingest, cheap to upload many times. Read-only (copy before modifying).

#include <filesystem>

#include "gtest/gtest.h"
#include "sim/simulator.h"
#include "tests/sim_cache.h"

namespace vlma::server::testing_harness {

inline std::filesystem::path SmallSessions() {
  static const std::filesystem::path dir = [] {
    sim::SimOptions o;
    o.scene = sim::SceneKind::kBridge;
    o.seed = 5;
    o.sessions = 2;
    o.duration = 3;
    o.width = 160;
    o.height = 120;
    o.focal = 100;
    auto r = test::CachedSimulation(o);
    EXPECT_TRUE(r.ok()) << r.status().ToString();
    return r.ok() ? *r : std::filesystem::path();
  }();
  return dir;
}

}  // namespace vlma::server::testing_harness
