// vlma-sim: simulated multi-session inspection data with exact ground truth.
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <map>
#include <string>

#include "sim/simulator.h"

namespace {

using vlma::sim::SimOptions;

int Fail(const std::string& msg) {
  std::cerr << "vlma-sim: " << msg << "\n";
  return 2;
}

/// "A-B" or "A" (metres).
bool ParseOffset(const std::string& v, SimOptions& o) {
  const auto dash = v.find('-', 1);
  try {
    std::size_t used = 0;
    if (dash == std::string::npos) {
      o.offset_min = o.offset_max = std::stod(v, &used);
      return used == v.size();
    }
    const std::string lo = v.substr(0, dash), hi = v.substr(dash + 1);
    o.offset_min = std::stod(lo, &used);
    if (used != lo.size()) return false;
    o.offset_max = std::stod(hi, &used);
    return used == hi.size();
  } catch (const std::exception&) {
    return false;
  }
}

void DefineOptions(CLI::App& app, SimOptions& o, bool& quiet) {
  static const std::map<std::string, vlma::sim::SceneKind> kScenes = {{"lab", vlma::sim::SceneKind::kLab},
                                                                        {"bridge", vlma::sim::SceneKind::kBridge}};
  static const std::map<std::string, vlma::sim::ChangeLevel> kChanges = {
      {"none", vlma::sim::ChangeLevel::kNone}, {"some", vlma::sim::ChangeLevel::kSome}, {"many", vlma::sim::ChangeLevel::kMany}};
  static const std::map<std::string, vlma::sim::TextureLevel> kTextures = {{"normal", vlma::sim::TextureLevel::kNormal},
                                                                            {"low", vlma::sim::TextureLevel::kLow}};
  app.add_option("--scene", o.scene, "lab | bridge")->required()->transform(CLI::CheckedTransformer(kScenes));
  app.add_option("--seed", o.seed, "scene and route seed (default 1)");
  app.add_option("--sessions", o.sessions, "number of sessions (default 2)");
  app.add_option("--out", o.out, "output folder: session_0 .. session_{K-1}, scenario.json")->required();
  app.add_option("--duration", o.duration, "seconds per session (default 60)");
  app.add_option("--speed", o.speed, "walking speed, m/s (default 1.25)");
  app.add_option_function<std::string>(
      "--route",
      [&o](const std::string& v) {
        auto r = vlma::sim::ParseRoutes(v);
        if (!r.ok()) throw CLI::ValidationError("--route", r.status().message());
        o.routes = *r;
      },
      "per-session route modes, comma separated: same|reverse|shifted|partial (session 0 walks the base route; "
      "the last mode repeats; default same)");
  app.add_option("--drift", o.drift_percent, "SLAM drift, percent of distance travelled (default 1)");
  app.add_option_function<std::string>(
      "--offset",
      [&o](const std::string& v) {
        if (!ParseOffset(v, o)) throw CLI::ValidationError("--offset", "expected MIN-MAX or one number (metres), got '" + v + "'");
      },
      "world-frame offset range A[-B] in metres (default 10-100), any yaw");
  app.add_option("--changes", o.changes, "scene changes between sessions: none | some | many (default some)")
      ->transform(CLI::CheckedTransformer(kChanges));
  app.add_option("--texture", o.texture, "normal | low: mostly bare concrete (default normal)")
      ->transform(CLI::CheckedTransformer(kTextures));
  app.add_option("--lidar-dropout", o.lidar_dropout, "fraction of lidar returns lost (default 0)");
  app.add_option("--darkness", o.darkness, "underexposed shaded regions / soffit, 0..0.95 (default 0)");
  app.add_flag("--foreign", o.foreign, "the last session is of a different structure (no overlap)");
  app.add_flag("--chain", o.chain, "longer structure; session k overlaps only k-1 and k+1");
  app.add_option("--width", o.width, "camera width, px (default 640)");
  app.add_option("--height", o.height, "camera height, px (default 480)");
  app.add_option("--focal", o.focal, "camera focal length, px (default 400)");
  app.add_flag("--distortion", o.distortion, "radial-tangential lens distortion");
  app.add_option("--camera-rate", o.camera_rate, "Hz (default 10)");
  app.add_option("--lidar-rate", o.lidar_rate, "Hz (default 10)");
  app.add_option("--image-format", o.image_format, "jpg | png (default jpg)");
  app.add_option("--scan-format", o.scan_format, "bin | pcd | ply (default bin)");
  app.add_flag_callback("--no-images", [&o] { o.write_images = false; }, "lidar-only sessions");
  app.add_flag("--quiet", quiet, "no progress output");
}

}  // namespace

int main(int argc, char** argv) {
  SimOptions o;
  bool quiet = false;
  CLI::App app("vlma-sim: simulated multi-session inspection data with exact ground truth. Writes "
               "DIR/session_0 .. session_{K-1} (session format + ground_truth.tum) and DIR/scenario.json.",
               "vlma-sim");
  DefineOptions(app, o, quiet);
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    return Fail(std::string(e.what()) + "\nRun `vlma-sim --help` for the options.");
  }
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
