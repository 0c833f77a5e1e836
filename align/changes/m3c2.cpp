#include "align/changes/m3c2.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

namespace vlma::changes {
namespace {

/// Position and standard error of a layer from its points [a, b).
void Fit(const std::vector<AxisPoint>& pts, size_t a, size_t b, int min_plane_points, LayerStats* out) {
  const size_t n = b - a;
  out->n = static_cast<int>(n);
  double mean = 0.0;
  for (size_t k = a; k < b; ++k) mean += pts[k].h;
  mean /= static_cast<double>(n);
  double ss = 0.0;
  for (size_t k = a; k < b; ++k) ss += (pts[k].h - mean) * (pts[k].h - mean);
  out->plane = false;
  out->slope.setZero();
  out->position = mean;
  out->centroid.setZero();
  for (size_t k = a; k < b; ++k) out->centroid += Eigen::Vector2d(pts[k].u, pts[k].v);
  out->centroid /= static_cast<double>(n);
  out->sigma = n > 1 ? std::sqrt(ss / static_cast<double>(n - 1)) : 0.0;
  out->se = out->sigma / std::sqrt(static_cast<double>(n));
  if (static_cast<int>(n) < std::max(min_plane_points, 4)) return;
  Eigen::Matrix3d XtX = Eigen::Matrix3d::Zero();
  Eigen::Vector3d Xth = Eigen::Vector3d::Zero();
  for (size_t k = a; k < b; ++k) {
    const Eigen::Vector3d x(1.0, pts[k].u, pts[k].v);
    XtX += x * x.transpose();
    Xth += x * static_cast<double>(pts[k].h);
  }
  // The points must span the disc in both directions, else the slopes are not determined.
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> spread(XtX.bottomRightCorner<2, 2>() / static_cast<double>(n) -
                                                              (XtX.block<2, 1>(1, 0) / static_cast<double>(n)) *
                                                                  (XtX.block<1, 2>(0, 1) / static_cast<double>(n)));
  if (spread.eigenvalues()(0) < 1e-4) return;  // < 1 cm standard deviation across
  const Eigen::LDLT<Eigen::Matrix3d> ldlt(XtX);
  if (ldlt.info() != Eigen::Success) return;
  const Eigen::Vector3d beta = ldlt.solve(Xth);
  double rss = 0.0;
  for (size_t k = a; k < b; ++k) {
    const double r = pts[k].h - (beta(0) + beta(1) * pts[k].u + beta(2) * pts[k].v);
    rss += r * r;
  }
  const double s = std::sqrt(rss / static_cast<double>(n - 3));
  const Eigen::Matrix3d inv = ldlt.solve(Eigen::Matrix3d::Identity());
  if (!(inv(0, 0) > 0) || !std::isfinite(beta(0))) return;
  (void)s;
  out->plane = true;
  out->slope = beta.tail<2>();
}

}  // namespace

bool FitNormal(std::span<const Eigen::Vector3f> points, Eigen::Vector3f* normal, float min_spread, float max_thickness) {
  if (points.size() < 3) return false;
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& p : points) mean += p.cast<double>();
  mean /= static_cast<double>(points.size());
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (const auto& p : points) {
    const Eigen::Vector3d d = p.cast<double>() - mean;
    cov += d * d.transpose();
  }
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(cov);
  if (eig.info() != Eigen::Success) return false;
  const Eigen::Vector3d ev = eig.eigenvalues() / static_cast<double>(points.size());  // ascending variances
  if (!(ev(1) > 0.0) || ev(0) > 0.999 * ev(1)) return false;
  const double spread = std::sqrt(ev(1)), thickness = std::sqrt(std::max(0.0, ev(0)));
  if (spread < min_spread || thickness > max_thickness * spread) return false;
  *normal = eig.eigenvectors().col(0).cast<float>().normalized();
  return normal->allFinite();
}

bool FitSurfaceNormal(std::span<const Eigen::Vector3f> points, const Eigen::Vector3f& core, float radius, float band,
                      int min_points, float min_spread, float max_thickness, Eigen::Vector3f* normal) {
  std::vector<Eigen::Vector3f> subset;
  subset.reserve(points.size());
  const float seed2 = 0.25f * radius * radius;
  for (const auto& q : points) {
    if ((q - core).squaredNorm() <= seed2) subset.push_back(q);
  }
  Eigen::Vector3f n;
  if (!FitNormal(subset.size() >= 3 ? std::span<const Eigen::Vector3f>(subset) : points, &n)) return false;
  Eigen::Vector3f centre = Eigen::Vector3f::Zero();
  for (const auto& q : subset) centre += q;
  centre = subset.empty() ? core : Eigen::Vector3f(centre / static_cast<float>(subset.size()));
  constexpr int kRounds = 3;
  for (int round = 0; round < kRounds; ++round) {
    subset.clear();
    for (const auto& q : points) {
      if (std::abs((q - centre).dot(n)) <= band) subset.push_back(q);
    }
    if (static_cast<int>(subset.size()) < std::max(3, min_points)) return false;
    const bool last = round + 1 == kRounds;
    if (!FitNormal(subset, &n, last ? min_spread : 0.0f, last ? max_thickness : 1.0f)) return false;
    centre.setZero();
    for (const auto& q : subset) centre += q;
    centre /= static_cast<float>(subset.size());
  }
  if (std::abs((core - centre).dot(n)) > band) return false;
  *normal = n;
  return true;
}

void DiscBasis(const Eigen::Vector3f& n, Eigen::Vector3f* e1, Eigen::Vector3f* e2) {
  *e1 = (std::abs(n.x()) < 0.9f ? Eigen::Vector3f::UnitX() : Eigen::Vector3f::UnitY()).cross(n).normalized();
  *e2 = n.cross(*e1);
}

