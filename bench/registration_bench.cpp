/// registration_bench: vlma's GICP against PCL's pcl::GeneralizedIterativeClosestPoint on
/// the same downsampled clouds, from the same guess, with the same max correspondence
/// distance, neighbour count and iteration cap.
///
///   registration_bench [--data DIR] [--voxel 0.15] [--repeat N] [--max-corr 1.0]
///                      [--max-iter 50] [--neighbors 10]
///                      [--source FILE --target FILE --truth FILE] [--guess "x y z roll pitch yaw"
///                      | --guess-file FILE] [--label NAME] [--json FILE]
///
/// DIR (default: $VLMA_REAL_DATA) must hold gicp_pair/{source,target}.ply and
/// gicp_pair/T_target_source.txt; without it a synthetic scene with a known transform is
/// used. --source/--target (any cloud format io/ reads) with --truth (4x4 T_target_source)
/// take two clouds instead, e.g. the aggregates bench/dump_aggregate cuts from simulated
/// sessions. The guess defaults to the identity; --guess takes metres and degrees,
/// --guess-file a 4x4 matrix. --json writes the table as JSON. Times are wall-clock medians over N runs and include everything each library needs
/// from the downsampled clouds to the pose: KD-trees, covariances, iterations.

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iomanip>
#include <iostream>
#include <sstream>
#include <string>
#include <vector>

#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/registration/gicp.h>

#include "align/gicp.h"
#include "align/voxel.h"
#include "bench/flags.h"
#include "core/se3.h"
#include "io/pointcloud.h"
#include "tests/registration/synthetic_scene.h"

namespace {

using vlma::Pose;
using vlma::PointCloud;
using Clock = std::chrono::steady_clock;

struct Args {
  std::string data;
  double voxel = 0.15;
  int repeat = 5;
  double max_corr = 1.0;
  int max_iter = 50;
  int neighbors = vlma::GicpOptions{}.num_neighbors;
  std::string source, target, truth;  // two clouds + true T_target_source (4x4 file)
  std::string guess;                   // "x y z roll pitch yaw" (m, deg)
  std::string guess_file;              // 4x4
  std::string label;
  std::string json;
};

struct Input {
  std::string name;
  PointCloud target, source;  // downsampled
  size_t raw_target = 0, raw_source = 0;
  Pose reference = Pose::Identity();
  Pose guess = Pose::Identity();
  vlma::KdTree target_tree;  // over `target`, for the fit column only
};

struct Outcome {
  std::string name;
  double median_ms = 0.0;
  double min_ms = 0.0;
  int iterations = 0;
  bool converged = false;
  Pose T_target_source = Pose::Identity();
  double translation_error_m = 0.0;
  double rotation_error_deg = 0.0;
  double fit_mean_m = 0.0;  // mean nearest-target distance of the source within 0.5 m
  double fit_inliers = 0.0;
};

/// Method-neutral fit of a pose (vlma::EvaluateFitness on the downsampled clouds).
void Fit(const Input& input, const Pose& T_target_source, Outcome* out) {
  auto fit = vlma::EvaluateFitness(input.target_tree, input.source, T_target_source, 0.5, 1);
  if (fit.ok()) {
    out->fit_mean_m = fit->mean_distance;
    out->fit_inliers = fit->inlier_ratio;
  }
}

std::string JsonEscape(const std::string& s) {
  std::string out;
  for (const char c : s) {
    if (c == '"' || c == '\\') out += '\\';
    out += c;
  }
  return out;
}

void Usage() {
  std::cerr << "usage: registration_bench [--data DIR] [--voxel M] [--repeat N] [--max-corr M]"
               " [--max-iter N] [--neighbors K]\n"
               "         [--source FILE --target FILE --truth FILE] [--guess \"x y z roll pitch yaw\""
               " | --guess-file FILE] [--label NAME] [--json FILE]\n";
}

bool ParseArgs(int argc, char** argv, Args* args) {
  if (const char* env = std::getenv("VLMA_REAL_DATA")) args->data = env;
  const bool parsed = vlma::bench::ParseFlagPairs(argc, argv, [&](const std::string& flag, const std::string& value) {
    if (flag == "--data") args->data = value;
    else if (flag == "--voxel") args->voxel = std::stod(value);
    else if (flag == "--repeat") args->repeat = std::stoi(value);
    else if (flag == "--max-corr") args->max_corr = std::stod(value);
    else if (flag == "--max-iter") args->max_iter = std::stoi(value);
    else if (flag == "--neighbors") args->neighbors = std::stoi(value);
    else if (flag == "--source") args->source = value;
    else if (flag == "--target") args->target = value;
    else if (flag == "--truth") args->truth = value;
    else if (flag == "--guess") args->guess = value;
    else if (flag == "--guess-file") args->guess_file = value;
    else if (flag == "--label") args->label = value;
    else if (flag == "--json") args->json = value;
    else return false;
    return true;
  });
  if (!parsed) return false;
  if (args->repeat < 1 || !(args->voxel > 0.0)) {
    std::cerr << "--repeat must be >= 1 and --voxel > 0\n";
    return false;
  }
  if (args->source.empty() != args->target.empty() || args->source.empty() != args->truth.empty()) {
    std::cerr << "--source, --target and --truth go together\n";
    return false;
  }
  if (!args->guess.empty() && !args->guess_file.empty()) {
    std::cerr << "give --guess or --guess-file, not both\n";
    return false;
  }
  return true;
}

bool ReadMatrix4(const std::filesystem::path& path, Pose* T) {
  std::ifstream in(path);
  Eigen::Matrix4d m;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c)
      if (!(in >> m(r, c))) return false;
  T->matrix() = m;
  return true;
}

