#pragma once
/// Grouping of significant core points into changes: connected components of points
/// closer than a link distance (single linkage, via a spatial grid), and the pairing of a
/// loss with a gain of the same shape nearby as a moved object.
/// Pure functions; thread-safe.

#include <cstdint>
#include <span>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace vlma::changes {

/// Component label of every point (0, 1, ...; in order of each component's first point):
/// two points share a label when a chain of points, consecutive ones at most `link`
/// metres apart, joins them.
std::vector<int> ConnectedComponents(std::span<const Eigen::Vector3f> points, float link);

/// What a moved-object match compares: where a cluster is and how big.
struct ClusterShape {
  Eigen::Vector3d center = Eigen::Vector3d::Zero();
  Eigen::AlignedBox3d box;  ///< extent of the changed surface
  double area_m2 = 0.0;
};

/// Loss/gain pairs of similar shape (sorted box extents within `shape_tolerance` relative
/// difference, areas within a factor 1 / (1 - shape_tolerance)) whose centres lie within
/// max_distance metres, chosen greedily by distance + shape difference; each cluster is in
/// at most one pair. Returns (loss index, gain index) pairs.
std::vector<std::pair<int, int>> PairMoved(std::span<const ClusterShape> losses, std::span<const ClusterShape> gains,
                                           double max_distance, double shape_tolerance);

}  // namespace vlma::changes
