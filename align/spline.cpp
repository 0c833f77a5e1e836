#include "align/spline.h"

#include <algorithm>
#include <array>
#include <chrono>
#include <limits>
#include <cmath>
#include <memory>
#include <string>

#include <Eigen/Cholesky>
#include <ceres/autodiff_cost_function.h>
#include <ceres/crs_matrix.h>
#include <ceres/loss_function.h>
#include <ceres/manifold.h>
#include <ceres/problem.h>
#include <ceres/product_manifold.h>
#include <ceres/rotation.h>
#include <ceres/solver.h>

#include "core/se3.h"

namespace vlma {

namespace {

constexpr double kDegToRad = M_PI / 180.0;
constexpr double kRadToDeg = 180.0 / M_PI;

// ---------------------------------------------------------------------------------------
// SE(3) on (quaternion, translation), templated so that Ceres Jets and doubles share one
// implementation (the fit and Evaluate compute exactly the same curve).

template <typename T>
using Vec3 = Eigen::Matrix<T, 3, 1>;
template <typename T>
using Vec6 = Eigen::Matrix<T, 6, 1>;
template <typename T>
using Mat3 = Eigen::Matrix<T, 3, 3>;

template <typename T>
struct Rigid {
  Eigen::Quaternion<T> q;
  Vec3<T> t;
};

template <typename T>
Rigid<T> Compose(const Rigid<T>& a, const Rigid<T>& b) {
  return {a.q * b.q, a.q * b.t + a.t};
}

template <typename T>
Rigid<T> Inverse(const Rigid<T>& a) {
  const Eigen::Quaternion<T> qi = a.q.conjugate();
  return {qi, -(qi * a.t)};
}

template <typename T>
Rigid<T> Cast(const Rigid<double>& a) {
  return {a.q.template cast<T>(), a.t.template cast<T>()};
}

template <typename T>
Mat3<T> SkewT(const Vec3<T>& v) {
  Mat3<T> S;
  S << T(0), -v.z(), v.y(), v.z(), T(0), -v.x(), -v.y(), v.x(), T(0);
  return S;
}

// Left Jacobian of SO(3): I + A S + B S^2.
template <typename T>
Mat3<T> LeftJacobianT(const Vec3<T>& phi) {
  using std::cos;
  using std::sin;
  using std::sqrt;
  const T th2 = phi.squaredNorm();
  T a, b;
  if (th2 < T(1e-6)) {
    a = T(0.5) - th2 / T(24.0) + th2 * th2 / T(720.0);
    b = T(1.0 / 6.0) - th2 / T(120.0) + th2 * th2 / T(5040.0);
  } else {
    const T th = sqrt(th2);
    a = (T(1.0) - cos(th)) / th2;
    b = (th - sin(th)) / (th2 * th);
  }
  const Mat3<T> S = SkewT(phi);
  return Mat3<T>::Identity() + a * S + b * S * S;
}

// Inverse left Jacobian: I - S / 2 + k S^2, k = 1/th^2 - cot(th/2) / (2 th); finite at pi.
template <typename T>
Mat3<T> LeftJacobianInverseT(const Vec3<T>& phi) {
  using std::cos;
  using std::sin;
  using std::sqrt;
  const T th2 = phi.squaredNorm();
  T k;
  if (th2 < T(1e-6)) {
    k = T(1.0 / 12.0) + th2 / T(720.0) + th2 * th2 / T(30240.0);
  } else {
    const T th = sqrt(th2);
    const T h = T(0.5) * th;
    k = T(1.0) / th2 - cos(h) / (T(2.0) * th * sin(h));
  }
  const Mat3<T> S = SkewT(phi);
  return Mat3<T>::Identity() - T(0.5) * S + k * S * S;
}

template <typename T>
Vec6<T> LogT(const Rigid<T>& x) {
  const T quat[4] = {x.q.w(), x.q.x(), x.q.y(), x.q.z()};
  T aa[3];
  ceres::QuaternionToAngleAxis(quat, aa);
  const Vec3<T> phi(aa[0], aa[1], aa[2]);
  Vec6<T> xi;
  xi.template head<3>() = LeftJacobianInverseT(phi) * x.t;
  xi.template tail<3>() = phi;
  return xi;
}

template <typename T>
Rigid<T> ExpT(const Vec6<T>& xi) {
  const T aa[3] = {xi[3], xi[4], xi[5]};
  T quat[4];
  ceres::AngleAxisToQuaternion(aa, quat);
  const Vec3<T> phi = xi.template tail<3>();
  const Vec3<T> rho = xi.template head<3>();
  return {Eigen::Quaternion<T>(quat[0], quat[1], quat[2], quat[3]), LeftJacobianT(phi) * rho};
}

Rigid<double> ToRigid(const Pose& T) {
  return {Eigen::Quaterniond(T.linear()).normalized(), T.translation()};
}

Pose ToPose(const Rigid<double>& r) {
  Pose T = Pose::Identity();
  T.linear() = r.q.normalized().toRotationMatrix();
  T.translation() = r.t;
  return T;
}

template <typename T>
Rigid<T> LoadBlock(const T* p) {
  // Block layout [qx qy qz qw tx ty tz] (Eigen quaternion storage order).
  return {Eigen::Quaternion<T>(p[3], p[0], p[1], p[2]).normalized(), Vec3<T>(p[4], p[5], p[6])};
}

using PoseBlock = std::array<double, 7>;

PoseBlock ToBlock(const Rigid<double>& r) {
  const Eigen::Quaterniond q = r.q.normalized();
  return {q.x(), q.y(), q.z(), q.w(), r.t.x(), r.t.y(), r.t.z()};
}

// Cumulative cubic basis B1..B3 (B0 = 1).
std::array<double, 3> CumulativeBasis(double u) {
  const double u2 = u * u, u3 = u2 * u;
  return {(5.0 + 3.0 * u - 3.0 * u2 + u3) / 6.0, (1.0 + 3.0 * u + 3.0 * u2 - 2.0 * u3) / 6.0,
          u3 / 6.0};
}

// Segment index and local coordinate of (already clamped) time t.
struct SegmentPosition {
  int segment = 0;
  double u = 0.0;
};

SegmentPosition Locate(TimeNs t, TimeNs tau1, TimeNs spacing_ns, int num_segments) {
  const double x = static_cast<double>(t - tau1) / static_cast<double>(spacing_ns);
  SegmentPosition pos;
  pos.segment = std::clamp(static_cast<int>(std::floor(x)), 0, num_segments - 1);
  pos.u = std::clamp(x - pos.segment, 0.0, 1.0);
  return pos;
}

// ---------------------------------------------------------------------------------------
// Residuals. The optimiser works on D_k = C_k * A_c (A_c = translation by the weighted
// anchor centroid c): the curve is right-equivariant (spline{C_k A} = spline{C_k} A), so
// this only changes conditioning and makes the smoothness terms independent of where the
// target world origin is.

struct ResidualScale {
  double translation = 1.0;  // sqrt(weight) / sigma_t
  double rotation = 1.0;     // sqrt(weight) / sigma_r
};

// r = log(A_p^{-1} T_meas^{-1} T(t) A_p), T(t) = D(t) A_c^{-1}, scaled.
struct MeasurementError {
  Rigid<double> meas_inv;
  Eigen::Vector3d anchor;
  Eigen::Vector3d centre;
  ResidualScale scale;