vlma::Status LoadInput(const Args& args, Input* input) {
  PointCloud target, source;
  if (!args.guess_file.empty() && !ReadMatrix4(args.guess_file, &input->guess)) {
    return vlma::DataLoss("cannot read 4x4 matrix from " + args.guess_file);
  }
  if (!args.guess.empty()) {
    std::istringstream in(args.guess);
    double v[6];
    for (double& x : v) {
      if (!(in >> x)) return vlma::InvalidArgument("--guess wants \"x y z roll pitch yaw\" (m, deg)");
    }
    const double d = M_PI / 180.0;
    input->guess = vlma::MakePose(Eigen::Vector3d(v[0], v[1], v[2]), v[3] * d, v[4] * d, v[5] * d);
  }
  if (!args.source.empty()) {
    VLMA_ASSIGN_OR_RETURN(target, vlma::ReadPointCloud(args.target));
    VLMA_ASSIGN_OR_RETURN(source, vlma::ReadPointCloud(args.source));
    if (!ReadMatrix4(args.truth, &input->reference)) {
      return vlma::DataLoss("cannot read 4x4 matrix from " + args.truth);
    }
    input->name = args.label.empty() ? "source " + args.source + ", target " + args.target : args.label;
  } else if (!args.data.empty()) {
    const std::filesystem::path dir = std::filesystem::path(args.data) / "gicp_pair";
    VLMA_ASSIGN_OR_RETURN(target, vlma::ReadPly(dir / "target.ply"));
    VLMA_ASSIGN_OR_RETURN(source, vlma::ReadPly(dir / "source.ply"));
    if (!ReadMatrix4(dir / "T_target_source.txt", &input->reference)) {
      return vlma::DataLoss("cannot read 4x4 matrix from " + (dir / "T_target_source.txt").string());
    }
    input->name = "real gicp_pair (" + dir.string() + ")";
  } else {
    const vlma::testing::SyntheticScene scene(7);
    input->reference = vlma::MakePose(Eigen::Vector3d(0.45, 0.15, -0.05), 0.3 * M_PI / 180,
                                      -0.2 * M_PI / 180, 3.0 * M_PI / 180);
    target.points = scene.Sample(70000, 0.01, 1);
    source.points = scene.SampleInFrame(70000, 0.01, 2, input->reference.inverse());
    input->name = "synthetic scene (no --data / VLMA_REAL_DATA)";
  }
  input->raw_target = target.size();
  input->raw_source = source.size();
  VLMA_ASSIGN_OR_RETURN(input->target, vlma::VoxelDownsample(target, args.voxel));
  VLMA_ASSIGN_OR_RETURN(input->source, vlma::VoxelDownsample(source, args.voxel));
  input->target_tree = vlma::KdTree(input->target.points);
  return vlma::Status::Ok();
}

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 == 1 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

void Score(const Input& input, const std::vector<double>& times, Outcome* out) {
  out->median_ms = Median(times);
  out->min_ms = *std::min_element(times.begin(), times.end());
  const Pose delta = input.reference.inverse() * out->T_target_source;
  out->translation_error_m = vlma::TranslationNorm(delta);
  out->rotation_error_deg = vlma::RotationAngleDeg(delta);
  Fit(input, out->T_target_source, out);
}

/// Exposes the iteration count PCL keeps protected.
class PclGicp : public pcl::GeneralizedIterativeClosestPoint<pcl::PointXYZ, pcl::PointXYZ> {
 public:
  int iterations() const { return nr_iterations_; }
};

pcl::PointCloud<pcl::PointXYZ>::Ptr ToPcl(const PointCloud& cloud) {
  auto out = pcl::make_shared<pcl::PointCloud<pcl::PointXYZ>>();
  out->reserve(cloud.size());
  for (const auto& p : cloud.points) out->push_back(pcl::PointXYZ(p.x(), p.y(), p.z()));
  return out;
}

