#pragma once
/// Generalized-ICP (Segal, Haehnel, Thrun, RSS 2009): plane-to-plane ICP in which every
/// point carries a covariance estimated from its k nearest neighbours and regularised to a
/// plane (eigenvalues 1, 1, eps). Each iteration pairs every transformed source point with
/// its nearest target point (KD-tree, within max_correspondence_distance) and minimises
///   sum_i  e_i^T (C_t,j + R C_s,i R^T)^-1 e_i,   e_i = T_target_source * p_i - q_j
/// by Gauss-Newton or Levenberg-Marquardt on SE(3) with the right perturbation
/// T <- T * ExpSE3(xi), xi = [rho (m); phi (rad)] in the source frame (core/se3.h order;
/// solved internally in the equivalent left form ExpSE3(Ad(T) xi) * T).
/// The Mahalanobis matrices are held fixed within an iteration (as in Segal et al.).
///
/// Frames: T_target_source maps source-frame points into the target frame (metres).
/// Threads: the heavy loops (covariances, correspondences, normal equations) run on
/// `num_threads` OpenMP threads. Sums are formed per fixed block of points and added in a
/// fixed order, so results are identical for any thread count. An alignment runs about
/// eight short parallel loops; when other CPU-bound processes share the cores, libgomp's
/// default spin-waiting can cost a scheduler slice (~12 ms) per loop, so run such
/// deployments with OMP_WAIT_POLICY=passive (measured: 2 threads 76 -> 31 ms under load).
/// Nothing here asserts on user input: bad options or clouds give INVALID_ARGUMENT naming
/// the problem.

#include <cstddef>
#include <vector>

#include <Eigen/Core>

#include "align/kdtree.h"
#include "core/status.h"
#include "core/types.h"
#include "io/pointcloud.h"

namespace vlma {

class GaussianVoxelMap;  // align/gaussian_voxels.h

enum class GicpSolver {
  kGaussNewton,          ///< plain GN step each iteration
  /// Damped step (H + lambda I), accepted only if it lowers the Gauss-Newton model cost
  /// (the pairs and Mahalanobis matrices of the last linearisation); else lambda *= 10.
  kLevenbergMarquardt,
};

struct GicpOptions {
  int max_iterations = 50;                  ///< outer iterations (each re-pairs points), >= 1
  double max_correspondence_distance = 1.0; ///< m; farther pairs are ignored, > 0
  /// k for the covariances, in [3, 100]. 10 rather than PCL's 20: on the real outdoor pair
  /// (voxel 0.1-0.25 m) k = 20 planes put the GICP optimum 0.4-0.7 deg off in roll (PCL's
  /// GICP finds the same optimum when it runs to convergence); k = 10 lands within 0.1 deg
  /// of the reference at 0.1-0.2 m voxels (0.33 deg at 0.25 m), with better point fit.
  int num_neighbors = 10;
  double covariance_epsilon = 1e-3;         ///< plane thickness eigenvalue, in (0, 1]
  double rotation_epsilon = 1e-4;           ///< rad; converged when |update phi| < this ...
  double translation_epsilon = 1e-4;        ///< m;   ... and |update rho| < this (both >= 0)
  GicpSolver solver = GicpSolver::kLevenbergMarquardt;
  double lm_initial_lambda = 1e-4;          ///< LM damping added to the Hessian diagonal, > 0
  int lm_max_inner_iterations = 10;         ///< LM tries per iteration (each re-pairs), >= 1
  int num_threads = 2;                      ///< OpenMP threads, in [1, 256]

