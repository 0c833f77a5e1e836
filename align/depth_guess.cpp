#include "align/depth_guess.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <unordered_map>

namespace vlma {
namespace {

/// Features bucketed by a grid of `cell`-sized squares in normalised coordinates.
class FeatureGrid {
 public:
  FeatureGrid(std::span<const Eigen::Vector2d> xy, double cell) : cell_(cell) {
    for (size_t k = 0; k < xy.size(); ++k) {
      if (!xy[k].allFinite()) continue;
      cells_[Key(Cell(xy[k].x()), Cell(xy[k].y()))].push_back(static_cast<std::uint32_t>(k));
    }
  }
  /// Calls f(k) for every feature in the 3x3 cells around (x, y).
  template <typename F>
  void ForNear(double x, double y, F&& f) const {
    const std::int64_t cx = Cell(x), cy = Cell(y);
    for (std::int64_t dx = -1; dx <= 1; ++dx) {
      for (std::int64_t dy = -1; dy <= 1; ++dy) {
        auto it = cells_.find(Key(cx + dx, cy + dy));
        if (it == cells_.end()) continue;
        for (std::uint32_t k : it->second) f(k);
      }
    }
  }
  bool empty() const { return cells_.empty(); }

 private:
  std::int64_t Cell(double v) const { return static_cast<std::int64_t>(std::floor(v / cell_)); }
  static std::int64_t Key(std::int64_t x, std::int64_t y) { return (x << 32) ^ (y & 0xffffffff); }
  double cell_;
  std::unordered_map<std::int64_t, std::vector<std::uint32_t>> cells_;
};

double Median(std::vector<double> v) {
  const size_t mid = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(mid), v.end());
  return v[mid];
}

}  // namespace

Status DepthGuessOptions::Validate() const {
  if (!(max_ray_distance_px > 0 && max_ray_distance_px <= 50)) {
    return InvalidArgument("DepthGuessOptions.max_ray_distance_px must be in (0, 50]");
  }
  if (!(min_depth > 0)) return InvalidArgument("DepthGuessOptions.min_depth must be > 0");
  if (!(max_depth > min_depth)) return InvalidArgument("DepthGuessOptions.max_depth must be > min_depth");
  if (!(vote_inlier_m > 0)) return InvalidArgument("DepthGuessOptions.vote_inlier_m must be > 0");
  if (min_votes < 1) return InvalidArgument("DepthGuessOptions.min_votes must be >= 1");
  if (!(min_agreement > 0 && min_agreement <= 1)) {
    return InvalidArgument("DepthGuessOptions.min_agreement must be in (0, 1]");
  }
  return Status::Ok();
}

std::vector<float> DepthAtFeatures(const PointCloud& cloud, const Pose& T_cloud_camera,
                                   std::span<const Eigen::Vector2d> normalized, double radius,
                                   double min_depth, double max_depth) {
  std::vector<float> depth(normalized.size(), std::numeric_limits<float>::quiet_NaN());
  std::vector<double> best(normalized.size(), std::numeric_limits<double>::infinity());  // squared ray distance
  const FeatureGrid grid(normalized, radius);
  if (grid.empty() || !(radius > 0)) return depth;
  const Eigen::Isometry3f T_camera_cloud = T_cloud_camera.inverse().cast<float>();
  const double r2 = radius * radius;
  for (const Eigen::Vector3f& p : cloud.points) {
    const Eigen::Vector3f c = T_camera_cloud * p;
    if (!(c.z() >= min_depth && c.z() <= max_depth)) continue;
    const double x = c.x() / c.z(), y = c.y() / c.z();
    grid.ForNear(x, y, [&](std::uint32_t k) {
      const double dx = normalized[k].x() - x, dy = normalized[k].y() - y;
      const double d2 = dx * dx + dy * dy;
      if (d2 > r2) return;
      // The ray's nearest point, unless a clearly nearer surface also crosses the ray's
      // neighbourhood (an occluder in front of a background seen through a gap).
      const bool nearer = c.z() < 0.8 * depth[k];
      const bool closer = d2 < best[k] && !(depth[k] < 0.8 * c.z());
      if (std::isnan(depth[k]) || nearer || closer) {
        depth[k] = c.z();
        best[k] = d2;
      }
    });
  }
  return depth;
}

Result<DepthGuess> GuessTranslationFromDepth(const Pose& R_A_B, const PointCloud& cloud_a, const Pose& T_A_camera_a,
                                             std::span<const Eigen::Vector2d> normalized_a,
                                             const PointCloud& cloud_b, const Pose& T_B_camera_b,
                                             std::span<const Eigen::Vector2d> normalized_b, double focal_px,
                                             const DepthGuessOptions& options) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  if (!(focal_px > 0) || !std::isfinite(focal_px)) return InvalidArgument("focal_px must be a positive number");
  if (normalized_a.size() != normalized_b.size()) {
    return InvalidArgument("feature lists differ in length: " + std::to_string(normalized_a.size()) + " vs " +
                           std::to_string(normalized_b.size()));
  }
  const double radius = options.max_ray_distance_px / focal_px;
  const auto da = DepthAtFeatures(cloud_a, T_A_camera_a, normalized_a, radius, options.min_depth, options.max_depth);
  const auto db = DepthAtFeatures(cloud_b, T_B_camera_b, normalized_b, radius, options.min_depth, options.max_depth);
  DepthGuess g;
  g.T_A_B.linear() = R_A_B.linear();
  g.T_A_B.translation().setZero();
  const Eigen::Matrix3d R = R_A_B.linear();
  std::vector<Eigen::Vector3d> votes;
  for (size_t k = 0; k < normalized_a.size(); ++k) {
    const bool ha = std::isfinite(da[k]), hb = std::isfinite(db[k]);
    g.depth_a += ha;
    g.depth_b += hb;
    if (!ha || !hb) continue;
    const Eigen::Vector3d p_A = T_A_camera_a * (Eigen::Vector3d(normalized_a[k].x(), normalized_a[k].y(), 1.0) * da[k]);
    const Eigen::Vector3d p_B = T_B_camera_b * (Eigen::Vector3d(normalized_b[k].x(), normalized_b[k].y(), 1.0) * db[k]);
    votes.push_back(p_A - R * p_B);
  }
  g.votes = votes.size();
  if (votes.size() < options.min_votes) return g;
  Eigen::Vector3d t;
  for (int axis = 0; axis < 3; ++axis) {
    std::vector<double> v(votes.size());
    std::transform(votes.begin(), votes.end(), v.begin(), [axis](const Eigen::Vector3d& x) { return x[axis]; });
    t[axis] = Median(std::move(v));
  }
  std::vector<double> dist(votes.size());
  std::transform(votes.begin(), votes.end(), dist.begin(), [&t](const Eigen::Vector3d& x) { return (x - t).norm(); });
  g.agreeing = static_cast<size_t>(
      std::count_if(dist.begin(), dist.end(), [&options](double d) { return d <= options.vote_inlier_m; }));
  g.spread_m = Median(dist);
  g.ok = g.agreeing >= options.min_votes &&
         static_cast<double>(g.agreeing) >= options.min_agreement * static_cast<double>(votes.size());
  if (!g.ok) return g;
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();  // the agreeing votes' mean refines the median
  for (size_t k = 0; k < votes.size(); ++k) {
    if (dist[k] <= options.vote_inlier_m) sum += votes[k];
  }
  g.T_A_B.translation() = sum / static_cast<double>(g.agreeing);
  return g;
}

}  // namespace vlma
