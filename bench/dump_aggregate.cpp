/// dump_aggregate: writes a registration pair cut from two simulated sessions, for
/// registration_bench: the 2R+1-scan aggregates (align/aggregate.h, the pipeline's
/// aggregation) around a truly matching pair of scan times, each in its middle scan's lidar
/// frame, plus the true transform between them from the sessions' ground truth.
///
///   dump_aggregate --reference REF --target TGT --out DIR [--radius 18] [--voxel 0.05]
///                  [--max-yaw 30] [--max-distance 2] [--reference-time S --target-time S]
///
/// The pair: among scans at least R from either session end, the (reference, target) scans
/// whose true positions are closest, preferring pairs whose true relative rotation is within
/// --max-yaw degrees (where eq. 4.5's guess, "both sensors stood at the same pose", is the
/// identity) if such a pair lies within --max-distance metres; otherwise (a reversed route)
/// the closest pair is taken and, if its rotation exceeds --max-yaw, the guess gets the true
/// yaw rounded to ScanContext's 6-degree column (what the pipeline's ScanContext yaw gives
/// it), translation zero. --reference-time/--target-time (seconds
/// from each session's first scan) force the pair.
///
/// Writes DIR/target.ply (reference aggregate = the GICP target), DIR/source.ply (target
/// session aggregate = the GICP source), DIR/T_target_source.txt (truth, 4x4),
/// DIR/guess.txt (4x4) and DIR/pair.json. The truth is inv(T_asset_Lref) * T_asset_Ltgt from
/// ground_truth.tum; the aggregates are built with each session's estimated (drifting)
/// trajectory, as the pipeline does, so over the +-R scans they carry a little local drift.

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include "align/aggregate.h"
#include "bench/flags.h"
#include "core/se3.h"
#include "io/pointcloud.h"
#include "io/session.h"

