// Loading the sessions into the common frame; pass windows of the reference and the pairing
// of target scans with reference scans (align/changes/detect.h, steps 1-2).
#include <omp.h>

#include <algorithm>
#include <memory>

#include "align/changes/detect_internal.h"

namespace vlma::changes::detail {
namespace {

/// Covariance of the pose sample nearest in time to `t`.
const Matrix6d& NearestCovariance(const ChangeSessionInput& in, TimeNs t) {
  const auto& st = in.T_frame_lidar.stamps;
  auto it = std::lower_bound(st.begin(), st.end(), t);
  size_t i = static_cast<size_t>(it - st.begin());
  if (i == st.size() || (i > 0 && t - st[i - 1] < st[i] - t)) --i;
  return in.covariance[i];
}

/// For each scan, the first and last scan index within +-window of it (time order).
void WindowRanges(const std::vector<TimeNs>& stamps, TimeNs window, std::vector<std::uint32_t>* lo,
                  std::vector<std::uint32_t>* hi) {
  const size_t n = stamps.size();
  lo->resize(n);
  hi->resize(n);
  size_t a = 0, b = 0;
  for (size_t i = 0; i < n; ++i) {
    while (stamps[a] < stamps[i] - window) ++a;
    while (b + 1 < n && stamps[b + 1] <= stamps[i] + window) ++b;
    (*lo)[i] = static_cast<std::uint32_t>(a);
    (*hi)[i] = static_cast<std::uint32_t>(b);
  }
}

/// The reference scan a target scan at `t` (sensor at `origin`) is paired with: the nearest
/// one within pair_max_distance_m, among those within +-pass_window_s of the reference time
/// its alignment matched nearest in time when `hints` are given; -1 if none.
std::int32_t PairOf(const Context& ctx, const std::vector<std::pair<TimeNs, TimeNs>>& hints, TimeNs t,
                    const Eigen::Vector3f& origin) {
  const ChangeOptions& o = *ctx.o;
  const float max2 = static_cast<float>(o.pair_max_distance_m * o.pair_max_distance_m);
  std::uint32_t idx = 0;
  float d2 = std::numeric_limits<float>::infinity();
  if (hints.empty()) return ctx.ref_origins.NearestSearch(origin, &idx, &d2, max2) ? static_cast<std::int32_t>(idx) : -1;
  auto it = std::lower_bound(hints.begin(), hints.end(), std::make_pair(t, TimeNs{0}));
  if (it == hints.end() || (it != hints.begin() && t - std::prev(it)->first < it->first - t)) --it;
  const TimeNs centre = it->second + (t - it->first);
  const TimeNs pass = FromSeconds(o.pass_window_s);
  const auto& stamps = ctx.ref->stamps;
  const auto lo = std::lower_bound(stamps.begin(), stamps.end(), centre - pass);
  const auto hi = std::upper_bound(stamps.begin(), stamps.end(), centre + pass);
  for (auto k = lo; k != hi; ++k) {
    const size_t i = static_cast<size_t>(k - stamps.begin());
    const float d = (ctx.ref->origins[i] - origin).squaredNorm();
    if (d < d2) {
      d2 = d;
      idx = static_cast<std::uint32_t>(i);
    }
  }
  return d2 <= max2 ? static_cast<std::int32_t>(idx) : -1;
}

}  // namespace

Result<Cloud> LoadCloud(const ChangeSessionInput& in, const ChangeOptions& o, const char* who) {
  const Session& s = *in.session;
  struct Loaded {
    bool ok = false;
    Pose pose;
    PointCloud lidar;  // cropped, lidar frame
    Status error;
  };
  Cloud c;
  std::shared_ptr<BeamTable> beams;
  const double r2_min = o.min_range_m * o.min_range_m, r2_max = o.max_range_m * o.max_range_m;
  const auto load = [&](size_t i, Loaded* out) {
    auto pose = in.T_frame_lidar.At(s.scans[i].stamp);
    if (!pose.ok()) return;  // outside the placed span: not part of the comparison
    auto cloud = s.LoadScan(i);
    if (!cloud.ok()) {
      out->error = cloud.status().WithContext(std::string(who) + " scan " + std::to_string(i));
      return;
    }
    out->lidar.points.reserve(cloud->size());
    for (const auto& p : cloud->points) {
      const double r2 = p.cast<double>().squaredNorm();
      if (p.allFinite() && r2 >= r2_min && r2 <= r2_max) out->lidar.points.push_back(p);
    }
    out->pose = *pose;
    out->ok = true;
  };
  constexpr size_t kBlock = 64;
  std::vector<Loaded> block;
  for (size_t first = 0; first < s.scans.size(); first += kBlock) {
    if (Stopped(o)) return Cancelled("change detection cancelled");
    const size_t n = std::min(kBlock, s.scans.size() - first);
    block.assign(n, Loaded{});
#pragma omp parallel for schedule(dynamic, 1) num_threads(o.num_threads)
    for (size_t k = 0; k < n; ++k) load(first + k, &block[k]);
    for (size_t k = 0; k < n; ++k) {
      Loaded& l = block[k];
      if (!l.error.ok()) return l.error;
      if (!l.ok) continue;
      if (!beams) beams = std::make_shared<BeamTable>(BeamTable::FromScan(l.lidar));
      const auto scan = static_cast<std::uint32_t>(c.stamps.size());
      c.stamps.push_back(s.scans[first + k].stamp);
      c.poses.push_back(l.pose);
      c.inverse.push_back(l.pose.inverse());
      c.origins.push_back(l.pose.translation().cast<float>());
      if (!in.covariance.empty()) c.covariance.push_back(NearestCovariance(in, c.stamps.back()));
      c.scan_begin.push_back(static_cast<std::uint32_t>(c.points.size()));
      const Eigen::Matrix3f R = l.pose.linear().cast<float>();
      const Eigen::Vector3f t = l.pose.translation().cast<float>();
      for (const auto& p : l.lidar.points) {
        c.points.push_back(R * p + t);
        c.scan_of.push_back(scan);
      }
      c.ranges.emplace_back(l.lidar, beams);
    }
  }
  if (c.stamps.empty()) {
    return InvalidArgument(std::string(who) + " session: no scan lies inside the span of its poses in the frame");
  }
  c.scan_begin.push_back(static_cast<std::uint32_t>(c.points.size()));
  return c;
}

std::uint32_t Context::Foot(const Eigen::Vector3f& p) const {
  std::uint32_t idx = 0;
  float d2 = 0;
  ref_origins.NearestSearch(p, &idx, &d2);
  return idx;
}

void Context::TargetScans(ScanRun pass, std::vector<std::uint32_t>* out) const {
  const auto first = std::lower_bound(by_pair.begin(), by_pair.end(), std::make_pair(static_cast<std::int32_t>(pass.first), 0u));
  const auto last = std::upper_bound(by_pair.begin(), by_pair.end(),
                                     std::make_pair(static_cast<std::int32_t>(pass.last), std::numeric_limits<std::uint32_t>::max()));
  for (auto it = first; it != last; ++it) out->push_back(it->second);
}

ScanRuns Context::TargetRuns(ScanRun pass) const {
  std::vector<std::uint32_t> scans;
  TargetScans(pass, &scans);
  std::sort(scans.begin(), scans.end());
  ScanRuns runs;
  for (std::uint32_t s : scans) {
    if (!runs.empty() && runs.back().last + 1 == s) {
      runs.back().last = s;
    } else {
      runs.push_back({s, s});
    }
  }
  return runs;
}

bool Context::NearestTarget(ScanRun pass, const Eigen::Vector3f& p, std::uint32_t* scan) const {
  std::vector<std::uint32_t> scans;
  TargetScans(pass, &scans);
  float best = std::numeric_limits<float>::infinity();
  for (std::uint32_t j : scans) {
    const float d2 = (tgt->origins[j] - p).squaredNorm();
    if (d2 < best) {
      best = d2;
      *scan = j;
    }
  }
  return !scans.empty();
}

Context BuildContext(const ChangeOptions& o, const Cloud& ref, const Cloud& tgt,
                     std::vector<std::pair<TimeNs, TimeNs>> matched_times, ChangeReport* report) {
  Context ctx;
  ctx.o = &o;
  ctx.ref = &ref;
  ctx.tgt = &tgt;
  ctx.ref_origins = KdTree(ref.origins);
  WindowRanges(ref.stamps, FromSeconds(o.window_s), &ctx.lo, &ctx.hi);
  std::sort(matched_times.begin(), matched_times.end());
  ctx.pair.assign(tgt.stamps.size(), -1);
  for (size_t j = 0; j < tgt.stamps.size(); ++j) {
    const std::int32_t i = PairOf(ctx, matched_times, tgt.stamps[j], tgt.origins[j]);
    if (i < 0) continue;
    ctx.pair[j] = i;
    ctx.by_pair.emplace_back(i, static_cast<std::uint32_t>(j));
    ++report->paired_target_scans;
  }
  std::sort(ctx.by_pair.begin(), ctx.by_pair.end());
  return ctx;
}

}  // namespace vlma::changes::detail
