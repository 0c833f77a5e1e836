#pragma once
/// Point-cloud reduction before registration: voxel-grid downsampling and cropping.
/// Pure functions on value types: they copy what they keep, never modify the input, and are
/// safe to call concurrently. Output order is deterministic (first appearance of a voxel).

#include <limits>

#include <Eigen/Core>

#include "core/status.h"
#include "io/pointcloud.h"

namespace vlma {

/// Voxel-grid downsampling: one point per occupied cube of edge `voxel_size` (metres), at
/// the centroid of the input points in it (intensity averaged the same way when present).
/// Voxels are keyed by integer coordinates floor(p / voxel_size), hashed; output points
/// appear in the order their voxel was first hit. Non-finite points are skipped.
/// INVALID_ARGUMENT if voxel_size is not finite and > 0, if the intensity vector is neither
/// empty nor one value per point, or if a point lies beyond 2^20 voxels from the origin
/// (e.g. > 10 km at 1 cm voxels) on any axis.
Result<PointCloud> VoxelDownsample(const PointCloud& cloud, double voxel_size);

/// What CropCloud keeps, in the cloud's own (sensor) frame, metres.
struct CropOptions {
  /// Points with |x| < ego_half_extent.x() and |y| < ... and |z| < ... are removed (the
  /// vehicle / operator / mount around the sensor). Zero removes nothing.
  Eigen::Vector3d ego_half_extent = Eigen::Vector3d::Constant(1.0);
  /// Points farther than this (Euclidean, from the origin) are removed. Infinity keeps all.
  double max_range = std::numeric_limits<double>::infinity();

  /// INVALID_ARGUMENT naming the field when a half extent is negative/non-finite or
  /// max_range is not > 0 (infinity allowed).
  Status Validate() const;
};

/// Removes the points inside the ego box and beyond max_range (and non-finite points);
/// keeps the order of the rest and their intensity.
Result<PointCloud> CropCloud(const PointCloud& cloud, const CropOptions& options);

}  // namespace vlma
