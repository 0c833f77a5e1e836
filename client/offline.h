#pragma once
/// The `vlma` CLI's offline commands: `align` (two session folders -> alignment outputs)
/// and `evaluate` (metrics of an alignment against ground truth and map quality).
/// Exit codes: 0 aligned / ok, 2 bad input, 3 no_overlap.

namespace vlma::cli {

int AlignCommand(int argc, char** argv);
int EvaluateCommand(int argc, char** argv);
/// `plot`: top-down figure of trajectories in one frame.
int PlotCommand(int argc, char** argv);

}  // namespace vlma::cli
