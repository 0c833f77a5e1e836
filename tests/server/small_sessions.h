#pragma once
// Two small simulated bridge sessions (3 s each, 160 x 120 images at 10 Hz, 30 lidar scans),
// simulated once per machine into the temp dir and shared by the access and bad-input tests:
// enough to ingest, cheap to upload many times.

#include <filesystem>

#include "service_harness.h"
#include "sim/simulator.h"

namespace vlma::server::testing_harness {

inline std::filesystem::path SmallSessions() {
  static const std::filesystem::path dir = CachedDir("vlma_small_sessions_bridge_s5_n2_d3_160x120", [](const fs::path& tmp) {
    sim::SimOptions o;
    o.scene = sim::SceneKind::kBridge;
    o.seed = 5;
    o.sessions = 2;
    o.duration = 3;
    o.width = 160;
    o.height = 120;
    o.focal = 100;
    o.out = tmp;
    auto r = sim::Simulate(o);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
  });
  return dir;
}

}  // namespace vlma::server::testing_harness