  /// INVALID_ARGUMENT naming the first bad field and its value.
  Status Validate() const;
};

struct GicpResult {
  Pose T_target_source = Pose::Identity();  ///< estimate (metres)
  /// The update fell below both epsilons (or, with LM, no damped step lowered the cost)
  /// before max_iterations.
  bool converged = false;
  int iterations = 0;          ///< outer iterations run
  size_t num_correspondences = 0;  ///< pairs within max_correspondence_distance
  double fitness = 0.0;        ///< mean squared distance of those pairs, m^2
  double inlier_ratio = 0.0;   ///< num_correspondences / source points
  double cost = 0.0;           ///< GICP objective sum e^T M e (covariance-weighted, unitless)
  double time_ms = 0.0;        ///< wall time of the call, including any preprocessing
  /// Gauss-Newton Hessian sum J^T M J of the objective w.r.t. xi = [rho; phi] (right
  /// perturbation, source frame). The plane covariances are normalised (1, 1, eps), so it
  /// is an information matrix up to the unknown noise scale: use it for relative
  /// uncertainty/degeneracy, or scale by 1/sigma^2 (sigma in m) for metric information.
  Eigen::Matrix<double, 6, 6> information = Eigen::Matrix<double, 6, 6>::Zero();
  /// The statistics above (correspondences, fitness, inlier_ratio, cost, information) are
  /// evaluated at the last linearisation point, which differs from T_target_source by the
  /// last update (below the epsilons when converged).
};

/// A cloud preprocessed for GICP: owns its points, a KD-tree over them and one plane
/// covariance per point. Every covariance is regularised to eigenvalues (1, 1, eps), i.e.
/// C_i = I - (1 - eps) n_i n_i^T, so only the unit normals n_i are stored.
/// Immutable after creation; all const members are thread-safe, so one instance can serve
/// as the target (or source) of many concurrent alignments.
class GicpCloud {
 public:
  /// Builds the KD-tree and the covariances using options.num_neighbors,
  /// options.covariance_epsilon and options.num_threads. Non-finite points are dropped
  /// (indices then refer to the remaining points, in input order).
  /// INVALID_ARGUMENT for bad options or fewer than num_neighbors finite points.
  static Result<GicpCloud> Create(const PointCloud& cloud, const GicpOptions& options = {});
  static Result<GicpCloud> Create(std::vector<Eigen::Vector3f> points,
                                  const GicpOptions& options = {});

  size_t size() const { return tree_.size(); }
  const std::vector<Eigen::Vector3f>& points() const { return tree_.points(); }
  const KdTree& tree() const { return tree_; }
  /// normals()[i]: unit direction of least spread of the neighbourhood of points()[i].
  const std::vector<Eigen::Vector3f>& normals() const { return normals_; }
  double covariance_epsilon() const { return epsilon_; }
  /// C_i = U diag(1, 1, eps) U^T (unitless shape; the scale cancels in GICP).
  Eigen::Matrix3d covariance(size_t i) const;

 private:
  GicpCloud() = default;
  KdTree tree_;
  std::vector<Eigen::Vector3f> normals_;
  double epsilon_ = 1e-3;
};

/// The preprocessed fixed cloud of an alignment (any GicpCloud can be a target).
using GicpTarget = GicpCloud;

/// Aligns a preprocessed source to a preprocessed target from T_target_source_guess.
/// The options' covariance fields are ignored here (the clouds carry their covariances).
/// INVALID_ARGUMENT for bad options, an invalid guess, or empty clouds; FAILED_PRECONDITION
/// when fewer than 6 pairs lie within max_correspondence_distance (no overlap).
/// Not converging within max_iterations is not an error: check result.converged.
Result<GicpResult> AlignGicp(const GicpCloud& target, const GicpCloud& source,
                             const Pose& T_target_source_guess, const GicpOptions& options);
/// As above; builds the source covariances first (time included in time_ms).
Result<GicpResult> AlignGicp(const GicpTarget& target, const PointCloud& source,
                             const Pose& T_target_source_guess, const GicpOptions& options);
/// As above; preprocesses both clouds first (time included in time_ms).
Result<GicpResult> AlignGicp(const PointCloud& target, const PointCloud& source,
                             const Pose& T_target_source_guess, const GicpOptions& options);
/// Voxelized GICP (VGICP; align/gaussian_voxels.h): the first form with per-voxel Gaussians
/// as the target; each source point pairs with the voxel containing it (if that voxel's mean
/// lies within max_correspondence_distance) instead of its nearest target point.
Result<GicpResult> AlignVgicp(const GaussianVoxelMap& target, const GicpCloud& source,
                              const Pose& T_target_source_guess, const GicpOptions& options);

struct FitnessReport {
  double mean_distance = 0.0;  ///< m, over the inliers (0 when there are none)
  double inlier_ratio = 0.0;   ///< inliers / source points
  size_t num_inliers = 0;
};

/// Fitness check: for each source point transformed by T_target_source, the distance to its
/// nearest target point; inliers are those within max_distance (m). INVALID_ARGUMENT for an
/// empty cloud, max_distance not finite and > 0, num_threads outside [1, 256] or an invalid
/// pose. Thread-safe.
Result<FitnessReport> EvaluateFitness(const KdTree& target, const PointCloud& source,
                                      const Pose& T_target_source, double max_distance,
                                      int num_threads = 1);

}  // namespace vlma