  template <typename T>
  void operator()(const Rigid<T>& D, T* residual) const {
    const Rigid<T> curve{D.q, D.t - D.q * centre.cast<T>()};
    const Rigid<T> E = Compose(Cast<T>(meas_inv), curve);
    const Vec3<T> p = anchor.cast<T>();
    const Rigid<T> E_at_anchor{E.q, E.q * p + E.t - p};
    const Vec6<T> xi = LogT(E_at_anchor);
    for (int i = 0; i < 3; ++i) {
      residual[i] = xi[i] * T(scale.translation);
      residual[i + 3] = xi[i + 3] * T(scale.rotation);
    }
  }
};

struct SplineMeasurementCost {
  MeasurementError error;
  std::array<double, 3> basis;

  template <typename T>
  bool operator()(const T* c0, const T* c1, const T* c2, const T* c3, T* residual) const {
    const Rigid<T> C[4] = {LoadBlock(c0), LoadBlock(c1), LoadBlock(c2), LoadBlock(c3)};
    Rigid<T> D = C[0];
    for (int j = 1; j < 4; ++j) {
      const Vec6<T> w = LogT(Compose(Inverse(C[j - 1]), C[j]));
      D = Compose(D, ExpT<T>(T(basis[j - 1]) * w));
    }
    error(D, residual);
    return true;
  }
};

struct RigidMeasurementCost {
  MeasurementError error;

  template <typename T>
  bool operator()(const T* c, T* residual) const {
    error(LoadBlock(c), residual);
    return true;
  }
};

struct VelocityCost {
  ResidualScale scale;

  template <typename T>
  bool operator()(const T* c0, const T* c1, T* residual) const {
    const Vec6<T> w = LogT(Compose(Inverse(LoadBlock(c0)), LoadBlock(c1)));
    for (int i = 0; i < 3; ++i) {
      residual[i] = w[i] * T(scale.translation);
      residual[i + 3] = w[i + 3] * T(scale.rotation);
    }
    return true;
  }
};

struct AccelerationCost {
  ResidualScale scale;

