#pragma once
/// Static 3-D KD-tree over float points (metres, or any consistent unit).
///
/// Ownership: the tree owns a copy of the points (pass an rvalue to move them in). Indices
/// returned by queries refer to the order of the vector given to the constructor.
/// The tree is immutable after construction.
///
/// Thread safety: every const member is safe to call concurrently from any number of
/// threads. The pointer form of KnnSearch (k <= 128) and NearestSearch allocate nothing;
/// the vector-returning forms and RadiusSearch allocate only their (caller-owned) output.
///
/// Result order is fully deterministic: neighbours are sorted by (squared distance, index),
/// so ties are broken by the smaller index and results equal a brute-force scan exactly
/// (distances are computed as dx*dx + dy*dy + dz*dz in float).
///
/// Layout: nodes in one flat array (depth-first, left child adjacent), points re-ordered so
/// every leaf bucket is contiguous; median splits on the widest axis of each node's bounds.

#include <cstddef>
#include <cstdint>
#include <limits>
#include <vector>

#include <Eigen/Core>

namespace vlma {

/// One query hit: index into the constructor's point vector, squared distance (unit^2).
struct Neighbor {
  std::uint32_t index = 0;
  float squared_distance = 0.0f;

  friend bool operator==(const Neighbor&, const Neighbor&) = default;
};

class KdTree {
 public:
  static constexpr int kDefaultLeafSize = 12;
  static constexpr int kMaxLeafSize = 64;
  /// Largest supported cloud: indices are 32-bit.
  static constexpr size_t kMaxPoints = std::numeric_limits<std::uint32_t>::max() - 1;

  /// An empty tree: every query finds nothing.
  KdTree() = default;
  /// Builds the tree in O(n log n). `max_leaf_size` is clamped to [1, kMaxLeafSize]. Non-finite
  /// points are the caller's problem (they are stored, but may never be found).
  /// Clouds larger than kMaxPoints are truncated to kMaxPoints (check size()).
  explicit KdTree(std::vector<Eigen::Vector3f> points, int max_leaf_size = kDefaultLeafSize);

  size_t size() const { return points_.size(); }
  bool empty() const { return points_.empty(); }
  /// The stored points, in constructor order.
  const std::vector<Eigen::Vector3f>& points() const { return points_; }
  const Eigen::Vector3f& point(size_t index) const { return points_[index]; }
  /// Constructor indices in leaf (spatially coherent) order: a permutation of [0, size()).
  /// Issuing many queries in this order keeps consecutive queries close in space.
  const std::vector<std::uint32_t>& leaf_order() const { return leaf_indices_; }

  /// The k nearest neighbours of `query` with squared distance <= max_squared_distance,
  /// sorted ascending. Writes up to k entries into `indices` / `squared_distances` (either
  /// may be null) and returns how many were written (< k only if fewer points qualify).
  size_t KnnSearch(const Eigen::Vector3f& query, size_t k, std::uint32_t* indices,
                   float* squared_distances,
                   float max_squared_distance = std::numeric_limits<float>::infinity()) const;

  /// Convenience form of KnnSearch returning a vector (allocates).
  std::vector<Neighbor> KnnSearch(
      const Eigen::Vector3f& query, size_t k,
      float max_squared_distance = std::numeric_limits<float>::infinity()) const;

  /// The nearest neighbour within max_squared_distance; false if there is none.
  bool NearestSearch(const Eigen::Vector3f& query, std::uint32_t* index, float* squared_distance,
                     float max_squared_distance = std::numeric_limits<float>::infinity()) const;

  /// Every point with squared distance <= radius * radius (float), sorted ascending by
  /// (squared distance, index). `out` is cleared first; its capacity is reused.
  void RadiusSearch(const Eigen::Vector3f& query, float radius, std::vector<Neighbor>* out) const;

 private:
  // Inner node: axis in {0,1,2}, left child at (this index + 1), right child at
  // `right_or_begin`,
  // `low` = largest coordinate on `axis` in the left subtree, `high` = smallest in the right.
  // Leaf: axis == kLeaf, points [begin, end) in the leaf-ordered arrays.
  struct Node {
    std::uint32_t axis;
    std::uint32_t right_or_begin;
    std::uint32_t end;
    float low;
    float high;
  };
  static constexpr std::uint32_t kLeaf = 3;

  struct BuildItem {
    Eigen::Vector3f p;
    std::uint32_t index;
  };
  std::uint32_t Build(std::vector<BuildItem>& items, std::uint32_t begin, std::uint32_t end,
                      std::uint32_t max_leaf_size);
  template <class Results>
  void Search(std::uint32_t node, const Eigen::Vector3f& query, float box_distance,
              Eigen::Vector3f& offsets, Results& results) const;

  std::vector<Eigen::Vector3f> points_;        // constructor order
  std::vector<float> leaf_x_, leaf_y_, leaf_z_;  // leaf order, SoA for vectorised scans
  std::vector<std::uint32_t> leaf_indices_;    // leaf order -> constructor index
  std::vector<Node> nodes_;                    // nodes_[0] is the root
  Eigen::Vector3f bounds_min_ = Eigen::Vector3f::Zero();
  Eigen::Vector3f bounds_max_ = Eigen::Vector3f::Zero();
};

}  // namespace vlma
