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
  /// > 0: one spall on a face in full view of the route, absent in session 0, whose depth is
  /// this many metres times the session index (it deepens by this much per visit).
  double growing_spall_m = 0.0;
  int session = 0;              ///< which session's state to build (0 = base)
};

/// Ground truth of one object that differs from the base scene (session 0), asset frame.
struct ObjectChange {
  enum class Kind { kMoved, kRemoved, kAdded };
  Kind kind = Kind::kMoved;
  std::string id;    ///< "o<k>": base object k; "s<session>a<k>": object k added in that session
  std::string type;  ///< "barrel", "crate", "van", ...
  /// Axis-aligned bounds over the object's primitives in the base scene / in this session
  /// (empty boxes when absent: added / removed).
  Eigen::AlignedBox3f before, after;
};

/// Ground truth of one damage patch of this session's scene, asset frame.
struct DamageTruth {
  std::string kind;      ///< "spall", "cracks", "efflorescence", "rust", or "debris" (a spall's rubble)
  Eigen::Vector3f center = Eigen::Vector3f::Zero();  ///< on the intact surface (debris: its top)
  Eigen::Vector3f normal = Eigen::Vector3f::UnitZ();  ///< outward, unit
  float radius = 0;      ///< m
  float depth = 0;       ///< m, of the geometry below the intact surface (spall cavity)
  float height = 0;      ///< m, of the geometry above it (debris above the ground)
  int session = 0;       ///< the session that introduced it
  bool grew = false;     ///< deeper in this session than in the previous one
  bool texture_only = false;  ///< no geometry: appearance only (cracks, efflorescence, rust)
  bool growing = false;  ///< the --growing-spall patch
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
  std::vector<ObjectChange> object_changes;  ///< against session 0, in object order
  std::vector<DamageTruth> damage_truth;     ///< every patch (and debris) of this session

  /// Builds the BVH and damage index; call once after filling prims/damage.
  void Finalize();
  /// Nearest hit, with the damage geometry (spall cavities) applied.
  bool Cast(const Ray& ray, Hit* hit, std::int32_t hint = -1) const {
    if (!bvh.Intersect(ray, hit, hint)) return false;
    ApplyDamageGeometry(ray, hit);
    return true;
  }
  /// Moves a hit on an intact face into the spall cavity it falls in, if any.
  void ApplyDamageGeometry(const Ray& ray, Hit* hit) const;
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
