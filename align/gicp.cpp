#include "align/gicp.h"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <string>
#include <utility>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include "align/gaussian_voxels.h"
#include "core/se3.h"

namespace vlma {
namespace {

using Matrix6d = Eigen::Matrix<double, 6, 6>;
using Clock = std::chrono::steady_clock;

constexpr size_t kMinCorrespondences = 6;
constexpr std::int64_t kBlockSize = 256;  // points per reduction block (fixed: determinism)
constexpr std::int32_t kNoMatch = -1;

double MillisecondsSince(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

std::string Num(double v) { return std::to_string(v); }

Status CheckThreads(int num_threads, const char* where) {
  if (num_threads < 1 || num_threads > 256) {
    return InvalidArgument(std::string(where) + ".num_threads must be in [1, 256], got " +
                           std::to_string(num_threads));
  }
  return Status::Ok();
}

std::int64_t NumBlocks(size_t n) {
  return (static_cast<std::int64_t>(n) + kBlockSize - 1) / kBlockSize;
}

/// Unit normal (least-spread direction) of the k nearest neighbours of every point; the
/// plane covariance is then I - (1 - eps) n n^T = U diag(1, 1, eps) U^T.
std::vector<Eigen::Vector3f> EstimateNormals(const KdTree& tree, int k, int num_threads) {
  const std::vector<std::uint32_t>& order = tree.leaf_order();  // spatially coherent queries
  std::vector<Eigen::Vector3f> normals(tree.size());
  const auto n = static_cast<std::int64_t>(tree.size());
  const auto kk = static_cast<size_t>(k);
#pragma omp parallel num_threads(num_threads)
  {
    std::vector<std::uint32_t> neighbors(kk);
#pragma omp for schedule(dynamic, kBlockSize)
    for (std::int64_t pos = 0; pos < n; ++pos) {
      const std::uint32_t i = order[static_cast<size_t>(pos)];
      const size_t found = tree.KnnSearch(tree.point(i), kk, neighbors.data(), nullptr);
      const Eigen::Vector3d origin = tree.point(i).cast<double>();  // centre for accuracy
      Eigen::Vector3d sum = Eigen::Vector3d::Zero();
      Eigen::Matrix3d outer = Eigen::Matrix3d::Zero();
      for (size_t j = 0; j < found; ++j) {
        const Eigen::Vector3d d = tree.point(neighbors[j]).cast<double>() - origin;
        sum += d;
        outer.noalias() += d * d.transpose();
      }
      const double inv = 1.0 / static_cast<double>(found);
      const Eigen::Vector3d mean = sum * inv;
      const Eigen::Matrix3d cov = outer * inv - mean * mean.transpose();
      Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
      eig.computeDirect(cov, Eigen::ComputeEigenvectors);
      Eigen::Vector3d normal = eig.eigenvectors().col(0);  // ascending eigenvalues
      if (!normal.allFinite() || normal.squaredNorm() < 0.5) normal = Eigen::Vector3d::UnitZ();
      normals[i] = normal.normalized().cast<float>();
    }
  }
  return normals;
}

/// Symmetric 3x3 matrix by its upper triangle: xx, xy, xz, yy, yz, zz.
struct Sym3 {
  double xx, xy, xz, yy, yz, zz;

  Eigen::Vector3d operator*(const Eigen::Vector3d& v) const {
    return {xx * v.x() + xy * v.y() + xz * v.z(), xy * v.x() + yy * v.y() + yz * v.z(),
            xz * v.x() + yz * v.y() + zz * v.z()};
  }
};

/// Omega = C_t + R C_s R^T = 2 I - a m m^T - b n n^T with m = R n_s (unit normals).
Sym3 CombinedCovariance(const Eigen::Vector3d& m, double a, const Eigen::Vector3d& n, double b) {
  return {2.0 - a * m.x() * m.x() - b * n.x() * n.x(), -a * m.x() * m.y() - b * n.x() * n.y(),
          -a * m.x() * m.z() - b * n.x() * n.z(),      2.0 - a * m.y() * m.y() - b * n.y() * n.y(),
          -a * m.y() * m.z() - b * n.y() * n.z(),      2.0 - a * m.z() * m.z() - b * n.z() * n.z()};
}

/// Inverse by cofactors (Omega is symmetric positive definite: eigenvalues >= 2 eps).
Sym3 Inverse(const Sym3& o) {
  const double cxx = o.yy * o.zz - o.yz * o.yz;
  const double cxy = o.xz * o.yz - o.xy * o.zz;
  const double cxz = o.xy * o.yz - o.xz * o.yy;
  const double inv_det = 1.0 / (o.xx * cxx + o.xy * cxy + o.xz * cxz);
  return {cxx * inv_det,
          cxy * inv_det,
          cxz * inv_det,
          (o.xx * o.zz - o.xz * o.xz) * inv_det,
          (o.xy * o.xz - o.xx * o.yz) * inv_det,
          (o.xx * o.yy - o.xy * o.xy) * inv_det};
}

/// Per-block partial sums of the normal equations in the LEFT perturbation
/// T <- ExpSE3(delta) T (target frame), where every pair contributes with J = [I, -[q]x]:
///   H = [M, -M[q]x; [q]x M, -[q]x M [q]x],  b = [M e; q x (M e)].
/// Converted to the right perturbation once per iteration (see ToRight()).
struct Accumulator {
  Matrix6d H = Matrix6d::Zero();
  Vector6d b = Vector6d::Zero();
  double cost = 0.0;
  double sum_squared_distance = 0.0;
  size_t count = 0;
  double previous_pairs_cost = 0.0;  // objective here with the previous pass's pairs

  void AddPair(const Eigen::Vector3d& q, const Eigen::Vector3d& e, const Sym3& M) {
    const Eigen::Vector3d Me = M * e;
    // A = M [q]x, column j = M (q x e_j): (q x e_x) = (0, qz, -qy), etc.
    const Eigen::Vector3d a0 = M * Eigen::Vector3d(0.0, q.z(), -q.y());
    const Eigen::Vector3d a1 = M * Eigen::Vector3d(-q.z(), 0.0, q.x());
    const Eigen::Vector3d a2 = M * Eigen::Vector3d(q.y(), -q.x(), 0.0);
    // -[q]x A: element (i, j) = -(q x a_j)_i.
    const Eigen::Vector3d c0 = a0.cross(q), c1 = a1.cross(q), c2 = a2.cross(q);  // = -(q x a_j)
    H(0, 0) += M.xx; H(0, 1) += M.xy; H(0, 2) += M.xz;
    H(1, 1) += M.yy; H(1, 2) += M.yz; H(2, 2) += M.zz;
    H(0, 3) -= a0.x(); H(0, 4) -= a1.x(); H(0, 5) -= a2.x();
    H(1, 3) -= a0.y(); H(1, 4) -= a1.y(); H(1, 5) -= a2.y();
    H(2, 3) -= a0.z(); H(2, 4) -= a1.z(); H(2, 5) -= a2.z();
    H(3, 3) += c0.x(); H(3, 4) += c1.x(); H(3, 5) += c2.x();
    H(4, 4) += c1.y(); H(4, 5) += c2.y(); H(5, 5) += c2.z();
    b.head<3>() += Me;
    b.tail<3>() += q.cross(Me);
    cost += e.dot(Me);
    sum_squared_distance += e.squaredNorm();
    ++count;
  }

  void Add(const Accumulator& o) {
    H += o.H;
    b += o.b;
    cost += o.cost;
    sum_squared_distance += o.sum_squared_distance;
    count += o.count;
    previous_pairs_cost += o.previous_pairs_cost;
  }

  /// Fills the lower triangle (only the upper one is accumulated).
  void Symmetrize() { H.triangularView<Eigen::StrictlyLower>() = H.transpose(); }
};

/// Adjoint of T on [rho; phi]: ExpSE3(Ad xi) T = T ExpSE3(xi).
Matrix6d Adjoint(const Pose& T) {
  Matrix6d Ad = Matrix6d::Zero();
  const Eigen::Matrix3d R = T.linear();
  Ad.topLeftCorner<3, 3>() = R;
  Ad.bottomRightCorner<3, 3>() = R;
  Ad.topRightCorner<3, 3>() = Skew(T.translation()) * R;
  return Ad;
}

/// Pairing with a preprocessed cloud: the nearest target point (KD-tree).
class TreePairing {
 public:
  explicit TreePairing(const GicpCloud& target) : target_(target) {}
  size_t size() const { return target_.size(); }
  const std::vector<Eigen::Vector3f>& points() const { return target_.points(); }
  const std::vector<Eigen::Vector3f>& normals() const { return target_.normals(); }
  double covariance_epsilon() const { return target_.covariance_epsilon(); }
  bool Pair(const Eigen::Vector3f& q, std::uint32_t* j, float max_sq) const {
    float d2 = 0.0f;
    return target_.tree().NearestSearch(q, j, &d2, max_sq);
  }

 private:
  const GicpCloud& target_;
};

/// Pairing with per-voxel Gaussians (VGICP): the voxel containing the point, one lookup.
class VoxelPairing {
 public:
  explicit VoxelPairing(const GaussianVoxelMap& target) : target_(target) {}
  size_t size() const { return target_.size(); }
  const std::vector<Eigen::Vector3f>& points() const { return target_.means(); }
  const std::vector<Eigen::Vector3f>& normals() const { return target_.normals(); }
  double covariance_epsilon() const { return target_.covariance_epsilon(); }
  bool Pair(const Eigen::Vector3f& q, std::uint32_t* j, float max_sq) const {
    return target_.Find(q, j) && (target_.means()[*j] - q).squaredNorm() <= max_sq;
  }

 private:
  const GaussianVoxelMap& target_;
};

/// Everything an alignment needs, shared by the passes below.
template <class Target>
class Problem {
 public:
  Problem(const Target& target, const GicpCloud& source, const GicpOptions& options)
      : target_(target),
        source_(source),
        order_(source.tree().leaf_order()),
        threads_(options.num_threads),
        max_sq_(static_cast<float>(options.max_correspondence_distance *
                                   options.max_correspondence_distance)),
        a_source_(1.0 - source.covariance_epsilon()),
        a_target_(1.0 - target.covariance_epsilon()),
        matches_(source.size(), kNoMatch),
        pending_(source.size(), kNoMatch),
        blocks_(static_cast<size_t>(NumBlocks(source.size()))) {}

  /// Re-pairs every source point at T and builds the left-perturbation H, b and the cost.
  /// In the same pass it evaluates, at T, the Gauss-Newton model objective of the last
  /// committed pass: its pairs and its Mahalanobis matrices (fixed at its rotation, as in
  /// Segal et al.). That is the Levenberg-Marquardt acceptance test, so an accepted step
  /// costs one pass. The new pairs are kept aside until Commit().
  Accumulator Linearize(const Pose& T) {
    const Eigen::Matrix3d R = T.linear();
    const Eigen::Vector3d t = T.translation();
    RunBlocks([&](size_t i, Accumulator& acc) {
      const Eigen::Vector3d q = R * source_.points()[i].cast<double>() + t;
      if (const std::int32_t previous = matches_[i]; previous != kNoMatch) {
        const auto pj = static_cast<std::uint32_t>(previous);
        const Eigen::Vector3d e = q - target_.points()[pj].template cast<double>();
        acc.previous_pairs_cost += e.dot(Mahalanobis(R_committed_, i, pj) * e);
      }
      std::uint32_t j = 0;
      if (!target_.Pair(q.cast<float>(), &j, max_sq_)) {
        pending_[i] = kNoMatch;
        return;
      }
      pending_[i] = static_cast<std::int32_t>(j);
      const Eigen::Vector3d e = q - target_.points()[j].template cast<double>();
      acc.AddPair(q, e, Mahalanobis(R, i, j));
    });
    R_pending_ = R;
    Accumulator total = Sum();
    total.Symmetrize();
    return total;
  }

  /// Adopts the pairs (and rotation) of the last Linearize() for the next acceptance test.
  void Commit() {
    matches_.swap(pending_);
    R_committed_ = R_pending_;
  }

 private:
  /// (C_t + R C_s R^T)^-1.
  Sym3 Mahalanobis(const Eigen::Matrix3d& R, size_t i, std::uint32_t j) const {
    const Eigen::Vector3d m = R * source_.normals()[i].cast<double>();
    const Eigen::Vector3d n = target_.normals()[j].template cast<double>();
    return Inverse(CombinedCovariance(m, a_source_, n, a_target_));
  }

  /// Runs f(point index, block accumulator) over the source in leaf order, one fixed block
  /// of points per task.
  template <class F>
  void RunBlocks(const F& f) {
    const std::int64_t num_blocks = static_cast<std::int64_t>(blocks_.size());
    const std::int64_t n = static_cast<std::int64_t>(order_.size());
#pragma omp parallel for num_threads(threads_) schedule(dynamic, 1)
    for (std::int64_t blk = 0; blk < num_blocks; ++blk) {
      Accumulator acc;
      const std::int64_t end = std::min(n, (blk + 1) * kBlockSize);
      for (std::int64_t pos = blk * kBlockSize; pos < end; ++pos) {
        f(order_[static_cast<size_t>(pos)], acc);
      }
      blocks_[static_cast<size_t>(blk)] = acc;
    }
  }

  Accumulator Sum() const {
    Accumulator total;
    for (const Accumulator& a : blocks_) total.Add(a);
    return total;
  }

  const Target& target_;
  const GicpCloud& source_;
  const std::vector<std::uint32_t>& order_;
  int threads_;
  float max_sq_;
  double a_source_, a_target_;  // 1 - eps of each cloud
  std::vector<std::int32_t> matches_;  // pairs of the last committed pass (target index)
  std::vector<std::int32_t> pending_;  // pairs of the last pass
  Eigen::Matrix3d R_committed_ = Eigen::Matrix3d::Identity();
  Eigen::Matrix3d R_pending_ = Eigen::Matrix3d::Identity();
  std::vector<Accumulator> blocks_;
};

Status CheckCloud(size_t size, const char* name) {
  if (size == 0) return InvalidArgument(std::string("GICP: ") + name + " cloud is empty");
  return Status::Ok();
}

Status CheckGuess(const Pose& T) {
  if (!IsValidPose(T, 1e-5)) {
    return InvalidArgument(
        "GICP: T_target_source_guess is not a rigid transform (non-finite or non-orthonormal "
        "rotation)");
  }
  return Status::Ok();
}

/// Solves (H + lambda I) xi = -b; false if the system is singular.
bool SolveStep(const Matrix6d& H, const Vector6d& b, double lambda, Vector6d* xi) {
  const Eigen::LDLT<Matrix6d> ldlt(H + lambda * Matrix6d::Identity());
  if (ldlt.info() != Eigen::Success) return false;
  *xi = ldlt.solve(-b);
  return xi->allFinite();
}

/// Right-perturbation step of a left one applied at T_before (T_after = Exp(dl) T_before):
/// Ad(T_after)^-1 dl == Ad(T_before)^-1 dl because Exp(dl) commutes with itself.
Vector6d RightFromLeft(const Pose& T_after, const Vector6d& delta_left) {
  return Adjoint(T_after.inverse()) * delta_left;
}

void FillStatistics(const Accumulator& acc, const Pose& T, size_t source_size, GicpResult* result) {
  result->num_correspondences = acc.count;
  result->fitness = acc.count > 0 ? acc.sum_squared_distance / static_cast<double>(acc.count) : 0;
  result->inlier_ratio = static_cast<double>(acc.count) / static_cast<double>(source_size);
  result->cost = acc.cost;
  // Left -> right perturbation at the linearisation point: H_right = Ad^T H_left Ad.
  const Matrix6d Ad = Adjoint(T);
  result->information = Ad.transpose() * acc.H * Ad;
}

}  // namespace

Status GicpOptions::Validate() const {
  const auto bad = [](const std::string& field, const std::string& rule, double value) {
    return InvalidArgument("GicpOptions." + field + " must be " + rule + ", got " + Num(value));
  };
  if (max_iterations < 1) return bad("max_iterations", ">= 1", max_iterations);
  if (!std::isfinite(max_correspondence_distance) || max_correspondence_distance <= 0.0) {
    return bad("max_correspondence_distance", "finite and > 0 (m)", max_correspondence_distance);
  }
  if (num_neighbors < 3 || num_neighbors > 100) {
    return bad("num_neighbors", "in [3, 100]", num_neighbors);
  }
  if (!(covariance_epsilon > 0.0 && covariance_epsilon <= 1.0)) {
    return bad("covariance_epsilon", "in (0, 1]", covariance_epsilon);
  }
  if (!std::isfinite(rotation_epsilon) || rotation_epsilon < 0.0) {
    return bad("rotation_epsilon", "finite and >= 0 (rad)", rotation_epsilon);
  }
  if (!std::isfinite(translation_epsilon) || translation_epsilon < 0.0) {
    return bad("translation_epsilon", "finite and >= 0 (m)", translation_epsilon);
  }
  if (solver != GicpSolver::kGaussNewton && solver != GicpSolver::kLevenbergMarquardt) {
    return bad("solver", "kGaussNewton or kLevenbergMarquardt", static_cast<int>(solver));
  }
  if (!std::isfinite(lm_initial_lambda) || lm_initial_lambda <= 0.0) {
    return bad("lm_initial_lambda", "finite and > 0", lm_initial_lambda);
  }
  if (lm_max_inner_iterations < 1) {
    return bad("lm_max_inner_iterations", ">= 1", lm_max_inner_iterations);
  }
  return CheckThreads(num_threads, "GicpOptions");
}

Result<GicpCloud> GicpCloud::Create(const PointCloud& cloud, const GicpOptions& options) {
  return Create(cloud.points, options);
}

Result<GicpCloud> GicpCloud::Create(std::vector<Eigen::Vector3f> points,
                                    const GicpOptions& options) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  std::erase_if(points, [](const Eigen::Vector3f& p) { return !p.allFinite(); });
  if (points.size() < static_cast<size_t>(options.num_neighbors)) {
    return InvalidArgument("GicpCloud: cloud has " + std::to_string(points.size()) +
                           " finite points, fewer than num_neighbors = " +
                           std::to_string(options.num_neighbors));
  }
  if (points.size() > KdTree::kMaxPoints) {
    return InvalidArgument("GicpCloud: cloud has more than 2^32 - 2 points");
  }
  GicpCloud cloud;
  cloud.tree_ = KdTree(std::move(points));
  cloud.normals_ = EstimateNormals(cloud.tree_, options.num_neighbors, options.num_threads);
  cloud.epsilon_ = options.covariance_epsilon;
  return cloud;
}

Eigen::Matrix3d GicpCloud::covariance(size_t i) const {
  const Eigen::Vector3d n = normals_[i].cast<double>();
  return Eigen::Matrix3d::Identity() - (1.0 - epsilon_) * n * n.transpose();
}

namespace {

/// The Levenberg-Marquardt (or Gauss-Newton) loop of every AlignGicp form.
template <class Target>
Result<GicpResult> Align(const Target& target, const GicpCloud& source, const Pose& T_target_source_guess,
                         const GicpOptions& options) {
  const Clock::time_point start = Clock::now();
  VLMA_RETURN_IF_ERROR(options.Validate());
  VLMA_RETURN_IF_ERROR(CheckCloud(target.size(), "target"));
  VLMA_RETURN_IF_ERROR(CheckCloud(source.size(), "source"));
  VLMA_RETURN_IF_ERROR(CheckGuess(T_target_source_guess));

  Problem<Target> problem(target, source, options);
  GicpResult result;
  Pose T = T_target_source_guess;
  double lambda = options.lm_initial_lambda;
  const bool use_lm = options.solver == GicpSolver::kLevenbergMarquardt;

  Accumulator current = problem.Linearize(T);
  Pose T_linearized = T;  // where `current` was built
  problem.Commit();
  for (int iteration = 1; iteration <= options.max_iterations; ++iteration) {
    result.iterations = iteration;
    if (current.count < kMinCorrespondences) {
      return FailedPrecondition(
          "GICP: only " + std::to_string(current.count) + " source points lie within " +
          Num(options.max_correspondence_distance) + " m of the target at iteration " +
          std::to_string(iteration) + " (need >= " + std::to_string(kMinCorrespondences) +
          "): the clouds do not overlap under the guess");
    }

    // Steps are solved in the left perturbation and checked in the right one (source
    // frame): ExpSE3(delta) T = T ExpSE3(Ad(T)^-1 delta).
    bool accepted = false;
    bool done = false;
    const int tries = use_lm ? options.lm_max_inner_iterations : 1;
    for (int attempt = 0; attempt < tries && !accepted; ++attempt) {
      Vector6d delta;
      if (!SolveStep(current.H, current.b, use_lm ? lambda : 0.0, &delta)) {
        lambda *= 10.0;
        continue;
      }
      const Pose candidate = ExpSE3(delta) * T;
      const Vector6d xi = RightFromLeft(candidate, delta);
      if (xi.tail<3>().norm() < options.rotation_epsilon &&
          xi.head<3>().norm() < options.translation_epsilon) {
        T = candidate;  // a step this small cannot matter: converged
        accepted = done = true;
        result.converged = true;
        break;
      }
      Accumulator next = problem.Linearize(candidate);
      if (!use_lm || next.previous_pairs_cost <= current.cost) {
        T = T_linearized = candidate;
        current = next;
        problem.Commit();
        lambda = std::max(lambda * 0.1, 1e-12);
        accepted = true;
      } else {
        lambda *= 10.0;
      }
    }
    if (!accepted) {
      // GN: singular system (degenerate geometry). LM: no damped step lowers the cost of
      // these pairs, i.e. we sit at their minimum.
      result.converged = use_lm;
      break;
    }
    if (done) break;
  }
  FillStatistics(current, T_linearized, source.size(), &result);
  // Re-orthonormalise against drift from many compositions.
  result.T_target_source = T;
  result.T_target_source.linear() = Eigen::Quaterniond(T.linear()).normalized().toRotationMatrix();
  result.time_ms = MillisecondsSince(start);
  return result;
}

}  // namespace

Result<GicpResult> AlignGicp(const GicpCloud& target, const GicpCloud& source,
                             const Pose& T_target_source_guess, const GicpOptions& options) {
  return Align(TreePairing(target), source, T_target_source_guess, options);
}

Result<GicpResult> AlignVgicp(const GaussianVoxelMap& target, const GicpCloud& source,
                              const Pose& T_target_source_guess, const GicpOptions& options) {
  return Align(VoxelPairing(target), source, T_target_source_guess, options);
}

Result<GicpResult> AlignGicp(const GicpTarget& target, const PointCloud& source,
                             const Pose& T_target_source_guess, const GicpOptions& options) {
  const Clock::time_point start = Clock::now();
  VLMA_RETURN_IF_ERROR(options.Validate());
  VLMA_RETURN_IF_ERROR(CheckCloud(source.size(), "source"));
  VLMA_ASSIGN_OR_RETURN(GicpCloud prepared, GicpCloud::Create(source, options));
  VLMA_ASSIGN_OR_RETURN(GicpResult result,
                        AlignGicp(target, prepared, T_target_source_guess, options));
  result.time_ms = MillisecondsSince(start);
  return result;
}

Result<GicpResult> AlignGicp(const PointCloud& target, const PointCloud& source,
                             const Pose& T_target_source_guess, const GicpOptions& options) {
  const Clock::time_point start = Clock::now();
  VLMA_RETURN_IF_ERROR(options.Validate());
  VLMA_RETURN_IF_ERROR(CheckCloud(target.size(), "target"));
  VLMA_RETURN_IF_ERROR(CheckCloud(source.size(), "source"));
  VLMA_ASSIGN_OR_RETURN(GicpCloud prepared_target, GicpCloud::Create(target, options));
  VLMA_ASSIGN_OR_RETURN(GicpResult result,
                        AlignGicp(prepared_target, source, T_target_source_guess, options));
  result.time_ms = MillisecondsSince(start);
  return result;
}

Result<FitnessReport> EvaluateFitness(const KdTree& target, const PointCloud& source,
                                      const Pose& T_target_source, double max_distance,
                                      int num_threads) {
  if (target.empty()) return InvalidArgument("EvaluateFitness: target cloud is empty");
  if (source.empty()) return InvalidArgument("EvaluateFitness: source cloud is empty");
  if (!std::isfinite(max_distance) || max_distance <= 0.0) {
    return InvalidArgument("EvaluateFitness: max_distance must be finite and > 0 (m), got " +
                           Num(max_distance));
  }
  VLMA_RETURN_IF_ERROR(CheckThreads(num_threads, "EvaluateFitness"));
  if (!IsValidPose(T_target_source, 1e-5)) {
    return InvalidArgument("EvaluateFitness: T_target_source is not a rigid transform");
  }
  const Eigen::Matrix3f R = T_target_source.linear().cast<float>();
  const Eigen::Vector3f t = T_target_source.translation().cast<float>();
  const auto max_sq = static_cast<float>(max_distance * max_distance);
  const std::int64_t num_blocks = NumBlocks(source.size());
  const auto n = static_cast<std::int64_t>(source.size());
  std::vector<std::pair<double, size_t>> blocks(static_cast<size_t>(num_blocks));
#pragma omp parallel for num_threads(num_threads) schedule(dynamic, 1)
  for (std::int64_t blk = 0; blk < num_blocks; ++blk) {
    double sum = 0.0;
    size_t count = 0;
    const std::int64_t end = std::min(n, (blk + 1) * kBlockSize);
    for (std::int64_t i = blk * kBlockSize; i < end; ++i) {
      const Eigen::Vector3f& p = source.points[static_cast<size_t>(i)];
      if (!p.allFinite()) continue;
      float d2 = 0.0f;
      if (target.NearestSearch(R * p + t, nullptr, &d2, max_sq)) {
        sum += std::sqrt(static_cast<double>(d2));
        ++count;
      }
    }
    blocks[static_cast<size_t>(blk)] = {sum, count};
  }
  FitnessReport report;
  double sum = 0.0;
  for (const auto& [s, c] : blocks) {
    sum += s;
    report.num_inliers += c;
  }
  report.mean_distance = report.num_inliers > 0 ? sum / static_cast<double>(report.num_inliers) : 0;
  report.inlier_ratio = static_cast<double>(report.num_inliers) / static_cast<double>(source.size());
  return report;
}

}  // namespace vlma
