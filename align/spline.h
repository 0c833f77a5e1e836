#pragma once
/// Uniform cumulative cubic B-spline on SE(3) for relative trajectories T_ref_target(t)
/// (maps target-world points into the reference world at target time t), and its robust
/// least-squares fit to relative pose measurements.
///
/// Curve (Lovegrove et al. 2013, Sommer et al. 2020): control poses C_0..C_{M-1} with
/// uniform knot spacing dt; control pose k has knot time tau_k = tau_0 + k * dt. Segment s
/// (s = 0..M-4) covers [tau_{s+1}, tau_{s+2}] and, with u = (t - tau_{s+1}) / dt in [0, 1],
///   T(t) = C_s * exp(B1(u) * W_{s+1}) * exp(B2(u) * W_{s+2}) * exp(B3(u) * W_{s+3}),
///   W_k = log(C_{k-1}^{-1} C_k)   (core/se3.h conventions: tangent = [rho; phi]),
///   B1 = (5 + 3u - 3u^2 + u^3) / 6,  B2 = (1 + 3u + 3u^2 - 2u^3) / 6,  B3 = u^3 / 6.
/// The curve is C2-smooth; it approximates (does not interpolate) the control poses.
/// A spline with a single control pose is constant (rigid mode).
///
/// Evaluate(t) is defined for every t: t is first clamped to the valid span
/// [valid_begin, valid_end] (the first and last measurement time of the fit), so outside
/// the measured span the value at the nearest end of the span is returned, never an
/// extrapolation or an uninitialised transform.
///
/// Thread safety: SE3Spline is an immutable value type; const methods are thread-safe.
/// FitSE3Spline is reentrant (each call owns its Ceres problem).

#include <array>
#include <span>
#include <string>
#include <vector>

#include <cmath>

#include <Eigen/Core>

#include "align/relative_filter.h"  // RelativePoseMeasurement
#include "core/status.h"
#include "core/types.h"

namespace vlma {

/// Stored form of a spline: enough to rebuild it exactly (SE3Spline::FromParameters).
struct SE3SplineParameters {
  std::vector<TimeNs> knot_times;   ///< one per control pose, uniformly spaced, ns
  std::vector<Pose> control_poses;  ///< T_ref_target control poses (1 = constant, or >= 4)
  TimeNs valid_begin = 0;  ///< Evaluate clamps t into [valid_begin, valid_end], ns
  TimeNs valid_end = 0;
};

class SE3Spline {
 public:
  /// Identity everywhere (valid span [0, 0]).
  SE3Spline();
  /// Constant spline (rigid transform); knot_times = {valid_begin}.
  static SE3Spline Constant(const Pose& T_ref_target, TimeNs valid_begin = 0,
                            TimeNs valid_end = 0);
  /// Rebuilds a spline. INVALID_ARGUMENT unless: sizes match; 1 or >= 4 control poses;
  /// knot times strictly increasing with exactly uniform spacing (for >= 4);
  /// valid_begin <= valid_end, and for >= 4 control poses
  /// [valid_begin, valid_end] within [knot_times[1], knot_times[M-2]]; poses valid.
  static Result<SE3Spline> FromParameters(SE3SplineParameters parameters);

  /// T_ref_target at target time t (ns), clamped to the valid span.
  Pose Evaluate(TimeNs t) const;

  bool is_constant() const { return p_.control_poses.size() == 1; }
  const SE3SplineParameters& parameters() const { return p_; }
  size_t num_control_poses() const { return p_.control_poses.size(); }
  TimeNs valid_begin() const { return p_.valid_begin; }
  TimeNs valid_end() const { return p_.valid_end; }
  /// Knot spacing, ns (0 for a constant spline).
  TimeNs knot_spacing_ns() const { return spacing_ns_; }

