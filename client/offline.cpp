#include "client/offline.h"

#include <CLI/CLI.hpp>

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <optional>
#include <iomanip>
#include <iostream>
#include <map>
#include <set>
#include <sstream>
#include <string>

#include "align/aggregate.h"
#include "align/metrics.h"
#include "align/pipeline.h"
#include "client/outputs.h"
#include "io/session.h"

namespace vlma::cli {
namespace {

namespace fs = std::filesystem;

int BadInput(const std::string& msg) {
  std::cerr << "vlma: " << msg << "\n";
  return 2;
}

Result<Session> Load(const std::string& dir, const char* role) {
  SessionReport report;
  SessionLoadOptions lo;
  auto s = LoadSession(dir, lo, &report);
  if (!s.ok()) {
    return Status(s.status().code(), std::string(role) + " session " + dir + ":\n" + report.ToString());
  }
  if (report.warnings() > 0) std::cerr << role << " session " << dir << ": " << report.warnings() << " warnings\n";
  return s;
}

class ProgressBar {
 public:
  explicit ProgressBar(bool enabled) : enabled_(enabled && isatty(STDERR_FILENO)) {}
  void operator()(const std::string& stage, double f) {
    if (!enabled_) return;
    const int width = 30, filled = static_cast<int>(std::clamp(f, 0.0, 1.0) * width);
    std::fprintf(stderr, "\r%-10s [%s%s] %3.0f%%", stage.c_str(), std::string(static_cast<size_t>(filled), '#').c_str(),
                 std::string(static_cast<size_t>(width - filled), '.').c_str(), 100 * f);
    if (f >= 1.0) std::fprintf(stderr, "\n");
    std::fflush(stderr);
  }

