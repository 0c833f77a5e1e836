#include "align/voxel.h"

#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "align/voxel_hash.h"

namespace vlma {
namespace {

using voxel_hash::VoxelKey;
using voxel_hash::VoxelTable;

bool IsFinite(const Eigen::Vector3f& p) { return p.allFinite(); }

struct VoxelSum {
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  double intensity = 0.0;
  std::uint32_t count = 0;
};

Status CheckIntensity(const PointCloud& cloud) {
  if (cloud.has_intensity() && cloud.intensity.size() != cloud.points.size()) {
    return InvalidArgument("cloud has " + std::to_string(cloud.intensity.size()) +
                           " intensity values for " + std::to_string(cloud.points.size()) +
                           " points");
  }
  return Status::Ok();
}

}  // namespace

Result<PointCloud> VoxelDownsample(const PointCloud& cloud, double voxel_size) {
  if (!std::isfinite(voxel_size) || voxel_size <= 0.0) {
    return InvalidArgument("VoxelDownsample: voxel_size must be finite and > 0, got " +
                           std::to_string(voxel_size));
  }
  VLMA_RETURN_IF_ERROR(CheckIntensity(cloud).WithContext("VoxelDownsample"));
  const bool with_intensity = cloud.has_intensity();
  const double inv_size = 1.0 / voxel_size;

  VoxelTable table(cloud.size());
  std::vector<VoxelSum> sums;
  sums.reserve(cloud.size() / 4 + 16);
  for (size_t i = 0; i < cloud.size(); ++i) {
    const Eigen::Vector3f& p = cloud.points[i];
    if (!IsFinite(p)) continue;
    std::uint64_t key = 0;
    if (!VoxelKey(p, inv_size, &key)) {
      return InvalidArgument("VoxelDownsample: point " + std::to_string(i) +
                             " lies more than 2^20 voxels of " + std::to_string(voxel_size) +
                             " m from the origin");
    }
    bool inserted = false;
    const auto slot = table.FindOrInsert(key, static_cast<std::uint32_t>(sums.size()), &inserted);
    if (inserted) sums.emplace_back();
    VoxelSum& v = sums[slot];
    v.sum += p.cast<double>();
    if (with_intensity) v.intensity += cloud.intensity[i];
    ++v.count;
  }

  PointCloud out;
  out.points.reserve(sums.size());
  if (with_intensity) out.intensity.reserve(sums.size());
  for (const VoxelSum& v : sums) {
    const double inv_count = 1.0 / v.count;
    out.points.push_back((v.sum * inv_count).cast<float>());
    if (with_intensity) out.intensity.push_back(static_cast<float>(v.intensity * inv_count));
  }
  return out;
}

Status CropOptions::Validate() const {
  for (int a = 0; a < 3; ++a) {
    if (!std::isfinite(ego_half_extent[a]) || ego_half_extent[a] < 0.0) {
      return InvalidArgument("CropOptions.ego_half_extent[" + std::to_string(a) +
                             "] must be finite and >= 0, got " +
                             std::to_string(ego_half_extent[a]));
    }
  }
  if (std::isnan(max_range) || max_range <= 0.0) {
    return InvalidArgument("CropOptions.max_range must be > 0 (infinity allowed), got " +
                           std::to_string(max_range));
  }
  return Status::Ok();
}

Result<PointCloud> CropCloud(const PointCloud& cloud, const CropOptions& options) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  VLMA_RETURN_IF_ERROR(CheckIntensity(cloud).WithContext("CropCloud"));
  const bool with_intensity = cloud.has_intensity();
  const Eigen::Vector3d half = options.ego_half_extent;
  const double max_range_sq = options.max_range * options.max_range;

  PointCloud out;
  out.points.reserve(cloud.size());
  if (with_intensity) out.intensity.reserve(cloud.size());
  for (size_t i = 0; i < cloud.size(); ++i) {
    const Eigen::Vector3f& pf = cloud.points[i];
    if (!IsFinite(pf)) continue;
    const Eigen::Vector3d p = pf.cast<double>();
    const bool in_ego_box = (p.cwiseAbs().array() < half.array()).all();
    if (in_ego_box || p.squaredNorm() > max_range_sq) continue;
    out.points.push_back(pf);
    if (with_intensity) out.intensity.push_back(cloud.intensity[i]);
  }
  return out;
}

}  // namespace vlma
