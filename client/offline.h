#pragma once
/// The `vlma` CLI's offline commands: `align` (two session folders -> alignment outputs),
/// `evaluate` (metrics of an alignment against ground truth and map quality) and `plot`.
/// Each takes its parsed arguments (the command line is client/main.cpp's, on CLI11).
/// Exit codes: 0 aligned / ok, 2 bad input, 3 no_overlap.

#include <string>
#include <vector>

#include "align/pipeline.h"

namespace CLI {
class App;
}

namespace vlma::cli {

struct OfflineAlignArgs {
  std::string reference, target, out;  ///< session folders, output folder
  std::string method = "vlma";
  bool no_scancontext = false, no_verify = false, no_lidar_retrieval = false;
  bool quiet = false, no_map = false, no_covariance = false;
  bool full_resolution_source = false, no_depth_guess = false, coarse_after_depth_guess = false;
  bool point_gicp = false, lidar_where_needed = false;
  PipelineOptions pipeline;  ///< --threads, --registration-stride, --scan-voxel bind here
};

/// The offline-only options of `vlma align` (not --reference, --method and the --no-*
/// filter flags, which the remote form shares: the caller adds those).
void DefineOfflineAlignArgs(CLI::App& app, OfflineAlignArgs& a);
int AlignCommand(const OfflineAlignArgs& a);

struct EvaluateArgs {
  std::string reference, target, alignment, reference_trajectory;
  double voxel_m = 0.05;
  bool json = false, no_maps = false;
};
void DefineEvaluateArgs(CLI::App& app, EvaluateArgs& a);
int EvaluateCommand(const EvaluateArgs& a);

struct PlotArgs {
  std::string out, map, title = "top-down view";
  std::vector<std::string> trajectories;  ///< [LABEL=]FILE.tum
};
void DefinePlotArgs(CLI::App& app, PlotArgs& a);
/// `plot`: top-down figure of trajectories in one frame.
int PlotCommand(const PlotArgs& a);

}  // namespace vlma::cli
