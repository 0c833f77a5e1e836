#include "align/verify.h"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <limits>
#include <numbers>
#include <optional>
#include <string>

#include <Eigen/Cholesky>
#include <Eigen/Geometry>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>

#include "core/se3.h"

namespace vlma {
namespace {

using Clock = std::chrono::steady_clock;

double MsSince(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

// ---- rays -------------------------------------------------------------------------------

/// One usable match: unit bearings in both cameras.
struct Ray {
  Eigen::Vector3d a;
  Eigen::Vector3d b;
  size_t match;  ///< index into the matches given
};

/// Normalised undistorted coordinates of a keypoint, or nullopt when the pixel does not
/// undistort to a ray in front of the camera within `max_tan` (tan of the largest angle
/// from the optical axis). Catches fisheye rays beyond 90 deg and radtan divergence at the
/// image border through a re-distortion round trip.
std::optional<Eigen::Vector2d> ToNormalized(const CameraIntrinsics& camera, const Keypoint& k,
                                            double max_tan) {
  const Eigen::Vector2d pixel(k.x, k.y);
  const Eigen::Vector2d xy = camera.PixelToNormalized(pixel);
  if (!xy.allFinite() || xy.norm() > max_tan) return std::nullopt;
  const Eigen::Vector2d distorted((pixel.x() - camera.cx) / camera.fx,
                                  (pixel.y() - camera.cy) / camera.fy);
  constexpr double kRoundTripTolerancePx = 0.05;
  if ((camera.Distort(xy) - distorted).norm() * std::max(camera.fx, camera.fy) >
      kRoundTripTolerancePx) {
    return std::nullopt;
  }
  return xy;
}

std::vector<Ray> MakeRays(const Features& fa, const CameraIntrinsics& ca, const Features& fb,
                          const CameraIntrinsics& cb, const std::vector<FeatureMatch>& matches,
                          double max_ray_angle_deg) {
  const double max_tan = std::tan(max_ray_angle_deg * std::numbers::pi / 180.0);
  std::vector<Ray> rays;
  rays.reserve(matches.size());
  for (size_t m = 0; m < matches.size(); ++m) {
    const auto xa = ToNormalized(ca, fa.keypoints[matches[m].index_a], max_tan);
    const auto xb = ToNormalized(cb, fb.keypoints[matches[m].index_b], max_tan);
    if (!xa || !xb) continue;
    rays.push_back({xa->homogeneous().normalized(), xb->homogeneous().normalized(), m});
  }
  return rays;
}

// ---- two-view model ---------------------------------------------------------------------

/// x_a = R x_b + s t, |t| = 1.
struct Model {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::UnitX();
};

/// Signed sines of the angles of ray a from the epipolar plane of ray b and of ray b from
/// that of ray a (both ~ angular epipolar error in radians for small errors).
Eigen::Vector2d EpipolarSines(const Model& m, const Ray& ray) {
  constexpr double kTiny = 1e-12;
  const Eigen::Vector3d rb = m.R * ray.b;
  const double triple = ray.a.dot(m.t.cross(rb));
  return {triple / std::max(m.t.cross(rb).norm(), kTiny),
          triple / std::max(m.t.cross(ray.a).norm(), kTiny)};
}

double AngularError(const Model& m, const Ray& ray) {
  return EpipolarSines(m, ray).cwiseAbs().maxCoeff();
}

std::vector<size_t> Classify(const Model& m, const std::vector<Ray>& rays, double threshold_rad) {
  std::vector<size_t> inliers;
  for (size_t i = 0; i < rays.size(); ++i) {
    if (AngularError(m, rays[i]) <= threshold_rad) inliers.push_back(i);
  }
  return inliers;
}

Eigen::Matrix3d ToEigen(const cv::Mat& m) {
  Eigen::Matrix3d out;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) out(r, c) = m.at<double>(r, c);
  }
  return out;
}

/// RANSAC over OpenCV's five-point solver on the normalised plane, then the cheirality-
/// consistent decomposition of each returned essential matrix; keeps the candidate with
/// most angular inliers. nullopt if OpenCV finds no model.
std::optional<Model> EstimateModel(const std::vector<Ray>& rays, double threshold_rad,
                                   const VerifyOptions& options) {
  std::vector<cv::Point2d> pa;
  std::vector<cv::Point2d> pb;
  pa.reserve(rays.size());
  pb.reserve(rays.size());
  for (const Ray& r : rays) {
    pa.emplace_back(r.a.x() / r.a.z(), r.a.y() / r.a.z());
    pb.emplace_back(r.b.x() / r.b.z(), r.b.y() / r.b.z());
  }
  std::optional<Model> best;
  size_t best_count = 0;
  try {
    cv::Mat ransac_mask;
    // points1 = b, points2 = a: OpenCV's E satisfies a^T E b = 0 and recoverPose returns the
    // R, t that map b into a.
    const cv::Mat E = cv::findEssentialMat(pb, pa, 1.0, cv::Point2d(0, 0), cv::RANSAC,
                                           options.confidence, threshold_rad,
                                           options.ransac_iterations, ransac_mask);
    if (E.empty() || E.cols != 3 || E.rows % 3 != 0) return std::nullopt;
    for (int k = 0; k < E.rows / 3; ++k) {
      cv::Mat mask = ransac_mask.clone();
      cv::Mat R;
      cv::Mat t;
      cv::recoverPose(E.rowRange(3 * k, 3 * k + 3), pb, pa, R, t, 1.0, cv::Point2d(0, 0), mask);
      Model candidate;
      candidate.R = ToEigen(R);
      candidate.t = Eigen::Vector3d(t.at<double>(0), t.at<double>(1), t.at<double>(2));
      if (!candidate.R.allFinite() || !candidate.t.allFinite() || candidate.t.norm() < 1e-12) {
        continue;
      }
      candidate.t.normalize();
      const size_t count = Classify(candidate, rays, threshold_rad).size();
      if (!best || count > best_count) {
        best = candidate;
        best_count = count;
      }
    }
  } catch (const cv::Exception&) {
    return std::nullopt;
  }
  return best;
}

// ---- refinement -------------------------------------------------------------------------

using Vector5d = Eigen::Matrix<double, 5, 1>;

/// Two unit vectors orthogonal to t (and to each other).
Eigen::Matrix<double, 3, 2> TangentBasis(const Eigen::Vector3d& t) {
  Eigen::Index axis = 0;
  t.cwiseAbs().minCoeff(&axis);
  const Eigen::Vector3d b1 = t.cross(Eigen::Vector3d::Unit(axis)).normalized();
  Eigen::Matrix<double, 3, 2> basis;
  basis << b1, t.cross(b1);
  return basis;
}

Model Perturb(const Model& m, const Vector5d& delta, const Eigen::Matrix<double, 3, 2>& basis) {
  Model out;
  out.R = m.R * ExpSO3(delta.head<3>());
  out.t = (m.t + basis * delta.tail<2>()).normalized();
  return out;
}

/// Huber cost and IRLS weight of one residual.
double HuberCost(double r, double delta) {
  const double a = std::abs(r);
  return a <= delta ? r * r : 2 * delta * a - delta * delta;
}
double HuberWeight(double r, double delta) {
  const double a = std::abs(r);
  return a <= delta ? 1.0 : delta / a;
}

double Cost(const Model& m, const std::vector<Ray>& rays, const std::vector<size_t>& subset,
            double delta) {
  double cost = 0;
  for (size_t i : subset) {
    const Eigen::Vector2d e = EpipolarSines(m, rays[i]);
    cost += HuberCost(e.x(), delta) + HuberCost(e.y(), delta);
  }
  return cost;
}

/// Levenberg-Marquardt with IRLS Huber weights on the 5-DoF (rotation, translation
/// direction) manifold; numeric Jacobians (5 parameters, cheap).
Model Refine(Model m, const std::vector<Ray>& rays, const std::vector<size_t>& subset,
             double delta) {
  if (subset.size() < 6) return m;
  double lambda = 1e-4;
  double cost = Cost(m, rays, subset, delta);
  for (int iteration = 0; iteration < 20; ++iteration) {
    const Eigen::Matrix<double, 3, 2> basis = TangentBasis(m.t);
    // Central differences: the 10 perturbed models are shared by every residual.
    constexpr double kStep = 1e-7;
    std::array<Model, 10> perturbed;
    for (int p = 0; p < 5; ++p) {
      Vector5d d = Vector5d::Zero();
      d[p] = kStep;
      perturbed[2 * p] = Perturb(m, d, basis);
      perturbed[2 * p + 1] = Perturb(m, -d, basis);
    }
    Eigen::Matrix<double, 5, 5> H = Eigen::Matrix<double, 5, 5>::Zero();
    Vector5d g = Vector5d::Zero();
    for (size_t i : subset) {
      const Eigen::Vector2d e = EpipolarSines(m, rays[i]);
      Eigen::Matrix<double, 2, 5> J;
      for (int p = 0; p < 5; ++p) {
        J.col(p) = (EpipolarSines(perturbed[2 * p], rays[i]) -
                    EpipolarSines(perturbed[2 * p + 1], rays[i])) / (2 * kStep);
      }
      const Eigen::Vector2d w(HuberWeight(e.x(), delta), HuberWeight(e.y(), delta));
      H += J.transpose() * w.asDiagonal() * J;
      g += J.transpose() * w.asDiagonal() * e;
    }
    bool improved = false;
    while (lambda < 1e8) {
      Eigen::Matrix<double, 5, 5> damped = H;
      damped.diagonal() *= 1 + lambda;
      const Vector5d step = -damped.ldlt().solve(g);
      const Model candidate = Perturb(m, step, basis);
      const double candidate_cost = Cost(candidate, rays, subset, delta);
      if (step.allFinite() && candidate_cost < cost) {
        const bool converged = step.norm() < 1e-10 || cost - candidate_cost < 1e-14 * cost;
        m = candidate;
        cost = candidate_cost;
        lambda = std::max(lambda / 10, 1e-10);
        improved = !converged;
        break;
      }
      lambda *= 10;
    }
    if (!improved) break;
  }
  return m;
}

Status CheckMatches(const Features& a, const Features& b, const std::vector<FeatureMatch>& matches) {
  for (const FeatureMatch& m : matches) {
    if (m.index_a >= a.size() || m.index_b >= b.size()) {
      return InvalidArgument("VerifyMatches: match (" + std::to_string(m.index_a) + ", " +
                             std::to_string(m.index_b) + ") out of range of " +
                             std::to_string(a.size()) + " x " + std::to_string(b.size()) +
                             " features");
    }
  }
  return Status::Ok();
}

Eigen::Matrix3d EssentialFrom(const Model& m) { return Skew(m.t) * m.R; }

}  // namespace

