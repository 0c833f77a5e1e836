#pragma once
/// A static spatial hash grid over float points: every point falls into one cubic cell of
/// edge `cell` (metres); the points of a cell are contiguous and in increasing index order,
/// so when points are stored in scan order a cell lists them oldest first.
///
/// Ownership: the grid keeps indices only; the caller keeps the points (they must not change
/// while the grid is used). Immutable after construction; const members are thread-safe.
/// Points farther than 2^20 cells from the origin on any axis are not indexed (reported by
/// skipped()).

#include <cstdint>
#include <span>
#include <vector>

#include <Eigen/Core>

namespace vlma::changes {

class SpatialGrid {
 public:
  SpatialGrid() = default;
  /// O(n log n). `cell` > 0 (metres); non-finite points are skipped.
  SpatialGrid(std::span<const Eigen::Vector3f> points, float cell);

  float cell() const { return cell_; }
  size_t skipped() const { return skipped_; }
  size_t size() const { return order_.size(); }

  /// Calls f(index) for every indexed point in the cells overlapping the box [lo, hi]
  /// (a superset of the points inside the box; the caller tests exact shapes).
  template <class F>
  void ForEachInBox(const Eigen::Vector3f& lo, const Eigen::Vector3f& hi, F&& f) const {
    ForEachCellInBox(lo, hi, [&](std::span<const std::uint32_t> cell) {
      for (std::uint32_t i : cell) f(i);
    });
  }

  /// Calls f(indices) with the point indices (increasing) of every non-empty cell
  /// overlapping the box [lo, hi]; a caller that wants an index range binary-searches them.
  template <class F>
  void ForEachCellInBox(const Eigen::Vector3f& lo, const Eigen::Vector3f& hi, F&& f) const {
    if (order_.empty()) return;
    const Eigen::Vector3i a = CellOf(lo), b = CellOf(hi);
    for (int x = a.x(); x <= b.x(); ++x) {
      for (int y = a.y(); y <= b.y(); ++y) {
        for (int z = a.z(); z <= b.z(); ++z) {
          const std::int64_t slot = Find(Pack(x, y, z));
          if (slot < 0) continue;
          const std::uint32_t begin = cell_begin_[static_cast<size_t>(slot)];
          const std::uint32_t end = cell_begin_[static_cast<size_t>(slot) + 1];
          f(std::span<const std::uint32_t>(order_.data() + begin, end - begin));
        }
      }
    }
  }

 private:
  Eigen::Vector3i CellOf(const Eigen::Vector3f& p) const;
  static std::uint64_t Pack(int x, int y, int z);
  /// Index into cell_begin_ of the cell with this key, or -1.
  std::int64_t Find(std::uint64_t key) const;

  float cell_ = 1.0f;
  size_t skipped_ = 0;
  std::vector<std::uint32_t> order_;       ///< point indices grouped by cell
  std::vector<std::uint32_t> cell_begin_;  ///< per cell (+1 sentinel): first entry in order_
  std::vector<std::uint64_t> table_keys_;  ///< open addressing: key + 1 (0 = empty)
  std::vector<std::uint32_t> table_cells_; ///< cell index of each table slot
};

}  // namespace vlma::changes
