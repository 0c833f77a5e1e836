#pragma once
/// Procedural inspection scenes in the asset frame (x east, y north, z up, metres; ground
/// at z = 0). A scene is a list of textured primitives grouped into objects, a lighting
/// set-up, shade regions (under a deck), damage patches and the centre line of the
/// inspection route. The same seed gives the same structure; `session` applies that
/// session's changes (moved/added/removed objects, damage, lighting).
/// Built once, then immutable; Cast() is const and thread-safe.

#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "sim/raycast.h"
#include "sim/texture.h"

namespace vlma::sim {

enum class SceneKind { kLab, kBridge };
enum class ChangeLevel { kNone, kSome, kMany };

struct Lighting {
  Eigen::Vector3f to_sun = Eigen::Vector3f(0.3f, 0.2f, 0.93f).normalized();  ///< unit
  float sun = 0.55f;       ///< directional strength
  float ambient = 0.5f;    ///< sky / room ambient
  float exposure = 1.0f;   ///< session exposure factor (camera gain multiplier)
};

/// Inside the box, sunlight is blocked and ambient scaled by `ambient_factor` (deck shade).
struct ShadeBox {
  Eigen::Vector3f lo, hi;
  float ambient_factor = 0.4f;
};

struct SceneOptions {
  SceneKind kind = SceneKind::kBridge;
  std::uint64_t seed = 1;
  double route_length = 75.0;   ///< metres of route one session walks (speed x duration)
  int sessions = 2;             ///< number of sessions (chain: sets the structure's length)
  bool chain = false;           ///< long structure walked in half-overlapping windows
  TextureLevel texture = TextureLevel::kNormal;
  double darkness = 0.0;        ///< [0, 1): extra underexposure of shaded regions
  ChangeLevel changes = ChangeLevel::kSome;
  int session = 0;              ///< which session's state to build (0 = base)
};

struct Scene {
  SceneKind kind = SceneKind::kBridge;
  std::vector<Primitive> prims;
  std::vector<DamagePatch> damage;
  std::vector<std::vector<int>> damage_by_prim;  ///< indices into damage, per primitive
  std::vector<ShadeBox> shade;
  Lighting lighting;
  TextureLevel texture = TextureLevel::kNormal;
  float darkness = 0.0f;
  std::vector<Eigen::Vector2d> route;  ///< centre line of the inspection route (xy)
  bool route_closed = true;
  double route_height = 1.7;           ///< sensor height above ground, metres
  int num_objects = 0;
  int num_movable = 0;
  int num_changed = 0;                 ///< objects moved/removed/added in this session

  /// Builds the BVH and damage index; call once after filling prims/damage.
  void Finalize();
  bool Cast(const Ray& ray, Hit* hit, std::int32_t hint = -1) const { return bvh.Intersect(ray, hit, hint); }
  Material MaterialOf(const Hit& hit) const {
    return static_cast<Material>(prims[static_cast<size_t>(hit.primitive)].material);
  }
  /// Light reaching a surface point with the given normal (before albedo and exposure).
  float Irradiance(const Eigen::Vector3f& point, const Eigen::Vector3f& normal) const;
  /// Albedo at a hit, with the footprint (metres per pixel/beam) for band-limiting.
  float AlbedoAt(const Hit& hit, float footprint, float time_s) const;

  Bvh bvh;
};

Scene BuildScene(const SceneOptions& options);
const char* SceneKindName(SceneKind k);
const char* ChangeLevelName(ChangeLevel c);

}  // namespace vlma::sim