  template <typename T>
  bool operator()(const T* c0, const T* c1, const T* c2, T* residual) const {
    const Rigid<T> a = LoadBlock(c0), b = LoadBlock(c1), c = LoadBlock(c2);
    const Vec6<T> d = LogT(Compose(Inverse(b), c)) - LogT(Compose(Inverse(a), b));
    for (int i = 0; i < 3; ++i) {
      residual[i] = d[i] * T(scale.translation);
      residual[i + 3] = d[i + 3] * T(scale.rotation);
    }
    return true;
  }
};

// ---------------------------------------------------------------------------------------

Status ValidateMeasurements(std::span<const RelativePoseMeasurement> ms) {
  if (ms.empty()) return InvalidArgument("FitSE3Spline: no measurements");
  for (size_t i = 0; i < ms.size(); ++i) {
    if (!IsValidPose(ms[i].T_ref_target, 1e-4)) {
      return InvalidArgument("FitSE3Spline: measurement " + std::to_string(i) +
                             ": T_ref_target is not a valid rigid transform");
    }
    if (!ms[i].anchor_target.allFinite()) {
      return InvalidArgument("FitSE3Spline: measurement " + std::to_string(i) +
                             ": anchor_target not finite");
    }
    if (!std::isfinite(ms[i].weight) || ms[i].weight <= 0.0) {
      return InvalidArgument("FitSE3Spline: measurement " + std::to_string(i) +
                             ": weight must be finite and > 0");
    }
  }
  return Status::Ok();
}

std::unique_ptr<ceres::LossFunction> MakeLoss(const SplineFitOptions& o) {
  switch (o.loss) {
    case SplineLoss::kHuber:
      return std::make_unique<ceres::HuberLoss>(o.loss_scale);
    case SplineLoss::kCauchy:
      return std::make_unique<ceres::CauchyLoss>(o.loss_scale);
    case SplineLoss::kNone:
      break;
  }
  return nullptr;
}

ceres::Solver::Options SolverOptions(const SplineFitOptions& o, bool banded) {
  ceres::Solver::Options s;
  s.max_num_iterations = o.max_iterations;
  s.function_tolerance = o.function_tolerance;
  s.num_threads = o.num_threads;
  s.logging_type = ceres::SILENT;
  s.minimizer_progress_to_stdout = false;
  s.dense_linear_algebra_library_type = ceres::EIGEN;
  s.linear_solver_type = ceres::DENSE_QR;
  if (banded) {
    // 6 tangent dimensions per control pose, each measurement touching 4 neighbours: a
    // banded system, solved sparsely when a sparse library is available.
    s.linear_solver_type =
        ceres::IsSparseLinearAlgebraLibraryTypeAvailable(s.sparse_linear_algebra_library_type)
            ? ceres::SPARSE_NORMAL_CHOLESKY
            : ceres::DENSE_NORMAL_CHOLESKY;
  }
  return s;
}

ceres::Problem::Options ProblemOptions() {
  ceres::Problem::Options p;
  p.loss_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  p.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  return p;
}

using PoseManifold = ceres::ProductManifold<ceres::EigenQuaternionManifold, ceres::EuclideanManifold<3>>;

MeasurementError MakeError(const RelativePoseMeasurement& m, const Eigen::Vector3d& centre,
                           const SplineFitOptions& o) {
  const double sw = std::sqrt(m.weight);
  return {Inverse(ToRigid(m.T_ref_target)), m.anchor_target, centre,
          {sw / o.translation_sigma_m, sw / (o.rotation_sigma_deg * kDegToRad)}};
}

// Robust starting point: the measurement with the smallest truncated sum of squared
// normalised deviations (rotation angle, translation at each anchor) to all others.
Pose MedoidMeasurement(std::span<const RelativePoseMeasurement> ms, const SplineFitOptions& o) {
  const size_t n = ms.size();
  std::vector<Eigen::Quaterniond> q(n);
  std::vector<Eigen::Vector3d> mapped(n);  // T_j * p_j
  for (size_t j = 0; j < n; ++j) {
    q[j] = Eigen::Quaterniond(ms[j].T_ref_target.linear()).normalized();
    mapped[j] = ms[j].T_ref_target * ms[j].anchor_target;
  }
  const double inv_sr = 1.0 / (o.rotation_sigma_deg * kDegToRad);
  const double inv_st = 1.0 / o.translation_sigma_m;
  const double cap = std::pow(3.0 * std::max(1.0, o.loss_scale), 2);
  const size_t stride = std::max<size_t>(1, n / 200);  // at most ~200 hypotheses
  size_t best = 0;
  double best_cost = std::numeric_limits<double>::infinity();
  for (size_t i = 0; i < n; i += stride) {
    const Pose& H = ms[i].T_ref_target;
    double cost = 0.0;
    for (size_t j = 0; j < n && cost < best_cost; ++j) {
      const double angle = 2.0 * std::acos(std::min(1.0, std::abs(q[i].dot(q[j]))));
      const double rot = angle * inv_sr;
      const double trans = (H * ms[j].anchor_target - mapped[j]).norm() * inv_st;
      cost += ms[j].weight * std::min(cap, rot * rot + trans * trans);
    }
    if (cost < best_cost) {
      best_cost = cost;
      best = i;
    }
  }
  return ms[best].T_ref_target;
}

void CopySummary(const ceres::Solver::Summary& s, SplineFitSummary* out) {
  out->converged = s.termination_type == ceres::CONVERGENCE;
  out->iterations = static_cast<int>(s.iterations.size()) - 1;
  out->initial_cost = s.initial_cost;
  out->final_cost = s.final_cost;
  out->message = s.message;
}

// Covariance of the solved problem's blocks (see SplineCovariance): dense normal equations
// over the given parameter blocks, robust loss applied, scaled by the variance factor of the
// measurement residuals.
SplineCovariance EstimateCovariance(ceres::Problem& problem, const std::vector<double*>& blocks,
                                    const std::vector<ceres::ResidualBlockId>& measurements,
                                    const std::vector<ceres::ResidualBlockId>& priors, const Eigen::Vector3d& centre,
                                    const std::vector<TimeNs>& times) {
  SplineCovariance out;
  out.centre = centre;
  ceres::Problem::EvaluateOptions eo;
  eo.parameter_blocks = blocks;
  eo.residual_blocks = measurements;
  eo.residual_blocks.insert(eo.residual_blocks.end(), priors.begin(), priors.end());
  eo.apply_loss_function = true;
  std::vector<double> residuals;
  ceres::CRSMatrix crs;
  if (!problem.Evaluate(eo, nullptr, &residuals, nullptr, &crs)) return out;
  Eigen::MatrixXd J = Eigen::MatrixXd::Zero(crs.num_rows, crs.num_cols);
  for (int r = 0; r < crs.num_rows; ++r) {
    for (int k = crs.rows[static_cast<size_t>(r)]; k < crs.rows[static_cast<size_t>(r) + 1]; ++k) {
      J(r, crs.cols[static_cast<size_t>(k)]) = crs.values[static_cast<size_t>(k)];
    }
  }
  // Every residual block is [translation (3); rotation (3)] along the target world's axes.
  // Four variance components (the options' sigmas fix their ratios only as a first guess),
  // estimated from the measurement residuals and applied to measurement and smoothness rows
  // alike: SLAM worlds are gravity-aligned, and registration and drift err differently
  // horizontally and vertically, in tilt (observable from gravity) and in yaw (not). A few
  // rounds, each reweighting the normal equations with the previous estimate.
  const size_t n_meas = measurements.size();
  constexpr std::array<int, 6> kComponentOf = {0, 0, 1, 2, 2, 3};
  constexpr std::array<double, 4> kRowsPerMeasurement = {2, 1, 2, 1};
  const auto component = [&](Eigen::Index row) { return static_cast<size_t>(kComponentOf[static_cast<size_t>(row % 6)]); };
  std::array<double, 4> ss{}, factor{1, 1, 1, 1}, redundancy{};
  for (size_t i = 0; i < 6 * n_meas; ++i) ss[component(static_cast<Eigen::Index>(i))] += residuals[i] * residuals[i];
  Eigen::MatrixXd inv;
  bool estimated = false;
  for (int round = 0; round < 6; ++round) {
    Eigen::VectorXd w(J.rows());
    for (Eigen::Index r = 0; r < J.rows(); ++r) w(r) = 1.0 / factor[component(r)];
    const Eigen::MatrixXd A = J.transpose() * w.asDiagonal() * J;
    const Eigen::LDLT<Eigen::MatrixXd> ldlt(A);
    if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().array() > 1e-12 * std::max(1.0, A.diagonal().maxCoeff())).all()) {
      return out;
    }
    inv = ldlt.solve(Eigen::MatrixXd::Identity(A.rows(), A.cols()));
    // Hat-matrix diagonal of the measurement rows: the parameters each component uses up.
    std::array<double, 4> used{};
    for (Eigen::Index r = 0; r < static_cast<Eigen::Index>(6 * n_meas); ++r) {
      used[component(r)] += w(r) * J.row(r).dot(inv * J.row(r).transpose());
    }
    bool ok = true;
    for (size_t c = 0; c < 4; ++c) {
      redundancy[c] = kRowsPerMeasurement[c] * static_cast<double>(n_meas) - used[c];
      ok = ok && redundancy[c] >= 3.0;
    }
    if (!ok) break;
    estimated = true;
    bool stable = true;
    for (size_t c = 0; c < 4; ++c) {
      // A component whose residuals vanish (exact data) keeps a tiny positive factor.
      const double next = std::max(ss[c] / redundancy[c], 1e-12);
      stable = stable && std::abs(next / factor[c] - 1) < 0.01;
      factor[c] = next;
    }
    if (stable) break;
  }
  if (estimated) {
    // Covariance under the final weights.
    Eigen::VectorXd w(J.rows());
    for (Eigen::Index r = 0; r < J.rows(); ++r) w(r) = 1.0 / factor[component(r)];
    const Eigen::MatrixXd A = J.transpose() * w.asDiagonal() * J;
    const Eigen::LDLT<Eigen::MatrixXd> ldlt(A);
    if (ldlt.info() != Eigen::Success) return out;
    inv = ldlt.solve(Eigen::MatrixXd::Identity(A.rows(), A.cols()));
    out.component_factor = factor;
    // Pooled translation and rotation factors: the reference of the local factors.
    out.variance_factor = std::max(1e-12, (ss[0] + ss[1]) / (redundancy[0] + redundancy[1]));
    out.rotation_variance_factor = std::max(1e-12, (ss[2] + ss[3]) / (redundancy[2] + redundancy[3]));
    out.translation_redundancy = redundancy[0] + redundancy[1];
    out.rotation_redundancy = redundancy[2] + redundancy[3];
    out.redundancy = out.translation_redundancy + out.rotation_redundancy;
    out.estimated = true;
    // Serial correlation: neighbouring measurements share errors (overlapping aggregates, the
    // reference's local drift), so they are worth less than independent ones. The lag-1
    // autocorrelation rho of the time-ordered residuals inflates each component's variance
    // by (1 + rho) / (1 - rho) (the AR(1) variance inflation of a mean).
    std::vector<size_t> order(n_meas);
    for (size_t i = 0; i < n_meas; ++i) order[i] = i;
    std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return times[a] < times[b]; });
    std::array<double, 4> lag{}, zero{};
    for (size_t k = 0; k < n_meas; ++k) {
      for (size_t a = 0; a < 6; ++a) {
        const size_t c = static_cast<size_t>(kComponentOf[a]);
        const double x = residuals[6 * order[k] + a];
        zero[c] += x * x;
        if (k + 1 < n_meas) lag[c] += x * residuals[6 * order[k + 1] + a];
      }
    }
    for (size_t c = 0; c < 4; ++c) {
      const double rho = zero[c] > 0 ? std::clamp(lag[c] / zero[c], 0.0, 0.9) : 0.0;
      out.component_inflation[c] = (1.0 + rho) / (1.0 - rho);
    }
    out.translation_inflation = std::max(out.component_inflation[0], out.component_inflation[1]);
    out.rotation_inflation = std::max(out.component_inflation[2], out.component_inflation[3]);
    for (size_t i = 0; i < n_meas; ++i) {
      double t2 = 0.0, r2 = 0.0;
      for (size_t k = 0; k < 3; ++k) {
        t2 += residuals[6 * i + k] * residuals[6 * i + k];
        r2 += residuals[6 * i + 3 + k] * residuals[6 * i + 3 + k];
      }
      out.translation_residual_sq.push_back(t2 / 3.0);
      out.rotation_residual_sq.push_back(r2 / 3.0);
    }
  }
  out.control = 0.5 * (inv + inv.transpose());
  out.valid = out.control.allFinite();
  return out;
}

