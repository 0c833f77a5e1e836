#pragma once
/// vlma-sim's engine: simulates K inspection sessions of a scene and writes each in the
/// session format (io/session.h) plus ground_truth.tum (true T_asset_lidar at every scan and
/// image time) and DIR/scenario.json (every parameter and per-session figures).
/// Deterministic for a given seed (bit-identical files whatever the thread count).

#include <cstdint>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "core/camera.h"
#include "core/status.h"
#include "sim/motion.h"
#include "sim/scene.h"
#include "sim/sensors.h"

namespace vlma::sim {

struct SimOptions {
  SceneKind scene = SceneKind::kBridge;
  std::uint64_t seed = 1;
  int sessions = 2;
  std::filesystem::path out;
  double duration = 60.0;          ///< s per full session
  double speed = 1.25;             ///< m/s walking speed (1-1.5)
  /// Route per session (session 0 always walks the base route); the last entry repeats.
  std::vector<RouteMode> routes = {RouteMode::kSame};
  double drift_percent = 1.0;      ///< max position error / path length, percent
  double offset_min = 10.0, offset_max = 100.0;  ///< m, world-frame offset range
  double growing_spall_m = 0.0;    ///< > 0: one spall deepening this much per session, m
  ChangeLevel changes = ChangeLevel::kSome;
  TextureLevel texture = TextureLevel::kNormal;
  double lidar_dropout = 0.0;      ///< fraction of returns lost
  double darkness = 0.0;           ///< [0, 0.95]: underexposed shaded regions (soffit)
  bool foreign = false;            ///< last session: a different structure, no overlap
  bool chain = false;              ///< session k overlaps only k-1 and k+1
  int width = 640, height = 480;
  double focal = 400.0;            ///< px
  bool distortion = false;         ///< radtan lens distortion in the images
  double camera_rate = 10.0;       ///< Hz (10-20)
  double lidar_rate = 10.0;        ///< Hz
  std::string image_format = "jpg";  ///< jpg | png
  std::string scan_format = "bin";   ///< bin | pcd | ply
  bool write_images = true;        ///< false: lidar-only sessions

  Status Validate() const;
  CameraIntrinsics Intrinsics() const;
};

struct SessionSummary {
  int index = 0;
  std::filesystem::path dir;
  RouteMode route = RouteMode::kSame;
  bool foreign = false;
  int chain_window = -1;
  size_t scans = 0, images = 0;
  double duration = 0;             ///< s
  double path_length = 0;          ///< m
  double drift_max_error = 0;      ///< m
  Pose T_world_asset = Pose::Identity();
  int changed_objects = 0;
  size_t damage_patches = 0;
  std::vector<ObjectChange> object_changes;  ///< against session 0 (scenario.json "changes")
  std::vector<DamageTruth> damage;           ///< every patch present (scenario.json "damage")
  double mean_points_per_scan = 0;
  double seconds = 0;              ///< wall time to simulate
};

/// Progress: session index, fraction of that session done [0, 1].
using SimProgress = std::function<void(int session, double fraction)>;

Result<std::vector<SessionSummary>> Simulate(const SimOptions& options, const SimProgress& progress = {});

/// Parses "same", "reverse", ... and comma lists; INVALID_ARGUMENT naming the bad word.
Result<std::vector<RouteMode>> ParseRoutes(const std::string& text);

}  // namespace vlma::sim