void ProjectOntoAxis(std::span<const Eigen::Vector3f> points, const Eigen::Vector3f& core, const Eigen::Vector3f& n,
                     float radius, float max_depth, std::vector<AxisPoint>* out) {
  Eigen::Vector3f e1, e2;
  DiscBasis(n, &e1, &e2);
  const float r2 = radius * radius;
  for (const auto& q : points) {
    const Eigen::Vector3f d = q - core;
    const float along = d.dot(n);
    if (std::abs(along) > max_depth) continue;
    const float u = d.dot(e1), v = d.dot(e2);
    if (u * u + v * v <= r2) out->push_back({along, u, v});
  }
}

bool SelectLayer(std::vector<AxisPoint>& pts, const M3c2Params& p, LayerChoice choice, LayerStats* out) {
  std::sort(pts.begin(), pts.end(), [](const AxisPoint& a, const AxisPoint& b) { return a.h < b.h; });
  bool found = false;
  double best_key = 0.0;
  size_t begin = 0;
  for (size_t i = 1; i <= pts.size(); ++i) {
    if (i < pts.size() && pts[i].h - pts[i - 1].h <= p.layer_gap) continue;
    const size_t n = i - begin;
    if (n > 0 && static_cast<int>(n) >= p.min_points) {
      const double lo = pts[begin].h, hi = pts[i - 1].h;
      const double key = choice == LayerChoice::kOutermost ? -hi : (lo <= 0.0 && hi >= 0.0 ? 0.0 : std::min(std::abs(lo), std::abs(hi)));
      if (!found || key < best_key) {
        const float median = pts[begin + n / 2].h;
        size_t a = begin, b = i;
        if (p.surface_band > 0) {
          while (a < b && pts[a].h < median - p.surface_band) ++a;
          while (b > a && pts[b - 1].h > median + p.surface_band) --b;
        }
        Fit(pts, a, b, p.min_plane_points, out);
        out->top = hi;
        out->compactness = static_cast<double>(b - a) / static_cast<double>(n);
        best_key = key;
        found = true;
      }
    }
    begin = i;
  }
  return found;
}

double LevelOfDetection95(const LayerStats& a, const LayerStats& b, double registration_sigma) {
  return 1.96 * (std::sqrt(a.se * a.se + b.se * b.se) + std::max(0.0, registration_sigma));
}

namespace {

/// Top of the outermost run of at least `evidence` points (sorted input), or -inf.
double OutermostEvidence(const std::vector<AxisPoint>& pts, float gap, int evidence, int* count) {
  size_t end = pts.size();
  for (size_t i = pts.size(); i-- > 0;) {
    if (i == 0 || pts[i].h - pts[i - 1].h > gap) {
      const int n = static_cast<int>(end - i);
      if (n >= evidence) {
        *count = n;
        return pts[end - 1].h;
      }
      end = i;
    }
  }
  *count = 0;
  return -std::numeric_limits<double>::infinity();
}

}  // namespace

M3c2Distance MeasureM3c2(const Eigen::Vector3f& core, const Eigen::Vector3f& normal,
                         std::span<const Eigen::Vector3f> reference, std::span<const Eigen::Vector3f> target,
                         const M3c2Params& params, double registration_sigma) {
  M3c2Distance out;
  std::vector<AxisPoint> pts;
  pts.reserve(reference.size());
  ProjectOntoAxis(reference, core, normal, params.cylinder_radius, params.max_depth, &pts);
  if (!SelectLayer(pts, params, LayerChoice::kNearestZero, &out.reference)) return out;
  // The reference saw something in front of the core along n (even a few returns): the core
  // is not what the sensors see first along its normal, so "outermost target layer" could
  // compare different surfaces.
  int count = 0;
  if (OutermostEvidence(pts, params.layer_gap, 2, &count) > out.reference.top) {
    out.outcome = M3c2Distance::Outcome::kObstructed;
    return out;
  }
  pts.clear();
  ProjectOntoAxis(target, core, normal, params.cylinder_radius, params.max_depth, &pts);
  if (!SelectLayer(pts, params, LayerChoice::kOutermost, &out.target)) {
    out.outcome = M3c2Distance::Outcome::kNoTarget;
    return out;
  }
  // The target's outermost evidence must be its layer: a few returns in front of it mean the
  // target saw a surface there too sparsely to measure.
  if (OutermostEvidence(pts, params.layer_gap, 2, &count) > out.target.top) {
    out.outcome = M3c2Distance::Outcome::kInconsistent;
    return out;
  }
  out.distance = out.target.position - out.reference.position;
  out.lod = LevelOfDetection95(out.reference, out.target, registration_sigma);
  out.outcome = M3c2Distance::Outcome::kMeasured;
  if (out.reference.compactness < params.min_compactness || out.target.compactness < params.min_compactness) {
    out.outcome = M3c2Distance::Outcome::kInconsistent;
  } else if (out.reference.plane && out.target.plane) {
    const Eigen::Vector3d na(-out.reference.slope.x(), -out.reference.slope.y(), 1.0);
    const Eigen::Vector3d nb(-out.target.slope.x(), -out.target.slope.y(), 1.0);
    const double cosang = na.normalized().dot(nb.normalized());
    if (cosang < std::cos(params.max_tilt_difference_deg * M_PI / 180.0)) out.outcome = M3c2Distance::Outcome::kInconsistent;
    else out.confident = true;
  }
  return out;
}

}  // namespace vlma::changes
