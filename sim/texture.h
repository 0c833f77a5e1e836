#pragma once
/// Procedural surface appearance: albedo in [0, 1] of a surface point from its material,
/// surface seed and (u, v) in metres. Every pattern is band-limited by the pixel footprint
/// (metres covered by one pixel at that point), so distant surfaces fade to their mean
/// instead of aliasing into noise that differs between views. Pure functions, thread-safe.

#include <cstdint>
#include <vector>

#include <Eigen/Core>

namespace vlma::sim {

enum class Material : std::uint8_t {
  kConcrete,    ///< cast concrete: mottling, aggregate, stains, cracks, markings
  kFormwork,    ///< cast in place: plywood panel lines + tie holes + graffiti near ground
  kPrecast,     ///< smooth precast (girders): fewer marks
  kBlockWall,   ///< concrete masonry units with mortar joints
  kStrongFloor, ///< lab strong floor: tie-down hole grid, painted lines, tyre stains
  kSteel,       ///< painted steel: bolts, rust streaks, labels
  kEquipment,   ///< cabinets, pumps: paint, vents, warning labels
  kCardboard,   ///< boxes on shelves: tape, labels
  kWood,        ///< pallets, timber: grain and plank gaps
  kGrass,
  kSoil,
  kGravel,
  kFoliage,
  kWater,       ///< no lidar returns; time-varying ripples (no stable features)
  kSign,        ///< boards with high-contrast markings
};
constexpr int kMaterialCount = static_cast<int>(Material::kSign) + 1;

enum class TextureLevel : std::uint8_t { kNormal, kLow, kNone };

/// A damage patch on one primitive's surface (spall, crack cluster, efflorescence, rust).
struct DamagePatch {
  enum class Kind : std::uint8_t { kSpall, kCracks, kEfflorescence, kRust };
  Kind kind = Kind::kSpall;
  std::int32_t primitive = -1;
  std::int32_t face = -1;  ///< -1 = any face
  Eigen::Vector2f center_uv = Eigen::Vector2f::Zero();  ///< metres
  float radius = 0.3f;                                  ///< metres
  std::uint32_t seed = 0;
  /// Spalls: depth of the cavity (a flat-bottomed disc of `radius` recessed into the face),
  /// metres; 0 = texture only (cracks, efflorescence, rust, or a face too small to recess).
  float depth = 0.0f;
};

struct SurfacePoint {
  Material material = Material::kConcrete;
  std::uint32_t seed = 0;
  Eigen::Vector2f uv = Eigen::Vector2f::Zero();  ///< metres on the surface
  float height = 0;        ///< metres above the primitive's bottom (graffiti lives low)
  float footprint = 0.01f; ///< metres per pixel (or per lidar beam) at this point
  float time_s = 0;        ///< seconds (water ripples)
  TextureLevel level = TextureLevel::kNormal;
};

/// Albedo in [0.02, 0.98].
float Albedo(const SurfacePoint& p, const DamagePatch* const* patches, int num_patches);

/// Lidar reflectivity multiplier of a material (steel is shiny, water absorbs = 0).
float LidarReflectivity(Material m);
/// True if the lidar gets no return from this material (water).
bool AbsorbsLidar(Material m);

/// Smooth value noise in [-1, 1] (quintic interpolation of lattice hashes).
float ValueNoise(float x, float y, std::uint32_t seed);

}  // namespace vlma::sim
