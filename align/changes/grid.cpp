#include "align/changes/grid.h"

#include <algorithm>
#include <cmath>
#include <utility>

namespace vlma::changes {
namespace {

constexpr int kLimit = 1 << 20;

std::uint64_t Mix(std::uint64_t x) {
  x ^= x >> 33;
  x *= 0xff51afd7ed558ccdull;
  x ^= x >> 33;
  x *= 0xc4ceb9fe1a85ec53ull;
  return x ^ (x >> 33);
}

}  // namespace

Eigen::Vector3i SpatialGrid::CellOf(const Eigen::Vector3f& p) const {
  Eigen::Vector3i c;
  for (int a = 0; a < 3; ++a) {
    c[a] = static_cast<int>(std::clamp(std::floor(p[a] / cell_), static_cast<float>(-kLimit), static_cast<float>(kLimit - 1)));
  }
  return c;
}

std::uint64_t SpatialGrid::Pack(int x, int y, int z) {
  const auto u = [](int v) { return static_cast<std::uint64_t>(v + kLimit) & 0x1FFFFFull; };
  return (u(x) << 42) | (u(y) << 21) | u(z);
}

SpatialGrid::SpatialGrid(std::span<const Eigen::Vector3f> points, float cell) : cell_(cell > 0 ? cell : 1.0f) {
  std::vector<std::pair<std::uint64_t, std::uint32_t>> keyed;
  keyed.reserve(points.size());
  for (size_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector3f& p = points[i];
    if (!p.allFinite() || (p.array().abs() / cell_ >= static_cast<float>(kLimit)).any()) {
      ++skipped_;
      continue;
    }
    const Eigen::Vector3i c = CellOf(p);
    keyed.emplace_back(Pack(c.x(), c.y(), c.z()), static_cast<std::uint32_t>(i));
  }
  std::sort(keyed.begin(), keyed.end());
  order_.resize(keyed.size());
  std::vector<std::uint64_t> keys;
  for (size_t k = 0; k < keyed.size(); ++k) {
    order_[k] = keyed[k].second;
    if (k == 0 || keyed[k].first != keyed[k - 1].first) {
      keys.push_back(keyed[k].first);
      cell_begin_.push_back(static_cast<std::uint32_t>(k));
    }
  }
  cell_begin_.push_back(static_cast<std::uint32_t>(keyed.size()));
  size_t capacity = 16;
  while (capacity < 2 * keys.size()) capacity <<= 1;
  table_keys_.assign(capacity, 0);
  table_cells_.assign(capacity, 0);
  for (size_t c = 0; c < keys.size(); ++c) {
    size_t slot = Mix(keys[c]) & (capacity - 1);
    while (table_keys_[slot] != 0) slot = (slot + 1) & (capacity - 1);
    table_keys_[slot] = keys[c] + 1;
    table_cells_[slot] = static_cast<std::uint32_t>(c);
  }
}

std::int64_t SpatialGrid::Find(std::uint64_t key) const {
  const size_t mask = table_keys_.size() - 1;
  for (size_t slot = Mix(key) & mask;; slot = (slot + 1) & mask) {
    if (table_keys_[slot] == 0) return -1;
    if (table_keys_[slot] == key + 1) return table_cells_[slot];
  }
}

}  // namespace vlma::changes