// ---- matching ---------------------------------------------------------------------------

Status MatchOptions::Validate() const {
  if (!(ratio > 0.0 && ratio <= 1.0)) return InvalidArgument("MatchOptions.ratio must lie in (0, 1]");
  if (max_distance < 0 || max_distance > 256) {
    return InvalidArgument("MatchOptions.max_distance must lie in [0, 256]");
  }
  return Status::Ok();
}

std::vector<FeatureMatch> MatchFeatures(const Features& a, const Features& b,
                                        const MatchOptions& options) {
  const auto& da = a.descriptors;
  const auto& db = b.descriptors;
  if (da.empty() || db.empty()) return {};
  constexpr int kNone = std::numeric_limits<int>::max();
  struct RowBest {
    int best = kNone;
    int second = kNone;
    std::uint32_t index = 0;
  };
  std::vector<RowBest> rows(da.size());
  std::vector<int> col_best(db.size(), kNone);
  std::vector<std::uint32_t> col_index(db.size(), 0);
  std::vector<int> distances(db.size());
  for (size_t i = 0; i < da.size(); ++i) {
    RowBest& row = rows[i];
    HammingDistances(da[i], db, distances.data());
    for (size_t j = 0; j < db.size(); ++j) {
      const int d = distances[j];
      if (d < row.best) {
        row.second = row.best;
        row.best = d;
        row.index = static_cast<std::uint32_t>(j);
      } else if (d < row.second) {
        row.second = d;
      }
      if (d < col_best[j]) {
        col_best[j] = d;
        col_index[j] = static_cast<std::uint32_t>(i);
      }
    }
  }
  std::vector<FeatureMatch> matches;
  for (size_t i = 0; i < rows.size(); ++i) {
    const RowBest& row = rows[i];
    if (row.best > options.max_distance) continue;
    if (options.ratio < 1.0 && row.second != kNone &&
        !(row.best < options.ratio * static_cast<double>(row.second))) {
      continue;
    }
    if (options.cross_check && col_index[row.index] != i) continue;
    matches.push_back({static_cast<std::uint32_t>(i), row.index, row.best});
  }
  return matches;
}