Outcome RunPcl(const Input& input, const Args& args) {
  Outcome out;
  out.name = "PCL GICP";
  const auto target = ToPcl(input.target);  // conversion outside the timing
  const auto source = ToPcl(input.source);
  const Eigen::Matrix4f guess = input.guess.matrix().cast<float>();
  std::vector<double> times;
  for (int r = 0; r < args.repeat; ++r) {
    pcl::PointCloud<pcl::PointXYZ> aligned;
    const Clock::time_point start = Clock::now();
    PclGicp gicp;
    gicp.setInputSource(source);
    gicp.setInputTarget(target);
    gicp.setMaxCorrespondenceDistance(args.max_corr);
    gicp.setMaximumIterations(args.max_iter);
    gicp.setCorrespondenceRandomness(args.neighbors);
    gicp.setTransformationEpsilon(1e-4);
    gicp.setRotationEpsilon(1e-4);
    gicp.align(aligned, guess);
    times.push_back(std::chrono::duration<double, std::milli>(Clock::now() - start).count());
    out.iterations = gicp.iterations();
    out.converged = gicp.hasConverged();
    out.T_target_source.matrix() = gicp.getFinalTransformation().cast<double>();
  }
  Score(input, times, &out);
  return out;
}

vlma::GicpOptions VlmaOptions(const Args& args, int threads) {
  vlma::GicpOptions options;
  options.max_iterations = args.max_iter;
  options.max_correspondence_distance = args.max_corr;
  options.num_neighbors = args.neighbors;
  options.num_threads = threads;
  return options;
}

Outcome RunVlma(const Input& input, const Args& args, int threads) {
  Outcome out;
  out.name = "vlma GICP, " + std::to_string(threads) + " thread" + (threads > 1 ? "s" : "");
  const vlma::GicpOptions options = VlmaOptions(args, threads);
  std::vector<double> times;
  for (int r = 0; r < args.repeat; ++r) {
    const Clock::time_point start = Clock::now();
    auto result = vlma::AlignGicp(input.target, input.source, input.guess, options);
    times.push_back(std::chrono::duration<double, std::milli>(Clock::now() - start).count());
    if (!result.ok()) {
      std::cerr << "vlma GICP failed: " << result.status().ToString() << "\n";
      std::exit(1);
    }
    out.iterations = result->iterations;
    out.converged = result->converged;
    out.T_target_source = result->T_target_source;
  }
  Score(input, times, &out);
  return out;
}

/// Where vlma's time goes (median ms): target prep, source prep, iterations.
void PrintBreakdown(const Input& input, const Args& args, int threads) {
  const vlma::GicpOptions options = VlmaOptions(args, threads);
  std::vector<double> target_ms, source_ms, align_ms;
  for (int r = 0; r < args.repeat; ++r) {
    Clock::time_point t0 = Clock::now();
    auto target = vlma::GicpTarget::Create(input.target, options);
    Clock::time_point t1 = Clock::now();
    auto source = vlma::GicpCloud::Create(input.source, options);
    Clock::time_point t2 = Clock::now();
    if (!target.ok() || !source.ok()) return;
    auto result = vlma::AlignGicp(*target, *source, input.guess, options);
    Clock::time_point t3 = Clock::now();
    if (!result.ok()) return;
    target_ms.push_back(std::chrono::duration<double, std::milli>(t1 - t0).count());
    source_ms.push_back(std::chrono::duration<double, std::milli>(t2 - t1).count());
    align_ms.push_back(std::chrono::duration<double, std::milli>(t3 - t2).count());
  }
  std::printf("  vlma %d thread(s) breakdown: target prep %.1f ms, source prep %.1f ms, "
              "iterations %.1f ms\n",
              threads, Median(target_ms), Median(source_ms), Median(align_ms));
}

void PrintRow(const Outcome& o) {
  std::printf("%-22s %10.1f %10.1f %6d %6s %12.2f %12.3f %10.3f %8.4f\n", o.name.c_str(),
              o.median_ms, o.min_ms, o.iterations, o.converged ? "yes" : "no",
              o.translation_error_m * 100.0, o.rotation_error_deg, o.fit_mean_m * 100.0,
              o.fit_inliers);
}

}  // namespace