 private:
  SE3SplineParameters p_;
  TimeNs spacing_ns_ = 0;
  std::vector<Vector6d> increments_;  ///< W_k = log(C_{k-1}^{-1} C_k), k = 1..M-1 (index k-1)
};

enum class SplineMode {
  kSpline,  ///< non-rigid: cubic B-spline over time
  kRigid,   ///< one transform for the whole span (robust fit of a single pose)
};

enum class SplineLoss { kNone, kHuber, kCauchy };

enum class SplineSmoothness {
  kNone,
  kVelocity,      ///< penalises W_k (change between consecutive control poses)
  kAcceleration,  ///< penalises W_{k+1} - W_k (change of that change): drift at a constant
                  ///< rate is free, wiggles are not
};

struct SplineFitOptions {
  SplineMode mode = SplineMode::kSpline;
  /// > 0: knot spacing in seconds. 0: automatic, max(min_knot_spacing_s, span / (n / 2))
  /// for n measurements spanning `span` seconds.
  double knot_spacing_s = 0.0;
  double min_knot_spacing_s = 2.0;  ///< lower bound of the automatic spacing, seconds
  int max_control_poses = 10000;    ///< INVALID_ARGUMENT if the spacing would need more

  /// Measurement noise: residuals are divided by these (then multiplied by sqrt(weight)).
  double rotation_sigma_deg = 1.0;    ///< degrees
  double translation_sigma_m = 0.2;   ///< metres, at the measurement's anchor point
  SplineLoss loss = SplineLoss::kCauchy;
  double loss_scale = 3.0;  ///< in units of the sigma-normalised residual norm

  SplineSmoothness smoothness = SplineSmoothness::kAcceleration;
  /// Dimensionless: one sigma of change per knot costs as much as one sigma of misfit of one
  /// measurement times this weight. With kAcceleration a small velocity term
  /// (1e-4 * smoothness_weight) is added so that knots without data stay determined.
  double smoothness_weight = 1.0;

  int max_iterations = 100;         ///< Ceres iterations per solve
  double function_tolerance = 1e-10;
  int num_threads = 1;
  /// Estimate the fit's uncertainty (SplineFitResult::covariance). Off by default here; the
  /// pipeline turns it on for its final fit (PipelineOptions::pose_covariance).
  bool compute_covariance = false;