// ---- verification -----------------------------------------------------------------------

Status VerifyOptions::Validate() const {
  VLMA_RETURN_IF_ERROR(match.Validate().WithContext("VerifyOptions.match"));
  if (ransac_iterations < 1) return InvalidArgument("VerifyOptions.ransac_iterations must be >= 1");
  if (!(confidence > 0.0 && confidence < 1.0)) {
    return InvalidArgument("VerifyOptions.confidence must lie in (0, 1)");
  }
  if (!(threshold_px > 0.0) || !std::isfinite(threshold_px)) {
    return InvalidArgument("VerifyOptions.threshold_px must be a positive number of pixels");
  }
  if (!(pose_threshold_px > 0.0 && pose_threshold_px <= threshold_px)) {
    return InvalidArgument("VerifyOptions.pose_threshold_px must lie in (0, threshold_px]");
  }
  if (!(min_inlier_ratio >= 0.0 && min_inlier_ratio <= 1.0)) {
    return InvalidArgument("VerifyOptions.min_inlier_ratio must lie in [0, 1]");
  }
  if (!(max_ray_angle_deg > 0.0 && max_ray_angle_deg <= 89.0)) {
    return InvalidArgument("VerifyOptions.max_ray_angle_deg must lie in (0, 89]");
  }
  return Status::Ok();
}

