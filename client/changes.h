#pragma once
/// `vlma changes` offline: change detection between two session folders, the target placed
/// by an alignment written by `vlma align` (client/change_outputs.h lists the files).
/// The command body takes parsed options (ChangesOfflineArgs), so any argument parser can
/// drive it. Exit codes: 0 ok, 2 bad input.

#include <string>

#include "align/changes/detect.h"

namespace CLI {
class App;
}

namespace vlma::cli {

struct ChangesOfflineArgs {
  std::string reference, target, alignment, out;
  std::string method = "m3c2";     ///< m3c2 | c2c
  double threshold_m = 0.0;        ///< c2c: significance threshold (0: the M3C2 run's median LoD95)
  bool no_covariance = false;      ///< ignore OUT/aligned_covariance.csv (no registration term)
  bool no_images = false;          ///< skip the before/after images
  bool quiet = false;
  changes::ChangeOptions engine;   ///< tuning (core spacing, cylinder, window, range, threads)
};

/// Registers the options of `vlma changes --reference ...` on a CLI11 (sub)command.
void AddChangesOfflineOptions(CLI::App& app, ChangesOfflineArgs& args);
int RunChangesOffline(const ChangesOfflineArgs& args);

}  // namespace vlma::cli