// Robust rigid fit in the centred parameterisation; returns D = T * A_c.
Rigid<double> SolveRigid(std::span<const RelativePoseMeasurement> ms, const Eigen::Vector3d& centre,
                         const SplineFitOptions& o, ceres::Solver::Summary* summary, int* residuals,
                         SplineCovariance* covariance, double* covariance_ms) {
  const Pose init = MedoidMeasurement(ms, o);
  const Rigid<double> init_r = ToRigid(init);
  PoseBlock block = ToBlock({init_r.q, init_r.t + init_r.q * centre});
  std::unique_ptr<ceres::LossFunction> loss = MakeLoss(o);
  PoseManifold manifold;
  ceres::Problem problem(ProblemOptions());
  std::vector<ceres::ResidualBlockId> ids;
  for (const RelativePoseMeasurement& m : ms) {
    auto* cost = new ceres::AutoDiffCostFunction<RigidMeasurementCost, 6, 7>(
        new RigidMeasurementCost{MakeError(m, centre, o)});
    ids.push_back(problem.AddResidualBlock(cost, loss.get(), block.data()));
  }
  problem.SetManifold(block.data(), &manifold);
  ceres::Solve(SolverOptions(o, false), &problem, summary);
  *residuals = problem.NumResiduals();
  std::vector<TimeNs> times;
  for (const RelativePoseMeasurement& m : ms) times.push_back(m.target_time);
  if (covariance) {
    const auto t0 = std::chrono::steady_clock::now();
    *covariance = EstimateCovariance(problem, {block.data()}, ids, {}, centre, times);
    *covariance_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  }
  return LoadBlock(block.data());
}