int main(int argc, char** argv) {
  Args args;
  if (!ParseArgs(argc, argv, &args)) {
    Usage();
    return 2;
  }
  Input input;
  if (const vlma::Status s = LoadInput(args, &input); !s.ok()) {
    std::cerr << "registration_bench: " << s.ToString() << "\n";
    return 1;
  }
  std::printf("data: %s\n", input.name.c_str());
  std::printf("clouds: target %zu -> %zu, source %zu -> %zu points (voxel %.3f m)\n",
              input.raw_target, input.target.size(), input.raw_source, input.source.size(),
              args.voxel);
  const char* wait_policy = std::getenv("OMP_WAIT_POLICY");
  std::printf("OMP_WAIT_POLICY=%s (passive avoids spin-wait stalls when other processes "
              "load the cores)\n",
              wait_policy != nullptr ? wait_policy : "(unset: libgomp default)");
  const Pose guess_error = input.reference.inverse() * input.guess;
  std::printf("reference: %.3f m, %.3f deg; guess: %s (off by %.3f m, %.3f deg); max corr %.2f m, "
              "max iter %d, k %d, repeat %d\n\n",
              vlma::TranslationNorm(input.reference), vlma::RotationAngleDeg(input.reference),
              input.guess.isApprox(Pose::Identity()) ? "identity" : "given",
              vlma::TranslationNorm(guess_error), vlma::RotationAngleDeg(guess_error), args.max_corr,
              args.max_iter, args.neighbors, args.repeat);

  const Outcome pcl = RunPcl(input, args);
  const Outcome vlma1 = RunVlma(input, args, 1);
  const Outcome vlma2 = RunVlma(input, args, 2);

  Outcome reference;
  reference.name = "(reference pose)";
  reference.T_target_source = input.reference;
  Fit(input, input.reference, &reference);

  std::printf("%-22s %10s %10s %6s %6s %12s %12s %10s %8s\n", "method", "median ms", "min ms",
              "iter", "conv", "t err (cm)", "r err (deg)", "fit (cm)", "inliers");
  for (const Outcome* o : {&pcl, &vlma1, &vlma2}) PrintRow(*o);
  std::printf("%-22s %10s %10s %6s %6s %12s %12s %10.3f %8.4f\n", reference.name.c_str(), "", "",
              "", "", "", "", reference.fit_mean_m * 100.0, reference.fit_inliers);
  std::printf("(fit: mean distance of downsampled source points to their nearest target point "
              "within 0.5 m, and the fraction within)\n");
  std::printf("\nspeed-up PCL/vlma: %.2fx (1 thread), %.2fx (2 threads)\n",
              pcl.median_ms / vlma1.median_ms, pcl.median_ms / vlma2.median_ms);
  const Pose diff = pcl.T_target_source.inverse() * vlma2.T_target_source;
  std::printf("vlma vs PCL estimate: %.2f cm, %.3f deg\n", vlma::TranslationNorm(diff) * 100.0,
              vlma::RotationAngleDeg(diff));
  PrintBreakdown(input, args, 1);
  PrintBreakdown(input, args, 2);
  if (!args.json.empty()) {
    std::ofstream j(args.json);
    j << std::setprecision(10) << "{\"data\": \"" << JsonEscape(input.name) << "\", \"voxel_m\": " << args.voxel
      << ", \"raw_target_points\": " << input.raw_target << ", \"raw_source_points\": " << input.raw_source
      << ", \"target_points\": " << input.target.size() << ", \"source_points\": " << input.source.size()
      << ", \"true_translation_m\": " << vlma::TranslationNorm(input.reference)
      << ", \"true_rotation_deg\": " << vlma::RotationAngleDeg(input.reference)
      << ", \"guess_translation_error_m\": " << vlma::TranslationNorm(guess_error)
      << ", \"guess_rotation_error_deg\": " << vlma::RotationAngleDeg(guess_error) << ", \"max_corr_m\": "
      << args.max_corr << ", \"max_iter\": " << args.max_iter << ", \"neighbors\": " << args.neighbors
      << ", \"repeat\": " << args.repeat << ",\n \"methods\": [";
    bool first = true;
    for (const Outcome* o : {&pcl, &vlma1, &vlma2}) {
      j << (first ? "\n  " : ",\n  ") << "{\"name\": \"" << o->name << "\", \"median_ms\": " << o->median_ms
        << ", \"min_ms\": " << o->min_ms << ", \"iterations\": " << o->iterations
        << ", \"converged\": " << (o->converged ? "true" : "false")
        << ", \"translation_error_m\": " << o->translation_error_m
        << ", \"rotation_error_deg\": " << o->rotation_error_deg << ", \"fit_mean_m\": " << o->fit_mean_m
        << ", \"fit_inliers\": " << o->fit_inliers << "}";
      first = false;
    }
    j << "],\n \"reference_fit_mean_m\": " << reference.fit_mean_m << ", \"reference_fit_inliers\": "
      << reference.fit_inliers << "}\n";
    if (!j) {
      std::cerr << "registration_bench: cannot write " << args.json << "\n";
      return 1;
    }
  }
  return 0;
}
