#include "align/scancontext.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <string>

namespace vlma {

namespace {

constexpr double kTwoPi = 2.0 * M_PI;

double WrapAngle(double a) {
  a = std::fmod(a, kTwoPi);
  if (a <= -M_PI) a += kTwoPi;
  if (a > M_PI) a -= kTwoPi;
  return a;
}

int Mod(int a, int n) {
  const int m = a % n;
  return m < 0 ? m + n : m;
}

// Column index of `point` in an `num_sectors`-column descriptor; azimuth in [0, 2 pi).
int SectorOf(double x, double y, int num_sectors) {
  double azimuth = std::atan2(y, x);
  if (azimuth < 0) azimuth += kTwoPi;
  const int s = static_cast<int>(azimuth / kTwoPi * num_sectors);
  return std::clamp(s, 0, num_sectors - 1);
}

// Lowest z among finite points inside the descriptor's radius (0 if there are none).
double LowestZ(std::span<const Eigen::Vector3f> points, double max_radius_sq) {
  double lowest = std::numeric_limits<double>::infinity();
  for (const Eigen::Vector3f& p : points) {
    if (!p.allFinite()) continue;
    const double r_sq = double(p.x()) * p.x() + double(p.y()) * p.y();
    if (r_sq >= max_radius_sq) continue;
    lowest = std::min(lowest, double(p.z()));
  }
  return std::isfinite(lowest) ? lowest : 0.0;
}

// Sum and count of column cosine distances (1 - cos) at one shift; skipped pairs don't count.
struct ColumnStats {
  double sum = 0.0;
  int count = 0;
};

ColumnStats ShiftedColumnDistance(const Eigen::MatrixXf& a, const Eigen::VectorXd& a_norms,
                                  const Eigen::MatrixXf& b, const Eigen::VectorXd& b_norms,
                                  int shift, bool penalize_one_sided_empty) {
  ColumnStats stats;
  const int n = static_cast<int>(b.cols());
  for (int j = 0; j < n; ++j) {
    const int ja = Mod(j + shift, n);
    const double na = a_norms[ja];
    const double nb = b_norms[j];
    const bool a_empty = na <= 0.0;
    const bool b_empty = nb <= 0.0;
    if (a_empty && b_empty) continue;
    if (a_empty || b_empty) {
      if (penalize_one_sided_empty) {
        stats.sum += 1.0;
        ++stats.count;
      }
      continue;
    }
    const double dot = a.col(ja).cast<double>().dot(b.col(j).cast<double>());
    stats.sum += std::max(0.0, 1.0 - dot / (na * nb));
    ++stats.count;
  }
  return stats;
}

double MeanOrOne(const ColumnStats& s) { return s.count > 0 ? s.sum / s.count : 1.0; }

// Shift that best aligns the sector keys (L2), i.e. a.sector_key[j + k] ~ b.sector_key[j].
int SectorKeyShift(const Eigen::VectorXf& a, const Eigen::VectorXf& b) {
  const int n = static_cast<int>(b.size());
  int best = 0;
  double best_cost = std::numeric_limits<double>::infinity();
  for (int k = 0; k < n; ++k) {
    double cost = 0.0;
    for (int j = 0; j < n; ++j) {
      const double d = double(a[Mod(j + k, n)]) - b[j];
      cost += d * d;
    }
    if (cost < best_cost) {
      best_cost = cost;
      best = k;
    }
  }
  return best;
}

// Sub-sector offset in [-0.5, 0.5] of the minimum of a parabola through three samples.
double ParabolaOffset(double left, double centre, double right) {
  const double denom = left - 2.0 * centre + right;
  if (!(denom > 1e-12)) return 0.0;
  return std::clamp(0.5 * (left - right) / denom, -0.5, 0.5);
}

Eigen::VectorXd ColumnNorms(const Eigen::MatrixXf& m) {
  Eigen::VectorXd norms(m.cols());
  for (int j = 0; j < m.cols(); ++j) norms[j] = m.col(j).cast<double>().norm();
  return norms;
}

}  // namespace

Status ScanContextOptions::Validate() const {
  if (num_rings < 1 || num_rings > 1000) {
    return InvalidArgument("ScanContextOptions.num_rings must be in [1, 1000], got " +
                           std::to_string(num_rings));
  }
  if (num_sectors < 3 || num_sectors > 3600) {
    return InvalidArgument("ScanContextOptions.num_sectors must be in [3, 3600], got " +
                           std::to_string(num_sectors));
  }
  if (!std::isfinite(max_radius_m) || max_radius_m <= 0.0) {
    return InvalidArgument("ScanContextOptions.max_radius_m must be finite and > 0, got " +
                           std::to_string(max_radius_m));
  }
  if (!std::isfinite(sensor_height_m)) {
    return InvalidArgument("ScanContextOptions.sensor_height_m must be finite");
  }
  return Status::Ok();
}

ScanContext ScanContextFromMatrix(Eigen::MatrixXf matrix, ScanContextRingKey ring_key) {
  ScanContext sc;
  sc.matrix = std::move(matrix);
  const Eigen::Index cols = sc.matrix.cols();
  sc.ring_key = Eigen::VectorXf::Zero(sc.matrix.rows());
  sc.sector_key = Eigen::VectorXf::Zero(cols);
  if (sc.matrix.size() == 0) return sc;
  for (Eigen::Index r = 0; r < sc.matrix.rows(); ++r) {
    if (ring_key == ScanContextRingKey::kMean) {
      sc.ring_key[r] = sc.matrix.row(r).mean();
    } else {
      sc.ring_key[r] = static_cast<float>((sc.matrix.row(r).array() > 0.0f).count()) /
                       static_cast<float>(cols);
    }
  }
  sc.sector_key = sc.matrix.colwise().mean().transpose();
  return sc;
}

Result<ScanContext> MakeScanContext(std::span<const Eigen::Vector3f> points,
                                    const ScanContextOptions& options) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  const double max_r_sq = options.max_radius_m * options.max_radius_m;
  const double z_offset =
      options.height_reference == ScanContextHeight::kLowestPoint
          ? options.sensor_height_m - LowestZ(points, max_r_sq)
          : options.sensor_height_m;
  const double ring_scale = options.num_rings / options.max_radius_m;