Pose Uncentre(const Rigid<double>& D, const Eigen::Vector3d& centre) {
  return ToPose({D.q, D.t - D.q * centre});
}

}  // namespace

// =========================================================================================
// SE3Spline

SE3Spline::SE3Spline() {
  p_.knot_times = {0};
  p_.control_poses = {Pose::Identity()};
}

SE3Spline SE3Spline::Constant(const Pose& T_ref_target, TimeNs valid_begin, TimeNs valid_end) {
  SE3Spline s;
  s.p_.knot_times = {valid_begin};
  s.p_.control_poses = {T_ref_target};
  s.p_.valid_begin = std::min(valid_begin, valid_end);
  s.p_.valid_end = std::max(valid_begin, valid_end);
  return s;
}

Result<SE3Spline> SE3Spline::FromParameters(SE3SplineParameters p) {
  const size_t m = p.control_poses.size();
  if (p.knot_times.size() != m) {
    return InvalidArgument("SE3Spline: " + std::to_string(p.knot_times.size()) + " knot times for " +
                           std::to_string(m) + " control poses");
  }
  if (m != 1 && m < 4) {
    return InvalidArgument("SE3Spline: needs 1 (constant) or >= 4 control poses, got " +
                           std::to_string(m));
  }
  for (size_t k = 0; k < m; ++k) {
    if (!IsValidPose(p.control_poses[k], 1e-6)) {
      return InvalidArgument("SE3Spline: control pose " + std::to_string(k) + " is not valid");
    }
  }
  if (p.valid_begin > p.valid_end) {
    return InvalidArgument("SE3Spline: valid_begin after valid_end");
  }
  SE3Spline s;
  if (m >= 4) {
    const TimeNs dt = p.knot_times[1] - p.knot_times[0];
    if (dt <= 0) return InvalidArgument("SE3Spline: knot times must be strictly increasing");
    for (size_t k = 1; k < m; ++k) {
      if (p.knot_times[k] - p.knot_times[k - 1] != dt) {
        return InvalidArgument("SE3Spline: knot times not uniformly spaced at index " +
                               std::to_string(k));
      }
    }
    if (p.valid_begin < p.knot_times[1] || p.valid_end > p.knot_times[m - 2]) {
      return InvalidArgument("SE3Spline: valid span not covered by the knots [knot_times[1], "
                             "knot_times[M-2]]");
    }
    s.spacing_ns_ = dt;
    s.increments_.reserve(m - 1);
    for (size_t k = 1; k < m; ++k) {
      s.increments_.push_back(
          LogT(Compose(Inverse(ToRigid(p.control_poses[k - 1])), ToRigid(p.control_poses[k]))));
    }
  }
  s.p_ = std::move(p);
  return s;
}

Pose SE3Spline::Evaluate(TimeNs t) const {
  if (p_.control_poses.size() < 4) return p_.control_poses.front();
  const TimeNs tc = std::clamp(t, p_.valid_begin, p_.valid_end);
  const int num_segments = static_cast<int>(p_.control_poses.size()) - 3;
  const SegmentPosition pos = Locate(tc, p_.knot_times[1], spacing_ns_, num_segments);
  const std::array<double, 3> b = CumulativeBasis(pos.u);
  Rigid<double> X = ToRigid(p_.control_poses[pos.segment]);
  for (int j = 1; j < 4; ++j) {
    X = Compose(X, ExpT<double>(b[j - 1] * increments_[pos.segment + j - 1]));
  }
  return ToPose(X);
}

// =========================================================================================
// Fit

