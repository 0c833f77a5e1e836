#include "align/changes/clusters.h"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <tuple>

#include "align/changes/grid.h"

namespace vlma::changes {
namespace {

int Find(std::vector<int>& parent, int x) {
  while (parent[static_cast<size_t>(x)] != x) {
    parent[static_cast<size_t>(x)] = parent[static_cast<size_t>(parent[static_cast<size_t>(x)])];
    x = parent[static_cast<size_t>(x)];
  }
  return x;
}

/// Relative difference of the sorted extents of two boxes (max over the axes), in [0, 1].
double ShapeDifference(const ClusterShape& a, const ClusterShape& b) {
  Eigen::Vector3d ea = a.box.sizes(), eb = b.box.sizes();
  std::sort(ea.data(), ea.data() + 3);
  std::sort(eb.data(), eb.data() + 3);
  double worst = 0.0;
  for (int k = 0; k < 3; ++k) {
    const double m = std::max({ea[k], eb[k], 0.2});  // extents below 20 cm are alike
    worst = std::max(worst, std::abs(ea[k] - eb[k]) / m);
  }
  return worst;
}

}  // namespace

std::vector<int> ConnectedComponents(std::span<const Eigen::Vector3f> points, float link) {
  const int n = static_cast<int>(points.size());
  std::vector<int> parent(static_cast<size_t>(n));
  std::iota(parent.begin(), parent.end(), 0);
  const SpatialGrid grid(points, std::max(link, 1e-3f));
  const float l2 = link * link;
  const Eigen::Vector3f r = Eigen::Vector3f::Constant(link);
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector3f& p = points[static_cast<size_t>(i)];
    grid.ForEachInBox(p - r, p + r, [&](std::uint32_t j) {
      if (static_cast<int>(j) <= i || (points[j] - p).squaredNorm() > l2) return;
      const int a = Find(parent, i), b = Find(parent, static_cast<int>(j));
      if (a != b) parent[static_cast<size_t>(std::max(a, b))] = std::min(a, b);
    });
  }
  std::vector<int> label(static_cast<size_t>(n), -1), root_label(static_cast<size_t>(n), -1);
  int next = 0;
  for (int i = 0; i < n; ++i) {
    const int root = Find(parent, i);
    if (root_label[static_cast<size_t>(root)] < 0) root_label[static_cast<size_t>(root)] = next++;
    label[static_cast<size_t>(i)] = root_label[static_cast<size_t>(root)];
  }
  return label;
}

std::vector<std::pair<int, int>> PairMoved(std::span<const ClusterShape> losses, std::span<const ClusterShape> gains,
                                           double max_distance, double shape_tolerance) {
  std::vector<std::tuple<double, int, int>> candidates;
  for (size_t i = 0; i < losses.size(); ++i) {
    for (size_t j = 0; j < gains.size(); ++j) {
      const double d = (losses[i].center - gains[j].center).norm();
      if (d > max_distance) continue;
      const double shape = ShapeDifference(losses[i], gains[j]);
      const double lo = std::min(losses[i].area_m2, gains[j].area_m2), hi = std::max(losses[i].area_m2, gains[j].area_m2);
      if (shape > shape_tolerance || lo < (1.0 - shape_tolerance) * hi) continue;
      candidates.emplace_back(d / max_distance + shape, static_cast<int>(i), static_cast<int>(j));
    }
  }
  std::sort(candidates.begin(), candidates.end());
  std::vector<char> used_loss(losses.size(), 0), used_gain(gains.size(), 0);
  std::vector<std::pair<int, int>> out;
  for (const auto& [cost, i, j] : candidates) {
    if (used_loss[static_cast<size_t>(i)] || used_gain[static_cast<size_t>(j)]) continue;
    used_loss[static_cast<size_t>(i)] = used_gain[static_cast<size_t>(j)] = 1;
    out.emplace_back(i, j);
  }
  return out;
}

}  // namespace vlma::changes
