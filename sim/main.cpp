// vlma-sim: simulated multi-session inspection data with exact ground truth.
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <map>
#include <string>

#include "sim/simulator.h"

namespace {

using vlma::sim::SimOptions;

constexpr const char* kUsage = R"(usage: vlma-sim --scene lab|bridge --seed N --sessions K --out DIR [options]

Writes DIR/session_0 .. session_{K-1} (session format + ground_truth.tum) and DIR/scenario.json.
  --duration S         seconds per session (default 60)
  --speed V            walking speed, m/s (default 1.25)
  --route LIST         per-session route modes, comma separated: same|reverse|shifted|partial
                       (session 0 walks the base route; the last mode repeats; default same)
  --drift P            SLAM drift, percent of distance travelled (default 1)
  --offset A[-B]       world-frame offset range in metres (default 10-100), any yaw
  --changes none|some|many   scene changes between sessions (default some)
  --texture normal|low       low = mostly bare concrete (default normal)
  --lidar-dropout F    fraction of lidar returns lost (default 0)
  --darkness F         underexposed shaded regions / soffit, 0..0.95 (default 0)
  --foreign            the last session is of a different structure (no overlap)
  --chain              longer structure; session k overlaps only k-1 and k+1
  --width W --height H --focal F   camera (default 640 480 400)
  --distortion         radial-tangential lens distortion
  --camera-rate HZ     (default 10)     --lidar-rate HZ (default 10)
  --image-format jpg|png (default jpg)  --scan-format bin|pcd|ply (default bin)
  --no-images          lidar-only sessions
  --quiet              no progress output
)";

int Fail(const std::string& msg) {
  std::cerr << "vlma-sim: " << msg << "\n";
  return 2;
}

bool ParseDouble(const std::string& s, double* v) {
  char* end = nullptr;
  *v = std::strtod(s.c_str(), &end);
  return end && *end == '\0' && !s.empty();
}

}  // namespace

int main(int argc, char** argv) {
  SimOptions o;
  bool quiet = false;
  bool have_scene = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&](std::string* v) {
      if (i + 1 >= argc) return false;
      *v = argv[++i];
      return true;
    };
    std::string v;
    double d = 0;
    if (a == "-h" || a == "--help") {
      std::cout << kUsage;
      return 0;
    } else if (a == "--foreign") {
      o.foreign = true;
    } else if (a == "--chain") {
      o.chain = true;
    } else if (a == "--distortion") {
      o.distortion = true;
    } else if (a == "--no-images") {
      o.write_images = false;
    } else if (a == "--quiet") {
      quiet = true;
    } else if (!value(&v)) {
      return Fail("unknown option or missing value: " + a + "\n" + kUsage);
    } else if (a == "--scene") {
      if (v == "lab") o.scene = vlma::sim::SceneKind::kLab;
      else if (v == "bridge") o.scene = vlma::sim::SceneKind::kBridge;
      else return Fail("--scene must be lab or bridge, got '" + v + "'");
      have_scene = true;
    } else if (a == "--out") {
      o.out = v;
    } else if (a == "--route") {
      auto r = vlma::sim::ParseRoutes(v);
      if (!r.ok()) return Fail(r.status().message());
      o.routes = *r;
    } else if (a == "--changes") {
      if (v == "none") o.changes = vlma::sim::ChangeLevel::kNone;
      else if (v == "some") o.changes = vlma::sim::ChangeLevel::kSome;
      else if (v == "many") o.changes = vlma::sim::ChangeLevel::kMany;
      else return Fail("--changes must be none, some or many");
    } else if (a == "--texture") {
      if (v == "normal") o.texture = vlma::sim::TextureLevel::kNormal;
      else if (v == "low") o.texture = vlma::sim::TextureLevel::kLow;
      else return Fail("--texture must be normal or low");
    } else if (a == "--image-format") {
      o.image_format = v;
    } else if (a == "--scan-format") {
      o.scan_format = v;
    } else if (a == "--offset") {
      const auto dash = v.find('-', 1);
      double lo = 0, hi = 0;
      if (dash == std::string::npos) {
        if (!ParseDouble(v, &lo)) return Fail("--offset: not a number '" + v + "'");
        hi = lo;
      } else if (!ParseDouble(v.substr(0, dash), &lo) || !ParseDouble(v.substr(dash + 1), &hi)) {
        return Fail("--offset: expected MIN-MAX, got '" + v + "'");
      }
      o.offset_min = lo;
      o.offset_max = hi;
    } else if (!ParseDouble(v, &d)) {
      return Fail(a + ": not a number '" + v + "'");
    } else if (a == "--seed") {
      if (d < 0) return Fail("--seed must be >= 0");
      o.seed = static_cast<std::uint64_t>(d);
    } else if (a == "--sessions") {
      o.sessions = static_cast<int>(d);
    } else if (a == "--duration") {
      o.duration = d;
    } else if (a == "--speed") {
      o.speed = d;
    } else if (a == "--drift") {
      o.drift_percent = d;
    } else if (a == "--lidar-dropout") {
      o.lidar_dropout = d;
    } else if (a == "--darkness") {
      o.darkness = d;
    } else if (a == "--width") {
      o.width = static_cast<int>(d);
    } else if (a == "--height") {
      o.height = static_cast<int>(d);
    } else if (a == "--focal") {
      o.focal = d;
    } else if (a == "--camera-rate") {
      o.camera_rate = d;
    } else if (a == "--lidar-rate") {
      o.lidar_rate = d;
    } else {
      return Fail("unknown option " + a + "\n" + kUsage);
    }
  }
  if (!have_scene) return Fail("--scene is required\n" + std::string(kUsage));
  const bool tty = isatty(STDERR_FILENO) != 0;
  const auto start = std::chrono::steady_clock::now();
  auto progress = [&](int session, double f) {
    if (quiet) return;
    if (tty) {
      const int width = 30, filled = static_cast<int>(f * width);
      std::fprintf(stderr, "\rsession %d/%d [%s%s] %3.0f%%", session + 1, o.sessions,
                   std::string(static_cast<size_t>(filled), '#').c_str(),
                   std::string(static_cast<size_t>(width - filled), '.').c_str(), 100 * f);
      if (f >= 1.0) std::fprintf(stderr, "\n");
    } else if (f >= 1.0) {
      std::fprintf(stderr, "session %d/%d done\n", session + 1, o.sessions);
    }
  };
  auto result = vlma::sim::Simulate(o, progress);
  if (!result.ok()) return Fail(result.status().ToString());
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  std::printf("%-10s %-8s %6s %6s %8s %8s %9s %9s %8s %7s\n", "session", "route", "scans", "images",
              "length_m", "drift_m", "offset_m", "yaw_deg", "pts/scan", "time_s");
  for (const auto& s : *result) {
    const double yaw = std::atan2(s.T_world_asset.linear()(1, 0), s.T_world_asset.linear()(0, 0)) * 180 / M_PI;
    std::printf("%-10s %-8s %6zu %6zu %8.1f %8.2f %9.1f %9.1f %8.0f %7.1f%s\n",
                s.dir.filename().string().c_str(), vlma::sim::RouteModeName(s.route), s.scans, s.images,
                s.path_length, s.drift_max_error, s.T_world_asset.translation().norm(), yaw,
                s.mean_points_per_scan, s.seconds, s.foreign ? "  (foreign structure)" : "");
  }
  std::printf("wrote %s/scenario.json in %.1f s\n", o.out.string().c_str(), secs);
  return 0;
}
