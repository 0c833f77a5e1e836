#include "sim/scene.h"

#include <algorithm>
#include <cmath>

#include "sim/motion.h"
#include "sim/random.h"

namespace vlma::sim {
namespace {

using Eigen::Vector2d;
using Eigen::Vector3f;

Eigen::Matrix3f RotZ(double yaw) {
  return Eigen::AngleAxisf(static_cast<float>(yaw), Vector3f::UnitZ()).toRotationMatrix();
}

double DistanceToSegment(const Vector2d& p, const Vector2d& a, const Vector2d& b) {
  const Vector2d ab = b - a;
  const double t = std::clamp((p - a).dot(ab) / std::max(ab.squaredNorm(), 1e-12), 0.0, 1.0);
  return (a + t * ab - p).norm();
}

struct ObjectRecord {
  int first = 0;
  int count = 0;
  bool movable = false;
  Vector3f centre = Vector3f::Zero();
  const char* type = "structure";
};

/// Collects primitives into objects and keeps placement free of the route corridor.
class Builder {
 public:
  Builder(Scene* scene, std::uint64_t seed, double clearance)
      : scene_(scene), rng_(seed), clearance_(clearance) {}

  Rng& rng() { return rng_; }

  void BeginObject(bool movable, const Vector3f& centre, const char* type = "structure") {
    objects_.push_back({static_cast<int>(scene_->prims.size()), 0, movable, centre, type});
  }

  void Box(const Vector3f& c, const Vector3f& half, Material m, double yaw = 0.0,
           const Eigen::Matrix3f& extra = Eigen::Matrix3f::Identity()) {
    Primitive p;
    p.shape = Primitive::Shape::kBox;
    p.center = c;
    p.half = half;
    p.R_world_local = RotZ(yaw) * extra;
    Add(p, m);
  }
  /// Axis-aligned box from min/max corners.
  void BoxMinMax(const Vector3f& lo, const Vector3f& hi, Material m) {
    Box(0.5f * (lo + hi), 0.5f * (hi - lo), m);
  }
  void Cylinder(const Vector3f& c, float radius, float half_height, Material m,
                const Eigen::Matrix3f& R = Eigen::Matrix3f::Identity()) {
    Primitive p;
    p.shape = Primitive::Shape::kCylinder;
    p.center = c;
    p.half = Vector3f(radius, radius, half_height);
    p.R_world_local = R;
    Add(p, m);
  }
  void Sphere(const Vector3f& c, float radius, Material m) {
    Primitive p;
    p.shape = Primitive::Shape::kSphere;
    p.center = c;
    p.half = Vector3f::Constant(radius);
    Add(p, m);
  }

  /// True if a disc of `radius` at (x, y) keeps the route clearance and does not overlap
  /// an already placed footprint. Registers the footprint when free.
  bool Claim(double x, double y, double radius) {
    if (RouteDistance(Vector2d(x, y)) < clearance_ + radius) return false;
    for (const auto& f : footprints_) {
      if ((Vector2d(x, y) - f.head<2>()).norm() < radius + f.z()) return false;
    }
    footprints_.emplace_back(x, y, radius);
    return true;
  }
  Vector2d NearestRoutePoint(const Vector2d& p) const {
    const auto& r = scene_->route;
    Vector2d best = r.front();
    const auto consider = [&](const Vector2d& a, const Vector2d& c) {
      const Vector2d ab = c - a;
      const double t = std::clamp((p - a).dot(ab) / std::max(ab.squaredNorm(), 1e-12), 0.0, 1.0);
      if ((a + t * ab - p).norm() < (best - p).norm()) best = a + t * ab;
    };
    for (size_t i = 0; i + 1 < r.size(); ++i) consider(r[i], r[i + 1]);
    if (scene_->route_closed && r.size() > 2) consider(r.back(), r.front());
    return best;
  }
  /// Arc length along the route (from its first point) of the route point nearest p.
  double RouteArcLength(const Vector2d& p) const {
    const auto& r = scene_->route;
    double best = 1e18, arc = 0.0, best_arc = 0.0;
    const size_t n = r.size(), segs = scene_->route_closed && n > 2 ? n : n - 1;
    for (size_t i = 0; i < segs; ++i) {
      const Vector2d& a = r[i];
      const Vector2d& c = r[(i + 1) % n];
      const Vector2d ab = c - a;
      const double t = std::clamp((p - a).dot(ab) / std::max(ab.squaredNorm(), 1e-12), 0.0, 1.0);
      const double d = (a + t * ab - p).norm();
      if (d < best) {
        best = d;
        best_arc = arc + t * ab.norm();
      }
      arc += ab.norm();
    }
    return best_arc;
  }
  double RouteDistance(const Vector2d& p) const {
    const auto& r = scene_->route;
    double best = 1e9;
    for (size_t i = 0; i + 1 < r.size(); ++i) best = std::min(best, DistanceToSegment(p, r[i], r[i + 1]));
    if (scene_->route_closed && r.size() > 2) best = std::min(best, DistanceToSegment(p, r.back(), r.front()));
    return best;
  }

  std::vector<ObjectRecord>& objects() { return objects_; }

 private:
  void Add(Primitive p, Material m) {
    p.material = static_cast<int>(m);
    p.seed = static_cast<std::uint32_t>(rng_.Next());
    p.object = static_cast<std::uint32_t>(objects_.empty() ? 0 : objects_.size() - 1);
    scene_->prims.push_back(p);
    if (!objects_.empty()) objects_.back().count++;
  }