const char* VerifyOutcomeName(VerifyOutcome outcome) {
  switch (outcome) {
    case VerifyOutcome::kVerified: return "verified";
    case VerifyOutcome::kTooFewMatches: return "too_few_matches";
    case VerifyOutcome::kNoModel: return "no_model";
    case VerifyOutcome::kTooFewInliers: return "too_few_inliers";
    case VerifyOutcome::kLowInlierRatio: return "low_inlier_ratio";
  }
  return "unknown";
}

Result<VerificationResult> VerifyMatches(const Features& features_a,
                                         const CameraIntrinsics& intrinsics_a,
                                         const Features& features_b,
                                         const CameraIntrinsics& intrinsics_b,
                                         const std::vector<FeatureMatch>& matches,
                                         const VerifyOptions& options) {
  const auto start = Clock::now();
  VLMA_RETURN_IF_ERROR(options.Validate());
  VLMA_RETURN_IF_ERROR(intrinsics_a.Validate().WithContext("VerifyMatches: camera a"));
  VLMA_RETURN_IF_ERROR(intrinsics_b.Validate().WithContext("VerifyMatches: camera b"));
  VLMA_RETURN_IF_ERROR(features_a.Validate().WithContext("VerifyMatches: features a"));
  VLMA_RETURN_IF_ERROR(features_b.Validate().WithContext("VerifyMatches: features b"));
  VLMA_RETURN_IF_ERROR(CheckMatches(features_a, features_b, matches));

  VerificationResult result;
  result.num_matches = matches.size();
  const auto finish = [&](VerifyOutcome outcome) {
    result.outcome = outcome;
    result.verified = outcome == VerifyOutcome::kVerified;
    result.model_time_ms = MsSince(start);
    result.time_ms = result.model_time_ms;
    return Result<VerificationResult>(std::move(result));
  };
  if (matches.size() < options.min_matches) return finish(VerifyOutcome::kTooFewMatches);

  const std::vector<Ray> rays = MakeRays(features_a, intrinsics_a, features_b, intrinsics_b,
                                         matches, options.max_ray_angle_deg);
  result.num_usable = rays.size();
  if (rays.size() < 5) return finish(VerifyOutcome::kNoModel);

  const double focal =
      0.25 * (intrinsics_a.fx + intrinsics_a.fy + intrinsics_b.fx + intrinsics_b.fy);
  const double threshold_rad = options.threshold_px / focal;
  const double pose_threshold_rad = options.pose_threshold_px / focal;
  std::optional<Model> model = EstimateModel(rays, pose_threshold_rad, options);
  if (!model) return finish(VerifyOutcome::kNoModel);
  std::vector<size_t> pose_inliers = Classify(*model, rays, pose_threshold_rad);
  if (options.refine) {
    // Two rounds: polish on the pose inliers, re-classify, polish again.
    for (int round = 0; round < 2; ++round) {
      const Model refined = Refine(*model, rays, pose_inliers, 0.5 * pose_threshold_rad);
      std::vector<size_t> refined_inliers = Classify(refined, rays, pose_threshold_rad);
      if (refined_inliers.size() + 2 < pose_inliers.size()) break;  // must not lose support
      model = refined;
      pose_inliers = std::move(refined_inliers);
    }
  }
  const std::vector<size_t> inliers = Classify(*model, rays, threshold_rad);

  result.num_pose_inliers = pose_inliers.size();
  result.num_inliers = inliers.size();
  result.inlier_ratio = static_cast<double>(inliers.size()) / static_cast<double>(matches.size());
  result.T_a_b.linear() = model->R;
  result.T_a_b.translation() = model->t;
  result.E_a_b = EssentialFrom(*model);
  double error_sum = 0;
  for (size_t i : inliers) {
    result.inliers.push_back(matches[rays[i].match]);
    error_sum += AngularError(*model, rays[i]);
  }
  if (!inliers.empty()) result.mean_inlier_error_px = focal * error_sum / inliers.size();

  if (result.num_inliers < options.min_inliers) return finish(VerifyOutcome::kTooFewInliers);
  if (result.inlier_ratio < options.min_inlier_ratio) {
    return finish(VerifyOutcome::kLowInlierRatio);
  }
  return finish(VerifyOutcome::kVerified);
}

Result<VerificationResult> VerifyPair(const Features& features_a,
                                      const CameraIntrinsics& intrinsics_a,
                                      const Features& features_b,
                                      const CameraIntrinsics& intrinsics_b,
                                      const VerifyOptions& options) {
  const auto start = Clock::now();
  VLMA_RETURN_IF_ERROR(options.Validate());
  VLMA_RETURN_IF_ERROR(features_a.Validate().WithContext("VerifyPair: features a"));
  VLMA_RETURN_IF_ERROR(features_b.Validate().WithContext("VerifyPair: features b"));
  const std::vector<FeatureMatch> matches = MatchFeatures(features_a, features_b, options.match);
  const double match_ms = MsSince(start);
  VLMA_ASSIGN_OR_RETURN(VerificationResult result,
                        VerifyMatches(features_a, intrinsics_a, features_b, intrinsics_b,
                                      matches, options));
  result.match_time_ms = match_ms;
  result.time_ms = MsSince(start);
  return result;
}

}  // namespace vlma
