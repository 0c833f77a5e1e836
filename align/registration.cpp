#include "align/registration.h"

#include <cmath>

#include "align/depth_guess.h"
#include "align/gicp.h"
#include "core/se3.h"

namespace vlma::stages {
namespace {

/// Every stride-th point of a cloud (the fitness statistics do not need every point).
PointCloud Strided(const PointCloud& cloud, int stride) {
  if (stride <= 1) return cloud;
  PointCloud out;
  out.points.reserve(cloud.size() / static_cast<size_t>(stride) + 1);
  for (size_t i = 0; i < cloud.size(); i += static_cast<size_t>(stride)) out.points.push_back(cloud.points[i]);
  return out;
}

struct Registered {
  bool ok = false;
  Pose T_ref_target = Pose::Identity();
  int iterations = 0;
  double fitness_mean = 0, fitness_inlier_ratio = 0;
  DepthGuess depth;  ///< the lidar-depth guess, when one was tried
  double guess_correction_m = 0;  ///< |translation of registered T_Li_Lj - of the initial guess|
};

/// The camera at time t in the frame of an aggregate (its middle scan's lidar frame):
/// T_middle_camera = inv(T_world_middle) * T_world_lidar(t) * T_lidar_camera.
Pose CameraInAggregate(const Session& s, const Aggregate& a, TimeNs t) {
  auto T_world_lidar = s.trajectory.At(t);
  const Pose T_middle_lidar = T_world_lidar.ok() ? a.T_world_middle.inverse() * *T_world_lidar : Pose::Identity();
  return T_middle_lidar * s.calibration->T_lidar_camera;
}

/// The lidar-depth translation of a visually verified candidate (rotation_guess: the
/// cameras' rotation in lidar frames), in the aggregates' middle-scan frames.
DepthGuess GuessFromDepth(const AggregateStore& ref_store, const Aggregate& ref, const AggregateStore& tgt_store,
                          const Aggregate& tgt, const MatchCandidate& c, const Pose& rotation_guess,
                          const PipelineOptions& o) {
  const Session& rs = ref_store.session();
  const Session& ts = tgt_store.session();
  if (!rs.calibration || !ts.calibration) return {};
  const auto& cam = rs.calibration->camera;
  auto g = GuessTranslationFromDepth(rotation_guess, ref.cloud, CameraInAggregate(rs, ref, c.reference_time),
                                     c.inliers_ref_xy, tgt.cloud, CameraInAggregate(ts, tgt, c.target_time),
                                     c.inliers_target_xy, 0.5 * (cam.fx + cam.fy), o.depth);
  return g.ok() ? *g : DepthGuess{};
}

/// GICP of the aggregates around the two times in their middle-scan frames, coarse (0.4 m
/// voxels, wide pairing) then fine; T_Lref_Ltarget_guess is what the earlier stages know
/// about the relative pose of the two sensors (rotation; a visually verified candidate's
/// translation comes from lidar depth at its inlier features when they agree, and then the
/// coarse stage is skipped). Returns T_ref_target (world to world):
/// T_WR_WT = T_WR_Li * T_Li_Lj * inv(T_WT_Lj)  (eq. 4.5 / 4.6 with the refined T_Li_Lj).
Registered Register(AggregateStore& ref_store, AggregateStore& tgt_store, const MatchCandidate& c,
                    const Pose& T_Lref_Ltarget_guess, const PipelineOptions& o) {
  Registered r;
  const size_t i = ref_store.NearestScan(c.reference_time), j = tgt_store.NearestScan(c.target_time);
  const int R = o.aggregate.radius;
  auto ref = ref_store.Get(i, R);
  auto tgt = tgt_store.Get(j, R);
  if (!ref->Fine()) return r;
  GicpOptions g = o.gicp;
  g.num_threads = 1;
  Pose T_li_lj = T_Lref_Ltarget_guess;
  T_li_lj.translation().setZero();  // eq. 4.5: the sensors coincide unless lidar depth says otherwise
  bool coarse = true;
  if (o.depth_guess && !c.inliers_ref_xy.empty()) {
    r.depth = GuessFromDepth(ref_store, ref->aggregate, tgt_store, tgt->aggregate, c, T_Lref_Ltarget_guess, o);
    if (r.depth.ok) {
      T_li_lj = r.depth.T_A_B;
      coarse = !o.depth_guess_skips_coarse;
    }
  }
  const Eigen::Vector3d t_guess = T_li_lj.translation();
  if (coarse && ref->Coarse() && tgt->Coarse()) {
    GicpOptions gc = g;
    gc.max_correspondence_distance = 4.0;
    gc.max_iterations = 30;
    auto cr = AlignGicp(*ref->Coarse(), *tgt->Coarse(), T_li_lj, gc);
    if (cr.ok()) T_li_lj = cr->T_target_source;
  }
  const GicpCloud* source = o.coarse_registration_source && tgt->Coarse() ? tgt->Coarse() : tgt->Fine();
  if (!source) return r;
  auto fine = AlignGicp(*ref->Fine(), *source, T_li_lj, g);
  if (!fine.ok()) return r;
  T_li_lj = fine->T_target_source;
  r.guess_correction_m = (T_li_lj.translation() - t_guess).norm();
  r.T_ref_target = ref->aggregate.T_world_middle * T_li_lj * tgt->aggregate.T_world_middle.inverse();
  r.iterations = fine->iterations;
  // Fitness on larger aggregates (paper: 2R) so a locally consistent but wrong fit fails.
  auto ref_big = o.fitness_radius == R ? ref : ref_store.Get(i, o.fitness_radius);
  auto tgt_big = o.fitness_radius == R ? tgt : tgt_store.Get(j, o.fitness_radius);
  if (!ref_big->Fine()) return r;
  auto fit = EvaluateFitness(ref_big->Fine()->tree(), Strided(tgt_big->aggregate.cloud, o.fitness_stride), T_li_lj,
                             o.fitness_max_distance, 1);
  if (!fit.ok()) return r;
  r.fitness_mean = fit->mean_distance;
  r.fitness_inlier_ratio = fit->inlier_ratio;
  r.ok = true;
  return r;
}

Pose YawPose(double yaw) { return MakePose(Eigen::Vector3d::Zero(), 0.0, 0.0, yaw); }

/// The fitness check; stricter for candidates without visual support.
bool PassesFitness(const Registered& r, const MatchCandidate& c, const PipelineOptions& o) {
  const bool lidar_only = c.lidar_retrieved && !c.verified;
  const double max_mean = lidar_only ? o.lidar_only_max_mean : o.fitness_max_mean;
  const double min_ratio = lidar_only ? o.lidar_only_min_inlier_ratio : o.fitness_min_inlier_ratio;
  return r.ok && r.fitness_mean <= max_mean && r.fitness_inlier_ratio >= min_ratio;
}

}  // namespace

void RegisterCandidates(const ReferenceSession& ref, SessionContext& ref_ctx, SessionContext& tgt_ctx,
                        const std::vector<size_t>& todo, const PipelineOptions& o, AlignmentResult& res,
                        StageClock& reg_clock, const std::function<void(size_t)>& on_done) {
  // Registration with the best rotation guess, then the fitness check.
  const auto t0 = Clock::now();
  reg_clock.in += todo.size();
#pragma omp parallel for schedule(dynamic) num_threads(o.num_threads)
  for (size_t k = 0; k < todo.size(); ++k) {
    if (IsCancelled(o)) continue;
    MatchCandidate& c = res.candidates[todo[k]];
    Pose guess = Pose::Identity();
    if (c.verify_run && c.verified) guess = c.T_ref_target;  // camera rotation, in lidar frames
    else if (c.lpr_run) guess = YawPose(c.sc_yaw_deg * M_PI / 180.0);
    Registered r = Register(ref_ctx.store, tgt_ctx.store, c, guess, o);
    if (r.depth.ok && !PassesFitness(r, c, o)) {
      // A misleading depth guess (say, matches on a repeated element) must not cost the
      // candidate: register again the paper's way, coarse stage from zero translation.
      PipelineOptions without = o;
      without.depth_guess = false;
      const DepthGuess tried = r.depth;
      r = Register(ref_ctx.store, tgt_ctx.store, c, guess, without);
      r.depth = tried;
      r.depth.ok = false;
    }
    c.depth_votes = r.depth.votes;
    c.depth_agreeing = r.depth.agreeing;
    c.depth_guess = r.depth.ok;
    c.guess_correction_m = r.guess_correction_m;
    c.inliers_ref_xy = {};
    c.inliers_target_xy = {};
    c.registered = r.ok;
    c.T_ref_target = r.T_ref_target;
    c.T_frame_target = ref.T_frame_ref.Evaluate(c.reference_time) * r.T_ref_target;
    c.gicp_iterations = r.iterations;
    c.fitness_mean = r.fitness_mean;
    c.fitness_inlier_ratio = r.fitness_inlier_ratio;
    c.fitness_pass = PassesFitness(r, c, o);
    on_done(1);
  }
  for (size_t i : todo) reg_clock.out += res.candidates[i].fitness_pass;
  reg_clock.ms += MsSince(t0);
}

}  // namespace vlma::stages
