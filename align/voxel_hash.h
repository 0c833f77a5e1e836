#pragma once
/// Voxel keys and an open-addressing table from key to slot, shared by the voxel filters
/// (align/voxel.cpp), the aggregates' incremental grid (align/aggregate.cpp) and the
/// per-voxel Gaussians of VGICP (align/gaussian_voxels.cpp). Internal to align/.
///
/// A key packs the integer voxel coordinates floor(p / voxel) of the three axes, 21 bits
/// each (offset by 2^20), into 63 bits; all-ones is never a key.

#include <bit>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

namespace vlma::voxel_hash {

constexpr int kKeyBits = 21;
constexpr std::int64_t kKeyOffset = std::int64_t{1} << (kKeyBits - 1);  // 2^20 voxels per side
constexpr std::uint64_t kEmptyKey = ~std::uint64_t{0};

/// Packs floor(p * inv_size) per axis; false if a coordinate is out of the representable
/// range (or not finite).
inline bool VoxelKey(const Eigen::Vector3f& p, double inv_size, std::uint64_t* key) {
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

/// Integer voxel coordinates of a key (inverse of VoxelKey's packing).
inline Eigen::Vector3i KeyCoordinates(std::uint64_t key) {
  const std::uint64_t mask = (std::uint64_t{1} << kKeyBits) - 1;
  Eigen::Vector3i c;
  for (int a = 0; a < 3; ++a) {
    c[a] = static_cast<int>(static_cast<std::int64_t>((key >> (kKeyBits * a)) & mask) - kKeyOffset);
  }
  return c;
}

inline size_t HashKey(std::uint64_t k) {
  k ^= k >> 33;
  k *= 0xff51afd7ed558ccdULL;
  k ^= k >> 33;
  return static_cast<size_t>(k);
}

/// Open-addressing (linear probing) map from voxel key to slot, sized once for at most
/// `expected` keys (load factor <= 1/2).
class VoxelTable {
 public:
  explicit VoxelTable(size_t expected)
      : mask_(std::bit_ceil(2 * expected + 2) - 1), keys_(mask_ + 1, kEmptyKey), slots_(mask_ + 1) {}

  /// Slot of `key`, inserting `next_slot` if it is new (then *inserted = true).
  std::uint32_t FindOrInsert(std::uint64_t key, std::uint32_t next_slot, bool* inserted) {
    size_t i = HashKey(key) & mask_;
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

  /// Slot of `key`, or false if absent.
  bool Find(std::uint64_t key, std::uint32_t* slot) const {
    size_t i = HashKey(key) & mask_;
    while (keys_[i] != kEmptyKey) {
      if (keys_[i] == key) {
        *slot = slots_[i];
        return true;
      }
      i = (i + 1) & mask_;
    }
    return false;
  }

  /// Where the probe for `key` starts (for prefetching).
  const void* ProbeAddress(std::uint64_t key) const { return &keys_[HashKey(key) & mask_]; }

 private:
  size_t mask_;
  std::vector<std::uint64_t> keys_;
  std::vector<std::uint32_t> slots_;
};

}  // namespace vlma::voxel_hash