Status SplineFitOptions::Validate() const {
  auto positive = [](double v) { return std::isfinite(v) && v > 0.0; };
  if (!(std::isfinite(knot_spacing_s) && knot_spacing_s >= 0.0))
    return InvalidArgument("SplineFitOptions.knot_spacing_s must be >= 0 (0 = automatic)");
  if (!positive(min_knot_spacing_s))
    return InvalidArgument("SplineFitOptions.min_knot_spacing_s must be > 0");
  if (max_control_poses < 4)
    return InvalidArgument("SplineFitOptions.max_control_poses must be >= 4");
  if (!positive(rotation_sigma_deg))
    return InvalidArgument("SplineFitOptions.rotation_sigma_deg must be > 0");
  if (!positive(translation_sigma_m))
    return InvalidArgument("SplineFitOptions.translation_sigma_m must be > 0");
  if (loss != SplineLoss::kNone && !positive(loss_scale))
    return InvalidArgument("SplineFitOptions.loss_scale must be > 0");
  if (!(std::isfinite(smoothness_weight) && smoothness_weight >= 0.0))
    return InvalidArgument("SplineFitOptions.smoothness_weight must be >= 0");
  if (max_iterations < 1) return InvalidArgument("SplineFitOptions.max_iterations must be >= 1");
  if (!positive(function_tolerance))
    return InvalidArgument("SplineFitOptions.function_tolerance must be > 0");
  if (num_threads < 1) return InvalidArgument("SplineFitOptions.num_threads must be >= 1");
  return Status::Ok();
}

Result<SplineFitResult> FitSE3Spline(std::span<const RelativePoseMeasurement> ms,
                                     const SplineFitOptions& o) {
  const auto start = std::chrono::steady_clock::now();
  VLMA_RETURN_IF_ERROR(o.Validate());
  VLMA_RETURN_IF_ERROR(ValidateMeasurements(ms));

  TimeNs t_min = ms.front().target_time, t_max = ms.front().target_time;
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  double wsum = 0.0;
  for (const RelativePoseMeasurement& m : ms) {
    t_min = std::min(t_min, m.target_time);
    t_max = std::max(t_max, m.target_time);
    centre += m.weight * m.anchor_target;
    wsum += m.weight;
  }
  centre /= wsum;

  SplineFitResult result;
  SplineFitSummary& summary = result.summary;
  summary.num_measurements = static_cast<int>(ms.size());

  ceres::Solver::Summary rigid_summary;
  int rigid_residuals = 0;
  const bool constant = o.mode == SplineMode::kRigid || t_min == t_max;
  SplineCovariance rigid_covariance;
  double rigid_covariance_ms = 0.0;
  const Rigid<double> rigid = SolveRigid(ms, centre, o, &rigid_summary, &rigid_residuals,
                                         constant && o.compute_covariance ? &rigid_covariance : nullptr,
                                         &rigid_covariance_ms);
  summary.rigid_init_iterations = static_cast<int>(rigid_summary.iterations.size()) - 1;

  if (constant) {
    result.covariance = rigid_covariance;
    summary.covariance_ms = rigid_covariance_ms;
    summary.degenerate_to_constant = o.mode == SplineMode::kSpline;
    CopySummary(rigid_summary, &summary);
    summary.num_residuals = rigid_residuals;
    summary.num_control_poses = 1;
    result.spline = SE3Spline::Constant(Uncentre(rigid, centre), t_min, t_max);
  } else {
    // Knots: uniform spacing, covering [t_min, t_min + S * dt] >= [t_min, t_max].
    const double span_s = ToSeconds(t_max - t_min);
    const double spacing_s =
        o.knot_spacing_s > 0.0
            ? o.knot_spacing_s
            : std::max(o.min_knot_spacing_s, span_s / (static_cast<double>(ms.size()) / 2.0));
    const TimeNs dt = std::max<TimeNs>(1, static_cast<TimeNs>(std::llround(spacing_s * 1e9)));
    const TimeNs span_ns = t_max - t_min;
    const long long segments = std::max<long long>(1, (span_ns + dt - 1) / dt);
    if (segments + 3 > o.max_control_poses) {
      return InvalidArgument("FitSE3Spline: knot spacing " + std::to_string(spacing_s) +
                             " s over " + std::to_string(span_s) + " s needs " +
                             std::to_string(segments + 3) + " control poses (max_control_poses " +
                             std::to_string(o.max_control_poses) + ")");
    }
    const int num_segments = static_cast<int>(segments);
    const int num_control = num_segments + 3;
    const TimeNs tau1 = t_min;

    std::vector<PoseBlock> blocks(num_control, ToBlock(rigid));
    std::unique_ptr<ceres::LossFunction> loss = MakeLoss(o);
    PoseManifold manifold;
    ceres::Problem problem(ProblemOptions());
    std::vector<ceres::ResidualBlockId> measurement_ids, prior_ids;
    for (const RelativePoseMeasurement& m : ms) {
      const SegmentPosition pos = Locate(m.target_time, tau1, dt, num_segments);
      auto* cost = new ceres::AutoDiffCostFunction<SplineMeasurementCost, 6, 7, 7, 7, 7>(
          new SplineMeasurementCost{MakeError(m, centre, o), CumulativeBasis(pos.u)});
      const int s = pos.segment;
      measurement_ids.push_back(problem.AddResidualBlock(cost, loss.get(), blocks[s].data(), blocks[s + 1].data(),
                                                         blocks[s + 2].data(), blocks[s + 3].data()));
    }
    const ResidualScale smooth_scale{1.0 / o.translation_sigma_m,
                                     1.0 / (o.rotation_sigma_deg * kDegToRad)};
    auto scaled = [&](double w) {
      const double sw = std::sqrt(w);
      return ResidualScale{sw * smooth_scale.translation, sw * smooth_scale.rotation};
    };
    const double velocity_weight =
        o.smoothness == SplineSmoothness::kVelocity       ? o.smoothness_weight
        : o.smoothness == SplineSmoothness::kAcceleration ? 1e-4 * o.smoothness_weight
                                                          : 0.0;
    if (velocity_weight > 0.0) {
      for (int k = 1; k < num_control; ++k) {
        prior_ids.push_back(problem.AddResidualBlock(new ceres::AutoDiffCostFunction<VelocityCost, 6, 7, 7>(
                                                         new VelocityCost{scaled(velocity_weight)}),
                                                     nullptr, blocks[k - 1].data(), blocks[k].data()));
      }
    }
    if (o.smoothness == SplineSmoothness::kAcceleration && o.smoothness_weight > 0.0) {
      for (int k = 1; k + 1 < num_control; ++k) {
        prior_ids.push_back(problem.AddResidualBlock(new ceres::AutoDiffCostFunction<AccelerationCost, 6, 7, 7, 7>(
                                                         new AccelerationCost{scaled(o.smoothness_weight)}),
                                                     nullptr, blocks[k - 1].data(), blocks[k].data(),
                                                     blocks[k + 1].data()));
      }
    }
    for (PoseBlock& b : blocks) problem.SetManifold(b.data(), &manifold);

    ceres::Solver::Summary solve_summary;
    ceres::Solve(SolverOptions(o, true), &problem, &solve_summary);
    CopySummary(solve_summary, &summary);
    if (o.compute_covariance) {
      const auto t_cov = std::chrono::steady_clock::now();
      std::vector<double*> params;
      for (PoseBlock& b : blocks) params.push_back(b.data());
      std::vector<TimeNs> times;
      for (const RelativePoseMeasurement& m : ms) times.push_back(m.target_time);
      result.covariance = EstimateCovariance(problem, params, measurement_ids, prior_ids, centre, times);
      result.covariance.local_bandwidth_s = 2.0 * ToSeconds(dt);
      summary.covariance_ms =
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_cov).count();
    }
    summary.num_residuals = problem.NumResiduals();
    summary.num_control_poses = num_control;
    summary.knot_spacing_s = ToSeconds(dt);

    SE3SplineParameters params;
    params.valid_begin = t_min;
    params.valid_end = t_max;
    for (int k = 0; k < num_control; ++k) {
      params.knot_times.push_back(tau1 + static_cast<TimeNs>(k - 1) * dt);
      params.control_poses.push_back(Uncentre(LoadBlock(blocks[k].data()), centre));
    }
    Result<SE3Spline> spline = SE3Spline::FromParameters(std::move(params));
    if (!spline.ok()) return spline.status().WithContext("FitSE3Spline");
    result.spline = std::move(spline).value();
  }

  result.rotation_residual_deg.reserve(ms.size());
  result.translation_residual_m.reserve(ms.size());
  for (const RelativePoseMeasurement& m : ms) {
    const Pose T = result.spline.Evaluate(m.target_time);
    result.rotation_residual_deg.push_back(
        LogSO3(m.T_ref_target.linear().transpose() * T.linear()).norm() * kRadToDeg);
    result.translation_residual_m.push_back(
        (T * m.anchor_target - m.T_ref_target * m.anchor_target).norm());
  }
  result.covariance.measurement_sigma_m = o.translation_sigma_m;
  result.covariance.measurement_sigma_rad = o.rotation_sigma_deg * kDegToRad;
  if (!result.covariance.translation_residual_sq.empty()) {
    for (const RelativePoseMeasurement& m : ms) result.covariance.residual_times.push_back(m.target_time);
  }
  if (result.covariance.valid && !result.spline.is_constant()) {
    // RMS rate of change of the curve over its span, for the extrapolation term.
    const TimeNs h = std::max<TimeNs>(1, std::min<TimeNs>(500'000'000, (t_max - t_min) / 4));
    double sum_t = 0.0, sum_r = 0.0;
    for (const RelativePoseMeasurement& m : ms) {
      const TimeNs a = std::max(t_min, m.target_time - h), b = std::min(t_max, m.target_time + h);
      if (b <= a) continue;
      const Pose Ta = result.spline.Evaluate(a), Tb = result.spline.Evaluate(b);
      const double dt_s = ToSeconds(b - a);
      sum_t += std::pow((Tb * m.anchor_target - Ta * m.anchor_target).norm() / dt_s, 2);
      sum_r += std::pow(LogSO3(Tb.linear() * Ta.linear().transpose()).norm() / dt_s, 2);
    }
    result.covariance.drift_rate_m_per_s = std::sqrt(sum_t / static_cast<double>(ms.size()));
    result.covariance.drift_rate_rad_per_s = std::sqrt(sum_r / static_cast<double>(ms.size()));
  }
  summary.time_ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  return result;
}

