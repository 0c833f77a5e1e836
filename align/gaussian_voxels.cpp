#include "align/gaussian_voxels.h"

#include <string>

#include <Eigen/Eigenvalues>

namespace vlma {
namespace {

struct Moments {
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  Eigen::Matrix3d outer = Eigen::Matrix3d::Zero();  ///< sum of (p - ref)(p - ref)^T
  Eigen::Vector3d ref = Eigen::Vector3d::Zero();    ///< first point: centres the sums
  std::uint32_t count = 0;
};

}  // namespace

Status GaussianVoxelOptions::Validate() const {
  if (!std::isfinite(voxel) || voxel <= 0.0) {
    return InvalidArgument("GaussianVoxelOptions.voxel must be finite and > 0 m, got " + std::to_string(voxel));
  }
  if (min_points < 3) {
    return InvalidArgument("GaussianVoxelOptions.min_points must be >= 3, got " + std::to_string(min_points));
  }
  if (!(covariance_epsilon > 0.0 && covariance_epsilon <= 1.0)) {
    return InvalidArgument("GaussianVoxelOptions.covariance_epsilon must be in (0, 1], got " +
                           std::to_string(covariance_epsilon));
  }
  return Status::Ok();
}

Result<GaussianVoxelMap> GaussianVoxelMap::Create(std::span<const Eigen::Vector3f> points,
                                                  const GaussianVoxelOptions& options) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  const double inv = 1.0 / options.voxel;
  voxel_hash::VoxelTable all(points.size());
  std::vector<Moments> moments;
  std::vector<std::uint64_t> keys;
  moments.reserve(points.size() / 4 + 16);
  for (size_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector3f& p = points[i];
    if (!p.allFinite()) continue;
    std::uint64_t key = 0;
    if (!voxel_hash::VoxelKey(p, inv, &key)) {
      return InvalidArgument("GaussianVoxelMap: point " + std::to_string(i) + " lies more than 2^20 voxels of " +
                             std::to_string(options.voxel) + " m from the origin");
    }
    bool inserted = false;
    const auto slot = all.FindOrInsert(key, static_cast<std::uint32_t>(moments.size()), &inserted);
    if (inserted) {
      moments.emplace_back();
      moments.back().ref = p.cast<double>();
      keys.push_back(key);
    }
    Moments& m = moments[slot];
    const Eigen::Vector3d d = p.cast<double>() - m.ref;
    m.sum += d;
    m.outer.noalias() += d * d.transpose();
    ++m.count;
  }

  GaussianVoxelMap map;
  map.voxel_ = options.voxel;
  map.inv_voxel_ = inv;
  map.epsilon_ = options.covariance_epsilon;
  size_t kept = 0;
  for (const Moments& m : moments) kept += m.count >= static_cast<std::uint32_t>(options.min_points);
  map.table_ = voxel_hash::VoxelTable(kept);
  map.means_.reserve(kept);
  map.normals_.reserve(kept);
  map.counts_.reserve(kept);
  for (size_t v = 0; v < moments.size(); ++v) {
    const Moments& m = moments[v];
    if (m.count < static_cast<std::uint32_t>(options.min_points)) continue;
    const double n_inv = 1.0 / static_cast<double>(m.count);
    const Eigen::Vector3d mean = m.sum * n_inv;
    const Eigen::Matrix3d cov = m.outer * n_inv - mean * mean.transpose();
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
    eig.computeDirect(cov, Eigen::ComputeEigenvectors);
    Eigen::Vector3d normal = eig.eigenvectors().col(0);  // ascending eigenvalues
    if (!normal.allFinite() || normal.squaredNorm() < 0.5) normal = Eigen::Vector3d::UnitZ();
    bool inserted = false;
    map.table_.FindOrInsert(keys[v], static_cast<std::uint32_t>(map.means_.size()), &inserted);
    map.means_.push_back((mean + m.ref).cast<float>());
    map.normals_.push_back(normal.normalized().cast<float>());
    map.counts_.push_back(m.count);
  }
  return map;
}

}  // namespace vlma