 private:
  bool enabled_;
};

std::vector<size_t> AllScans(const Session& s) {
  std::vector<size_t> v(s.scans.size());
  for (size_t i = 0; i < v.size(); ++i) v[i] = i;
  return v;
}

/// Map of a session in the reference world: its own poses, or the aligned trajectory.
Result<PointCloud> SessionMap(const Session& s, double voxel, const Trajectory* aligned) {
  ScanCacheOptions co;
  co.capacity = 64;
  ScanCache cache(s, co);
  if (!aligned) return BuildMap(cache, AllScans(s), voxel);
  std::vector<size_t> usable;
  for (size_t i = 0; i < s.scans.size(); ++i) {
    if (aligned->At(s.scans[i].stamp).ok()) usable.push_back(i);
  }
  const std::function<Pose(size_t)> pose = [&](size_t i) { return *aligned->At(s.scans[i].stamp); };
  return BuildMap(cache, usable, voxel, &pose);
}

}  // namespace

void DefineOfflineAlignArgs(CLI::App& app, OfflineAlignArgs& a) {
  const char* g = "Offline align (vlma align --reference REF --target TGT --out OUT)";
  app.add_option("--target", a.target, "target session folder")->group(g);
  app.add_option("--out", a.out, "output folder: aligned_trajectory.tum, pose_support.csv (per pose: supported | "
                                 "extrapolated | unsupported), aligned_covariance.csv (per pose 6x6 covariance, sigmas), relative_trajectory.tum, matches.csv, report.json, "
                                 "merged_map.ply, alignment.png")->group(g);
  app.add_option("--threads", a.pipeline.num_threads, "worker threads")->group(g);
  app.add_option("--registration-stride", a.pipeline.registration_stride_s,
                 "one visual and one lidar candidate registered per S seconds of target time (default 2)")->group(g);
  app.add_option("--scan-voxel", a.pipeline.scan_voxel, "scan voxel, metres")->group(g);
  app.add_flag("--quiet", a.quiet, "no progress bar")->group(g);
  app.add_flag("--no-map", a.no_map, "do not write merged_map.ply")->group(g);
  app.add_flag("--no-covariance", a.no_covariance,
               "do not estimate the per-pose covariance (no aligned_covariance.csv)")->group(g);
  app.add_flag("--full-resolution-source", a.full_resolution_source,
               "fine GICP with the target aggregate at 0.15 m instead of its 0.3 m voxel centroids")->group(g);
  app.add_flag("--no-depth-guess", a.no_depth_guess, "start GICP from zero translation (the paper's eq. 4.5)")->group(g);
  app.add_flag("--coarse-after-depth-guess", a.coarse_after_depth_guess,
               "run the coarse GICP stage even when the depth guess agrees")->group(g);
  app.add_flag("--point-gicp", a.point_gicp,
               "fine registration against the reference aggregate's points (GICP) instead of its per-voxel "
               "Gaussians (VGICP)")->group(g);
  app.add_flag("--lidar-where-needed", a.lidar_where_needed,
               "register a slot's lidar-retrieved candidate only when no visual one registered (faster, less "
               "accurate)")->group(g);
}

int AlignCommand(const OfflineAlignArgs& args) {
  if (args.reference.empty() || args.target.empty() || args.out.empty()) {
    return BadInput("align needs --reference, --target and --out");
  }
  PipelineOptions o = args.pipeline;
  auto method = ParseMethod(args.method);
  if (!method.ok()) return BadInput(method.status().message());
  o.method = *method;
  o.scancontext_filter = !args.no_scancontext;
  o.geometric_verification = !args.no_verify;
  o.lidar_retrieval = !args.no_lidar_retrieval;
  o.coarse_registration_source = !args.full_resolution_source;
  o.depth_guess = !args.no_depth_guess;
  o.depth_guess_skips_coarse = !args.coarse_after_depth_guess;
  o.voxelized_registration = !args.point_gicp;
  o.lidar_only_where_needed = args.lidar_where_needed;
  o.pose_covariance = !args.no_covariance;
  if (auto st = o.Validate(); !st.ok()) return BadInput(st.message());

  auto ref = Load(args.reference, "reference");
  if (!ref.ok()) return BadInput(ref.status().message());
  auto tgt = Load(args.target, "target");
  if (!tgt.ok()) return BadInput(tgt.status().message());
  const fs::path out = args.out;
  std::error_code ec;
  fs::create_directories(out, ec);
  if (ec) return BadInput("cannot create " + out.string() + ": " + ec.message());

  ProgressBar bar(!args.quiet);
  auto r = AlignSessions(*ref, *tgt, o, [&](const std::string& s, double f) { bar(s, f); });
  if (!r.ok()) return BadInput(r.status().ToString());
  bar("done", 1.0);
  const std::string ref_name = args.reference, tgt_name = args.target;
  Status st = WriteMatchesCsv(out / "matches.csv", *r);
  if (st.ok()) st = WriteReportJson(out / "report.json", *r, ref_name, tgt_name);
  if (st.ok()) st = WriteRelativeTrajectory(out / "relative_trajectory.tum", *r);
  if (st.ok() && r->status == AlignmentResult::Status::kAligned) st = WriteTum(out / "aligned_trajectory.tum", r->aligned);
  if (st.ok() && r->status == AlignmentResult::Status::kAligned) st = WritePoseSupportCsv(out / "pose_support.csv", *r);
  std::error_code stale;
  fs::remove(out / "aligned_covariance.csv", stale);  // never leave one of an earlier run beside a new trajectory
  if (st.ok() && r->status == AlignmentResult::Status::kAligned && r->uncertainty.valid) {
    st = WriteCovarianceCsv(out / "aligned_covariance.csv", *r);
  }
  if (!st.ok()) return BadInput(st.ToString());
  PointCloud ref_map, tgt_map;
  if (!args.no_map) {
    auto rm = SessionMap(*ref, 0.2, nullptr);
    if (rm.ok()) ref_map = std::move(rm).value();
    if (r->status == AlignmentResult::Status::kAligned) {
      auto tm = SessionMap(*tgt, 0.2, &r->aligned);
      if (tm.ok()) tgt_map = std::move(tm).value();
    }
    if (auto m = WriteMergedMap(out / "merged_map.ply", ref_map, tgt_map); !m.ok()) return BadInput(m.ToString());
  }
  if (auto f = WriteAlignmentFigure(out / "alignment.png", ref_map, ref->trajectory, tgt->trajectory, *r); !f.ok()) {
    std::cerr << "warning: " << f.ToString() << "\n";
  }
  // Summary.
  std::printf("%-14s %8s %8s %10s\n", "stage", "in", "out", "time_ms");
  for (const auto& s : r->stages) std::printf("%-14s %8zu %8zu %10.1f\n", s.name.c_str(), s.in, s.out, s.time_ms);
  std::printf("method %s: %s (%s), total %.1f s\n", MethodName(r->method),
              r->status == AlignmentResult::Status::kAligned ? "aligned" : "no_overlap", r->message.c_str(),
              r->total_ms / 1000.0);
  std::printf("outputs in %s\n", out.string().c_str());
  return r->status == AlignmentResult::Status::kAligned ? 0 : 3;
}

namespace {

void PrintCoverage(const CovarianceCoverage& c) {
  std::printf("covariance coverage (aligned_covariance.csv, %zu poses): inside the 95 %% bound: position %.3f "
              "(x %.3f y %.3f z %.3f), rotation %.3f (x %.3f y %.3f z %.3f); NEES position %.2f rotation %.2f\n",
              c.poses, c.position, c.position_axis[0], c.position_axis[1], c.position_axis[2], c.rotation,
              c.rotation_axis[0], c.rotation_axis[1], c.rotation_axis[2], c.position_nees, c.rotation_nees);
}

template <typename Field>
void AddCoverageFields(const CovarianceCoverage& c, Field& field) {
  field("coverage_poses", static_cast<double>(c.poses));
  field("coverage95_position", c.position);
  field("coverage95_rotation", c.rotation);
  const char* axes[3] = {"x", "y", "z"};
  for (size_t a = 0; a < 3; ++a) {
    field(std::string("coverage95_") + axes[a], c.position_axis[a]);
    field(std::string("coverage95_r") + axes[a], c.rotation_axis[a]);
  }
  field("nees_position", c.position_nees);
  field("nees_rotation", c.rotation_nees);
  std::vector<double> s = c.sigma_m;
  std::sort(s.begin(), s.end());
  if (!s.empty()) field("sigma_median_m", s[s.size() / 2]);
}

}  // namespace

void DefineEvaluateArgs(CLI::App& app, EvaluateArgs& a) {
  app.footer(
      "ATE (rmse, mean, median, max; evo conventions, no extra alignment) of OUT/aligned_trajectory.tum\n"
      "against the reference-local truth (both sessions need ground_truth.tum), within 5 m of the\n"
      "reference's true path; where the reference passes a place twice, against each pass (the one\n"
      "that agrees counts; poses whose passes disagree are reported as ambiguous); rotation error;\n"
      "ASD/AVD at R = 0.2 m (CloudCompare) and point-to-point error of the merged maps.\n"
      "With OUT/aligned_covariance.csv: the fraction of poses whose true error lies inside the 95 % bound\n"
      "of the pose covariance (position: Mahalanobis^2 <= chi2_3 = 7.815; per axis |e| <= 1.96 sigma; rotation).\n"
      "Writes OUT/evaluation.json and OUT/ate_errors.csv (errors per pose).");
  app.add_option("--reference", a.reference, "reference session folder")->required();
  app.add_option("--target", a.target, "target session folder")->required();
  app.add_option("--alignment", a.alignment, "the output folder of vlma align")->required();
  app.add_option("--voxel", a.voxel_m, "map voxel, metres (default 0.05)")->check(CLI::PositiveNumber);
  app.add_option("--reference-trajectory", a.reference_trajectory,
                 "use this TUM file as the reference's estimate instead of its own trajectory.tum (e.g. the "
                 "reference exported in an asset frame by vlma-server)");
  app.add_flag("--no-maps", a.no_maps, "skip the map metrics");
  app.add_flag("--json", a.json, "print evaluation.json on stdout");
}

int EvaluateCommand(const EvaluateArgs& args) {
  auto ref = Load(args.reference, "reference");
  if (!ref.ok()) return BadInput(ref.status().message());
  auto tgt = Load(args.target, "target");
  if (!tgt.ok()) return BadInput(tgt.status().message());
  if (!args.reference_trajectory.empty()) {
    auto placed = ReadTum(args.reference_trajectory);
    if (!placed.ok()) return BadInput(placed.status().message());
    ref->trajectory = std::move(placed).value();
  }
  const fs::path dir = args.alignment;
  auto aligned = ReadTum(dir / "aligned_trajectory.tum");
  if (!aligned.ok()) return BadInput(aligned.status().message() + " (was the alignment successful?)");
  std::ostringstream json;
  json << std::setprecision(8) << "{";
  bool first = true;
  auto field = [&](const std::string& k, double v) {
    json << (first ? "" : ", ") << "\"" << k << "\": " << v;
    first = false;
  };
  if (ref->ground_truth && tgt->ground_truth) {
    auto ate = ComputeAlignedAte(*aligned, *tgt->ground_truth, ref->trajectory, *ref->ground_truth);
    if (ate.ok()) {
      std::printf("ATE [m] (no extra alignment, target poses within 5 m of the reference path: %zu, skipped %zu;\n"
                  "  each pose against the reference pass that agrees best)\n",
                  ate->pairs, ate->skipped_far);
      std::printf("  rmse %.4f  mean %.4f  median %.4f  std %.4f  max %.4f  rotation rmse %.3f max %.3f deg\n",
                  ate->rmse, ate->mean, ate->median, ate->std, ate->max, ate->rotation_rmse_deg, ate->rotation_max_deg);
      std::printf("  unambiguous poses %zu: rmse %.4f max %.4f\n", ate->unambiguous.pairs, ate->unambiguous.rmse,
                  ate->unambiguous.max);
      std::printf("  ambiguous poses %zu (the reference passes there twice and its passes disagree): rmse %.4f max "
                  "%.4f; against the nearest pass only: rmse %.4f max %.4f\n",
                  ate->ambiguous_poses, ate->ambiguous.rmse, ate->ambiguous.max, ate->nearest_pass.rmse,
                  ate->nearest_pass.max);
      field("ate_rmse_m", ate->rmse);
      field("ate_mean_m", ate->mean);
      field("ate_median_m", ate->median);
      field("ate_max_m", ate->max);
      field("ate_poses", static_cast<double>(ate->pairs));
      field("ate_skipped_far", static_cast<double>(ate->skipped_far));
      field("ate_rotation_rmse_deg", ate->rotation_rmse_deg);
      field("ate_rotation_max_deg", ate->rotation_max_deg);
      field("ate_unambiguous_rmse_m", ate->unambiguous.rmse);
      field("ate_unambiguous_max_m", ate->unambiguous.max);
      field("ate_ambiguous_poses", static_cast<double>(ate->ambiguous_poses));
      field("ate_ambiguous_rmse_m", ate->ambiguous.rmse);
      field("ate_ambiguous_max_m", ate->ambiguous.max);
      field("ate_nearest_pass_rmse_m", ate->nearest_pass.rmse);
      field("ate_nearest_pass_max_m", ate->nearest_pass.max);
      // The alignment's own uncertainty against the true errors (aligned_covariance.csv).
      std::optional<CovarianceCoverage> coverage;
      if (fs::exists(dir / "aligned_covariance.csv")) {
        auto cov = ReadCovarianceCsv(dir / "aligned_covariance.csv");
        if (!cov.ok()) return BadInput(cov.status().message());
        auto c = ComputeCovarianceCoverage(*ate, *cov);
        if (c.ok()) {
          coverage = std::move(c).value();
          PrintCoverage(*coverage);
          AddCoverageFields(*coverage, field);
        } else {
          std::printf("covariance coverage: %s\n", c.status().message().c_str());
        }
      }
      // Per-pose errors, for plots of error against time (where a spike sits).
      std::ofstream csv(dir / "ate_errors.csv");
      csv << "target_time_s,error_m,rotation_error_deg,ambiguous,passes,pass_spread_m,nearest_pass_error_m,"
             "reference_distance_m,error_x_m,error_y_m,error_z_m,rotation_error_x_rad,rotation_error_y_rad,"
             "rotation_error_z_rad,position_mahalanobis2,rotation_mahalanobis2\n"
          << std::setprecision(15);
      for (size_t i = 0; i < ate->poses.size(); ++i) {
        const AtePose& e = ate->poses[i];
        csv << ToSeconds(e.stamp) << "," << e.error_m << "," << e.rotation_error_deg << "," << (e.ambiguous ? 1 : 0) << ","
            << e.passes << "," << e.pass_spread_m << "," << e.nearest_pass_error_m << "," << e.reference_distance_m;
        for (int a = 0; a < 3; ++a) csv << "," << e.position_error(a);
        for (int a = 0; a < 3; ++a) csv << "," << e.rotation_error(a);
        csv << ",";
        if (coverage && std::isfinite(coverage->position_d2[i])) csv << coverage->position_d2[i];
        csv << ",";
        if (coverage && std::isfinite(coverage->rotation_d2[i])) csv << coverage->rotation_d2[i];
        csv << "\n";
      }
    } else {
      std::printf("ATE: %s\n", ate.status().message().c_str());
    }
  } else {
    std::printf("ATE: skipped (no ground_truth.tum in both sessions)\n");
  }
  if (!args.no_maps) {
    const double voxel = args.voxel_m;
    auto rm = SessionMap(*ref, voxel, nullptr);
    auto tm = SessionMap(*tgt, voxel, &aligned.value());
    if (!rm.ok() || !tm.ok()) return BadInput("cannot build maps: " + (rm.ok() ? tm.status() : rm.status()).message());
    PointCloud merged = *rm;
    merged.points.insert(merged.points.end(), tm->points.begin(), tm->points.end());
    merged.intensity.clear();
    auto density = ComputeDensity(merged, 0.2);
    PointToPointInfo p2p_info;
    auto p2p = PointToPointError(*tm, *rm, std::numeric_limits<double>::infinity(), &p2p_info);
    if (density.ok() && p2p.ok()) {
      std::printf("maps (voxel %.2f m): ASD %.2f  AVD %.2f  P2P %.4f m (median %.4f) over %zu points\n", voxel,
                  density->asd, density->avd, *p2p, p2p_info.median, density->points);
      field("asd", density->asd);
      field("avd", density->avd);
      field("p2p_m", *p2p);
      field("p2p_median_m", p2p_info.median);
      field("map_voxel_m", voxel);
    }
  }
  json << "}\n";
  std::ofstream f(dir / "evaluation.json");
  f << json.str();
  if (args.json) std::cout << json.str();
  return 0;
}

}  // namespace vlma::cli

