#include "align/voxel.h"

#include <bit>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

namespace vlma {
namespace {

constexpr int kKeyBits = 21;
constexpr std::int64_t kKeyOffset = std::int64_t{1} << (kKeyBits - 1);  // 2^20 voxels per side
constexpr std::uint64_t kEmptyKey = ~std::uint64_t{0};

bool IsFinite(const Eigen::Vector3f& p) { return p.allFinite(); }

/// Integer voxel coordinates packed into 63 bits; false if out of the representable range.
bool VoxelKey(const Eigen::Vector3f& p, double inv_size, std::uint64_t* key) {
  std::uint64_t packed = 0;
  for (int a = 0; a < 3; ++a) {
    const double c = std::floor(static_cast<double>(p[a]) * inv_size);
    if (!(c >= -static_cast<double>(kKeyOffset) && c < static_cast<double>(kKeyOffset))) {
      return false;
    }
    const auto shifted = static_cast<std::uint64_t>(static_cast<std::int64_t>(c) + kKeyOffset);
    packed |= shifted << (kKeyBits * a);
  }
  *key = packed;
  return true;
}

/// Open-addressing (linear probing) map from voxel key to output slot.
class VoxelTable {
 public:
  explicit VoxelTable(size_t expected)
      : mask_(std::bit_ceil(2 * expected + 2) - 1), keys_(mask_ + 1, kEmptyKey), slots_(mask_ + 1) {}

  /// Slot of `key`, inserting `next_slot` if it is new (then *inserted = true).
  std::uint32_t FindOrInsert(std::uint64_t key, std::uint32_t next_slot, bool* inserted) {
    size_t i = Hash(key) & mask_;
    while (keys_[i] != kEmptyKey) {
      if (keys_[i] == key) {
        *inserted = false;
        return slots_[i];
      }
      i = (i + 1) & mask_;
    }
    keys_[i] = key;
    slots_[i] = next_slot;
    *inserted = true;
    return next_slot;
  }

 private:
  static size_t Hash(std::uint64_t k) {
    k ^= k >> 33;
    k *= 0xff51afd7ed558ccdULL;
    k ^= k >> 33;
    return static_cast<size_t>(k);
  }
  size_t mask_;
  std::vector<std::uint64_t> keys_;
  std::vector<std::uint32_t> slots_;
};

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
