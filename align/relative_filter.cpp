#include "align/relative_filter.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <string>

#include <Eigen/SVD>

#include "core/se3.h"

namespace vlma {

namespace {

constexpr double kRadToDeg = 180.0 / M_PI;

double RotationDeviationDeg(const Eigen::Matrix3d& a, const Eigen::Matrix3d& b) {
  return LogSO3(a.transpose() * b).norm() * kRadToDeg;
}

double AbsSeconds(TimeNs a, TimeNs b) { return std::abs(ToSeconds(a - b)); }

struct Tolerance {
  double rot_deg;
  double trans_m;
};

Tolerance GrownTolerance(const RelativeFilterOptions& o, double dt_s) {
  return {std::min(o.rotation_tolerance_deg + o.rotation_drift_deg_per_s * dt_s,
                   std::max(o.rotation_tolerance_deg, o.max_rotation_tolerance_deg)),
          std::min(o.translation_tolerance_m + o.translation_drift_m_per_s * dt_s,
                   std::max(o.translation_tolerance_m, o.max_translation_tolerance_m))};
}

Status ValidateInput(std::span<const RelativePoseMeasurement> input) {
  for (size_t i = 0; i < input.size(); ++i) {
    const RelativePoseMeasurement& m = input[i];
    if (!IsValidPose(m.T_ref_target, 1e-4)) {
      return InvalidArgument("relative pose " + std::to_string(i) +
                             ": T_ref_target is not a valid rigid transform");
    }
    if (!m.anchor_target.allFinite()) {
      return InvalidArgument("relative pose " + std::to_string(i) + ": anchor_target not finite");
    }
    if (!std::isfinite(m.weight) || m.weight <= 0.0) {
      return InvalidArgument("relative pose " + std::to_string(i) + ": weight must be finite and > 0");
    }
  }
  return Status::Ok();
}

// Per-measurement quantities used by both steps.
struct Prepared {
  std::vector<Eigen::Quaterniond> q;      // rotation of T_j
  std::vector<Eigen::Vector3d> mapped;    // T_j * p_j (anchor in the reference world)
  std::vector<size_t> order;              // indices sorted by target time
  std::vector<size_t> rank;               // position of each index in `order`
};

Prepared Prepare(std::span<const RelativePoseMeasurement> in) {
  const size_t n = in.size();
  Prepared p;
  p.q.resize(n);
  p.mapped.resize(n);
  for (size_t j = 0; j < n; ++j) {
    p.q[j] = Eigen::Quaterniond(in[j].T_ref_target.linear()).normalized();
    p.mapped[j] = in[j].T_ref_target * in[j].anchor_target;
  }
  p.order.resize(n);
  std::iota(p.order.begin(), p.order.end(), size_t{0});
  std::stable_sort(p.order.begin(), p.order.end(), [&](size_t a, size_t b) {
    return in[a].target_time < in[b].target_time;
  });
  p.rank.resize(n);
  for (size_t r = 0; r < n; ++r) p.rank[p.order[r]] = r;
  return p;
}

double AngleDeg(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b) {
  return 2.0 * std::acos(std::min(1.0, std::abs(a.dot(b)))) * kRadToDeg;
}

// Step 1: best hypothesis by weighted support with drift-grown tolerances.
struct Seed {
  int index = -1;
  int count = 0;
  double weight = 0.0;
  std::vector<bool> members;
};

Seed BestHypothesis(std::span<const RelativePoseMeasurement> in, const Prepared& pre,
                    const RelativeFilterOptions& o) {
  const size_t n = in.size();
  Seed best;
  double best_dev = std::numeric_limits<double>::infinity();
  std::vector<bool> members(n);
  for (size_t i = 0; i < n; ++i) {
    const Pose& Ti = in[i].T_ref_target;
    int count = 0;
    double weight = 0.0, dev_sum = 0.0;
    for (size_t j = 0; j < n; ++j) {
      const Tolerance tol = GrownTolerance(o, AbsSeconds(in[i].target_time, in[j].target_time));
      const double rot = AngleDeg(pre.q[i], pre.q[j]);
      members[j] = false;
      if (rot > tol.rot_deg) continue;
      const double trans = (Ti * in[j].anchor_target - pre.mapped[j]).norm();
      if (trans > tol.trans_m) continue;
      members[j] = true;
      ++count;
      weight += in[j].weight;
      dev_sum += rot / tol.rot_deg + trans / tol.trans_m;
    }
    const bool better = weight > best.weight * (1.0 + 1e-12) ||
                        (weight >= best.weight * (1.0 - 1e-12) &&
                         (count > best.count || (count == best.count && dev_sum < best_dev)));
    if (best.index < 0 || better) {
      best.index = static_cast<int>(i);
      best.count = count;
      best.weight = weight;
      best.members = members;
      best_dev = dev_sum;
    }
  }
  return best;
}

// Local consensus of the inliers around measurement j (leave-one-out), and j's deviation.
struct LocalDeviation {
  bool valid = false;
  double rot_deg = 0.0;
  double trans_m = 0.0;
  double extra_dt_s = 0.0;  // time gap to account for when the window had to be widened
};

// The other inliers within +- window_s of j, or the nearest min_window_members of them.
std::vector<size_t> Neighbours(std::span<const RelativePoseMeasurement> in, const Prepared& pre,
                               const std::vector<bool>& inlier, size_t j,
                               const RelativeFilterOptions& o, double* mean_gap_s) {
  const size_t n = in.size();
  const auto usable = [&](size_t k) { return k != j && inlier[k]; };
  std::ptrdiff_t left = static_cast<std::ptrdiff_t>(pre.rank[j]) - 1;
  size_t right = pre.rank[j] + 1;
  const auto skip = [&] {
    while (left >= 0 && !usable(pre.order[left])) --left;
    while (right < n && !usable(pre.order[right])) ++right;
  };
  std::vector<size_t> out;
  double gap_sum = 0.0;
  bool widened = false;
  for (skip(); left >= 0 || right < n; skip()) {
    const double dl = left >= 0 ? AbsSeconds(in[pre.order[left]].target_time, in[j].target_time)
                                : std::numeric_limits<double>::infinity();
    const double dr = right < n ? AbsSeconds(in[pre.order[right]].target_time, in[j].target_time)
                                : std::numeric_limits<double>::infinity();
    const double d = std::min(dl, dr);
    if (d > o.window_s) {
      if (out.size() >= static_cast<size_t>(o.min_window_members)) break;
      widened = true;
    }
    if (dl <= dr) {
      out.push_back(pre.order[left--]);
    } else {
      out.push_back(pre.order[right++]);
    }
    gap_sum += d;
  }
  *mean_gap_s = widened && !out.empty() ? gap_sum / static_cast<double>(out.size()) : 0.0;
  return out;
}

LocalDeviation DeviationFromNeighbours(std::span<const RelativePoseMeasurement> in,
                                       const Prepared& pre, const std::vector<bool>& inlier,
                                       size_t j, const RelativeFilterOptions& o) {
  LocalDeviation out;
  const std::vector<size_t> nb = Neighbours(in, pre, inlier, j, o, &out.extra_dt_s);
  if (nb.empty()) return out;
  std::vector<Eigen::Matrix3d> rotations;
  std::vector<double> weights;
  Eigen::Vector3d predicted = Eigen::Vector3d::Zero();
  double wsum = 0.0;
  const Eigen::Vector3d& p = in[j].anchor_target;
  for (size_t k : nb) {
    const RelativePoseMeasurement& m = in[k];
    rotations.push_back(m.T_ref_target.linear());
    weights.push_back(m.weight);
    predicted += m.weight * (m.T_ref_target * p);
    wsum += m.weight;
  }
  predicted /= wsum;
  const Eigen::Matrix3d R = ChordalMeanRotation(rotations, weights);
  out.valid = true;
  out.rot_deg = RotationDeviationDeg(R, in[j].T_ref_target.linear());
  out.trans_m = (predicted - pre.mapped[j]).norm();
  return out;
}

}  // namespace

Status RelativeFilterOptions::Validate() const {
  auto positive = [](double v) { return std::isfinite(v) && v > 0.0; };
  auto non_negative = [](double v) { return std::isfinite(v) && v >= 0.0; };
  if (!positive(rotation_tolerance_deg))
    return InvalidArgument("RelativeFilterOptions.rotation_tolerance_deg must be > 0");
  if (!positive(translation_tolerance_m))
    return InvalidArgument("RelativeFilterOptions.translation_tolerance_m must be > 0");
  if (!non_negative(rotation_drift_deg_per_s))
    return InvalidArgument("RelativeFilterOptions.rotation_drift_deg_per_s must be >= 0");
  if (!non_negative(translation_drift_m_per_s))
    return InvalidArgument("RelativeFilterOptions.translation_drift_m_per_s must be >= 0");
  if (!positive(max_rotation_tolerance_deg))
    return InvalidArgument("RelativeFilterOptions.max_rotation_tolerance_deg must be > 0");
  if (!positive(max_translation_tolerance_m))
    return InvalidArgument("RelativeFilterOptions.max_translation_tolerance_m must be > 0");
  if (!non_negative(window_s)) return InvalidArgument("RelativeFilterOptions.window_s must be >= 0");
  if (min_window_members < 1)
    return InvalidArgument("RelativeFilterOptions.min_window_members must be >= 1");
  if (max_refinement_iterations < 0)
    return InvalidArgument("RelativeFilterOptions.max_refinement_iterations must be >= 0");
  if (min_inliers < 1) return InvalidArgument("RelativeFilterOptions.min_inliers must be >= 1");
  if (!(min_inlier_fraction >= 0.0 && min_inlier_fraction <= 1.0))
    return InvalidArgument("RelativeFilterOptions.min_inlier_fraction must be in [0, 1]");
  return Status::Ok();
}

Eigen::Matrix3d ChordalMeanRotation(std::span<const Eigen::Matrix3d> rotations,
                                    std::span<const double> weights) {
  Eigen::Matrix3d sum = Eigen::Matrix3d::Zero();
  for (size_t i = 0; i < rotations.size(); ++i) {
    sum += (i < weights.size() ? weights[i] : 1.0) * rotations[i];
  }
  if (!(sum.norm() > 0.0)) return Eigen::Matrix3d::Identity();
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(sum, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d D = Eigen::Matrix3d::Identity();
  D(2, 2) = (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1.0 : 1.0;
  return svd.matrixU() * D * svd.matrixV().transpose();
}

std::vector<RelativePoseMeasurement> SelectInliers(std::span<const RelativePoseMeasurement> input,
                                                   const std::vector<bool>& inlier) {
  std::vector<RelativePoseMeasurement> out;
  for (size_t i = 0; i < input.size() && i < inlier.size(); ++i) {
    if (inlier[i]) out.push_back(input[i]);
  }
  return out;
}

Result<RelativeFilterResult> FilterRelativePoses(std::span<const RelativePoseMeasurement> input,
                                                 const RelativeFilterOptions& options) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  VLMA_RETURN_IF_ERROR(ValidateInput(input));
  const size_t n = input.size();
  RelativeFilterResult result;
  result.inlier.assign(n, false);
  result.rotation_deviation_deg.assign(n, 0.0);
  result.translation_deviation_m.assign(n, 0.0);
  const int required = std::max(
      options.min_inliers, static_cast<int>(std::ceil(options.min_inlier_fraction * n - 1e-9)));
  if (n == 0) {
    result.reason = "no relative poses given";
    return result;
  }

  const Prepared pre = Prepare(input);
  const Seed seed = BestHypothesis(input, pre, options);
  result.seed_index = seed.index;
  result.seed_support_count = seed.count;
  result.seed_support_weight = seed.weight;
  if (seed.count < required) {
    result.reason = "no consensus: the best hypothesis (#" + std::to_string(seed.index) +
                    ") is supported by " + std::to_string(seed.count) + " of " +
                    std::to_string(n) + " relative poses, " + std::to_string(required) +
                    " required";
    return result;
  }

  // Step 2: windowed refinement until the mask is stable.
  std::vector<bool> mask = seed.members;
  std::vector<LocalDeviation> dev(n);
  for (int it = 0; it <= options.max_refinement_iterations; ++it) {
    std::vector<bool> next(n, false);
    for (size_t j = 0; j < n; ++j) {
      dev[j] = DeviationFromNeighbours(input, pre, mask, j, options);
      if (!dev[j].valid) continue;
      const Tolerance tol = GrownTolerance(options, dev[j].extra_dt_s);
      next[j] = dev[j].rot_deg <= tol.rot_deg && dev[j].trans_m <= tol.trans_m;
    }
    result.refinement_iterations = it;
    if (it == options.max_refinement_iterations) break;  // dev[] matches `mask`
    const bool stable = next == mask;
    if (std::count(next.begin(), next.end(), true) < required) break;  // keep the last good mask
    mask = std::move(next);
    if (stable) break;
  }

  result.inlier = mask;
  result.num_inliers = static_cast<int>(std::count(mask.begin(), mask.end(), true));
  for (size_t j = 0; j < n; ++j) {
    result.rotation_deviation_deg[j] = dev[j].rot_deg;
    result.translation_deviation_m[j] = dev[j].trans_m;
  }
  if (result.num_inliers < required) {
    result.inlier.assign(n, false);
    result.num_inliers = 0;
    result.reason = "no consensus: refinement left fewer than " + std::to_string(required) +
                    " consistent relative poses";
    return result;
  }

  // Rigid summary and inlier statistics.
  std::vector<Eigen::Matrix3d> rotations;
  std::vector<double> weights;
  Eigen::Vector3d t_mean = Eigen::Vector3d::Zero();
  double wsum = 0.0, rot_sq = 0.0, trans_sq = 0.0;
  for (size_t j = 0; j < n; ++j) {
    if (!mask[j]) continue;
    rotations.push_back(input[j].T_ref_target.linear());
    weights.push_back(input[j].weight);
    t_mean += input[j].weight * input[j].T_ref_target.translation();
    wsum += input[j].weight;
    rot_sq += dev[j].rot_deg * dev[j].rot_deg;
    trans_sq += dev[j].trans_m * dev[j].trans_m;
  }
  result.consensus.linear() = ChordalMeanRotation(rotations, weights);
  result.consensus.translation() = t_mean / wsum;
  result.inlier_rms_rotation_deg = std::sqrt(rot_sq / result.num_inliers);
  result.inlier_rms_translation_m = std::sqrt(trans_sq / result.num_inliers);
  result.has_consensus = true;
  return result;
}

}  // namespace vlma