namespace {

/// Value of a spline segment from its four control poses (as SE3Spline::Evaluate).
Rigid<double> SegmentValue(const std::array<Rigid<double>, 4>& C, const std::array<double, 3>& b) {
  Rigid<double> X = C[0];
  for (int j = 1; j < 4; ++j) X = Compose(X, ExpT<double>(b[static_cast<size_t>(j - 1)] * LogT(Compose(Inverse(C[static_cast<size_t>(j - 1)]), C[static_cast<size_t>(j)]))));
  return X;
}

}  // namespace

double SplineCovariance::LocalVarianceFactor(TimeNs t, bool rotation) const {
  const double global = rotation ? rotation_variance_factor : variance_factor;
  const std::vector<double>& sq = rotation ? rotation_residual_sq : translation_residual_sq;
  if (!estimated || sq.empty() || sq.size() != residual_times.size()) return global;
  const double correction = 3.0 * static_cast<double>(sq.size()) / std::max(1.0, rotation ? rotation_redundancy : translation_redundancy);
  double sum = global, weight = 1.0;
  for (size_t i = 0; i < sq.size(); ++i) {
    const double z = ToSeconds(t - residual_times[i]) / std::max(1e-3, local_bandwidth_s);
    const double w = std::exp(-0.5 * z * z);
    sum += w * sq[i] * correction;
    weight += w;
  }
  return sum / weight;
}

