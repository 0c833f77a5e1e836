#include "client/changes.h"

#include <unistd.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>

#include "client/change_outputs.h"
#include "io/covariance.h"
#include "io/session.h"
#include "io/trajectory.h"

namespace vlma::cli {
namespace {

namespace fs = std::filesystem;

int Bad(const std::string& msg) {
  std::cerr << "vlma changes: " << msg << "\n";
  return 2;
}

Result<Session> LoadFolder(const std::string& dir, const char* role) {
  SessionReport report;
  SessionLoadOptions lo;
  lo.check_image_headers = false;
  auto s = LoadSession(dir, lo, &report);
  if (!s.ok()) return Status(s.status().code(), std::string(role) + " session " + dir + ":\n" + report.ToString());
  return s;
}

/// (target time, reference time) of the accepted matches in OUT/matches.csv (empty when the
/// file is missing: the pairing then uses the nearest reference scan).
std::vector<std::pair<TimeNs, TimeNs>> AcceptedMatches(const fs::path& csv) {
  std::vector<std::pair<TimeNs, TimeNs>> out;
  std::ifstream f(csv);
  std::string line;
  std::getline(f, line);  // header
  while (std::getline(f, line)) {
    const auto comma = line.find(','), second = line.find(',', comma + 1);
    if (comma == std::string::npos || second == std::string::npos) continue;
    if (line.size() < 9 || line.compare(line.size() - 8, 8, "accepted") != 0) continue;
    try {
      out.emplace_back(std::stoll(line.substr(0, comma)), std::stoll(line.substr(comma + 1, second - comma - 1)));
    } catch (const std::exception&) {
    }
  }
  return out;
}

class Bar {
 public:
  explicit Bar(bool on) : on_(on && isatty(STDERR_FILENO)) {}
  void operator()(const std::string& stage, double f) const {
    if (!on_) return;
    const int width = 30, filled = static_cast<int>(std::clamp(f, 0.0, 1.0) * width);
    std::fprintf(stderr, "\r%-10s [%s%s] %3.0f%%", stage.c_str(), std::string(static_cast<size_t>(filled), '#').c_str(),
                 std::string(static_cast<size_t>(width - filled), '.').c_str(), 100 * f);
    if (f >= 1.0) std::fprintf(stderr, "\n");
  }