  Eigen::MatrixXf m = Eigen::MatrixXf::Zero(options.num_rings, options.num_sectors);
  for (const Eigen::Vector3f& p : points) {
    if (!p.allFinite()) continue;
    const double x = p.x(), y = p.y();
    const double r_sq = x * x + y * y;
    if (r_sq >= max_r_sq) continue;
    const int ring = std::min(static_cast<int>(std::sqrt(r_sq) * ring_scale), options.num_rings - 1);
    const int sector = SectorOf(x, y, options.num_sectors);
    const float h = static_cast<float>(std::max(0.0, double(p.z()) + z_offset));
    float& bin = m(ring, sector);
    bin = std::max(bin, h);
  }
  return ScanContextFromMatrix(std::move(m), options.ring_key);
}

Result<ScanContext> MakeScanContext(const PointCloud& cloud, const ScanContextOptions& options) {
  return MakeScanContext(std::span<const Eigen::Vector3f>(cloud.points), options);
}

Result<ScanContextDistance> Distance(const ScanContext& a, const ScanContext& b,
                                     const ScanContextDistanceOptions& options) {
  if (a.empty() || b.empty()) return InvalidArgument("ScanContext Distance: empty descriptor");
  if (a.matrix.rows() != b.matrix.rows() || a.matrix.cols() != b.matrix.cols()) {
    return InvalidArgument("ScanContext Distance: shapes differ (" +
                           std::to_string(a.matrix.rows()) + "x" + std::to_string(a.matrix.cols()) +
                           " vs " + std::to_string(b.matrix.rows()) + "x" +
                           std::to_string(b.matrix.cols()) + ")");
  }
  if (options.search_radius_sectors < 0) {
    return InvalidArgument("ScanContextDistanceOptions.search_radius_sectors must be >= 0");
  }
  const int n = b.num_sectors();
  const Eigen::VectorXd a_norms = ColumnNorms(a.matrix);
  const Eigen::VectorXd b_norms = ColumnNorms(b.matrix);

  // Shifts to try: all, or a window around the sector-key alignment.
  std::vector<int> shifts;
  if (options.search_radius_sectors == 0 || 2 * options.search_radius_sectors + 1 >= n) {
    shifts.resize(n);
    std::iota(shifts.begin(), shifts.end(), 0);
  } else {
    const int centre = SectorKeyShift(a.sector_key, b.sector_key);
    for (int k = -options.search_radius_sectors; k <= options.search_radius_sectors; ++k) {
      shifts.push_back(Mod(centre + k, n));
    }
  }

  auto eval = [&](int shift) {
    return ShiftedColumnDistance(a.matrix, a_norms, b.matrix, b_norms, shift,
                                 options.penalize_one_sided_empty);
  };

  ScanContextDistance out;
  ColumnStats best_stats;
  double best = std::numeric_limits<double>::infinity();
  for (int k : shifts) {
    const ColumnStats s = eval(k);
    const double d = MeanOrOne(s);
    if (d < best) {
      best = d;
      best_stats = s;
      out.best_shift = k;
    }
  }
  out.distance = best;
  out.compared_columns = best_stats.count;
  // Wrap the shift to (-n/2, n/2] so that it reads as a signed yaw.
  if (out.best_shift > n / 2) out.best_shift -= n;
  const double sector_rad = kTwoPi / n;
  double offset = 0.0;
  if (best_stats.count > 0) {
    offset = ParabolaOffset(MeanOrOne(eval(out.best_shift - 1)), best,
                            MeanOrOne(eval(out.best_shift + 1)));
  }
  out.yaw_rad = WrapAngle((out.best_shift + offset) * sector_rad);
  return out;
}