namespace {

namespace fs = std::filesystem;
using vlma::Pose;

struct Args {
  std::string reference, target, out;
  int radius = 18;
  double voxel = 0.05;
  double max_yaw_deg = 30.0;
  double max_distance_m = 2.0;
  std::optional<double> reference_time_s, target_time_s;
};

void Usage() {
  std::cerr << "usage: dump_aggregate --reference REF --target TGT --out DIR [--radius 18] [--voxel 0.05]\n"
               "                      [--max-yaw 30] [--max-distance 2] [--reference-time S --target-time S]\n";
}

bool ParseArgs(int argc, char** argv, Args* a) {
  const bool parsed = vlma::bench::ParseFlagPairs(argc, argv, [&](const std::string& flag, const std::string& v) {
    if (flag == "--reference") a->reference = v;
    else if (flag == "--target") a->target = v;
    else if (flag == "--out") a->out = v;
    else if (flag == "--radius") a->radius = std::stoi(v);
    else if (flag == "--voxel") a->voxel = std::stod(v);
    else if (flag == "--max-yaw") a->max_yaw_deg = std::stod(v);
    else if (flag == "--max-distance") a->max_distance_m = std::stod(v);
    else if (flag == "--reference-time") a->reference_time_s = std::stod(v);
    else if (flag == "--target-time") a->target_time_s = std::stod(v);
    else return false;
    return true;
  });
  if (!parsed) return false;
  if (a->reference.empty() || a->target.empty() || a->out.empty()) {
    std::cerr << "--reference, --target and --out are required\n";
    return false;
  }
  if (a->reference_time_s.has_value() != a->target_time_s.has_value()) {
    std::cerr << "--reference-time and --target-time go together\n";
    return false;
  }
  return true;
}

bool WriteMatrix(const fs::path& path, const Pose& T) {
  std::FILE* f = std::fopen(path.c_str(), "w");
  if (f == nullptr) return false;
  for (int r = 0; r < 4; ++r) {
    std::fprintf(f, "%.12g %.12g %.12g %.12g\n", T.matrix()(r, 0), T.matrix()(r, 1), T.matrix()(r, 2),
                 T.matrix()(r, 3));
  }
  return std::fclose(f) == 0;
}

/// Index of the scan nearest to first-scan + s seconds.
size_t ScanAt(const vlma::Session& s, double seconds) {
  const vlma::TimeNs t = s.scans.front().stamp + vlma::FromSeconds(seconds);
  size_t best = 0;
  for (size_t i = 0; i < s.scans.size(); ++i) {
    if (std::llabs(s.scans[i].stamp - t) < std::llabs(s.scans[best].stamp - t)) best = i;
  }
  return best;
}

int Fail(const std::string& what) {
  std::cerr << "dump_aggregate: " << what << "\n";
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  Args args;
  if (!ParseArgs(argc, argv, &args)) {
    Usage();
    return 2;
  }
  vlma::SessionLoadOptions lo;
  lo.check_scans = false;
  lo.check_image_headers = false;
  auto ref = vlma::LoadSession(args.reference, lo);
  if (!ref.ok()) return Fail(ref.status().ToString());
  auto tgt = vlma::LoadSession(args.target, lo);
  if (!tgt.ok()) return Fail(tgt.status().ToString());
  if (!ref->ground_truth || !tgt->ground_truth) return Fail("both sessions need ground_truth.tum");

  // True poses of the candidate scans (far enough from the ends for a full window).
  auto truth = [](const vlma::Session& s, size_t i) -> std::optional<Pose> {
    auto p = s.ground_truth->At(s.scans[i].stamp);
    if (!p.ok() || !s.trajectory.At(s.scans[i].stamp).ok()) return std::nullopt;
    return *p;
  };
  const size_t R = static_cast<size_t>(std::max(args.radius, 0));
  size_t best_r = 0, best_t = 0;
  bool found = false, yaw_ok = false;
  double best_d = std::numeric_limits<double>::infinity();
  if (args.reference_time_s) {
    best_r = ScanAt(*ref, *args.reference_time_s);
    best_t = ScanAt(*tgt, *args.target_time_s);
    found = truth(*ref, best_r) && truth(*tgt, best_t);
    if (found) {
      const Pose rel = truth(*ref, best_r)->inverse() * *truth(*tgt, best_t);
      best_d = vlma::TranslationNorm(rel);
      yaw_ok = vlma::RotationAngleDeg(rel) <= args.max_yaw_deg;
    }
  } else {
    std::vector<std::optional<Pose>> rp(ref->scans.size()), tp(tgt->scans.size());
    for (size_t i = R; i + R < ref->scans.size(); ++i) rp[i] = truth(*ref, i);
    for (size_t j = R; j + R < tgt->scans.size(); ++j) tp[j] = truth(*tgt, j);
    double best_any = std::numeric_limits<double>::infinity();
    size_t any_r = 0, any_t = 0;
    for (size_t i = 0; i < rp.size(); ++i) {
      if (!rp[i]) continue;
      for (size_t j = 0; j < tp.size(); ++j) {
        if (!tp[j]) continue;
        const Pose rel = rp[i]->inverse() * *tp[j];
        const double d = vlma::TranslationNorm(rel);
        if (d < best_any) {
          best_any = d;
          any_r = i;
          any_t = j;
        }
        if (d < best_d && vlma::RotationAngleDeg(rel) <= args.max_yaw_deg) {
          best_d = d;
          best_r = i;
          best_t = j;
          yaw_ok = true;
        }
      }
    }
    found = yaw_ok || std::isfinite(best_any);
    if (found && (!yaw_ok || best_d > args.max_distance_m)) {
      best_r = any_r;
      best_t = any_t;
      best_d = best_any;
      yaw_ok = vlma::RotationAngleDeg(rp[any_r]->inverse() * *tp[any_t]) <= args.max_yaw_deg;
    }
  }
  if (!found) return Fail("no scan pair with ground truth and a full aggregate window");

  const Pose T_true = truth(*ref, best_r)->inverse() * *truth(*tgt, best_t);
  Pose guess = Pose::Identity();
  std::string guess_kind = "identity (eq. 4.5)";
  if (!yaw_ok) {
    const double yaw = vlma::Yaw(T_true.linear());
    const double step = 2.0 * M_PI / 60.0;
    guess = vlma::MakePose(Eigen::Vector3d::Zero(), 0.0, 0.0, std::round(yaw / step) * step);
    guess_kind = "ScanContext-like yaw (true yaw rounded to 6 deg), zero translation";
  }

  vlma::ScanCacheOptions co;
  co.capacity = 2 * R + 4;
  vlma::AggregateOptions ao;
  ao.radius = args.radius;
  ao.voxel = args.voxel;
  co.crop = ao.crop;
  vlma::ScanCache ref_cache(*ref, co), tgt_cache(*tgt, co);
  auto ra = vlma::AggregateScans(ref_cache, ref->scans[best_r].stamp, ao, vlma::AggregateFrame::kMiddleScan);
  if (!ra.ok()) return Fail("reference aggregate: " + ra.status().ToString());
  auto ta = vlma::AggregateScans(tgt_cache, tgt->scans[best_t].stamp, ao, vlma::AggregateFrame::kMiddleScan);
  if (!ta.ok()) return Fail("target aggregate: " + ta.status().ToString());

  const fs::path out = args.out;
  std::error_code ec;
  fs::create_directories(out, ec);
  if (ec) return Fail("cannot create " + out.string() + ": " + ec.message());
  if (auto s = vlma::WritePly(out / "target.ply", ra->cloud); !s.ok()) return Fail(s.ToString());
  if (auto s = vlma::WritePly(out / "source.ply", ta->cloud); !s.ok()) return Fail(s.ToString());
  if (!WriteMatrix(out / "T_target_source.txt", T_true) || !WriteMatrix(out / "guess.txt", guess)) {
    return Fail("cannot write matrices in " + out.string());
  }
  const double t_ref = vlma::ToSeconds(ref->scans[best_r].stamp - ref->scans.front().stamp);
  const double t_tgt = vlma::ToSeconds(tgt->scans[best_t].stamp - tgt->scans.front().stamp);
  std::ofstream j(out / "pair.json");
  j << "{\"reference\": \"" << args.reference << "\", \"target\": \"" << args.target << "\",\n"
    << " \"reference_scan\": " << best_r << ", \"target_scan\": " << best_t << ", \"reference_time_s\": " << t_ref
    << ", \"target_time_s\": " << t_tgt << ",\n"
    << " \"radius\": " << args.radius << ", \"voxel_m\": " << args.voxel << ", \"reference_points\": "
    << ra->cloud.size() << ", \"target_points\": " << ta->cloud.size() << ",\n"
    << " \"true_translation_m\": " << best_d << ", \"true_rotation_deg\": " << vlma::RotationAngleDeg(T_true)
    << ", \"true_yaw_deg\": " << vlma::Yaw(T_true.linear()) * 180.0 / M_PI << ",\n"
    << " \"guess\": \"" << guess_kind << "\", \"guess_translation_error_m\": "
    << vlma::TranslationNorm(T_true.inverse() * guess)
    << ", \"guess_rotation_error_deg\": " << vlma::RotationAngleDeg(T_true.inverse() * guess) << "}\n";
  if (!j) return Fail("cannot write pair.json");
  std::printf("pair: reference scan %zu (%.1f s), target scan %zu (%.1f s); true offset %.2f m, %.1f deg; "
              "aggregates %zu / %zu points; guess: %s\n",
              best_r, t_ref, best_t, t_tgt, best_d, vlma::RotationAngleDeg(T_true), ra->cloud.size(),
              ta->cloud.size(), guess_kind.c_str());
  return 0;
}
