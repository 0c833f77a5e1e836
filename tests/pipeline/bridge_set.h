#pragma once
// The simulated bridge set of the pipeline tests (pipeline_test.cpp, uncertainty_test.cpp):
// session 0, session 1 walked in reverse, session 2 the middle 45 % of the route, session 3
// of a different structure. Cached once per build tree (tests/sim_cache.h).

#include "sim/simulator.h"

namespace vlma::test {

inline sim::SimOptions BridgeSetOptions() {
  sim::SimOptions o;
  o.scene = sim::SceneKind::kBridge;
  o.seed = 21;
  o.sessions = 4;
  o.duration = 16;
  o.routes = {sim::RouteMode::kSame, sim::RouteMode::kReverse, sim::RouteMode::kPartial};
  o.foreign = true;
  return o;
}

}  // namespace vlma::test
