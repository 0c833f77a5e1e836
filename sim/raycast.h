#pragma once
/// Ray casting against the simulator's scene primitives (oriented boxes, cylinders,
/// spheres) through a bounding volume hierarchy. Frames: everything in the asset frame
/// (metres). Surface coordinates (u, v) are metres along the surface, fixed to the
/// primitive, so a texture stays on its object across sessions and as objects move.
/// The BVH is immutable after Build(); Intersect() is const and thread-safe.

#include <cstdint>
#include <vector>

#include <Eigen/Core>

namespace vlma::sim {

struct Primitive {
  enum class Shape : std::uint8_t { kBox, kCylinder, kSphere };
  Shape shape = Shape::kBox;
  Eigen::Matrix3f R_world_local = Eigen::Matrix3f::Identity();
  Eigen::Vector3f center = Eigen::Vector3f::Zero();  ///< world
  /// Box: half extents. Cylinder: (radius, radius, half height) along local z. Sphere: radius in x.
  Eigen::Vector3f half = Eigen::Vector3f::Ones();
  int material = 0;
  std::uint32_t seed = 0;    ///< texture seed of this surface
  std::uint32_t object = 0;  ///< id of the object this primitive belongs to
  bool axis_aligned = false; ///< set by Bvh::Build (R_world_local == I)
  /// Texture frame: a piece of a split box keeps its parent's surface coordinates.
  /// local_texture = local + tex_offset, with the parent's half extents tex_half.
  Eigen::Vector3f tex_offset = Eigen::Vector3f::Zero();
  Eigen::Vector3f tex_half = Eigen::Vector3f::Zero();  ///< zero = use `half`
  std::int32_t source = -1;  ///< index of the unsplit primitive (set by SplitLargeBoxes)
};

struct Ray {
  Eigen::Vector3f origin;
  Eigen::Vector3f dir;  ///< unit
  float t_max = 1e30f;
};

struct Hit {
  float t = 0;                   ///< distance along the ray, metres
  std::int32_t primitive = -1;   ///< index into the primitive list; -1 = no hit
  std::int32_t face = 0;         ///< box face 0..5, cylinder 0 side / 1-2 caps, sphere 0
  Eigen::Vector3f normal;        ///< world, unit, facing the ray origin
  Eigen::Vector2f uv;            ///< metres on the surface
  Eigen::Vector3f local;         ///< hit point in the primitive's texture frame
};

/// Splits boxes longer than max_length along their long axes (better BVH); pieces keep
/// the parent's texture coordinates and record it in `source`.
std::vector<Primitive> SplitLargeBoxes(const std::vector<Primitive>& prims, float max_length);

/// Intersects one primitive; true with hit filled if the ray hits within (1e-4, ray.t_max).
bool IntersectPrimitive(const Primitive& p, const Ray& ray, Hit* hit);

class Bvh {
 public:
  void Build(std::vector<Primitive>* primitives);  ///< keeps the pointer; list must outlive
  /// Nearest hit along the ray; false when nothing is hit (sky). `hint`: a primitive likely
  /// to be hit (e.g. the neighbouring pixel's), tested first to prune the traversal.
  bool Intersect(const Ray& ray, Hit* hit, std::int32_t hint = -1) const;
  size_t node_count() const { return nodes_.size(); }

  /// Primitives whose bounds may intersect the pyramid with apex `origin` bounded by the
  /// planes through it with inward normals `normals` (a bundle of coherent rays, e.g. an
  /// image tile). Sorted by distance from the origin to their bounds (`near_distance`).
  void CollectFrustum(const Eigen::Vector3f& origin, const Eigen::Vector3f* normals,
                      int num_planes, std::vector<std::int32_t>* out,
                      std::vector<float>* near_distance) const;
  /// Nearest hit among `candidates` (as from CollectFrustum, sorted by near distance).
  bool IntersectCandidates(const Ray& ray, const std::vector<std::int32_t>& candidates,
                           const std::vector<float>& near_distance, Hit* hit) const;

 private:
  struct Node {
    Eigen::Vector3f lo = Eigen::Vector3f::Zero(), hi = Eigen::Vector3f::Zero();
    std::int32_t left_or_first = 0;  ///< inner: right child (left is the next node); leaf: first
    std::int32_t count = 0;          ///< 0 for inner nodes
  };
  std::int32_t BuildRecursive(std::int32_t first, std::int32_t count);
  std::int32_t SahSplit(std::int32_t first, std::int32_t count, const Eigen::Vector3f& lo,
                        const Eigen::Vector3f& hi, const Eigen::Vector3f& clo,
                        const Eigen::Vector3f& chi);
  const std::vector<Primitive>* prims_ = nullptr;
  std::vector<std::int32_t> order_;
  std::vector<Eigen::Vector3f> lo_, hi_, centroid_;
  std::vector<Node> nodes_;
};

/// A flat-bottomed circular cavity recessed `depth` metres into one vertical box face (a
/// spall): `center_uv` and `radius` in that face's surface coordinates (metres, as
/// Hit::uv). If `hit` (the ray's hit on the intact face) lies inside the disc, moves it to
/// where the ray meets the cavity (its bottom or its cylindrical wall) and returns true.
bool IntersectCavity(const Primitive& p, const Ray& ray, const Eigen::Vector2f& center_uv,
                     float radius, float depth, Hit* hit);

/// World-space bounding box of a primitive.
void PrimitiveBounds(const Primitive& p, Eigen::Vector3f* lo, Eigen::Vector3f* hi);

}  // namespace vlma::sim
