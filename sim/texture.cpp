#include "sim/texture.h"

#include <algorithm>
#include <cmath>

#include "sim/random.h"

namespace vlma::sim {
namespace {

inline float Smoothstep(float e0, float e1, float x) {
  const float t = std::clamp((x - e0) / (e1 - e0), 0.0f, 1.0f);
  return t * t * (3.0f - 2.0f * t);
}
inline float Fade(float t) { return t * t * t * (t * (t * 6.0f - 15.0f) + 10.0f); }

/// Weight of a pattern whose smallest detail is `size` metres when a pixel covers `fp`.
inline float Visible(float size, float fp) { return Smoothstep(0.7f, 2.0f, size / fp); }

/// Band-limited fractional Brownian motion: octaves from base_freq (cycles per metre).
float Fbm(float u, float v, std::uint32_t seed, float base_freq, int octaves, float gain,
          float fp) {
  float sum = 0, amp = 1, freq = base_freq;
  for (int o = 0; o < octaves; ++o) {
    const float w = Visible(0.5f / freq, fp);
    if (w <= 0) break;
    sum += w * amp * ValueNoise(u * freq, v * freq, seed + 977u * static_cast<std::uint32_t>(o));
    amp *= gain;
    freq *= 2.0f;
  }
  return sum;
}

/// Anti-aliased disc mask: 1 inside radius r around c, 0 outside.
inline float Disc(const Eigen::Vector2f& uv, const Eigen::Vector2f& c, float r, float fp) {
  const float aa = std::max(0.5f * fp, 1e-3f);
  return 1.0f - Smoothstep(r - aa, r + aa, (uv - c).norm());
}

/// Anti-aliased line mask for the distance d to a line of half width hw.
inline float LineMask(float d, float hw, float fp) {
  const float aa = std::max(0.5f * fp, 1e-3f);
  const float width_fade = std::min(1.0f, (2.0f * hw) / std::max(fp, 1e-6f));
  return (1.0f - Smoothstep(hw - aa, hw + aa, d)) * width_fade;
}

/// Distance from uv to the nearest line of a periodic grid with the given period.
inline float PeriodicDistance(float x, float period) {
  const float m = x - period * std::floor(x / period);
  return std::min(m, period - m);
}

/// Random spots: cells of `cell` metres, each holding a spot with probability p;
/// returns the signed contrast at uv (band-limited to the spot's mean when too small).
float Spots(const Eigen::Vector2f& uv, float cell, float p, float contrast, std::uint32_t seed,
            float fp) {
  const float cu = std::floor(uv.x() / cell), cv = std::floor(uv.y() / cell);
  const std::uint64_t h = Hash(static_cast<std::uint64_t>(static_cast<std::int64_t>(cu) * 73856093ll ^
                                                         static_cast<std::int64_t>(cv) * 19349663ll),
                               seed);
  if (HashToUnit(h) >= p) return 0.0f;
  const float r = cell * (0.18f + 0.2f * HashToUnit(Mix64(h + 1)));
  const float ox = r + (cell - 2 * r) * HashToUnit(Mix64(h + 2));
  const float oy = r + (cell - 2 * r) * HashToUnit(Mix64(h + 3));
  const float sign = HashToUnit(Mix64(h + 4)) < 0.7f ? -1.0f : 1.0f;
  const float c = sign * contrast * (0.6f + 0.4f * HashToUnit(Mix64(h + 5)));
  const float w = Visible(r, fp);
  const float mean = c * static_cast<float>(M_PI) * r * r / (cell * cell);
  const Eigen::Vector2f centre(cu * cell + ox, cv * cell + oy);
  return w * c * Disc(uv, centre, r, fp) + (1.0f - w) * mean;
}

/// Painted marks (labels, survey marks, arrows): a rectangle outline with strokes inside.
float Marking(const Eigen::Vector2f& uv, float cell, float p, std::uint32_t seed, float fp) {
  const float cu = std::floor(uv.x() / cell), cv = std::floor(uv.y() / cell);
  const std::uint64_t h = Hash(static_cast<std::uint64_t>(static_cast<std::int64_t>(cu) * 83492791ll ^
                                                         static_cast<std::int64_t>(cv) * 2971215073ll),
                               seed ^ 0xA5A5u);
  if (HashToUnit(h) >= p) return 0.0f;
  const float w = 0.25f + 0.45f * HashToUnit(Mix64(h + 1));
  const float hgt = 0.15f + 0.3f * HashToUnit(Mix64(h + 2));
  const Eigen::Vector2f origin(cu * cell + (cell - w) * HashToUnit(Mix64(h + 3)),
                               cv * cell + (cell - hgt) * HashToUnit(Mix64(h + 4)));
  const Eigen::Vector2f q = uv - origin;
  if (q.x() < -0.05f || q.y() < -0.05f || q.x() > w + 0.05f || q.y() > hgt + 0.05f) return 0.0f;
  const float sign = HashToUnit(Mix64(h + 5)) < 0.6f ? 1.0f : -1.0f;
  const float stroke = 0.012f + 0.015f * HashToUnit(Mix64(h + 6));
  const float filled = HashToUnit(Mix64(h + 7)) < 0.35f ? 1.0f : 0.0f;
  const float inside = (q.x() > 0 && q.y() > 0 && q.x() < w && q.y() < hgt) ? 1.0f : 0.0f;
  const float d_edge = std::min({std::abs(q.x()), std::abs(q.y()), std::abs(q.x() - w),
                                 std::abs(q.y() - hgt)});
  float mask = std::max(LineMask(d_edge, stroke, fp), filled * inside);
  // "Characters": a few strokes inside, dark on a filled label, bright on an outline.
  const int strokes = 2 + static_cast<int>(HashToUnit(Mix64(h + 8)) * 5);
  float glyphs = 0;
  for (int s = 0; s < strokes; ++s) {
    const float x0 = w * (0.12f + 0.76f * (static_cast<float>(s) + 0.5f) / static_cast<float>(strokes));
    const float kind = HashToUnit(Mix64(h + 20 + static_cast<std::uint64_t>(s)));
    float d;
    if (kind < 0.4f) {
      d = (q.y() > 0.2f * hgt && q.y() < 0.8f * hgt) ? std::abs(q.x() - x0) : 1.0f;
    } else if (kind < 0.7f) {
      d = (std::abs(q.x() - x0) < 0.3f * w / static_cast<float>(strokes)) ? std::abs(q.y() - 0.5f * hgt) : 1.0f;
    } else {
      d = std::abs((uv - origin - Eigen::Vector2f(x0, 0.5f * hgt)).norm() - 0.18f * hgt);
    }
    glyphs = std::max(glyphs, LineMask(d, stroke * 0.8f, fp) * inside);
  }
  if (filled > 0) mask = std::max(0.0f, mask - glyphs);
  else mask = std::max(mask, glyphs);
  return sign * 0.38f * mask * Visible(stroke, fp * 0.5f);
}

/// Graffiti: thick blobby strokes with sharp edges, only near the ground.
float Graffiti(const Eigen::Vector2f& uv, float height, std::uint32_t seed, float fp) {
  if (height > 2.6f) return 0.0f;
  const float cell = 3.0f;
  const float cu = std::floor(uv.x() / cell);
  const std::uint64_t h = Hash(static_cast<std::uint64_t>(static_cast<std::int64_t>(cu) + 1000003ll), seed ^ 0x6A6Au);
  if (HashToUnit(h) >= 0.35f) return 0.0f;
  const float cx = cu * cell + 0.5f * cell, cy = 0.6f + 1.0f * HashToUnit(Mix64(h + 1));
  const float rx = 0.7f + 0.6f * HashToUnit(Mix64(h + 2)), ry = 0.35f + 0.3f * HashToUnit(Mix64(h + 3));
  const float e = ((uv.x() - cx) / rx) * ((uv.x() - cx) / rx) + ((height - cy) / ry) * ((height - cy) / ry);
  if (e > 1.0f) return 0.0f;
  const float n = ValueNoise(uv.x() * 4.0f, height * 4.0f, seed + 17u) +
                  0.5f * ValueNoise(uv.x() * 9.0f, height * 9.0f, seed + 29u);
  const float aa = std::max(fp * 2.0f, 0.01f);
  const float ink = Smoothstep(0.1f - aa, 0.1f + aa, std::abs(n)) * (1.0f - Smoothstep(0.8f, 1.0f, e));
  const float sign = HashToUnit(Mix64(h + 4)) < 0.5f ? 1.0f : -1.0f;
  return sign * 0.42f * (1.0f - ink) * Visible(0.05f, fp);
}

/// Ridged-noise cracks in masked regions.
float Cracks(const Eigen::Vector2f& uv, std::uint32_t seed, float fp, float density) {
  const float mask = ValueNoise(uv.x() * 0.35f, uv.y() * 0.35f, seed + 101u);
  if (mask < 1.0f - 2.0f * density) return 0.0f;
  const float n = ValueNoise(uv.x() * 1.7f, uv.y() * 1.7f, seed + 202u) +
                  0.35f * ValueNoise(uv.x() * 5.0f, uv.y() * 5.0f, seed + 303u);
  return -0.28f * LineMask(std::abs(n) / 3.4f, 0.004f, fp);
}

float DamageContribution(const SurfacePoint& p, const DamagePatch& d) {
  const float dist = (p.uv - d.center_uv).norm();
  if (dist > d.radius * 1.3f) return 0.0f;
  const float edge = d.radius * (1.0f + 0.25f * ValueNoise(p.uv.x() * 6.0f, p.uv.y() * 6.0f, d.seed));
  const float inside = 1.0f - Smoothstep(edge - 0.01f, edge + 0.01f, dist);
  switch (d.kind) {
    case DamagePatch::Kind::kSpall: {
      const float rough = 0.18f * Fbm(p.uv.x(), p.uv.y(), d.seed + 5u, 8.0f, 3, 0.6f, p.footprint);
      const float rebar = LineMask(PeriodicDistance(p.uv.y() - d.center_uv.y(), 0.15f), 0.008f, p.footprint);
      return inside * (-0.22f + rough + 0.35f * rebar * (dist < 0.7f * d.radius ? 1.0f : 0.0f));
    }
    case DamagePatch::Kind::kCracks:
      return inside * 2.0f * Cracks(p.uv * 2.0f, d.seed, p.footprint, 0.5f);
    case DamagePatch::Kind::kEfflorescence:
      return inside * (0.22f + 0.1f * ValueNoise(p.uv.x() * 2.0f, p.uv.y() * 9.0f, d.seed));
    case DamagePatch::Kind::kRust:
      return inside * (-0.18f + 0.08f * ValueNoise(p.uv.x() * 3.0f, p.uv.y() * 12.0f, d.seed));
  }
  return 0.0f;
}

struct Concrete {
  float mottling, speckle_p, speckle_c, stains, cracks, marks;
};

Concrete ConcreteParams(TextureLevel level, float marks) {
  switch (level) {
    case TextureLevel::kNormal: return {0.09f, 0.35f, 0.28f, 0.12f, 0.35f, marks};
    case TextureLevel::kLow: return {0.03f, 0.03f, 0.06f, 0.03f, 0.0f, 0.0f};
    case TextureLevel::kNone: return {0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f};
  }
  return {};
}

float ConcreteAlbedo(const SurfacePoint& p, float base, float marks) {
  const Concrete c = ConcreteParams(p.level, marks);
  const float fp = p.footprint;
  const std::uint32_t s = p.seed;
  float a = base + c.mottling * Fbm(p.uv.x(), p.uv.y(), s, 0.4f, 7, 0.55f, fp);
  // Water streaks: noise stretched vertically.
  a += -c.stains * Smoothstep(0.25f, 0.5f, ValueNoise(p.uv.x() * 1.2f, p.uv.y() * 0.15f, s + 7u));
  a += Spots(p.uv, 0.035f, c.speckle_p, c.speckle_c, s + 11u, fp);
  a += Spots(p.uv, 0.16f, c.speckle_p * 0.5f, c.speckle_c, s + 13u, fp);
  a += Spots(p.uv, 0.7f, c.speckle_p * 0.25f, c.speckle_c * 0.8f, s + 17u, fp);
  if (c.cracks > 0) a += Cracks(p.uv, s, fp, c.cracks * 0.4f);
  if (c.marks > 0) a += Marking(p.uv, 4.0f, c.marks, s, fp);
  return a;
}

float Formwork(const SurfacePoint& p, float base) {
  float a = ConcreteAlbedo(p, base, 0.12f);
  if (p.level == TextureLevel::kNone) return a;
  const float fp = p.footprint;
  const float strength = p.level == TextureLevel::kNormal ? 1.0f : 0.3f;
  const float du = PeriodicDistance(p.uv.x(), 1.22f), dv = PeriodicDistance(p.uv.y(), 2.44f);
  a -= strength * 0.09f * LineMask(std::min(du, dv), 0.006f, fp);
  // Per-panel tone.
  const auto pu = static_cast<std::int32_t>(std::floor(p.uv.x() / 1.22f));
  const auto pv = static_cast<std::int32_t>(std::floor(p.uv.y() / 2.44f));
  a += strength * 0.05f * (Lattice(pu, pv, p.seed + 31u) - 0.5f);
  if (p.level == TextureLevel::kNormal) {
    // Tie holes on a 0.61 m grid.
    const Eigen::Vector2f g(std::round(p.uv.x() / 0.61f) * 0.61f, std::round(p.uv.y() / 0.61f) * 0.61f);
    a -= 0.3f * Disc(p.uv, g, 0.015f, fp) * Visible(0.015f, fp);
    a += Graffiti(p.uv, p.height, p.seed, fp);
  }
  return a;
}

float BlockWall(const SurfacePoint& p) {
  const float bw = 0.4f, bh = 0.2f;
  const auto row = static_cast<std::int32_t>(std::floor(p.uv.y() / bh));
  const float shift = (row % 2 == 0) ? 0.0f : 0.5f * bw;
  const auto col = static_cast<std::int32_t>(std::floor((p.uv.x() + shift) / bw));
  float a = 0.58f;
  const float fp = p.footprint;
  if (p.level == TextureLevel::kNormal) {
    a += 0.08f * (Lattice(col, row, p.seed) - 0.5f);
    a += 0.05f * Fbm(p.uv.x(), p.uv.y(), p.seed, 2.0f, 5, 0.5f, fp);
    a += Spots(p.uv, 0.05f, 0.3f, 0.15f, p.seed + 3u, fp);
    const float d = std::min(PeriodicDistance(p.uv.y(), bh), PeriodicDistance(p.uv.x() + shift, bw));
    a += 0.12f * LineMask(d, 0.006f, fp);
    a += Marking(p.uv, 3.0f, 0.3f, p.seed, fp);
  } else if (p.level == TextureLevel::kLow) {
    a += 0.02f * (Lattice(col, row, p.seed) - 0.5f);
  }
  return a;
}

float StrongFloor(const SurfacePoint& p) {
  float a = ConcreteAlbedo(p, 0.5f, 0.0f);
  if (p.level != TextureLevel::kNormal) return a;
  const float fp = p.footprint;
  const Eigen::Vector2f g(std::round(p.uv.x() / 0.9f) * 0.9f, std::round(p.uv.y() / 0.9f) * 0.9f);
  a -= 0.35f * Disc(p.uv, g, 0.04f, fp) * Visible(0.04f, fp);
  a += 0.06f * Disc(p.uv, g, 0.07f, fp) * Visible(0.07f, fp);
  a += 0.3f * LineMask(PeriodicDistance(p.uv.x() + 1.3f, 9.0f), 0.05f, fp);
  a -= 0.12f * Smoothstep(0.3f, 0.6f, ValueNoise(p.uv.x() * 0.3f, p.uv.y() * 2.0f, p.seed + 5u));
  return a;
}

float PaintedMetal(const SurfacePoint& p, float marks, bool vents) {
  const float fp = p.footprint;
  float a = 0.25f + 0.55f * HashToUnit(Mix64(p.seed));
  if (p.level == TextureLevel::kNone) return a;
  const float k = p.level == TextureLevel::kNormal ? 1.0f : 0.25f;
  a += k * 0.04f * Fbm(p.uv.x(), p.uv.y(), p.seed, 1.0f, 4, 0.5f, fp);
  a -= k * 0.15f * Smoothstep(0.45f, 0.7f, ValueNoise(p.uv.x() * 2.0f, p.uv.y() * 0.3f, p.seed + 9u));
  a += k * Spots(p.uv, 0.12f, 0.25f * k, 0.3f, p.seed + 3u, fp);
  if (vents && p.level == TextureLevel::kNormal && p.height > 1.0f && p.height < 1.5f) {
    a -= 0.25f * LineMask(PeriodicDistance(p.uv.y(), 0.04f), 0.008f, fp);
  }
  if (p.level == TextureLevel::kNormal) a += Marking(p.uv, 1.2f, marks, p.seed, fp);
  return a;
}

float Natural(const SurfacePoint& p, float base, float amp, float freq, float spot_p) {
  const float fp = p.footprint;
  if (p.level != TextureLevel::kNormal) {  // low: mown grass, fine gravel, dull foliage
    amp *= 0.3f;
    spot_p *= 0.1f;
  }
  float a = base + amp * Fbm(p.uv.x(), p.uv.y(), p.seed, freq, 7, 0.6f, fp);
  a += Spots(p.uv, 0.06f, spot_p, 0.2f, p.seed + 5u, fp);
  a += Spots(p.uv, 0.25f, spot_p * 0.5f, 0.2f, p.seed + 7u, fp);
  return a;
}

}  // namespace

float ValueNoise(float x, float y, std::uint32_t seed) {
  const float fx = std::floor(x), fy = std::floor(y);
  const auto ix = static_cast<std::int32_t>(fx), iy = static_cast<std::int32_t>(fy);
  const float tx = Fade(x - fx), ty = Fade(y - fy);
  const float a = Lattice(ix, iy, seed), b = Lattice(ix + 1, iy, seed);
  const float c = Lattice(ix, iy + 1, seed), d = Lattice(ix + 1, iy + 1, seed);
  const float v = a + (b - a) * tx + (c - a) * ty + (a - b - c + d) * tx * ty;
  return 2.0f * v - 1.0f;
}

float Albedo(const SurfacePoint& p, const DamagePatch* const* patches, int num_patches) {
  float a = 0.5f;
  switch (p.material) {
    case Material::kConcrete: a = ConcreteAlbedo(p, 0.52f, 0.08f); break;
    case Material::kFormwork: a = Formwork(p, 0.55f); break;
    case Material::kPrecast: a = ConcreteAlbedo(p, 0.62f, 0.03f); break;
    case Material::kBlockWall: a = BlockWall(p); break;
    case Material::kStrongFloor: a = StrongFloor(p); break;
    case Material::kSteel: a = PaintedMetal(p, 0.15f, false); break;
    case Material::kEquipment: a = PaintedMetal(p, 0.45f, true); break;
    case Material::kCardboard: {
      a = 0.5f + 0.04f * Fbm(p.uv.x(), p.uv.y(), p.seed, 3.0f, 4, 0.5f, p.footprint);
      if (p.level == TextureLevel::kNormal) {
        a += 0.12f * LineMask(std::abs(p.uv.x() - 0.3f), 0.025f, p.footprint);
        a += Marking(p.uv, 0.5f, 0.6f, p.seed, p.footprint);
      }
      break;
    }
    case Material::kWood: {
      if (p.level != TextureLevel::kNormal) {
        a = 0.5f + 0.02f * Fbm(p.uv.x() * 0.2f, p.uv.y() * 4.0f, p.seed, 3.0f, 3, 0.6f, p.footprint);
        break;
      }
      a = 0.5f + 0.1f * Fbm(p.uv.x() * 0.2f, p.uv.y() * 4.0f, p.seed, 3.0f, 5, 0.6f, p.footprint);
      a -= 0.3f * LineMask(PeriodicDistance(p.uv.y(), 0.12f), 0.008f, p.footprint);
      break;
    }
    case Material::kGrass: a = Natural(p, 0.32f, 0.16f, 0.5f, 0.5f); break;
    case Material::kSoil: a = Natural(p, 0.4f, 0.12f, 0.3f, 0.3f); break;
    case Material::kGravel: a = Natural(p, 0.5f, 0.08f, 1.0f, 0.9f); break;
    case Material::kFoliage: a = Natural(p, 0.22f, 0.2f, 1.5f, 0.6f); break;
    case Material::kWater: {
      a = 0.16f + 0.05f * ValueNoise(p.uv.x() * 3.0f + p.time_s * 0.8f,
                                     p.uv.y() * 3.0f - p.time_s * 0.5f, p.seed);
      break;
    }
    case Material::kSign: {
      if (p.level != TextureLevel::kNormal) {
        a = 0.8f;
        break;
      }
      a = 0.85f - 1.8f * std::max(0.0f, -Marking(p.uv, 0.35f, 0.95f, p.seed, p.footprint));
      a -= 0.5f * LineMask(PeriodicDistance(p.uv.y(), 0.25f), 0.02f, p.footprint);
      break;
    }
  }
  for (int i = 0; i < num_patches; ++i) a += DamageContribution(p, *patches[i]);
  return std::clamp(a, 0.02f, 0.98f);
}

float LidarReflectivity(Material m) {
  switch (m) {
    case Material::kSteel: return 1.4f;
    case Material::kEquipment: return 1.2f;
    case Material::kSign: return 2.5f;  // retro-reflective
    case Material::kFoliage: return 0.6f;
    case Material::kWater: return 0.0f;
    default: return 1.0f;
  }
}

bool AbsorbsLidar(Material m) { return m == Material::kWater; }

}  // namespace vlma::sim
