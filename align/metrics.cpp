#include "align/metrics.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numbers>
#include <utility>
#include <vector>

#include <Eigen/Geometry>
#include <Eigen/SVD>

#include "align/kdtree.h"
#include "core/se3.h"

namespace vlma {
namespace {

// ------------------------------------------------------------------------------ helpers

bool IsFinite(const Eigen::Vector3f& p) { return p.allFinite(); }

/// Finite points of `cloud` (input order) and how many were dropped.
std::vector<Eigen::Vector3f> FinitePoints(const PointCloud& cloud, size_t* dropped) {
  std::vector<Eigen::Vector3f> out;
  out.reserve(cloud.points.size());
  for (const Eigen::Vector3f& p : cloud.points) {
    if (IsFinite(p)) out.push_back(p);
  }
  *dropped = cloud.points.size() - out.size();
  return out;
}

Eigen::Vector3d Centroid(const std::vector<Eigen::Vector3f>& points) {
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  for (const Eigen::Vector3f& p : points) sum += p.cast<double>();
  return points.empty() ? sum : Eigen::Vector3d(sum / static_cast<double>(points.size()));
}

/// Points shifted by -origin, in float: keeps KD-tree distances precise for clouds far from
/// the origin (e.g. UTM coordinates).
std::vector<Eigen::Vector3f> Centered(const std::vector<Eigen::Vector3f>& points,
                                      const Eigen::Vector3d& origin) {
  std::vector<Eigen::Vector3f> out;
  out.reserve(points.size());
  for (const Eigen::Vector3f& p : points) out.push_back((p.cast<double>() - origin).cast<float>());
  return out;
}

Status CheckTreeSize(size_t n, const char* what) {
  if (n > KdTree::kMaxPoints) {
    return InvalidArgument(std::string(what) + " has " + std::to_string(n) +
                           " points, more than the KD-tree maximum " +
                           std::to_string(KdTree::kMaxPoints));
  }
  return Status::Ok();
}

/// Median of values (copied: nth_element reorders). Mean of the two middle values for an
/// even count, as numpy does. `values` must be non-empty.
double Median(std::vector<double> values) {
  const size_t n = values.size();
  const size_t mid = n / 2;
  std::nth_element(values.begin(), values.begin() + static_cast<std::ptrdiff_t>(mid), values.end());
  const double upper = values[mid];
  if (n % 2 == 1) return upper;
  const double lower = *std::max_element(values.begin(), values.begin() + static_cast<std::ptrdiff_t>(mid));
  return 0.5 * (lower + upper);
}

/// evo's statistics of a non-empty error vector (population std).
ApeStats ErrorStats(const std::vector<double>& errors, std::string alignment) {
  ApeStats s;
  const double n = static_cast<double>(errors.size());
  double sum = 0.0;
  double sum_sq = 0.0;
  for (double e : errors) {
    sum += e;
    sum_sq += e * e;
  }
  s.mean = sum / n;
  s.rmse = std::sqrt(sum_sq / n);
  double var = 0.0;
  for (double e : errors) var += (e - s.mean) * (e - s.mean);
  s.std = std::sqrt(var / n);
  const auto [lo, hi] = std::minmax_element(errors.begin(), errors.end());
  s.min = *lo;
  s.max = *hi;
  s.median = Median(errors);
  s.pairs = errors.size();
  s.alignment = std::move(alignment);
  return s;
}

// ------------------------------------------------------------------- time pairing

/// |a - b| without signed overflow.
std::uint64_t AbsDiff(TimeNs a, TimeNs b) {
  return a >= b ? static_cast<std::uint64_t>(a) - static_cast<std::uint64_t>(b)
                : static_cast<std::uint64_t>(b) - static_cast<std::uint64_t>(a);
}

/// Tolerance in ns (saturating); the caller has checked it is finite and >= 0.
std::uint64_t ToleranceNs(double seconds) {
  const double ns = std::round(seconds * 1e9);
  if (ns >= 1.8e19) return std::numeric_limits<std::uint64_t>::max();
  return static_cast<std::uint64_t>(ns);
}

Status CheckTolerance(double seconds) {
  if (!std::isfinite(seconds) || seconds < 0.0) {
    return InvalidArgument("max_time_difference_s must be finite and >= 0, got " +
                           std::to_string(seconds));
  }
  return Status::Ok();
}

/// Index of the sample of `traj` nearest to t if within tolerance, else false.
bool NearestWithin(const Trajectory& traj, TimeNs t, std::uint64_t tol_ns, size_t* index) {
  const size_t j = traj.NearestIndex(t);
  if (AbsDiff(traj.stamps[j], t) > tol_ns) return false;
  *index = j;
  return true;
}

Status CheckTrajectory(const Trajectory& traj, const char* name) {
  if (traj.empty()) return InvalidArgument(std::string(name) + " trajectory is empty");
  return traj.Validate().WithContext(name);
}

// ------------------------------------------------------------------------ Umeyama

/// Rigid (no scale) Umeyama transform T with dst ~= T * src. INVALID_ARGUMENT on fewer than
/// 3 pairs or a degenerate cross-covariance (rank < 2, e.g. all points collinear), the
/// condition under which evo also refuses.
Result<Pose> RigidUmeyama(const Eigen::Matrix3Xd& src, const Eigen::Matrix3Xd& dst) {
  const Eigen::Index n = src.cols();
  if (n < 3) {
    return InvalidArgument("SE(3) alignment needs at least 3 pose pairs, got " + std::to_string(n));
  }
  const Eigen::Vector3d mu_src = src.rowwise().mean();
  const Eigen::Vector3d mu_dst = dst.rowwise().mean();
  const Eigen::Matrix3d cov = (dst.colwise() - mu_dst) * (src.colwise() - mu_src).transpose() /
                              static_cast<double>(n);
  const Eigen::Vector3d sv = Eigen::JacobiSVD<Eigen::Matrix3d>(cov).singularValues();
  const double threshold = std::max(sv(0), 1.0) * 1e-12;
  if ((sv.array() > threshold).count() < 2) {
    return InvalidArgument("SE(3) alignment is degenerate: the paired positions are (nearly) "
                           "collinear or coincident");
  }
  Pose T = Pose::Identity();
  T.matrix() = Eigen::umeyama(src, dst, /*with_scaling=*/false);
  return T;
}

}  // namespace

// ------------------------------------------------------------------------------- density

Result<DensityStats> ComputeDensity(const PointCloud& merged, double radius) {
  if (!std::isfinite(radius) || radius <= 0.0) {
    return InvalidArgument("density radius must be finite and > 0, got " + std::to_string(radius));
  }
  size_t dropped = 0;
  std::vector<Eigen::Vector3f> finite = FinitePoints(merged, &dropped);
  if (finite.empty()) return InvalidArgument("density: the cloud has no finite point");
  VLMA_RETURN_IF_ERROR(CheckTreeSize(finite.size(), "density cloud"));

  const KdTree tree(Centered(finite, Centroid(finite)));
  const std::vector<std::uint32_t>& order = tree.leaf_order();  // spatially coherent queries
  const auto n = static_cast<std::ptrdiff_t>(order.size());
  const auto r = static_cast<float>(radius);
  std::uint64_t total = 0;  // integer sum: exact and independent of the thread count
#pragma omp parallel reduction(+ : total)
  {
    std::vector<Neighbor> hits;
#pragma omp for schedule(dynamic, 256)
    for (std::ptrdiff_t i = 0; i < n; ++i) {
      tree.RadiusSearch(tree.point(order[static_cast<size_t>(i)]), r, &hits);
      total += hits.size();  // includes the point itself (distance 0)
    }
  }

  DensityStats s;
  s.radius = radius;
  s.points = finite.size();
  s.skipped_non_finite = dropped;
  s.mean_neighbors = static_cast<double>(total) / static_cast<double>(s.points);
  s.asd = s.mean_neighbors / (std::numbers::pi * radius * radius);
  s.avd = s.mean_neighbors / (4.0 / 3.0 * std::numbers::pi * radius * radius * radius);
  return s;
}

// ------------------------------------------------------------------- point-to-point error

Result<double> PointToPointError(const PointCloud& aligned_target, const PointCloud& reference,
                                 double max_distance, PointToPointInfo* info) {
  if (std::isnan(max_distance) || max_distance <= 0.0) {
    return InvalidArgument("point-to-point max_distance must be > 0, got " +
                           std::to_string(max_distance));
  }
  size_t dropped_target = 0;
  size_t dropped_reference = 0;
  const std::vector<Eigen::Vector3f> target = FinitePoints(aligned_target, &dropped_target);
  const std::vector<Eigen::Vector3f> ref = FinitePoints(reference, &dropped_reference);
  if (target.empty()) return InvalidArgument("point-to-point: the aligned target has no finite point");
  if (ref.empty()) return InvalidArgument("point-to-point: the reference has no finite point");
  VLMA_RETURN_IF_ERROR(CheckTreeSize(ref.size(), "point-to-point reference cloud"));

  const Eigen::Vector3d origin = Centroid(ref);
  const KdTree tree(Centered(ref, origin));
  // Float search bound slightly inflated; the exact decision is made in double below.
  const float bound = std::isinf(max_distance)
                          ? std::numeric_limits<float>::infinity()
                          : static_cast<float>(max_distance * max_distance * (1.0 + 1e-4) + 1e-9);
  std::vector<double> dist(target.size(), -1.0);  // -1: nothing within max_distance
  const auto n = static_cast<std::ptrdiff_t>(target.size());
#pragma omp parallel for schedule(dynamic, 256)
  for (std::ptrdiff_t i = 0; i < n; ++i) {
    const Eigen::Vector3d p = target[static_cast<size_t>(i)].cast<double>();
    std::uint32_t j = 0;
    float sq = 0.0f;
    if (!tree.NearestSearch((p - origin).cast<float>(), &j, &sq, bound)) continue;
    const double d = (p - ref[j].cast<double>()).norm();
    if (d <= max_distance) dist[static_cast<size_t>(i)] = d;
  }

  std::vector<double> used;
  used.reserve(dist.size());
  for (double d : dist) {
    if (d >= 0.0) used.push_back(d);
  }
  if (used.empty()) {
    return InvalidArgument("point-to-point: no aligned target point has a reference point within " +
                           std::to_string(max_distance) + " m");
  }
  const ApeStats s = ErrorStats(used, "");
  if (info != nullptr) {
    info->used = used.size();
    info->skipped_far = target.size() - used.size();
    info->skipped_non_finite = dropped_target + dropped_reference;
    info->mean = s.mean;
    info->rmse = s.rmse;
    info->median = s.median;
    info->max = s.max;
  }
  return s.mean;
}

// --------------------------------------------------------------------------------- APE

const char* AlignmentName(ApeOptions::Alignment alignment) {
  switch (alignment) {
    case ApeOptions::Alignment::kNone:
      return "none";
    case ApeOptions::Alignment::kSE3:
      return "se3_umeyama";
  }
  return "unknown";
}

Result<ApeStats> ComputeApe(const Trajectory& estimate, const Trajectory& reference,
                            const ApeOptions& options) {
  VLMA_RETURN_IF_ERROR(CheckTolerance(options.max_time_difference_s).WithContext("APE options"));
  if (options.alignment != ApeOptions::Alignment::kNone &&
      options.alignment != ApeOptions::Alignment::kSE3) {
    return InvalidArgument("APE options: unknown alignment mode");
  }
  VLMA_RETURN_IF_ERROR(CheckTrajectory(estimate, "APE estimate"));
  VLMA_RETURN_IF_ERROR(CheckTrajectory(reference, "APE reference"));

  const std::uint64_t tol = ToleranceNs(options.max_time_difference_s);
  std::vector<Eigen::Vector3d> est_pos;
  std::vector<Eigen::Vector3d> ref_pos;
  for (size_t i = 0; i < estimate.size(); ++i) {
    size_t j = 0;
    if (!NearestWithin(reference, estimate.stamps[i], tol, &j)) continue;
    est_pos.push_back(estimate.poses[i].translation());
    ref_pos.push_back(reference.poses[j].translation());
  }
  if (est_pos.empty()) {
    return InvalidArgument("APE: no estimate pose has a reference pose within " +
                           std::to_string(options.max_time_difference_s) + " s (estimate has " +
                           std::to_string(estimate.size()) + " poses, reference " +
                           std::to_string(reference.size()) + ")");
  }

  Pose T_ref_est = Pose::Identity();
  if (options.alignment == ApeOptions::Alignment::kSE3) {
    const auto cols = static_cast<Eigen::Index>(est_pos.size());
    Eigen::Matrix3Xd src(3, cols);
    Eigen::Matrix3Xd dst(3, cols);
    for (Eigen::Index k = 0; k < cols; ++k) {
      src.col(k) = est_pos[static_cast<size_t>(k)];
      dst.col(k) = ref_pos[static_cast<size_t>(k)];
    }
    Result<Pose> T = RigidUmeyama(src, dst);
    if (!T.ok()) return T.status().WithContext("APE");
    T_ref_est = *T;
  }

  std::vector<double> errors(est_pos.size());
  for (size_t k = 0; k < est_pos.size(); ++k) {
    errors[k] = (T_ref_est * est_pos[k] - ref_pos[k]).norm();
  }
  ApeStats s = ErrorStats(errors, AlignmentName(options.alignment));
  s.alignment_transform = T_ref_est;
  return s;
}

// ------------------------------------------------------------------- aligned-target ATE

namespace {

/// Reference samples with both an estimate and a truth pose: true positions (for the
/// KD-tree), their stamps (in time order) and the local correction
/// C = T_refworld_ref_est * inv(T_asset_ref_true).
struct ReferenceCorrections {
  std::vector<Eigen::Vector3d> true_positions;
  std::vector<TimeNs> stamps;
  std::vector<Pose> corrections;
};

ReferenceCorrections PairReference(const Trajectory& estimate, const Trajectory& truth,
                                   std::uint64_t tol) {
  ReferenceCorrections out;
  for (size_t k = 0; k < estimate.size(); ++k) {
    size_t j = 0;
    if (!NearestWithin(truth, estimate.stamps[k], tol, &j)) continue;
    out.true_positions.push_back(truth.poses[j].translation());
    out.stamps.push_back(estimate.stamps[k]);
    out.corrections.push_back(estimate.poses[k] * truth.poses[j].inverse());
  }
  return out;
}

Status CheckAlignedAteOptions(const AlignedAteOptions& o) {
  VLMA_RETURN_IF_ERROR(CheckTolerance(o.max_time_difference_s));
  if (std::isnan(o.max_distance) || o.max_distance <= 0.0) {
    return InvalidArgument("max_distance must be > 0, got " + std::to_string(o.max_distance));
  }
  if (!std::isfinite(o.pass_margin_m) || o.pass_margin_m < 0.0) {
    return InvalidArgument("pass_margin_m must be finite and >= 0, got " + std::to_string(o.pass_margin_m));
  }
  if (!std::isfinite(o.pass_min_gap_s) || o.pass_min_gap_s <= 0.0) {
    return InvalidArgument("pass_min_gap_s must be finite and > 0, got " + std::to_string(o.pass_min_gap_s));
  }
  if (!std::isfinite(o.ambiguity_tolerance_m) || o.ambiguity_tolerance_m <= 0.0) {
    return InvalidArgument("ambiguity_tolerance_m must be finite and > 0, got " +
                           std::to_string(o.ambiguity_tolerance_m));
  }
  return Status::Ok();
}

double RotationErrorDeg(const Pose& a, const Pose& b) {
  const Eigen::AngleAxisd d(Eigen::Matrix3d(a.linear().transpose() * b.linear()));
  return std::abs(d.angle()) * 180.0 / std::numbers::pi;
}

/// For each pass of the reference near p (samples within `radius`, split at time gaps), the
/// index of its sample nearest p; `hits` is scratch.
std::vector<size_t> PassSamples(const KdTree& tree, const ReferenceCorrections& ref, const Eigen::Vector3d& origin,
                                const Eigen::Vector3d& p, double radius, TimeNs min_gap,
                                std::vector<Neighbor>* hits) {
  tree.RadiusSearch((p - origin).cast<float>(), static_cast<float>(radius * (1.0 + 1e-6) + 1e-6), hits);
  std::vector<std::uint32_t> idx;
  idx.reserve(hits->size());
  for (const Neighbor& n : *hits) idx.push_back(n.index);
  std::sort(idx.begin(), idx.end());  // reference samples are in time order
  std::vector<size_t> best;
  double best_d = 0.0;
  for (size_t k = 0; k < idx.size(); ++k) {
    const double d = (ref.true_positions[idx[k]] - p).norm();
    const bool new_pass = k == 0 || ref.stamps[idx[k]] - ref.stamps[idx[k - 1]] > min_gap;
    if (new_pass) {
      best.push_back(idx[k]);
      best_d = d;
    } else if (d < best_d) {
      best.back() = idx[k];
      best_d = d;
    }
  }
  return best;
}

ApeStats StatsOrEmpty(const std::vector<double>& errors) {
  return errors.empty() ? ApeStats{} : ErrorStats(errors, "reference_local");
}

}  // namespace

Result<AlignedAteStats> ComputeAlignedAte(const Trajectory& aligned_target,
                                          const Trajectory& target_truth,
                                          const Trajectory& reference_estimate,
                                          const Trajectory& reference_truth,
                                          const AlignedAteOptions& options) {
  VLMA_RETURN_IF_ERROR(CheckAlignedAteOptions(options).WithContext("aligned ATE options"));
  VLMA_RETURN_IF_ERROR(CheckTrajectory(aligned_target, "aligned ATE aligned target"));
  VLMA_RETURN_IF_ERROR(CheckTrajectory(target_truth, "aligned ATE target truth"));
  VLMA_RETURN_IF_ERROR(CheckTrajectory(reference_estimate, "aligned ATE reference estimate"));
  VLMA_RETURN_IF_ERROR(CheckTrajectory(reference_truth, "aligned ATE reference truth"));

  const std::uint64_t tol = ToleranceNs(options.max_time_difference_s);
  const ReferenceCorrections ref = PairReference(reference_estimate, reference_truth, tol);
  if (ref.corrections.empty()) {
    return InvalidArgument("aligned ATE: no reference estimate pose has a reference truth pose "
                           "within " + std::to_string(options.max_time_difference_s) + " s");
  }
  VLMA_RETURN_IF_ERROR(CheckTreeSize(ref.true_positions.size(), "aligned ATE reference path"));

  // KD-tree over the reference true positions, centred at the first one for float precision.
  const Eigen::Vector3d origin = ref.true_positions.front();
  std::vector<Eigen::Vector3f> centred;
  centred.reserve(ref.true_positions.size());
  for (const Eigen::Vector3d& p : ref.true_positions) centred.push_back((p - origin).cast<float>());
  const KdTree tree(std::move(centred));
  const auto min_gap = static_cast<TimeNs>(std::llround(options.pass_min_gap_s * 1e9));

  AlignedAteStats out;
  std::vector<double> errors, unambiguous, ambiguous, nearest, rotations;
  std::vector<Neighbor> hits;
  for (size_t i = 0; i < aligned_target.size(); ++i) {
    size_t truth_index = 0;
    if (!NearestWithin(target_truth, aligned_target.stamps[i], tol, &truth_index)) {
      ++out.skipped_unpaired;
      continue;
    }
    const Pose& T_asset_target = target_truth.poses[truth_index];
    const Eigen::Vector3d p = T_asset_target.translation();
    std::uint32_t j = 0;
    float sq = 0.0f;
    tree.NearestSearch((p - origin).cast<float>(), &j, &sq);
    const double d0 = (p - ref.true_positions[j]).norm();
    if (d0 > options.max_distance) {
      ++out.skipped_far;
      continue;
    }
    std::vector<size_t> passes = PassSamples(tree, ref, origin, p, d0 + options.pass_margin_m, min_gap, &hits);
    if (std::find(passes.begin(), passes.end(), j) == passes.end()) passes.push_back(j);  // float rounding
    const Pose& aligned = aligned_target.poses[i];
    AtePose e;
    e.stamp = aligned_target.stamps[i];
    e.reference_distance_m = d0;
    e.passes = static_cast<int>(passes.size());
    e.error_m = std::numeric_limits<double>::infinity();
    std::vector<Eigen::Vector3d> truths;
    for (size_t k : passes) {
      const Pose truth = ref.corrections[k] * T_asset_target;
      const double err = (aligned.translation() - truth.translation()).norm();
      truths.push_back(truth.translation());
      if (k == j) e.nearest_pass_error_m = err;
      if (err < e.error_m) {
        e.error_m = err;
        e.rotation_error_deg = RotationErrorDeg(aligned, truth);
        e.position_error = aligned.translation() - truth.translation();
        e.rotation_error = LogSO3(aligned.linear() * truth.linear().transpose());
      }
    }
    for (size_t a = 0; a < truths.size(); ++a) {
      for (size_t b = a + 1; b < truths.size(); ++b) e.pass_spread_m = std::max(e.pass_spread_m, (truths[a] - truths[b]).norm());
    }
    e.ambiguous = e.pass_spread_m > options.ambiguity_tolerance_m;
    errors.push_back(e.error_m);
    nearest.push_back(e.nearest_pass_error_m);
    rotations.push_back(e.rotation_error_deg);
    (e.ambiguous ? ambiguous : unambiguous).push_back(e.error_m);
    out.poses.push_back(e);
  }
  if (errors.empty()) {
    return InvalidArgument("aligned ATE: no aligned target pose evaluated (" +
                           std::to_string(out.skipped_far) + " farther than " +
                           std::to_string(options.max_distance) + " m from the reference path, " +
                           std::to_string(out.skipped_unpaired) +
                           " without target truth within tolerance)");
  }
  static_cast<ApeStats&>(out) = ErrorStats(errors, "reference_local");
  out.unambiguous = StatsOrEmpty(unambiguous);
  out.ambiguous = StatsOrEmpty(ambiguous);
  out.nearest_pass = StatsOrEmpty(nearest);
  out.ambiguous_poses = ambiguous.size();
  const ApeStats rot = ErrorStats(rotations, "");
  out.rotation_rmse_deg = rot.rmse;
  out.rotation_max_deg = rot.max;
  out.reference_pairs = ref.corrections.size();
  return out;
}

// ------------------------------------------------------------------ covariance coverage

namespace {

/// e^T P^-1 e, or infinity when P is not positive definite.
double Mahalanobis2(const Eigen::Vector3d& e, const Eigen::Matrix3d& P) {
  const Eigen::LLT<Eigen::Matrix3d> llt(0.5 * (P + P.transpose()));
  if (llt.info() != Eigen::Success) return std::numeric_limits<double>::infinity();
  return e.dot(llt.solve(e));
}

}  // namespace

Result<CovarianceCoverage> ComputeCovarianceCoverage(const AlignedAteStats& ate, const PoseCovariances& covariances,
                                                     double max_time_difference_s) {
  if (!(std::isfinite(max_time_difference_s) && max_time_difference_s >= 0.0)) {
    return InvalidArgument("covariance coverage: max_time_difference_s must be finite and >= 0");
  }
  if (covariances.stamps.size() != covariances.covariance.size()) {
    return InvalidArgument("covariance coverage: " + std::to_string(covariances.covariance.size()) +
                           " covariances for " + std::to_string(covariances.stamps.size()) + " stamps");
  }
  constexpr double kChi2_3_95 = 7.814727903251178;  // chi2 quantile, 3 degrees of freedom, 0.95
  constexpr double kZ95 = 1.959963984540054;        // two-sided normal quantile, 0.95
  const TimeNs tol = FromSeconds(max_time_difference_s);
  CovarianceCoverage out;
  double nees_p = 0, nees_r = 0;
  std::array<size_t, 3> in_axis{}, in_rot_axis{};
  size_t in_p = 0, in_r = 0;
  for (const AtePose& e : ate.poses) {
    double d2p = std::numeric_limits<double>::quiet_NaN(), d2r = d2p;
    const auto it = std::lower_bound(covariances.stamps.begin(), covariances.stamps.end(), e.stamp);
    size_t j = covariances.stamps.size();
    TimeNs best = tol + 1;
    for (auto c : {it, it == covariances.stamps.begin() ? it : std::prev(it)}) {
      if (c == covariances.stamps.end()) continue;
      const TimeNs d = *c > e.stamp ? *c - e.stamp : e.stamp - *c;
      if (d < best) {
        best = d;
        j = static_cast<size_t>(c - covariances.stamps.begin());
      }
    }
    if (j < covariances.stamps.size()) {
      const Eigen::Matrix<double, 6, 6>& C = covariances.covariance[j];
      d2p = Mahalanobis2(e.position_error, C.topLeftCorner<3, 3>());
      d2r = Mahalanobis2(e.rotation_error, C.bottomRightCorner<3, 3>());
      ++out.poses;
      in_p += d2p <= kChi2_3_95;
      in_r += d2r <= kChi2_3_95;
      nees_p += std::min(d2p, 1e6);
      nees_r += std::min(d2r, 1e6);
      for (int a = 0; a < 3; ++a) {
        in_axis[static_cast<size_t>(a)] += std::abs(e.position_error(a)) <= kZ95 * std::sqrt(std::max(0.0, C(a, a)));
        in_rot_axis[static_cast<size_t>(a)] +=
            std::abs(e.rotation_error(a)) <= kZ95 * std::sqrt(std::max(0.0, C(a + 3, a + 3)));
      }
      out.sigma_m.push_back(std::sqrt(std::max(0.0, C.topLeftCorner<3, 3>().trace() / 3.0)));
    }
    out.position_d2.push_back(d2p);
    out.rotation_d2.push_back(d2r);
  }
  if (out.poses == 0) {
    return InvalidArgument("covariance coverage: none of the " + std::to_string(ate.poses.size()) +
                           " evaluated poses has a covariance within " + std::to_string(max_time_difference_s) + " s");
  }
  const double n = static_cast<double>(out.poses);
  out.position = static_cast<double>(in_p) / n;
  out.rotation = static_cast<double>(in_r) / n;
  for (size_t a = 0; a < 3; ++a) {
    out.position_axis[a] = static_cast<double>(in_axis[a]) / n;
    out.rotation_axis[a] = static_cast<double>(in_rot_axis[a]) / n;
  }
  out.position_nees = nees_p / (3.0 * n);
  out.rotation_nees = nees_r / (3.0 * n);
  return out;
}

}  // namespace vlma