namespace vlma::cli {

void DefinePlotArgs(CLI::App& app, PlotArgs& a) {
  app.add_option("--out", a.out, "figure file (PNG)")->required();
  app.add_option("--map", a.map, "a map (PLY/PCD) drawn below the trajectories");
  app.add_option("--title", a.title, "figure title");
  app.add_option("TRAJECTORY", a.trajectories, "[LABEL=]FILE.tum, all in one frame")->required();
}

int PlotCommand(const PlotArgs& args) {
  const fs::path out = args.out;
  const std::string map_file = args.map, title = args.title;
  std::vector<LabelledTrajectory> trajectories;
  for (const std::string& a : args.trajectories) {
    const size_t eq = a.find('=');
    const std::string file = eq == std::string::npos ? a : a.substr(eq + 1);
    auto t = ReadTum(file);
    if (!t.ok()) return BadInput(t.status().message());
    trajectories.push_back({eq == std::string::npos ? fs::path(file).stem().string() : a.substr(0, eq), std::move(t).value()});
  }
  std::optional<PointCloud> map;
  if (!map_file.empty()) {
    auto m = ReadPointCloud(map_file);
    if (!m.ok()) return BadInput(m.status().message());
    map = std::move(m).value();
  }
  if (auto st = WriteTrajectoriesFigure(out, trajectories, map ? &*map : nullptr, title); !st.ok()) return BadInput(st.message());
  std::cout << "figure: " << out.string() << "\n";
  return 0;
}

}  // namespace vlma::cli