  Scene* scene_;
  Rng rng_;
  double clearance_;
  std::vector<ObjectRecord> objects_;
  std::vector<Eigen::Vector3d> footprints_;
};

std::vector<Vector2d> RoundedRectangle(double x0, double y0, double x1, double y1, double r) {
  std::vector<Vector2d> pts;
  const Vector2d corners[4] = {{x1 - r, y0 + r}, {x1 - r, y1 - r}, {x0 + r, y1 - r}, {x0 + r, y0 + r}};
  const double start[4] = {-M_PI / 2, 0, M_PI / 2, M_PI};
  for (int c = 0; c < 4; ++c) {
    for (int k = 0; k <= 8; ++k) {
      const double a = start[c] + (M_PI / 2) * k / 8.0;
      pts.push_back(corners[c] + r * Vector2d(std::cos(a), std::sin(a)));
    }
  }
  return pts;
}

// ----------------------------------------------------------------------------------- lab
void AddShelving(Builder& b, double x, double y, double yaw) {
  Rng& rng = b.rng();
  const float len = static_cast<float>(rng.Uniform(2.0, 3.5)), depth = 0.6f, h = 2.4f;
  b.BeginObject(false, Vector3f(static_cast<float>(x), static_cast<float>(y), 1.2f));
  const Eigen::Matrix3f R = RotZ(yaw);
  auto at = [&](float lx, float ly, float z) -> Vector3f {
    const Vector3f local(lx, ly, z);
    Vector3f out = R * local;
    out.x() += static_cast<float>(x);
    out.y() += static_cast<float>(y);
    return out;
  };
  for (float lx : {-len / 2, len / 2}) {
    for (float ly : {-depth / 2, depth / 2}) b.Box(at(lx, ly, h / 2), {0.04f, 0.04f, h / 2}, Material::kSteel, yaw);
  }
  for (float z : {0.15f, 0.9f, 1.65f, 2.35f}) {
    b.Box(at(0, 0, z), {len / 2, depth / 2, 0.03f}, Material::kSteel, yaw);
    for (float lx = -len / 2 + 0.3f; lx < len / 2 - 0.3f; lx += static_cast<float>(rng.Uniform(0.45, 0.8))) {
      if (z > 2.3f || rng.Bernoulli(0.25)) continue;
      const float bh = static_cast<float>(rng.Uniform(0.15, 0.33));
      b.Box(at(lx, 0, z + 0.03f + bh), {static_cast<float>(rng.Uniform(0.15, 0.25)), 0.25f, bh},
            Material::kCardboard, yaw + rng.Uniform(-0.1, 0.1));
    }
  }
}

void AddCabinet(Builder& b, double x, double y, double yaw, bool movable) {
  Rng& rng = b.rng();
  const Vector3f half(static_cast<float>(rng.Uniform(0.3, 0.7)), static_cast<float>(rng.Uniform(0.25, 0.45)),
                      static_cast<float>(rng.Uniform(0.5, 1.0)));
  b.BeginObject(movable, Vector3f(static_cast<float>(x), static_cast<float>(y), half.z()), "cabinet");
  b.Box({static_cast<float>(x), static_cast<float>(y), half.z()}, half, Material::kEquipment, yaw);
  if (rng.Bernoulli(0.5)) {  // a pump or actuator on top
    b.Cylinder({static_cast<float>(x), static_cast<float>(y), 2 * half.z() + 0.25f}, 0.15f, 0.25f,
               Material::kSteel);
  }
}

void AddClutter(Builder& b, double x, double y, bool movable) {
  Rng& rng = b.rng();
  const int kind = rng.UniformInt(0, 3);
  const auto fx = static_cast<float>(x), fy = static_cast<float>(y);
  static constexpr const char* kTypes[4] = {"barrel", "pallet", "specimens", "crate"};
  b.BeginObject(movable, Vector3f(fx, fy, 0.4f), kTypes[kind]);
  switch (kind) {
    case 0: {  // barrel
      b.Cylinder({fx, fy, 0.45f}, 0.3f, 0.45f, Material::kSteel);
      break;
    }
    case 1: {  // pallet with boxes
      b.Box({fx, fy, 0.07f}, {0.6f, 0.5f, 0.07f}, Material::kWood, rng.Uniform(0, M_PI));
      b.Box({fx, fy, 0.14f + 0.3f}, {0.4f, 0.35f, 0.3f}, Material::kCardboard, rng.Uniform(0, M_PI));
      break;
    }
    case 2: {  // concrete cylinder specimens
      for (int i = 0; i < 4; ++i) {
        b.Cylinder({fx + 0.35f * static_cast<float>(i % 2), fy + 0.35f * static_cast<float>(i / 2), 0.15f},
                   0.075f, 0.15f, Material::kPrecast);
      }
      b.Box({fx + 0.17f, fy + 0.17f, 0.02f}, {0.35f, 0.35f, 0.02f}, Material::kWood);
      break;
    }
    default: {  // crate
      b.Box({fx, fy, 0.35f}, {0.45f, 0.35f, 0.35f}, Material::kWood, rng.Uniform(0, M_PI));
      break;
    }
  }
}

void AddReactionFrame(Builder& b, double x, double y0, double y1) {
  Rng& rng = b.rng();
  const float h = static_cast<float>(rng.Uniform(3.8, 5.0));
  const auto fx = static_cast<float>(x);
  b.BeginObject(false, Vector3f(fx, static_cast<float>(0.5 * (y0 + y1)), h / 2));
  for (double y : {y0, y1}) b.Box({fx, static_cast<float>(y), h / 2}, {0.2f, 0.2f, h / 2}, Material::kSteel);
  b.Box({fx, static_cast<float>(0.5 * (y0 + y1)), h + 0.3f},
        {0.25f, static_cast<float>(0.5 * (y1 - y0)) + 0.3f, 0.3f}, Material::kSteel);
  // Actuator hanging from the beam.
  b.Cylinder({fx, static_cast<float>(0.5 * (y0 + y1)), h - 0.6f}, 0.12f, 0.5f, Material::kEquipment);
}

void AddBeamSpecimen(Builder& b, double x, double y, double yaw) {
  Rng& rng = b.rng();
  const float len = static_cast<float>(rng.Uniform(3.0, 5.0));
  b.BeginObject(false, Vector3f(static_cast<float>(x), static_cast<float>(y), 0.6f));
  const Eigen::Matrix3f R = RotZ(yaw);
  const Vector3f c(static_cast<float>(x), static_cast<float>(y), 0);
  for (float s : {-0.42f, 0.42f}) b.Box(c + R * Vector3f(s * len, 0, 0.25f), {0.2f, 0.3f, 0.25f}, Material::kConcrete, yaw);
  b.Box(c + R * Vector3f(0, 0, 0.5f + 0.3f), {len / 2, 0.17f, 0.3f}, Material::kFormwork, yaw);
}

void AddColumnSpecimen(Builder& b, double x, double y) {
  Rng& rng = b.rng();
  const float h = static_cast<float>(rng.Uniform(2.0, 3.2));
  const auto fx = static_cast<float>(x), fy = static_cast<float>(y);
  b.BeginObject(false, Vector3f(fx, fy, h / 2));
  b.Box({fx, fy, 0.2f}, {0.6f, 0.6f, 0.2f}, Material::kConcrete);
  b.Box({fx, fy, 0.4f + h / 2}, {0.22f, 0.22f, h / 2}, Material::kFormwork);
}

/// Doors, electrical panels, pipes and signs along a wall running along x at `y`
/// (normal = +1 or -1 towards the room).
void AddWallFixtures(Builder& b, double x0, double x1, double y, double normal) {
  Rng& rng = b.rng();
  const auto fy = static_cast<float>(y + normal * 0.05);
  b.BeginObject(false, Vector3f(static_cast<float>(0.5 * (x0 + x1)), fy, 2.0f));
  for (double x = x0 + rng.Uniform(0.5, 2.0); x < x1 - 1.0; x += rng.Uniform(1.5, 4.0)) {
    const double pick = rng.Uniform();
    const auto fx = static_cast<float>(x);
    if (pick < 0.25) {  // door
      b.Box({fx, fy, 1.05f}, {0.5f, 0.05f, 1.05f}, Material::kSteel);
    } else if (pick < 0.6) {  // electrical panel / switch box
      const auto hw = static_cast<float>(rng.Uniform(0.2, 0.5)), hh = static_cast<float>(rng.Uniform(0.2, 0.5));
      b.Box({fx, fy, static_cast<float>(rng.Uniform(1.2, 2.2))}, {hw, 0.1f, hh}, Material::kEquipment);
    } else if (pick < 0.8) {  // notice board
      b.Box({fx, fy, static_cast<float>(rng.Uniform(1.3, 2.0))}, {0.4f, 0.03f, 0.3f}, Material::kSign);
    }
  }
  // Horizontal pipes and a cable tray along the wall.
  const Eigen::Matrix3f along_x = Eigen::AngleAxisf(static_cast<float>(M_PI / 2), Vector3f::UnitY()).toRotationMatrix();
  for (float z : {3.2f, 3.6f}) {
    b.Cylinder({static_cast<float>(0.5 * (x0 + x1)), static_cast<float>(y + normal * 0.25), z}, 0.07f,
               static_cast<float>(0.5 * (x1 - x0)), Material::kSteel, along_x);
  }
  b.Box({static_cast<float>(0.5 * (x0 + x1)), static_cast<float>(y + normal * 0.3), 4.2f},
        {static_cast<float>(0.5 * (x1 - x0)), 0.2f, 0.04f}, Material::kSteel);
}

/// Fills a rectangle with lab content, avoiding the route corridor.
void FillLabZone(Builder& b, const Vector2d& lo, const Vector2d& hi, int attempts, bool shelves) {
  Rng& rng = b.rng();
  for (int i = 0; i < attempts; ++i) {
    const double x = rng.Uniform(lo.x(), hi.x()), y = rng.Uniform(lo.y(), hi.y());
    const double pick = rng.Uniform();
    if (shelves && pick < 0.2) {
      if (b.Claim(x, y, 1.3)) AddShelving(b, x, y, std::round(rng.Uniform(0, 2)) * M_PI / 2);
    } else if (pick < 0.4) {
      if (b.Claim(x, y, 0.9)) AddCabinet(b, x, y, rng.Uniform(0, M_PI), rng.Bernoulli(0.5));
    } else if (pick < 0.55) {
      if (b.Claim(x, y, 2.6)) AddBeamSpecimen(b, x, y, rng.Bernoulli(0.5) ? 0.0 : M_PI / 2);
    } else if (pick < 0.65) {
      if (b.Claim(x, y, 0.9)) AddColumnSpecimen(b, x, y);
    } else {
      if (b.Claim(x, y, 0.7)) AddClutter(b, x, y, true);
    }
  }
}

void BuildLab(Scene& s, Builder& b, const SceneOptions& o) {
  // The hall itself depends on the seed: a different seed is a different building.
  Rng& shell = b.rng();
  const double Lx = o.chain ? std::max(34.0, ChainLength(o.sessions, o.route_length) + 14.0)
                            : shell.Uniform(28.0, 36.0);
  const double Ly = shell.Uniform(20.0, 24.0), H = shell.Uniform(8.0, 12.0);
  const double pitch = shell.Uniform(5.0, 7.0);
  if (o.chain) {
    s.route = {{5.0, 0.5 * Ly}, {Lx - 5.0, 0.5 * Ly}};
    s.route_closed = false;
  } else {
    s.route = RoundedRectangle(5.0, 6.0, Lx - 5.0, Ly - 6.0, 2.0);
    s.route_closed = true;
  }
  const auto fLx = static_cast<float>(Lx), fLy = static_cast<float>(Ly), fH = static_cast<float>(H);
  b.BeginObject(false, Vector3f::Zero());
  b.BoxMinMax({-1, -1, -0.5f}, {fLx + 1, fLy + 1, 0}, Material::kStrongFloor);
  b.BoxMinMax({-0.3f, -0.3f, 0}, {fLx + 0.3f, 0, fH}, Material::kBlockWall);
  b.BoxMinMax({-0.3f, fLy, 0}, {fLx + 0.3f, fLy + 0.3f, fH}, Material::kBlockWall);
  b.BoxMinMax({-0.3f, 0, 0}, {0, fLy, fH}, Material::kBlockWall);
  b.BoxMinMax({fLx, 0, 0}, {fLx + 0.3f, fLy, fH}, Material::kBlockWall);
  b.BoxMinMax({-0.3f, -0.3f, fH}, {fLx + 0.3f, fLy + 0.3f, fH + 0.3f}, Material::kSteel);
  // Steel columns and crane rails along the long walls (repetitive structure).
  for (double x = 3.0; x < Lx - 1.0; x += pitch) {
    for (double y : {0.35, Ly - 0.35}) {
      b.Box({static_cast<float>(x), static_cast<float>(y), fH / 2}, {0.18f, 0.18f, fH / 2}, Material::kSteel);
    }
  }
  for (double y : {0.8, Ly - 0.8}) {
    b.Box({fLx / 2, static_cast<float>(y), 7.5f}, {fLx / 2, 0.3f, 0.35f}, Material::kSteel);
  }
  // Roof trusses.
  for (double x = 3.0; x < Lx - 1.0; x += pitch) {
    b.Box({static_cast<float>(x), fLy / 2, fH - 0.6f}, {0.15f, fLy / 2, 0.5f}, Material::kSteel);
  }
  // Posters and signs on the walls.
  Rng& rng = b.rng();
  for (double x = 2.0; x < Lx - 2.0; x += rng.Uniform(2.5, 6.0)) {
    for (double y : {0.02, Ly - 0.02}) {
      if (rng.Bernoulli(0.5)) {
        b.Box({static_cast<float>(x), static_cast<float>(y), static_cast<float>(rng.Uniform(1.4, 2.4))},
              {static_cast<float>(rng.Uniform(0.3, 0.6)), 0.03f, static_cast<float>(rng.Uniform(0.2, 0.4))},
              Material::kSign);
      }
    }
  }
  AddWallFixtures(b, 0.5, Lx - 0.5, 0.0, 1.0);
  AddWallFixtures(b, 0.5, Lx - 0.5, Ly, -1.0);
  // Strong (reaction) wall along the north side.
  b.BeginObject(false, Vector3f(10, static_cast<float>(Ly) - 2.0f, 3));
  b.BoxMinMax({4.0f, fLy - 2.6f, 0}, {std::min(18.0f, fLx - 6), fLy - 1.2f, 6.0f}, Material::kFormwork);
  if (o.chain) {
    for (double x = 8.0; x < Lx - 6.0; x += rng.Uniform(7.0, 11.0)) AddReactionFrame(b, x, 0.5 * Ly + 3.2, 0.5 * Ly + 6.5);
    FillLabZone(b, {1.0, 1.0}, {Lx - 1.0, 0.5 * Ly - 2.5}, static_cast<int>(Lx * 2.5), true);
    FillLabZone(b, {1.0, 0.5 * Ly + 2.5}, {Lx - 1.0, Ly - 3.0}, static_cast<int>(Lx * 2.0), false);
  } else {
    for (double f : {0.31, 0.48, 0.66}) AddReactionFrame(b, f * Lx + rng.Uniform(-0.5, 0.5), 9.0, Ly - 9.0);
    FillLabZone(b, {7.5, 8.5}, {Lx - 7.5, Ly - 8.5}, 80, false);
    FillLabZone(b, {0.8, 0.8}, {Lx - 0.8, 3.6}, 200, true);
    FillLabZone(b, {0.8, Ly - 3.6}, {Lx - 0.8, Ly - 0.8}, 150, true);
    FillLabZone(b, {0.8, 3.6}, {2.6, Ly - 3.6}, 60, true);
    FillLabZone(b, {Lx - 2.6, 3.6}, {Lx - 0.8, Ly - 3.6}, 60, true);
  }
  // Light fittings.
  for (double x = 4.0; x < Lx - 2.0; x += 5.0) {
    for (double y = 5.0; y < Ly - 2.0; y += 6.0) {
      b.BeginObject(false, Vector3f(static_cast<float>(x), static_cast<float>(y), 8.5f));
      b.Box({static_cast<float>(x), static_cast<float>(y), 8.5f}, {0.6f, 0.15f, 0.08f}, Material::kEquipment);
    }
  }
  s.lighting.to_sun = Vector3f(0.2f, 0.1f, 1.0f).normalized();
  s.lighting.sun = 0.35f;
  s.lighting.ambient = 0.6f * (1.0f - 0.8f * static_cast<float>(o.darkness));
}

// -------------------------------------------------------------------------------- bridge
void AddBush(Builder& b, double x, double y, bool movable) {
  Rng& rng = b.rng();
  const auto fx = static_cast<float>(x), fy = static_cast<float>(y);
  b.BeginObject(movable, Vector3f(fx, fy, 0.6f), "bush");
  const int n = rng.UniformInt(3, 6);
  for (int i = 0; i < n; ++i) {
    const auto r = static_cast<float>(rng.Uniform(0.35, 0.9));
    b.Sphere({fx + static_cast<float>(rng.Uniform(-0.8, 0.8)), fy + static_cast<float>(rng.Uniform(-0.8, 0.8)),
              r * 0.8f}, r, Material::kFoliage);
  }
}

void AddTree(Builder& b, double x, double y) {
  Rng& rng = b.rng();
  const auto fx = static_cast<float>(x), fy = static_cast<float>(y);
  const auto h = static_cast<float>(rng.Uniform(2.5, 5.0));
  b.BeginObject(false, Vector3f(fx, fy, h));
  b.Cylinder({fx, fy, h / 2}, static_cast<float>(rng.Uniform(0.12, 0.3)), h / 2, Material::kWood);
  const int n = rng.UniformInt(2, 4);
  for (int i = 0; i < n; ++i) {
    b.Sphere({fx + static_cast<float>(rng.Uniform(-1, 1)), fy + static_cast<float>(rng.Uniform(-1, 1)),
              h + static_cast<float>(rng.Uniform(0.3, 1.5))},
             static_cast<float>(rng.Uniform(1.2, 2.4)), Material::kFoliage);
  }
}

void AddBridgeClutter(Builder& b, double x, double y) {
  Rng& rng = b.rng();
  const auto fx = static_cast<float>(x), fy = static_cast<float>(y);
  const int kind = rng.UniformInt(0, 4);
  static constexpr const char* kTypes[5] = {"van", "scaffold", "barriers", "boulder", "pile"};
  b.BeginObject(true, Vector3f(fx, fy, 0.5f), kTypes[kind]);
  switch (kind) {
    case 0:  // a parked maintenance van
      b.Box({fx, fy, 1.1f}, {2.4f, 1.0f, 0.85f}, Material::kEquipment, rng.Uniform(-0.2, 0.2));
      break;
    case 1: {  // scaffold tower
      for (float dx : {-0.7f, 0.7f}) {
        for (float dy : {-0.7f, 0.7f}) b.Box({fx + dx, fy + dy, 2.0f}, {0.03f, 0.03f, 2.0f}, Material::kSteel);
      }
      for (float z : {1.0f, 2.0f, 3.0f, 4.0f}) b.Box({fx, fy, z}, {0.75f, 0.75f, 0.03f}, Material::kWood);
      break;
    }
    case 2:  // barrier blocks
      for (int i = 0; i < 3; ++i) {
        b.Box({fx + 2.1f * static_cast<float>(i), fy, 0.4f}, {1.0f, 0.3f, 0.4f}, Material::kPrecast);
      }
      break;
    case 3:  // boulder
      b.Sphere({fx, fy, 0.2f}, static_cast<float>(rng.Uniform(0.5, 1.0)), Material::kGravel);
      break;
    default:  // material pile on pallets
      b.Box({fx, fy, 0.07f}, {0.6f, 0.5f, 0.07f}, Material::kWood);
      b.Box({fx, fy, 0.5f}, {0.55f, 0.45f, 0.35f}, Material::kCardboard);
      break;
  }
}

void BuildBridge(Scene& s, Builder& b, const SceneOptions& o) {
  Rng& rng = b.rng();
  const double span = rng.Uniform(13.0, 17.0);
  double walk;
  if (o.chain) {
    walk = ChainLength(o.sessions, o.route_length) + 2.0;
  } else {
    walk = std::max(12.0, (o.route_length - 4.0 * M_PI) / 2.0);
  }
  const int n_spans = std::max(3, static_cast<int>(std::ceil((walk + 10.0) / span)));
  const double Lb = n_spans * span;
  const double x0 = 0.5 * (Lb - walk);
  if (o.chain) {
    s.route = {{x0, -2.0}, {x0 + walk, -2.0}};
    s.route_closed = false;
  } else {
    s.route = RoundedRectangle(x0 - 2.0, -2.0, x0 + walk + 2.0, 2.0, 2.0);
    s.route_closed = true;
  }
  const auto fLb = static_cast<float>(Lb);
  // Deck height and girder pitch depend on the seed (a different seed is a different bridge).
  const auto soffit = static_cast<float>(rng.Uniform(5.6, 6.8));
  const auto gp = static_cast<float>(rng.Uniform(2.2, 2.8));  // girder pitch
  const float girder_lo = soffit - 1.2f, cap_hi = girder_lo - 0.2f, cap_lo = cap_hi - 1.0f;
  const float deck_top = soffit + 0.25f;
  const float girders[5] = {-2 * gp, -gp, 0.0f, gp, 2 * gp};
  const float creek_lo = 6.2f, creek_hi = 10.0f;
  // Ground, gravel path, creek.
  b.BeginObject(false, Vector3f::Zero());
  b.BoxMinMax({-70, -70, -1}, {fLb + 70, -3.5f, 0}, Material::kGrass);
  b.BoxMinMax({-70, -3.5f, -1}, {fLb + 70, 3.5f, 0}, Material::kGravel);
  b.BoxMinMax({-70, 3.5f, -1}, {fLb + 70, creek_lo, 0}, Material::kGrass);
  b.BoxMinMax({-70, creek_hi, -1}, {fLb + 70, 70, 0}, Material::kGrass);
  b.BoxMinMax({-70, creek_lo, -1.5f}, {fLb + 70, creek_hi, -0.45f}, Material::kWater);
  // Distant hills so the camera sees more than sky.
  for (double y : {-62.0, 62.0}) {
    b.Box({fLb / 2, static_cast<float>(y), 4.0f}, {fLb / 2 + 70, 6.0f, 8.0f}, Material::kGrass, 0.0,
          Eigen::AngleAxisf(static_cast<float>(y > 0 ? 0.5 : -0.5), Vector3f::UnitX()).toRotationMatrix());
  }
  // Abutments, wing walls, embankments.
  for (int end = 0; end < 2; ++end) {
    const float sx = end == 0 ? -1.0f : 1.0f;
    const float xa = end == 0 ? 0.0f : fLb;
    b.BeginObject(false, Vector3f(xa, 0, 3));
    b.Box({xa + sx * 1.0f, 0, soffit / 2}, {1.0f, 8.5f, soffit / 2}, Material::kFormwork);
    for (float y : {-8.3f, 8.3f}) b.Box({xa + sx * 5.0f, y, soffit / 2}, {4.0f, 0.3f, soffit / 2}, Material::kFormwork);
    b.BoxMinMax({end == 0 ? -60.0f : fLb + 2.0f, -8.0f, 0}, {end == 0 ? -2.0f : fLb + 60.0f, 8.0f, deck_top}, Material::kSoil);
    const float slope = std::atan2(deck_top, 14.0f);
    for (float y : {-14.0f, 14.0f}) {
      b.Box({xa + sx * 16.0f, y, 0}, {20.0f, 6.0f, 0.5f * deck_top}, Material::kGrass, 0.0,
            Eigen::AngleAxisf(y > 0 ? slope : -slope, Vector3f::UnitX()).toRotationMatrix());
    }
  }
  // Piers: two columns and a cap each; near-identical on purpose (repetition).
  for (int k = 1; k < n_spans; ++k) {
    const auto x = static_cast<float>(k * span);
    b.BeginObject(false, Vector3f(x, 0, cap_lo / 2));
    for (float y : {-2 * gp, 2 * gp}) b.Cylinder({x, y, cap_lo / 2}, 0.55f, cap_lo / 2, Material::kFormwork);
    b.Box({x, 0, 0.5f * (cap_lo + cap_hi)}, {0.8f, 7.0f, 0.5f * (cap_hi - cap_lo)}, Material::kFormwork);
    for (float y : girders) {
      b.Box({x, y, 0.5f * (cap_hi + girder_lo)}, {0.3f, 0.3f, 0.5f * (girder_lo - cap_hi)}, Material::kSteel);
    }
    if (rng.Bernoulli(0.5)) {  // drainage pipe down one column
      b.Cylinder({x + 0.7f, 2 * gp, cap_lo / 2}, 0.08f, cap_lo / 2, Material::kSteel);
    }
    if (rng.Bernoulli(0.4)) {  // pier number sign
      b.Box({x - 0.6f, -2 * gp, 2.2f}, {0.02f, 0.3f, 0.2f}, Material::kSign);
    }
  }
  // Girders (I-sections: web + bottom flange), diaphragms, deck, parapets.
  b.BeginObject(false, Vector3f(fLb / 2, 0, soffit));
  for (float y : girders) {
    b.BoxMinMax({0, y - 0.12f, girder_lo}, {fLb, y + 0.12f, soffit}, Material::kPrecast);
    b.BoxMinMax({0, y - 0.35f, girder_lo}, {fLb, y + 0.35f, girder_lo + 0.18f}, Material::kPrecast);
  }
  for (int k = 0; k <= 2 * n_spans; ++k) {
    const auto x = static_cast<float>(0.5 * k * span);
    for (int g = 0; g < 4; ++g) {
      const float y = 0.5f * (girders[g] + girders[g + 1]);
      b.Box({x, y, 0.5f * (girder_lo + 0.3f + soffit)}, {0.12f, 0.5f * gp - 0.12f, 0.5f * (soffit - girder_lo - 0.3f)},
            Material::kConcrete);
    }
  }
  b.BoxMinMax({-0.5f, -7.5f, soffit}, {fLb + 0.5f, 7.5f, deck_top}, Material::kConcrete);
  for (float y : {-7.3f, 7.3f}) b.BoxMinMax({-0.5f, y - 0.2f, deck_top}, {fLb + 0.5f, y + 0.2f, deck_top + 1.0f}, Material::kFormwork);
  // Fence along the field.
  b.BeginObject(false, Vector3f(fLb / 2, -13, 0.6f));
  for (double x = -20; x < Lb + 20; x += 2.5) {
    b.Box({static_cast<float>(x), -13.0f, 0.6f}, {0.05f, 0.05f, 0.6f}, Material::kWood);
  }
  b.Box({fLb / 2, -13.0f, 1.0f}, {fLb / 2 + 20, 0.02f, 0.05f}, Material::kWood);
  // Vegetation and boulders along the creek and in the fields; clutter under the deck.
  for (int i = 0; i < static_cast<int>(Lb * 0.8); ++i) {
    const double x = rng.Uniform(-15, Lb + 15);
    const double y = rng.Bernoulli(0.5) ? rng.Uniform(10.5, 25) : rng.Uniform(-30, -8.5);
    if (rng.Bernoulli(0.3)) {
      if (b.Claim(x, y, 2.5)) AddTree(b, x, y);
    } else if (b.Claim(x, y, 1.2)) {
      AddBush(b, x, y, rng.Bernoulli(0.4));
    }
  }
  for (int i = 0; i < static_cast<int>(Lb * 0.3); ++i) {
    const double x = rng.Uniform(0, Lb), y = rng.Uniform(5.7, 6.4);
    if (b.Claim(x, y, 0.6)) {
      b.BeginObject(false, Vector3f(static_cast<float>(x), static_cast<float>(y), 0));
      b.Sphere({static_cast<float>(x), static_cast<float>(y), -0.1f}, static_cast<float>(rng.Uniform(0.3, 0.6)),
               Material::kGravel);
    }
  }
  for (int i = 0; i < static_cast<int>(Lb * 0.12); ++i) {
    const double x = rng.Uniform(2, Lb - 2), y = rng.Bernoulli(0.5) ? rng.Uniform(-7.0, -4.0) : rng.Uniform(-12, -8);
    if (b.Claim(x, y, 2.6)) AddBridgeClutter(b, x, y);
  }
  s.shade.push_back({Vector3f(-0.55f, -7.55f, -2.0f), Vector3f(fLb + 0.55f, 7.55f, soffit + 0.05f),
                     0.45f * (1.0f - static_cast<float>(o.darkness))});
  s.lighting.to_sun = Vector3f(0.4f, -0.35f, 0.85f).normalized();
  s.lighting.sun = 0.6f;
  s.lighting.ambient = 0.55f;
}

// ------------------------------------------------------------------------------ changes
struct ChangeRates {
  double move, remove, add_per_100m2, damage, light;
};
ChangeRates Rates(ChangeLevel c) {
  switch (c) {
    case ChangeLevel::kNone: return {0, 0, 0, 0, 0};
    case ChangeLevel::kSome: return {0.12, 0.06, 0.15, 4, 0.15};
    case ChangeLevel::kMany: return {0.3, 0.15, 0.4, 12, 0.4};
  }
  return {};
}

Eigen::AlignedBox3f ObjectBounds(const Scene& s, const ObjectRecord& ob) {
  Eigen::AlignedBox3f box;
  for (int i = ob.first; i < ob.first + ob.count; ++i) {
    Vector3f lo, hi;
    PrimitiveBounds(s.prims[static_cast<size_t>(i)], &lo, &hi);
    box.extend(lo);
    box.extend(hi);
  }
  return box;
}

void TransformObject(Scene& s, const ObjectRecord& ob, const Vector3f& shift, double yaw) {
  const Eigen::Matrix3f R = RotZ(yaw);
  for (int i = ob.first; i < ob.first + ob.count; ++i) {
    Primitive& p = s.prims[static_cast<size_t>(i)];
    p.center = ob.centre + shift + R * (p.center - ob.centre);
    p.R_world_local = R * p.R_world_local;
  }
}

void ApplyChanges(Scene& s, Builder& b, const SceneOptions& o) {
  const ChangeRates r = Rates(o.changes);
  if (o.session <= 0 || o.changes == ChangeLevel::kNone) return;
  std::vector<bool> removed(s.prims.size(), false);
  auto& objects = b.objects();
  const size_t base_objects = objects.size();
  for (size_t k = 0; k < base_objects; ++k) {
    const ObjectRecord ob = objects[k];
    if (!ob.movable) continue;
    Rng rng(Hash(o.seed, static_cast<std::uint64_t>(o.session) * 1000003u, k));
    const double u = rng.Uniform();
    ObjectChange change;
    change.id = "o" + std::to_string(k);
    change.type = ob.type;
    change.before = ObjectBounds(s, ob);
    if (u < r.remove) {
      for (int i = ob.first; i < ob.first + ob.count; ++i) removed[static_cast<size_t>(i)] = true;
      s.num_changed++;
      change.kind = ObjectChange::Kind::kRemoved;
      s.object_changes.push_back(change);
    } else if (u < r.remove + r.move) {
      for (int attempt = 0; attempt < 10; ++attempt) {
        const double a = rng.Uniform(0, 2 * M_PI), d = rng.Uniform(0.6, 2.5);
        const Vector3f shift(static_cast<float>(d * std::cos(a)), static_cast<float>(d * std::sin(a)), 0);
        const Vector2d c(ob.centre.x() + shift.x(), ob.centre.y() + shift.y());
        if (b.RouteDistance(c) < 2.4) continue;
        TransformObject(s, ob, shift, rng.Uniform(-0.6, 0.6));
        s.num_changed++;
        change.kind = ObjectChange::Kind::kMoved;
        change.after = ObjectBounds(s, ob);
        s.object_changes.push_back(change);
        break;
      }
    }
  }
  // Remove primitives of removed objects (indices shift; damage is added afterwards).
  std::vector<Primitive> kept;
  kept.reserve(s.prims.size());
  for (size_t i = 0; i < s.prims.size(); ++i) {
    if (!removed[i]) kept.push_back(s.prims[i]);
  }
  std::vector<int> remap(s.prims.size(), -1);
  for (size_t i = 0, j = 0; i < s.prims.size(); ++i) {
    if (!removed[i]) remap[i] = static_cast<int>(j++);
  }
  for (auto& d : s.damage) d.primitive = remap[static_cast<size_t>(d.primitive)];
  s.prims.swap(kept);
  // New objects.
  Rng rng(Hash(o.seed, static_cast<std::uint64_t>(o.session), 0xADDu));
  Eigen::Vector3f lo = Vector3f::Constant(1e9f), hi = -lo;
  for (const auto& p : s.route) {
    lo = lo.cwiseMin(Vector3f(static_cast<float>(p.x()), static_cast<float>(p.y()), 0));
    hi = hi.cwiseMax(Vector3f(static_cast<float>(p.x()), static_cast<float>(p.y()), 0));
  }
  const double area = (hi.x() - lo.x() + 12) * (hi.y() - lo.y() + 12);
  const int n_add = static_cast<int>(r.add_per_100m2 * area / 100.0);
  for (int i = 0; i < n_add; ++i) {
    const double x = rng.Uniform(lo.x() - 6, hi.x() + 6), y = rng.Uniform(lo.y() - 6, hi.y() + 6);
    if (!b.Claim(x, y, 0.8)) continue;
    if (s.kind == SceneKind::kLab) AddClutter(b, x, y, true);
    else AddBridgeClutter(b, x, y);
    s.num_changed++;
    ObjectChange change;
    change.kind = ObjectChange::Kind::kAdded;
    change.id = "s" + std::to_string(o.session) + "a" + std::to_string(i);
    change.type = b.objects().back().type;
    change.after = ObjectBounds(s, b.objects().back());
    s.object_changes.push_back(change);
  }
  // Lighting and exposure.
  Rng lr(Hash(o.seed, static_cast<std::uint64_t>(o.session), 0x116u));
  const float k = static_cast<float>(r.light);
  const float az = static_cast<float>(lr.Uniform(-1, 1)) * k * 2.0f;
  s.lighting.to_sun = (RotZ(az) * s.lighting.to_sun).normalized();
  s.lighting.sun *= 1.0f + k * static_cast<float>(lr.Uniform(-1, 1));
  s.lighting.ambient *= 1.0f + 0.6f * k * static_cast<float>(lr.Uniform(-1, 1));
  s.lighting.exposure = 1.0f + k * static_cast<float>(lr.Uniform(-1, 1));
}

const char* DamageKindName(DamagePatch::Kind k) {
  switch (k) {
    case DamagePatch::Kind::kSpall: return "spall";
    case DamagePatch::Kind::kCracks: return "cracks";
    case DamagePatch::Kind::kEfflorescence: return "efflorescence";
    case DamagePatch::Kind::kRust: return "rust";
  }
  return "?";
}

/// Point of a vertical box face (0..3) at surface coordinates u (along the face, from its
/// start) and v (up from its bottom), metres; and the face's outward normal.
Vector3f FacePoint(const Primitive& p, int face, float u, float v) {
  const int a = face / 2, bax = a == 0 ? 1 : 0;
  Vector3f q = Vector3f::Zero();
  q[a] = (face % 2 == 0 ? -1.0f : 1.0f) * p.half[a];
  q[bax] = u - p.half[bax];
  q.z() = v - p.half.z();
  return p.center + p.R_world_local * q;
}
Vector3f FaceNormal(const Primitive& p, int face) {
  return p.R_world_local.col(face / 2) * (face % 2 == 0 ? -1.0f : 1.0f);
}

DamageTruth PatchTruth(const DamagePatch& d, const Primitive& p, int session) {
  DamageTruth t;
  t.kind = DamageKindName(d.kind);
  t.center = FacePoint(p, d.face, d.center_uv.x() - 37.0f * static_cast<float>(d.face), d.center_uv.y());
  t.normal = FaceNormal(p, d.face);
  t.radius = d.radius;
  t.depth = d.depth;
  t.session = session;
  t.texture_only = d.depth <= 0.0f;
  return t;
}

/// Site of the --growing-spall patch: a point 1.4 m above the ground on a vertical concrete
/// face that looks at the route from 2.5-7 m with nothing in between; the nearest such,
/// preferring the start of the route (so short sessions pass it too).
bool GrowingSpallSite(const Scene& s, const Builder& b, const std::vector<int>& candidates, size_t num_structure,
                      float radius, int* prim, int* face, float* u, float* v) {
  struct Site {
    double distance;
    int prim, face;
    float u, v;
  };
  std::vector<Site> sites;
  for (int i : candidates) {
    const Primitive& p = s.prims[static_cast<size_t>(i)];
    for (int f = 0; f < 4; ++f) {
      const int bax = f / 2 == 0 ? 1 : 0;
      const float su = 2 * p.half[bax], sv = 2 * p.half.z();
      const float vv = 1.4f - (p.center.z() - p.half.z());
      if (vv < radius + 0.05f || vv > sv - radius - 0.05f || std::abs(FaceNormal(p, f).z()) > 0.1f) continue;
      for (float uu = radius + 0.1f; uu <= su - radius - 0.1f; uu += 0.5f) {
        const Vector3f c = FacePoint(p, f, uu, vv), n = FaceNormal(p, f);
        const double d = b.RouteDistance(Vector2d(c.x(), c.y()));
        const Vector3f out = c + 0.5f * n;
        if (d < 2.5 || d > 7.0 || b.RouteDistance(Vector2d(out.x(), out.y())) > d - 0.25) continue;
        sites.push_back({d + 2.0 * std::abs(b.RouteArcLength(Vector2d(c.x(), c.y())) - 5.0), i, f, uu, vv});
      }
    }
  }
  std::stable_sort(sites.begin(), sites.end(), [](const Site& x, const Site& y) { return x.distance < y.distance; });
  for (const Site& site : sites) {
    const Primitive& p = s.prims[static_cast<size_t>(site.prim)];
    const Vector3f c = FacePoint(p, site.face, site.u, site.v);
    const Vector2d foot = b.NearestRoutePoint(Vector2d(c.x(), c.y()));
    Ray ray;
    ray.origin = Vector3f(static_cast<float>(foot.x()), static_cast<float>(foot.y()), 1.7f);
    ray.dir = (c - ray.origin).normalized();
    ray.t_max = (c - ray.origin).norm() - 0.05f;
    bool blocked = false;
    for (size_t k = 0; k < num_structure && !blocked; ++k) {
      Hit hit;
      blocked = static_cast<int>(k) != site.prim && IntersectPrimitive(s.prims[k], ray, &hit);
    }
    if (blocked) continue;
    *prim = site.prim;
    *face = site.face;
    *u = site.u;
    *v = site.v;
    return true;
  }
  return false;
}

/// Damage accumulates: session s carries the patches of sessions 1..s. Spalls are cavities
/// (depth 2-8 cm) with rubble on the ground below; the other kinds are texture only.
void AddDamage(Scene& s, Builder& b, const SceneOptions& o) {
  const ChangeRates r = Rates(o.changes);
  std::vector<int> candidates;
  const auto& objects = b.objects();
  for (size_t i = 0; i < s.prims.size(); ++i) {
    if (objects[s.prims[i].object].movable) continue;  // damage lives on the structure
    const auto m = static_cast<Material>(s.prims[i].material);
    const bool concrete = m == Material::kFormwork || m == Material::kConcrete || m == Material::kPrecast;
    if (concrete && s.prims[i].shape == Primitive::Shape::kBox && s.prims[i].half.minCoeff() > 0.1f &&
        s.prims[i].half.maxCoeff() < 60.0f) {
      candidates.push_back(static_cast<int>(i));
    }
  }
  if (candidates.empty()) return;
  const size_t num_structure = s.prims.size();  // before any rubble: the same in every session
  for (int session = 1; session <= o.session; ++session) {
    Rng rng(Hash(o.seed, static_cast<std::uint64_t>(session), 0xDA3Au));
    for (int n = 0; n < static_cast<int>(r.damage); ++n) {
      const int prim = candidates[static_cast<size_t>(rng.UniformInt(0, static_cast<int>(candidates.size()) - 1))];
      const Primitive p = s.prims[static_cast<size_t>(prim)];
      const int face = rng.UniformInt(0, 3);  // vertical faces
      const int a = face / 2, bax = a == 0 ? 1 : 0;
      const float su = 2 * p.half[bax], sv = 2 * p.half.z();
      float radius = static_cast<float>(rng.Uniform(0.15, 0.5));
      float u = static_cast<float>(rng.Uniform(0, 1)) * su, v = std::min(sv, static_cast<float>(rng.Uniform(0.3, 3.0)));
      DamagePatch d;
      d.kind = static_cast<DamagePatch::Kind>(rng.UniformInt(0, 3));
      d.primitive = prim;
      d.face = face;
      d.seed = static_cast<std::uint32_t>(rng.Next());
      if (d.kind == DamagePatch::Kind::kSpall) {
        // A cavity must lie inside its face (and the rubble below it).
        radius = std::min(radius, 0.5f * std::min(su, sv) - 0.03f);
        if (radius >= 0.1f) {
          u = std::clamp(u, radius + 0.02f, su - radius - 0.02f);
          v = std::clamp(v, radius + 0.02f, sv - radius - 0.02f);
          d.depth = std::min(0.02f + 0.06f * HashToUnit(Mix64(d.seed)), p.half[a]);
        } else {
          radius = std::max(radius, 0.05f);
        }
      }
      d.center_uv = Eigen::Vector2f(u + 37.0f * static_cast<float>(face), v);
      d.radius = radius;
      s.damage.push_back(d);
      s.damage_truth.push_back(PatchTruth(d, p, session));
      if (d.depth > 0.0f) {
        const Vector3f centre = s.damage_truth.back().center, out = s.damage_truth.back().normal;
        const Vector3f ground(centre.x() + 0.5f * out.x(), centre.y() + 0.5f * out.y(), 0.05f);
        if (centre.z() < 4.0f) {
          b.BeginObject(false, ground, "debris");
          b.Sphere(ground, 0.12f, Material::kConcrete);
          DamageTruth rubble;
          rubble.kind = "debris";
          rubble.center = ground;
          rubble.radius = 0.12f;
          rubble.height = 0.17f;
          rubble.session = session;
          s.damage_truth.push_back(rubble);
        }
      }
    }
  }
  if (o.growing_spall_m > 0 && o.session >= 1) {
    constexpr float kRadius = 0.3f;
    int prim = -1, face = 0;
    float u = 0, v = 0;
    if (GrowingSpallSite(s, b, candidates, num_structure, kRadius, &prim, &face, &u, &v)) {
      const Primitive& p = s.prims[static_cast<size_t>(prim)];
      DamagePatch d;
      d.kind = DamagePatch::Kind::kSpall;
      d.primitive = prim;
      d.face = face;
      d.center_uv = Eigen::Vector2f(u + 37.0f * static_cast<float>(face), v);
      d.radius = kRadius;
      d.seed = static_cast<std::uint32_t>(Hash(o.seed, 0x6A0Bu));
      d.depth = std::min(static_cast<float>(o.growing_spall_m) * static_cast<float>(o.session), p.half[face / 2]);
      s.damage.push_back(d);
      DamageTruth t = PatchTruth(d, p, 1);
      t.grew = o.session >= 2;
      t.growing = true;
      s.damage_truth.push_back(t);
    }
  }
}

}  // namespace

void Scene::ApplyDamageGeometry(const Ray& ray, Hit* hit) const {
  if (hit->primitive < 0 || static_cast<size_t>(hit->primitive) >= damage_by_prim.size()) return;
  for (int index : damage_by_prim[static_cast<size_t>(hit->primitive)]) {
    const DamagePatch& d = damage[static_cast<size_t>(index)];
    if (d.depth <= 0.0f || d.face != hit->face) continue;
    if (IntersectCavity(prims[static_cast<size_t>(hit->primitive)], ray, d.center_uv, d.radius, d.depth, hit)) return;
  }
}

void Scene::Finalize() {
  std::vector<std::vector<int>> by_source(prims.size());
  for (size_t i = 0; i < damage.size(); ++i) {
    if (damage[i].primitive >= 0 && static_cast<size_t>(damage[i].primitive) < prims.size()) {
      by_source[static_cast<size_t>(damage[i].primitive)].push_back(static_cast<int>(i));
    }
  }
  prims = SplitLargeBoxes(prims, 8.0f);
  damage_by_prim.resize(prims.size());
  for (size_t i = 0; i < prims.size(); ++i) damage_by_prim[i] = by_source[static_cast<size_t>(prims[i].source)];
  bvh.Build(&prims);
}

float Scene::Irradiance(const Eigen::Vector3f& point, const Eigen::Vector3f& normal) const {
  float ambient_factor = 1.0f;
  bool shaded = false;
  for (const auto& box : shade) {
    if ((point.array() >= box.lo.array()).all() && (point.array() <= box.hi.array()).all()) {
      ambient_factor = box.ambient_factor;
      shaded = true;
      break;
    }
  }
  const float sky = lighting.ambient * ambient_factor * (0.75f + 0.25f * normal.z());
  const float sun = shaded ? 0.0f : lighting.sun * std::max(0.0f, normal.dot(lighting.to_sun));
  return sky + sun;
}

float Scene::AlbedoAt(const Hit& hit, float footprint, float time_s) const {
  const Primitive& p = prims[static_cast<size_t>(hit.primitive)];
  SurfacePoint sp;
  sp.material = static_cast<Material>(p.material);
  sp.seed = p.seed;
  sp.uv = hit.uv;
  const float half_z = p.tex_half.x() > 0 ? p.tex_half.z() : p.half.z();
  sp.height = hit.local.z() + (p.shape == Primitive::Shape::kSphere ? p.half.x() : half_z);
  sp.footprint = footprint;
  sp.time_s = time_s;
  sp.level = texture;
  const DamagePatch* patches[16];
  int n = 0;
  for (int index : damage_by_prim[static_cast<size_t>(hit.primitive)]) {
    const DamagePatch& d = damage[static_cast<size_t>(index)];
    if ((d.face < 0 || d.face == hit.face) && n < 16) patches[n++] = &d;
  }
  return Albedo(sp, patches, n);
}

Scene BuildScene(const SceneOptions& o) {
  Scene s;
  s.kind = o.kind;
  s.texture = o.texture;
  s.darkness = static_cast<float>(o.darkness);
  Builder b(&s, Hash(o.seed, o.kind == SceneKind::kLab ? 0x1ABu : 0xB21Du), 2.3);
  if (o.kind == SceneKind::kLab) BuildLab(s, b, o);
  else BuildBridge(s, b, o);
  s.num_objects = static_cast<int>(b.objects().size());
  s.num_movable = static_cast<int>(std::count_if(b.objects().begin(), b.objects().end(),
                                                 [](const ObjectRecord& r) { return r.movable; }));
  AddDamage(s, b, o);  // on static structure, before objects change (indices stay valid)
  ApplyChanges(s, b, o);
  s.Finalize();
  return s;
}

const char* SceneKindName(SceneKind k) { return k == SceneKind::kLab ? "lab" : "bridge"; }
const char* ChangeLevelName(ChangeLevel c) {
  switch (c) {
    case ChangeLevel::kNone: return "none";
    case ChangeLevel::kSome: return "some";
    case ChangeLevel::kMany: return "many";
  }
  return "?";
}

}  // namespace vlma::sim
