#pragma once
/// Per-voxel Gaussians of a point cloud: the target of voxelized GICP (VGICP; Koide et al.,
/// "Voxelized GICP for Fast and Accurate 3D Point Cloud Registration", ICRA 2021, as
/// small_gicp and fast_gicp build it). Every occupied cube of edge `voxel` holds the mean of
/// its points and their covariance, regularised like GICP's to a plane: eigenvalues
/// (1, 1, eps) around the direction of least spread, so only the unit normal is stored.
/// A registration pairs each source point with the voxel containing it (one hash lookup)
/// instead of searching a KD-tree, and the map needs no k-nearest-neighbour covariances:
/// the voxel's own points give its shape.
///
/// Frames: the map is in the frame of its input points (metres). Immutable after creation;
/// every const member is thread-safe.

#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include <Eigen/Core>

#include "align/voxel_hash.h"
#include "core/status.h"

namespace vlma {

struct GaussianVoxelOptions {
  double voxel = 0.5;          ///< m, edge of the cubes, > 0
  /// Voxels with fewer points are dropped (their shape is not a plane), >= 3.
  int min_points = 5;
  double covariance_epsilon = 1e-3;  ///< plane thickness eigenvalue, in (0, 1]

  /// INVALID_ARGUMENT naming the field.
  Status Validate() const;
};

class GaussianVoxelMap {
 public:
  /// An empty map (every Find fails).
  GaussianVoxelMap() = default;
  /// Builds the map from `points` (non-finite points skipped). INVALID_ARGUMENT for bad
  /// options or a point beyond 2^20 voxels from the origin.
  static Result<GaussianVoxelMap> Create(std::span<const Eigen::Vector3f> points,
                                         const GaussianVoxelOptions& options = {});

  size_t size() const { return means_.size(); }
  bool empty() const { return means_.empty(); }
  double voxel_size() const { return voxel_; }
  double covariance_epsilon() const { return epsilon_; }
  /// Kept voxels, in order of first appearance in the input.
  const std::vector<Eigen::Vector3f>& means() const { return means_; }
  /// Unit normal (least-spread direction) of each kept voxel.
  const std::vector<Eigen::Vector3f>& normals() const { return normals_; }
  /// Points of each kept voxel.
  const std::vector<std::uint32_t>& counts() const { return counts_; }

  /// The kept voxel containing p: true and its index into means(), else false.
  bool Find(const Eigen::Vector3f& p, std::uint32_t* index) const {
    std::uint64_t key = 0;
    if (!voxel_hash::VoxelKey(p, inv_voxel_, &key)) return false;
    return table_.Find(key, index);
  }

 private:
  double voxel_ = 0.5, inv_voxel_ = 2.0, epsilon_ = 1e-3;
  std::vector<Eigen::Vector3f> means_, normals_;
  std::vector<std::uint32_t> counts_;
  voxel_hash::VoxelTable table_{0};
};

}  // namespace vlma