Eigen::Matrix<double, 6, 6> PoseCovariance(const SE3Spline& spline, const SplineCovariance& cov, TimeNs t,
                                           const Pose& T_target_body) {
  Eigen::Matrix<double, 6, 6> out = Eigen::Matrix<double, 6, 6>::Zero();
  const auto& p = spline.parameters();
  const int m = static_cast<int>(p.control_poses.size());
  if (!cov.valid || cov.control.rows() != 6 * m) return out;
  // The control blocks involved and the local basis.
  int first = 0, count = 1;
  std::array<double, 3> basis{};
  if (m >= 4) {
    const TimeNs tc = std::clamp(t, p.valid_begin, p.valid_end);
    const SegmentPosition pos = Locate(tc, p.knot_times[1], spline.knot_spacing_ns(), m - 3);
    first = pos.segment;
    count = 4;
    basis = CumulativeBasis(pos.u);
  }
  const Rigid<double> body = ToRigid(T_target_body);
  std::vector<PoseBlock> D(static_cast<size_t>(count));
  for (int k = 0; k < count; ++k) {
    const Rigid<double> C = ToRigid(p.control_poses[static_cast<size_t>(first + k)]);
    D[static_cast<size_t>(k)] = ToBlock({C.q, C.t + C.q * cov.centre});
  }
  const auto value = [&](const std::vector<PoseBlock>& blocks) {
    std::array<Rigid<double>, 4> C;
    for (int k = 0; k < count; ++k) {
      const Rigid<double> d = LoadBlock(blocks[static_cast<size_t>(k)].data());
      C[static_cast<size_t>(k)] = {d.q, d.t - d.q * cov.centre};
    }
    const Rigid<double> T = count == 1 ? C[0] : SegmentValue(C, basis);
    return Compose(T, body);
  };
  const Rigid<double> X0 = value(D);
  const PoseManifold manifold;
  constexpr double kStep = 1e-6;
  Eigen::MatrixXd J(6, 6 * count);
  for (int c = 0; c < 6 * count; ++c) {
    Rigid<double> X[2];
    for (int side = 0; side < 2; ++side) {
      std::vector<PoseBlock> moved = D;
      double delta[6] = {0, 0, 0, 0, 0, 0};
      delta[c % 6] = side == 0 ? kStep : -kStep;
      PoseBlock plus{};
      manifold.Plus(D[static_cast<size_t>(c / 6)].data(), delta, plus.data());
      moved[static_cast<size_t>(c / 6)] = plus;
      X[side] = value(moved);
    }
    J.block<3, 1>(0, c) = (X[0].t - X[1].t) / (2 * kStep);
    const Eigen::Matrix3d dR = (X[0].q * X[1].q.conjugate()).normalized().toRotationMatrix();
    J.block<3, 1>(3, c) = LogSO3(dR) / (2 * kStep);
  }
  (void)X0;
  out = J * cov.control.block(6 * first, 6 * first, 6 * count, 6 * count) * J.transpose();
  // Local quality: scale the position and rotation parts by the local / global factors and
  // each axis by its component's serial-correlation inflation (the frame's z is the target
  // world's: both worlds are gravity-aligned).
  constexpr std::array<size_t, 6> kComponentOfAxis = {0, 0, 1, 2, 2, 3};
  const double local_t = cov.LocalVarianceFactor(t, false) / std::max(1e-300, cov.variance_factor);
  const double local_r = cov.LocalVarianceFactor(t, true) / std::max(1e-300, cov.rotation_variance_factor);
  Eigen::Matrix<double, 6, 1> d;
  for (int k = 0; k < 6; ++k) {
    d(k) = std::sqrt(cov.component_inflation[kComponentOfAxis[static_cast<size_t>(k)]] * (k < 3 ? local_t : local_r));
  }
  // (into a temporary: diagonal products are lazy and would read `out` while writing it)
  const Eigen::Matrix<double, 6, 6> symmetric = 0.5 * (out + out.transpose());
  out = d.asDiagonal() * symmetric * d.asDiagonal();
  // Floor: the local accuracy of one registration, per axis. Neighbouring registrations share
  // much of their error (overlapping aggregates, the reference's local drift), and a slowly
  // varying error is indistinguishable from drift, so averaging them cannot beat one of them.
  if (cov.estimated) {
    for (int k = 0; k < 6; ++k) {
      const double sigma2 = k < 3 ? std::pow(cov.measurement_sigma_m, 2) : std::pow(cov.measurement_sigma_rad, 2);
      const double floor =
          (k < 3 ? local_t : local_r) * cov.component_factor[kComponentOfAxis[static_cast<size_t>(k)]] * sigma2;
      out(k, k) += std::max(0.0, floor - out(k, k));
    }
  }
  // Outside the measured span the curve is constant; the relative transform is not.
  const TimeNs beyond = t < p.valid_begin ? p.valid_begin - t : t > p.valid_end ? t - p.valid_end : 0;
  if (beyond > 0) {
    const double dt_s = ToSeconds(beyond);
    out.topLeftCorner<3, 3>().diagonal().array() += std::pow(cov.drift_rate_m_per_s * dt_s, 2);
    out.bottomRightCorner<3, 3>().diagonal().array() += std::pow(cov.drift_rate_rad_per_s * dt_s, 2);
  }
  return out;
}

}  // namespace vlma
