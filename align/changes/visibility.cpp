#include "align/changes/visibility.h"

#include <algorithm>
#include <cmath>
#include <utility>

namespace vlma::changes {
namespace {

constexpr double kDeg = M_PI / 180.0;

double Elevation(const Eigen::Vector3f& p) {
  return std::atan2(static_cast<double>(p.z()), std::hypot(static_cast<double>(p.x()), static_cast<double>(p.y())));
}

}  // namespace

BeamTable BeamTable::FromScan(const PointCloud& scan, int max_beams) {
  std::vector<double> el;
  el.reserve(scan.size());
  for (const auto& p : scan.points) {
    if (p.allFinite() && p.squaredNorm() > 1e-6f) el.push_back(Elevation(p));
  }
  BeamTable t;
  if (el.empty()) {
    t.elevation_ = {0.0};
    return t;
  }
  std::sort(el.begin(), el.end());
  std::vector<double> centres;
  double sum = el.front();
  size_t count = 1;
  for (size_t i = 1; i < el.size(); ++i) {
    if (el[i] - el[i - 1] > 0.3 * kDeg) {
      centres.push_back(sum / static_cast<double>(count));
      sum = 0;
      count = 0;
    }
    sum += el[i];
    ++count;
  }
  centres.push_back(sum / static_cast<double>(count));
  if (static_cast<int>(centres.size()) > max_beams) return Uniform(el.front(), el.back(), 0.5 * kDeg);
  t.elevation_ = std::move(centres);
  return t;
}

BeamTable BeamTable::Uniform(double lo, double hi, double step) {
  BeamTable t;
  step = std::max(step, 1e-4);
  for (double e = lo; e <= hi + 0.5 * step; e += step) t.elevation_.push_back(e);
  if (t.elevation_.empty()) t.elevation_ = {lo};
  return t;
}

int BeamTable::RowOf(double elevation, double tolerance) const {
  const auto it = std::lower_bound(elevation_.begin(), elevation_.end(), elevation);
  int best = -1;
  double best_d = tolerance;
  for (auto c : {it, it == elevation_.begin() ? it : it - 1}) {
    if (c == elevation_.end()) continue;
    const double d = std::abs(*c - elevation);
    if (d <= best_d) {
      best_d = d;
      best = static_cast<int>(c - elevation_.begin());
    }
  }
  return best;
}

RangeImage::RangeImage(const PointCloud& scan, std::shared_ptr<const BeamTable> table, int columns)
    : beams_(std::move(table)), columns_(std::max(1, columns)) {
  if (!beams_) return;
  const BeamTable& beams = *beams_;
  range_cm_.assign(static_cast<size_t>(beams.rows()) * static_cast<size_t>(columns_), 0);
  for (const auto& p : scan.points) {
    if (!p.allFinite()) continue;
    const float r = p.norm();
    if (r < 0.01f) continue;
    const int row = beams.RowOf(Elevation(p), 0.5 * kDeg);
    if (row < 0) continue;
    double az = std::atan2(static_cast<double>(p.y()), static_cast<double>(p.x()));
    if (az < 0) az += 2 * M_PI;
    const int col = std::min(columns_ - 1, static_cast<int>(az / (2 * M_PI) * columns_));
    const auto cm = static_cast<std::uint16_t>(std::clamp(std::lround(r * 100.0f), 1l, 65535l));
    std::uint16_t& cell = range_cm_[static_cast<size_t>(row) * static_cast<size_t>(columns_) + static_cast<size_t>(col)];
    if (cell == 0 || cm < cell) cell = cm;
  }
}

Visibility Verdict(const RayVotes& v) {
  if (v.surface > 0) return Visibility::kSurface;
  if (v.free > 0) return Visibility::kFree;
  if (v.occluded > 0) return Visibility::kOccluded;
  return Visibility::kUnknown;
}

RayVotes RangeImage::QueryDisc(const Eigen::Vector3f& p, const Eigen::Vector3f& n, float radius, float margin) const {
  RayVotes votes;
  if (range_cm_.empty() || !p.allFinite() || !n.allFinite()) return votes;
  const double r = p.norm();
  if (r < 0.05 || radius <= 0) return votes;
  // Rays that can meet the disc lie within its angular radius of the direction to p.
  const double half_angle = std::asin(std::min(1.0, radius / r));
  const double el = Elevation(p);
  double az = std::atan2(static_cast<double>(p.y()), static_cast<double>(p.x()));
  if (az < 0) az += 2 * M_PI;
  const double col_width = 2 * M_PI / columns_;
  const double az_half = half_angle / std::max(0.05, std::cos(el));
  const int c0 = static_cast<int>(std::floor((az - az_half) / col_width)), c1 = static_cast<int>(std::floor((az + az_half) / col_width));
  const auto& rows = beams_->elevations();
  const auto first = std::lower_bound(rows.begin(), rows.end(), el - half_angle);
  const float r2 = radius * radius;
  for (auto it = first; it != rows.end() && *it <= el + half_angle; ++it) {
    const size_t row = static_cast<size_t>(it - rows.begin());
    const double ce = std::cos(*it), se = std::sin(*it);
    for (int c = c0; c <= c1; ++c) {
      const int col = ((c % columns_) + columns_) % columns_;
      const std::uint16_t cm = range_cm_[row * static_cast<size_t>(columns_) + static_cast<size_t>(col)];
      if (cm == 0) continue;
      const double a = (col + 0.5) * col_width;
      const Eigen::Vector3f d(static_cast<float>(ce * std::cos(a)), static_cast<float>(ce * std::sin(a)), static_cast<float>(se));
      const float dn = d.dot(n);
      if (std::abs(dn) < 1e-3f) continue;  // parallel to the disc
      const float t = p.dot(n) / dn;
      if (t <= 0 || (t * d - p).squaredNorm() > r2) continue;
      const float range = static_cast<float>(cm) * 0.01f;
      if (range > t + margin) ++votes.free;
      else if (range < t - margin) ++votes.occluded;
      else ++votes.surface;
    }
  }
  return votes;
}

}  // namespace vlma::changes