Status ScanContextIndex::Add(std::uint64_t id, ScanContext descriptor) {
  if (descriptor.empty()) return InvalidArgument("ScanContextIndex::Add: empty descriptor");
  if (!descriptors_.empty() &&
      (descriptor.matrix.rows() != descriptors_.front().matrix.rows() ||
       descriptor.matrix.cols() != descriptors_.front().matrix.cols())) {
    return InvalidArgument("ScanContextIndex::Add: descriptor shape differs from the index's");
  }
  if (descriptor.ring_key.size() != descriptor.matrix.rows()) {
    return InvalidArgument("ScanContextIndex::Add: ring key size does not match the matrix");
  }
  if (std::find(ids_.begin(), ids_.end(), id) != ids_.end()) {
    return AlreadyExists("ScanContextIndex::Add: id " + std::to_string(id) + " already present");
  }
  ids_.push_back(id);
  descriptors_.push_back(std::move(descriptor));
  return Status::Ok();
}

Result<std::vector<ScanContextIndex::Match>> ScanContextIndex::Query(
    const ScanContext& query, const QueryOptions& options) const {
  if (options.num_candidates < 1 || options.max_results < 1) {
    return InvalidArgument("ScanContextIndex::Query: num_candidates and max_results must be >= 1");
  }
  std::vector<Match> out;
  if (descriptors_.empty()) return out;
  if (query.empty() || query.matrix.rows() != descriptors_.front().matrix.rows() ||
      query.matrix.cols() != descriptors_.front().matrix.cols() ||
      query.ring_key.size() != query.matrix.rows()) {
    return InvalidArgument("ScanContextIndex::Query: descriptor shape differs from the index's");
  }

  // Ring-key pre-selection.
  std::vector<std::pair<double, size_t>> by_key(descriptors_.size());
  for (size_t i = 0; i < descriptors_.size(); ++i) {
    by_key[i] = {(descriptors_[i].ring_key - query.ring_key).cast<double>().norm(), i};
  }
  const size_t k = std::min(by_key.size(), static_cast<size_t>(options.num_candidates));
  std::partial_sort(by_key.begin(), by_key.begin() + static_cast<std::ptrdiff_t>(k), by_key.end());

  // Re-rank by full distance.
  for (size_t c = 0; c < k; ++c) {
    const size_t i = by_key[c].second;
    Result<ScanContextDistance> d = Distance(query, descriptors_[i], options.distance);
    if (!d.ok()) return d.status();
    if (d->distance > options.max_distance) continue;
    out.push_back(Match{ids_[i], by_key[c].first, *d});
  }
  std::sort(out.begin(), out.end(), [](const Match& x, const Match& y) {
    if (x.distance.distance != y.distance.distance) return x.distance.distance < y.distance.distance;
    return x.id < y.id;
  });
  if (out.size() > static_cast<size_t>(options.max_results)) out.resize(options.max_results);
  return out;
}

}  // namespace vlma