 private:
  bool on_;
};

}  // namespace

void AddChangesOfflineOptions(CLI::App& app, ChangesOfflineArgs& a) {
  app.add_option("--reference", a.reference, "offline: reference session folder");
  app.add_option("--target", a.target, "offline: target session folder");
  app.add_option("--alignment", a.alignment, "offline: output folder of `vlma align` (aligned_trajectory.tum)");
  app.add_option("--out", a.out, "offline: output folder");
  app.add_option("--method", a.method, "m3c2 (default) or c2c (thresholded nearest-neighbour baseline)")
      ->check(CLI::IsMember({"m3c2", "c2c"}));
  app.add_option("--threshold", a.threshold_m, "c2c: significance threshold, m (default: the M3C2 median LoD95)");
  app.add_flag("--no-covariance", a.no_covariance, "ignore aligned_covariance.csv (no registration term in the LoD)");
  app.add_flag("--no-images", a.no_images, "do not write before/after images");
  app.add_flag("--quiet", a.quiet, "no progress bar");
  auto& e = a.engine;
  app.add_option("--core-spacing", e.core_spacing_m, "core point grid, m")->capture_default_str();
  app.add_option("--cylinder-radius", e.m3c2.cylinder_radius, "M3C2 cylinder radius d/2, m")->capture_default_str();
  app.add_option("--normal-radius", e.m3c2.normal_radius, "normal scale D/2, m")->capture_default_str();
  app.add_option("--max-depth", e.m3c2.max_depth, "cylinder half-length, m")->capture_default_str();
  app.add_option("--window", e.window_s, "half-width of a pass, s")->capture_default_str();
  app.add_option("--max-range", e.max_range_m, "scan points farther from the sensor are ignored, m")->capture_default_str();
  app.add_option("--min-change", e.min_change_m, "changes whose median |distance| is below this are dropped, m")
      ->capture_default_str();
  app.add_option("--threads", e.num_threads, "threads")->capture_default_str();
}

int RunChangesOffline(const ChangesOfflineArgs& a) {
  if (a.reference.empty() || a.target.empty() || a.alignment.empty() || a.out.empty()) {
    return Bad("the offline form needs --reference, --target, --alignment and --out (or give SESSION for the "
               "changes a server stored)");
  }
  changes::ChangeOptions o = a.engine;
  o.method = a.method == "c2c" ? changes::ChangeMethod::kCloudToCloud : changes::ChangeMethod::kM3c2;
  if (auto st = o.Validate(); !st.ok()) return Bad(st.message());
  auto ref = LoadFolder(a.reference, "reference");
  if (!ref.ok()) return Bad(ref.status().message());
  auto tgt = LoadFolder(a.target, "target");
  if (!tgt.ok()) return Bad(tgt.status().message());
  const fs::path align_dir = a.alignment;
  auto aligned = ReadTum(align_dir / "aligned_trajectory.tum");
  if (!aligned.ok()) return Bad(aligned.status().message() + " (was the alignment successful?)");
  changes::ChangeSessionInput rin{&*ref, ref->trajectory, {}, {}};
  changes::ChangeSessionInput tin{&*tgt, *aligned, {}, AcceptedMatches(align_dir / "matches.csv")};
  const fs::path cov_file = align_dir / "aligned_covariance.csv";
  if (!a.no_covariance && fs::exists(cov_file)) {
    auto cov = ReadCovarianceCsv(cov_file);
    if (!cov.ok()) return Bad(cov.status().message());
    tin.covariance = changes::CovariancesAt(cov->stamps, cov->covariance, *aligned);
  } else if (!a.no_covariance) {
    std::cerr << "vlma changes: no " << cov_file.string() << ": the LoD has no registration term\n";
  }
  const fs::path out = a.out;
  std::error_code ec;
  fs::create_directories(out, ec);
  if (ec) return Bad("cannot create " + out.string() + ": " + ec.message());
  const Bar bar(!a.quiet);
  if (o.method == changes::ChangeMethod::kCloudToCloud && a.threshold_m <= 0) {
    changes::ChangeOptions m = o;
    m.method = changes::ChangeMethod::kM3c2;
    auto first = changes::DetectChanges(rin, tin, m, [&](const std::string& s, double f) { bar("m3c2 " + s, f); });
    if (!first.ok()) return Bad(first.status().ToString());
    o.c2c_threshold_m = std::max(first->median_lod_m, 1e-3);
    std::printf("c2c threshold = M3C2 median LoD95 = %.4f m\n", o.c2c_threshold_m);
  } else if (a.threshold_m > 0) {
    o.c2c_threshold_m = a.threshold_m;
  }
  auto r = changes::DetectChanges(rin, tin, o, [&](const std::string& s, double f) { bar(s, f); });
  if (!r.ok()) return Bad(r.status().ToString());
  std::vector<ChangeImages> images(r->changes.size());
  if (!a.no_images) {
    const auto before = WriteChangeViews(out, *r, *ref, ref->trajectory, true);
    const auto after = WriteChangeViews(out, *r, *tgt, *aligned, false);
    for (size_t i = 0; i < images.size(); ++i) images[i] = {before[i], after[i]};
  }
  const std::string frame = "reference session world (as aligned_trajectory.tum)";
  Status st = WriteChangesJson(out / "changes.json", *r, a.reference, a.target, frame, images);
  if (st.ok()) st = WriteChangeMapPly(out / "change_map.ply", r->cores);
  if (st.ok()) {
    char caption[256];
    std::snprintf(caption, sizeof caption, "%s: %zu changes, %zu cores compared, median LoD95 %.1f mm",
                  changes::ChangeMethodName(r->method), r->changes.size(), r->cores.size(), 1000 * r->median_lod_m);
    st = WriteChangesFigure(out / "changes.png", *r, caption);
  }
  if (!st.ok()) return Bad(st.ToString());
  std::printf("%-12s %10s %10s\n", "stage", "time_ms", "cpu_ms");
  for (const auto& s : r->stages) std::printf("%-12s %10.1f %10.1f\n", s.name.c_str(), s.time_ms, s.cpu_ms);
  std::printf("%s: %zu changes; cores: %zu measured, %zu open losses, %zu open gains, %zu unseen; median LoD95 %.4f m "
              "(registration sigma %.4f m); total %.1f s\n",
              changes::ChangeMethodName(r->method), r->changes.size(), r->measured_cores, r->open_loss_cores,
              r->open_gain_cores, r->unseen_cores, r->median_lod_m, r->median_registration_sigma_m, r->total_ms / 1000);
  for (const auto& c : r->changes) {
    std::printf("  #%-3d %-5s at (%.2f, %.2f, %.2f)  %5.2f m2  %s %.3f m  +- %.3f  conf %.2f\n", c.id,
                changes::ChangeKindName(c.kind), c.center.x(), c.center.y(), c.center.z(), c.area_m2,
                c.kind == changes::ChangeKind::kGain ? "height" : "depth", c.magnitude_m, c.mean_lod_m, c.confidence);
  }
  std::printf("outputs in %s\n", out.string().c_str());
  return 0;
}

}  // namespace vlma::cli