  /// OK, or INVALID_ARGUMENT naming the offending field.
  Status Validate() const;
};

struct SplineFitSummary {
  bool converged = false;    ///< Ceres reported convergence for the final solve
  int iterations = 0;        ///< Ceres iterations of the final solve
  int rigid_init_iterations = 0;  ///< iterations of the rigid initialisation solve
  double initial_cost = 0.0;  ///< Ceres cost (0.5 * sum of robustified squares) before/after
  double final_cost = 0.0;
  int num_residuals = 0;       ///< scalar residuals of the final problem
  int num_measurements = 0;
  int num_control_poses = 0;
  double knot_spacing_s = 0.0;  ///< 0 for a constant result
  bool degenerate_to_constant = false;  ///< spline mode, but all measurements at one time
  double time_ms = 0.0;         ///< wall time of the whole fit
  double covariance_ms = 0.0;   ///< of which the covariance (compute_covariance)
  std::string message;          ///< Ceres' termination message of the final solve
};

/// The uncertainty of a fitted spline (FitSE3Spline with compute_covariance): the covariance
/// of its control poses from the fit's normal equations (measurements and smoothness terms,
/// robust loss applied, at the solution), with the measurement noise estimated from the data:
/// the options' sigmas are only relative weights. Four variance components (every residual is
/// [translation (3); rotation (3)] along the target world's axes, sigma-normalised; SLAM
/// worlds are gravity-aligned, so horizontal x y, vertical z, tilt rx ry and yaw rz err
/// differently) are estimated from the measurement residuals r_c of their k_c rows per
/// measurement (2, 1, 2, 1),
///   sigma_c^2 = sum r_c^2 / (k_c n - p_c),   p_c = sum over those rows of the hat matrix
/// diagonal (the parameters the component uses up), iterated with the normal equations
/// reweighted by 1 / sigma_c^2 (a simplified Foerstner / Helmert variance component
/// estimation; smoothness rows reweighted alike). With too few measurements to estimate them
/// (3 n - p_c < 3) the options' sigmas are taken as they are (estimated = false).
/// The measurements' quality varies along a session (a stretch matched against two passes of
/// a drifting reference disagrees with itself), so PoseCovariance scales the position and
/// rotation parts by local factors: the kernel-weighted mean of the measurements' squared
/// residuals near t (Gaussian kernel, sigma = local_bandwidth_s = 2 knot spacings, the global
/// factor counted as one measurement), times the redundancy correction 3 n / (3 n - p_c),
/// times the serial-correlation inflation (1 + rho) / (1 - rho) of each axis' component. Its
/// diagonal is floored at the local accuracy of one registration (local / global factor x
/// the axis' component factor x the options' sigma^2): neighbouring registrations share much of their error (overlapping
/// aggregates, the reference's local drift), and an error that varies slowly is
/// indistinguishable from drift, so averaging them cannot beat one of them.
/// Outside the measured span the curve is held at its end value while the true relative
/// transform keeps drifting: PoseCovariance adds (v dt)^2 per axis there, v = the curve's RMS
/// rate of change over its span (translation at the measurement anchors, and rotation).
struct SplineCovariance {
  bool valid = false;
  /// 6M x 6M, over each control pose's tangent in the fit's centred parameterisation
  /// (D_k = C_k * translation(centre); Ceres' EigenQuaternion x Euclidean3 tangent).
  Eigen::MatrixXd control;
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();  ///< target-world centroid of the anchors, m
  /// sigma_c^2 of the four components: horizontal translation (x, y), vertical (z), tilt
  /// (rotation about x, y), yaw (about z), along the target world's axes.
  std::array<double, 4> component_factor{1.0, 1.0, 1.0, 1.0};
  double variance_factor = 1.0;           ///< pooled sigma_c^2 of the translation components
  double rotation_variance_factor = 1.0;  ///< ... of the rotation components
  bool estimated = false;                 ///< the factors came from the residuals
  double redundancy = 0.0;                ///< 6 n - p_eff over both components
  double translation_redundancy = 0.0, rotation_redundancy = 0.0;
  double drift_rate_m_per_s = 0.0;    ///< v of the extrapolation term, translation
  double drift_rate_rad_per_s = 0.0;  ///< rotation
  /// Per measurement: its time and mean squared normalised residual per component.
  std::vector<TimeNs> residual_times;
  std::vector<double> translation_residual_sq, rotation_residual_sq;
  double local_bandwidth_s = 4.0;     ///< kernel sigma of the local factors, seconds
  /// (1 + rho) / (1 - rho) from the lag-1 autocorrelation rho (clamped to [0, 0.9]) of the
  /// time-ordered residuals, per component: correlated neighbours are not independent.
  std::array<double, 4> component_inflation{1.0, 1.0, 1.0, 1.0};  ///< per component, as component_factor
  double translation_inflation = 1.0, rotation_inflation = 1.0;  ///< the larger of their components' 
  /// The options' measurement sigmas (m, rad): with a local factor, one registration's
  /// accuracy, the floor of PoseCovariance's diagonal.
  double measurement_sigma_m = 0.2, measurement_sigma_rad = 1.0 * M_PI / 180.0;

  /// The variance factor of one component at target time t (see above).
  double LocalVarianceFactor(TimeNs t, bool rotation) const;
};

/// Covariance of the pose T_ref_body(t) = spline(t) * T_target_body (e.g. an aligned lidar
/// pose, T_target_body = the target's T_world_lidar(t)), 6x6 over [position of the body in
/// the reference frame (m); rotation (rad, reference-frame axes, left perturbation
/// R_true = Exp(dtheta) R)]. Zero when the covariance is not valid.
Eigen::Matrix<double, 6, 6> PoseCovariance(const SE3Spline& spline, const SplineCovariance& covariance, TimeNs t,
                                           const Pose& T_target_body);

struct SplineFitResult {
  SE3Spline spline;
  SplineFitSummary summary;
  SplineCovariance covariance;  ///< when options.compute_covariance
  /// Per measurement, deviation of the fitted curve at its time (at its anchor):
  /// degrees and metres.
  std::vector<double> rotation_residual_deg;
  std::vector<double> translation_residual_m;
};

/// Fits a spline (or a rigid transform) to the measurements (any order; times may repeat).
/// The valid span is [min target_time, max target_time]. INVALID_ARGUMENT for invalid
/// options, no measurements, or an invalid measurement (naming its index).
Result<SplineFitResult> FitSE3Spline(std::span<const RelativePoseMeasurement> measurements,
                                     const SplineFitOptions& options = {});

}  // namespace vlma
