#include "align/changes/detect.h"

#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <memory>
#include <numeric>
#include <unordered_map>

#include "align/changes/clusters.h"
#include "align/changes/grid.h"
#include "align/changes/visibility.h"
#include "align/kdtree.h"

namespace vlma::changes {
namespace {

using Clock = std::chrono::steady_clock;

double MsSince(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

bool Stopped(const ChangeOptions& o) { return o.cancel && o.cancel->load(); }

Eigen::Matrix3d Skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d S;
  S << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return S;
}

/// A session's scans in the common frame, points in scan order.
struct Cloud {
  std::vector<Eigen::Vector3f> points;
  std::vector<std::uint32_t> scan_of;  ///< per point: index into the per-scan arrays
  std::vector<TimeNs> stamps;          ///< per loaded scan
  std::vector<Pose> poses;             ///< T_frame_lidar per loaded scan
  std::vector<Pose> inverse;           ///< T_lidar_frame
  std::vector<Eigen::Vector3f> origins;
  std::vector<RangeImage> ranges;
  std::vector<Matrix6d> covariance;    ///< per loaded scan, or empty
  SpatialGrid grid;
};

/// Covariance of the pose sample nearest in time to `t`.
const Matrix6d& NearestCovariance(const ChangeSessionInput& in, TimeNs t) {
  const auto& st = in.T_frame_lidar.stamps;
  auto it = std::lower_bound(st.begin(), st.end(), t);
  size_t i = static_cast<size_t>(it - st.begin());
  if (i == st.size() || (i > 0 && t - st[i - 1] < st[i] - t)) --i;
  return in.covariance[i];
}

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
  return c;
}

/// For each scan of `c`, the first and last scan index within +-window of it (time order).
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

/// Quantised cell key of a point (core grid).
std::uint64_t CellKey(const Eigen::Vector3f& p, float cell) {
  const auto q = [cell](float v) { return static_cast<std::uint64_t>(static_cast<std::int64_t>(std::floor(v / cell)) + (1 << 20)) & 0x1FFFFFull; };
  return (q(p.x()) << 42) | (q(p.y()) << 21) | q(p.z());
}
Eigen::Vector3f CellCentre(std::uint64_t key, float cell) {
  const auto u = [cell](std::uint64_t v) { return (static_cast<float>(static_cast<std::int64_t>(v & 0x1FFFFFull) - (1 << 20)) + 0.5f) * cell; };
  return {u(key >> 42), u(key >> 21), u(key)};
}

/// Everything the per-core work reads (shared, read-only).
struct Context {
  const ChangeOptions* o = nullptr;
  const Cloud* ref = nullptr;
  const Cloud* tgt = nullptr;
  KdTree ref_origins;                 ///< reference sensor positions, by scan
  std::vector<std::uint32_t> lo, hi;  ///< reference window per foot scan
  std::vector<std::int32_t> pair;     ///< per target scan: its nearest reference scan, -1 unpaired
  /// Target scans sorted by their paired reference scan (for window lookups).
  std::vector<std::pair<std::int32_t, std::uint32_t>> by_pair;

  std::uint32_t Foot(const Eigen::Vector3f& p) const {
    std::uint32_t idx = 0;
    float d2 = 0;
    ref_origins.NearestSearch(p, &idx, &d2);
    return idx;
  }
  /// Target scans paired with a reference scan in [lo, hi].
  std::pair<size_t, size_t> TargetScans(std::uint32_t a, std::uint32_t b) const {
    const auto first = std::lower_bound(by_pair.begin(), by_pair.end(), std::make_pair(static_cast<std::int32_t>(a), 0u));
    const auto last = std::upper_bound(by_pair.begin(), by_pair.end(),
                                       std::make_pair(static_cast<std::int32_t>(b), std::numeric_limits<std::uint32_t>::max()));
    return {static_cast<size_t>(first - by_pair.begin()), static_cast<size_t>(last - by_pair.begin())};
  }
  bool TargetInWindow(std::uint32_t scan, std::uint32_t a, std::uint32_t b) const {
    const std::int32_t p = pair[scan];
    return p >= static_cast<std::int32_t>(a) && p <= static_cast<std::int32_t>(b);
  }
};

/// Points of `cloud` in the box around p, passing `keep(scan)`, into `out`.
template <class Keep>
void Gather(const Cloud& cloud, const Eigen::Vector3f& lo, const Eigen::Vector3f& hi, Keep keep,
            std::vector<Eigen::Vector3f>* out) {
  out->clear();
  cloud.grid.ForEachInBox(lo, hi, [&](std::uint32_t i) {
    const Eigen::Vector3f& q = cloud.points[i];
    if ((q.array() < lo.array()).any() || (q.array() > hi.array()).any()) return;
    if (keep(cloud.scan_of[i])) out->push_back(q);
  });
}

/// Normal at scale D of `cloud`'s points (passing `keep(scan)`) within normal_radius of p;
/// false when there are too few or they are no surface patch. `pts` is scratch.
template <class Keep>
bool NormalAt(const Cloud& cloud, const Eigen::Vector3f& p, Keep keep, const M3c2Params& m, std::vector<Eigen::Vector3f>* pts,
              Eigen::Vector3f* n) {
  const Eigen::Vector3f rn = Eigen::Vector3f::Constant(m.normal_radius);
  Gather(cloud, p - rn, p + rn, keep, pts);
  const float nr2 = m.normal_radius * m.normal_radius;
  pts->erase(std::remove_if(pts->begin(), pts->end(), [&](const Eigen::Vector3f& q) { return (q - p).squaredNorm() > nr2; }),
             pts->end());
  return static_cast<int>(pts->size()) >= m.min_normal_points &&
         FitNormal(*pts, n, m.min_normal_spread * m.normal_radius, m.max_normal_thickness);
}

/// Axis-aligned half extents of the cylinder (radius r, half-length L along unit n).
Eigen::Vector3f CylinderHalfExtent(const Eigen::Vector3f& n, float r, float L) {
  Eigen::Vector3f e;
  for (int a = 0; a < 3; ++a) e[a] = L * std::abs(n[a]) + r * std::sqrt(std::max(0.0f, 1.0f - n[a] * n[a]));
  return e;
}

/// Per-scan verdicts of the given scans on the disc (p, n, radius).
RayVotes Votes(const Cloud& c, const Eigen::Vector3f& p, const Eigen::Vector3f& n, const std::vector<std::uint32_t>& scans,
               const ChangeOptions& o, float radius) {
  RayVotes v;
  for (std::uint32_t j : scans) {
    const Eigen::Vector3f q = (c.inverse[j] * p.cast<double>()).cast<float>();
    const Eigen::Vector3f nq = c.inverse[j].linear().cast<float>() * n;
    switch (Verdict(c.ranges[j].QueryDisc(q, nq, radius, static_cast<float>(o.visibility_margin_m)))) {
      case Visibility::kFree: ++v.free; break;
      case Visibility::kSurface: ++v.surface; break;
      case Visibility::kOccluded: ++v.occluded; break;
      case Visibility::kUnknown: break;
    }
  }
  return v;
}

bool SaysEmpty(const RayVotes& v, const ChangeOptions& o) { return v.free >= o.min_free_rays && v.free > 2 * v.surface; }

double SigmaAt(const Cloud& c, std::uint32_t scan, const Eigen::Vector3f& p, const Eigen::Vector3f& n) {
  if (c.covariance.empty()) return 0.0;
  return SigmaAlongNormal(c.covariance[scan], c.origins[scan].cast<double>(), p.cast<double>(), n.cast<double>());
}

enum class CoreOutcome : std::uint8_t { kNone, kSparse, kObstructed, kUnseen, kMeasured, kOpen };

struct CoreResult {
  CoreOutcome outcome = CoreOutcome::kNone;
  CorePoint core;
  int free_votes = 0, votes = 0;
  std::uint32_t foot = 0;
};

/// M3C2 (or its open-loss fallback) at one reference core.
CoreResult EvaluateReferenceCore(const Context& ctx, const Eigen::Vector3f& p, std::uint32_t foot,
                                 std::vector<Eigen::Vector3f>& ref_pts, std::vector<Eigen::Vector3f>& tgt_pts,
                                 std::vector<std::uint32_t>& scans) {
  const ChangeOptions& o = *ctx.o;
  const M3c2Params& m = o.m3c2;
  CoreResult r;
  r.foot = foot;
  const std::uint32_t a = ctx.lo[foot], b = ctx.hi[foot];
  const auto ref_keep = [a, b](std::uint32_t s) { return s >= a && s <= b; };
  const auto tgt_keep = [&ctx, a, b](std::uint32_t s) { return ctx.TargetInWindow(s, a, b); };
  Eigen::Vector3f n;
  if (!NormalAt(*ctx.ref, p, ref_keep, m, &ref_pts, &n)) {
    r.outcome = CoreOutcome::kSparse;
    return r;
  }
  if (n.dot(ctx.ref->origins[foot] - p) < 0) n = -n;
  const Eigen::Vector3f e = CylinderHalfExtent(n, m.cylinder_radius, m.max_depth);
  Gather(*ctx.ref, p - e, p + e, ref_keep, &ref_pts);
  Gather(*ctx.tgt, p - e, p + e, tgt_keep, &tgt_pts);
  // Target scans of this pass, the nearest one's pose uncertainty for the LoD.
  scans.clear();
  const auto [first, last] = ctx.TargetScans(a, b);
  std::uint32_t nearest = 0;
  float best = std::numeric_limits<float>::infinity();
  for (size_t k = first; k < last; ++k) {
    const std::uint32_t j = ctx.by_pair[k].second;
    scans.push_back(j);
    const float d2 = (ctx.tgt->origins[j] - p).squaredNorm();
    if (d2 < best) {
      best = d2;
      nearest = j;
    }
  }
  double sigma2 = 0.0;
  if (!scans.empty()) sigma2 += std::pow(SigmaAt(*ctx.tgt, nearest, p, n), 2);
  sigma2 += std::pow(SigmaAt(*ctx.ref, foot, p, n), 2);
  const double sigma = std::sqrt(sigma2);
  const M3c2Distance d = MeasureM3c2(p, n, ref_pts, tgt_pts, m, sigma);
  r.core.position = p;
  r.core.normal = n;
  r.core.registration_sigma = static_cast<float>(sigma);
  switch (d.outcome) {
    case M3c2Distance::Outcome::kNoReference: r.outcome = CoreOutcome::kSparse; return r;
    case M3c2Distance::Outcome::kObstructed:
    case M3c2Distance::Outcome::kInconsistent: r.outcome = CoreOutcome::kObstructed; return r;
    case M3c2Distance::Outcome::kMeasured: {
      r.outcome = CoreOutcome::kMeasured;
      r.core.distance = static_cast<float>(d.distance);
      r.core.lod = static_cast<float>(d.lod);
      r.core.significant = d.significant();
      // A difference larger than the rays' range agreement must be seen by the rays too:
      // the target's rays through the reference surface (loss), the reference's rays
      // through where the target's surface now is (gain). Otherwise one session merely saw
      // a part of the place the other did not (an overhang, the far side of an edge).
      if (r.core.significant && std::abs(d.distance) > o.visibility_margin_m) {
        RayVotes v;
        if (d.distance < 0) {
          v = Votes(*ctx.tgt, p, n, scans, o, m.cylinder_radius);
        } else {
          // The disc of the target's surface where its points are (their centroid), with its
          // own normal.
          Eigen::Vector3f e1, e2;
          DiscBasis(n, &e1, &e2);
          const Eigen::Vector3f q = p + static_cast<float>(d.target.position) * n +
                                    static_cast<float>(d.target.centroid.x()) * e1 + static_cast<float>(d.target.centroid.y()) * e2;
          Eigen::Vector3f nq;
          if (!NormalAt(*ctx.tgt, q, tgt_keep, m, &tgt_pts, &nq)) {
            r.outcome = CoreOutcome::kUnseen;
            return r;
          }
          if (nq.dot(n) < 0) nq = -nq;
          // A reference return right where the target's surface is: the reference saw it.
          const auto gd = static_cast<float>(o.gain_disc_radius_m);
          const Eigen::Vector3f g = Eigen::Vector3f::Constant(gd);
          Gather(*ctx.ref, q - g, q + g, ref_keep, &ref_pts);
          for (const auto& x : ref_pts) {
            if ((x - q).squaredNorm() <= gd * gd) {
              r.outcome = CoreOutcome::kUnseen;
              return r;
            }
          }
          std::vector<std::uint32_t> ref_scans;
          for (std::uint32_t s = a; s <= b; ++s) ref_scans.push_back(s);
          v = Votes(*ctx.ref, q, nq, ref_scans, o, gd);
        }
        r.free_votes = v.free;
        r.votes = v.free + v.surface + v.occluded;
        if (!SaysEmpty(v, o)) r.outcome = CoreOutcome::kUnseen;
      }
      return r;
    }
    case M3c2Distance::Outcome::kNoTarget: break;
  }
  const RayVotes v = Votes(*ctx.tgt, p, n, scans, o, m.cylinder_radius);
  r.free_votes = v.free;
  r.votes = v.free + v.surface + v.occluded;
  if (!SaysEmpty(v, o)) {
    r.outcome = CoreOutcome::kUnseen;
    return r;
  }
  r.outcome = CoreOutcome::kOpen;
  r.core.open = true;
  r.core.significant = true;
  r.core.distance = std::numeric_limits<float>::quiet_NaN();
  r.core.lod = std::numeric_limits<float>::quiet_NaN();
  return r;
}

/// An open gain at a target point (the reference's rays passed where it is), if it is one.
CoreResult EvaluateTargetCore(const Context& ctx, const Eigen::Vector3f& q, std::uint32_t tgt_scan, std::uint32_t foot,
                              std::vector<Eigen::Vector3f>& ref_pts, std::vector<Eigen::Vector3f>& tgt_pts,
                              std::vector<std::uint32_t>& scans) {
  const ChangeOptions& o = *ctx.o;
  const M3c2Params& m = o.m3c2;
  CoreResult r;
  r.foot = foot;
  const std::uint32_t a = ctx.lo[foot], b = ctx.hi[foot];
  const auto ref_keep = [a, b](std::uint32_t s) { return s >= a && s <= b; };
  const auto tgt_keep = [&ctx, a, b](std::uint32_t s) { return ctx.TargetInWindow(s, a, b); };
  // A reference surface right there: the reference cores cover this place.
  const float check = std::max(m.cylinder_radius, static_cast<float>(o.core_spacing_m));
  const Eigen::Vector3f c = Eigen::Vector3f::Constant(check);
  Gather(*ctx.ref, q - c, q + c, ref_keep, &ref_pts);
  for (const auto& x : ref_pts) {
    if ((x - q).squaredNorm() <= check * check) return r;
  }
  Eigen::Vector3f n;
  if (!NormalAt(*ctx.tgt, q, tgt_keep, m, &tgt_pts, &n)) {
    r.outcome = CoreOutcome::kSparse;
    return r;
  }
  if (n.dot(ctx.tgt->origins[tgt_scan] - q) < 0) n = -n;
  const Eigen::Vector3f e = CylinderHalfExtent(n, m.cylinder_radius, m.max_depth);
  Gather(*ctx.ref, q - e, q + e, ref_keep, &ref_pts);
  std::vector<AxisPoint> h;
  ProjectOntoAxis(ref_pts, q, n, m.cylinder_radius, m.max_depth, &h);
  if (static_cast<int>(h.size()) >= m.min_points) return r;  // a reference surface along n: measured by its cores
  scans.clear();
  for (std::uint32_t s = a; s <= b; ++s) scans.push_back(s);
  const RayVotes v = Votes(*ctx.ref, q, n, scans, o, static_cast<float>(o.gain_disc_radius_m));
  r.free_votes = v.free;
  r.votes = v.free + v.surface + v.occluded;
  if (!SaysEmpty(v, o)) {
    r.outcome = CoreOutcome::kUnseen;
    return r;
  }
  r.outcome = CoreOutcome::kOpen;
  r.core.position = q;
  r.core.normal = n;
  r.core.open = true;
  r.core.from_target = true;
  r.core.significant = true;
  r.core.distance = std::numeric_limits<float>::quiet_NaN();
  r.core.lod = std::numeric_limits<float>::quiet_NaN();
  return r;
}

/// One candidate core per cell of the core grid: the point captured nearest in time to the
/// pass that owns the cell (its foot). `time_of(point)` gives the reference-clock time a
/// point stands for; cells whose best point is farther than the window from the foot drop.
struct Candidate {
  std::uint32_t point;
  std::uint32_t foot;
};

template <class TimeOf, class Use>
std::vector<Candidate> CoreCandidates(const Context& ctx, const Cloud& cloud, TimeOf time_of, Use use, bool owned = true) {
  const ChangeOptions& o = *ctx.o;
  const auto cell = static_cast<float>(o.core_spacing_m);
  const TimeNs window = FromSeconds(o.window_s);
  struct Best {
    std::uint32_t foot;
    std::uint32_t point;
    TimeNs dt;
  };
  std::unordered_map<std::uint64_t, Best> cells;
  cells.reserve(cloud.points.size() / 8);
  for (size_t i = 0; i < cloud.points.size(); ++i) {
    if (!use(cloud.scan_of[i])) continue;
    const std::uint64_t key = CellKey(cloud.points[i], cell);
    auto it = cells.find(key);
    if (it == cells.end()) {
      const std::uint32_t foot = ctx.Foot(CellCentre(key, cell));
      it = cells.emplace(key, Best{foot, 0, std::numeric_limits<TimeNs>::max()}).first;
    }
    const TimeNs dt = std::abs(time_of(cloud.scan_of[i]) - ctx.ref->stamps[it->second.foot]);
    if (dt < it->second.dt) {
      it->second.dt = dt;
      it->second.point = static_cast<std::uint32_t>(i);
    }
  }
  std::vector<Candidate> out;
  out.reserve(cells.size());
  for (const auto& [key, best] : cells) {
    if (owned && best.dt > window) continue;
    const float range = (cloud.points[best.point] - ctx.ref->origins[best.foot]).norm();
    if (range > o.max_range_m) continue;
    out.push_back({best.point, best.foot});
  }
  std::sort(out.begin(), out.end(), [](const Candidate& x, const Candidate& y) { return x.point < y.point; });
  return out;
}

double Median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  const auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
  std::nth_element(v.begin(), mid, v.end());
  return *mid;
}

double Percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const double x = q * static_cast<double>(v.size() - 1);
  const size_t i = static_cast<size_t>(std::floor(x));
  const double f = x - static_cast<double>(i);
  return i + 1 < v.size() ? v[i] * (1 - f) + v[i + 1] * f : v[i];
}

struct Cluster {
  std::vector<size_t> cores;  ///< indices into ChangeReport::cores
  bool gain = false;
};

/// Figures of a change from its cores.
void Describe(const std::vector<CorePoint>& cores, const std::vector<size_t>& members, double spacing,
              const std::vector<CoreResult>* votes, Change* c) {
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  std::vector<double> magnitudes;
  double dsum = 0, lsum = 0;
  long free = 0, all = 0;
  c->box.setEmpty();
  c->cores = static_cast<int>(members.size());
  c->open_cores = 0;
  for (size_t i : members) {
    const CorePoint& k = cores[i];
    const Eigen::Vector3d p = k.position.cast<double>();
    sum += p;
    c->box.extend(p);
    if (k.open) {
      ++c->open_cores;
    } else {
      c->box.extend(p + static_cast<double>(k.distance) * k.normal.cast<double>());
      magnitudes.push_back(std::abs(static_cast<double>(k.distance)));
      dsum += k.distance;
      lsum += k.lod;
    }
    if (votes) {
      free += (*votes)[i].free_votes;
      all += (*votes)[i].votes;
    }
  }
  c->center = sum / static_cast<double>(std::max<size_t>(1, members.size()));
  c->from_center = c->center;
  c->area_m2 = static_cast<double>(members.size()) * spacing * spacing;
  double volume = 0;
  for (double m : magnitudes) volume += m * spacing * spacing;
  c->volume_m3 = volume;
  const size_t measured = magnitudes.size();
  c->magnitude_m = Percentile(magnitudes, 0.9);
  c->median_magnitude_m = Percentile(magnitudes, 0.5);
  c->max_magnitude_m = magnitudes.empty() ? 0.0 : *std::max_element(magnitudes.begin(), magnitudes.end());
  c->mean_distance_m = measured ? dsum / static_cast<double>(measured) : 0.0;
  c->mean_lod_m = measured ? lsum / static_cast<double>(measured) : 0.0;
  if (measured > 0 && c->mean_lod_m > 0) {
    const double z = std::abs(c->mean_distance_m) / (c->mean_lod_m / 1.96);
    c->confidence = std::erf(z / std::sqrt(2.0));
  } else {
    c->confidence = all > 0 ? static_cast<double>(free) / static_cast<double>(all) : 0.0;
  }
}

Status ValidateInput(const ChangeSessionInput& in, const char* who) {
  if (!in.session) return InvalidArgument(std::string(who) + ": no session");
  if (in.T_frame_lidar.empty()) return InvalidArgument(std::string(who) + ": no poses in the frame");
  if (!in.covariance.empty() && in.covariance.size() != in.T_frame_lidar.size()) {
    return InvalidArgument(std::string(who) + ": " + std::to_string(in.covariance.size()) + " covariances for " +
                           std::to_string(in.T_frame_lidar.size()) + " poses");
  }
  for (size_t i = 0; i < in.covariance.size(); ++i) {
    if (!in.covariance[i].allFinite()) return InvalidArgument(std::string(who) + ": covariance " + std::to_string(i) + " is not finite");
  }
  if (in.session->scans.empty()) return InvalidArgument(std::string(who) + ": the session has no scans");
  return Status::Ok();
}

}  // namespace

const char* ChangeMethodName(ChangeMethod m) { return m == ChangeMethod::kM3c2 ? "m3c2" : "c2c"; }

const char* ChangeKindName(ChangeKind k) {
  switch (k) {
    case ChangeKind::kLoss: return "loss";
    case ChangeKind::kGain: return "gain";
    case ChangeKind::kMoved: return "moved";
  }
  return "?";
}

Status ChangeOptions::Validate() const {
  auto positive = [](double v) { return std::isfinite(v) && v > 0; };
  if (!positive(m3c2.normal_radius)) return InvalidArgument("ChangeOptions.m3c2.normal_radius must be > 0");
  if (!positive(m3c2.cylinder_radius)) return InvalidArgument("ChangeOptions.m3c2.cylinder_radius must be > 0");
  if (!positive(m3c2.max_depth)) return InvalidArgument("ChangeOptions.m3c2.max_depth must be > 0");
  if (!positive(m3c2.layer_gap)) return InvalidArgument("ChangeOptions.m3c2.layer_gap must be > 0");
  if (m3c2.min_points < 2) return InvalidArgument("ChangeOptions.m3c2.min_points must be >= 2");
  if (m3c2.min_normal_points < 3) return InvalidArgument("ChangeOptions.m3c2.min_normal_points must be >= 3");
  if (!(core_spacing_m >= 0.01 && core_spacing_m <= 5)) return InvalidArgument("ChangeOptions.core_spacing_m must be in [0.01, 5] m");
  if (!(min_range_m >= 0 && max_range_m > min_range_m && std::isfinite(max_range_m))) {
    return InvalidArgument("ChangeOptions: need 0 <= min_range_m < max_range_m (finite)");
  }
  if (!positive(window_s)) return InvalidArgument("ChangeOptions.window_s must be > 0");
  if (!positive(pair_max_distance_m)) return InvalidArgument("ChangeOptions.pair_max_distance_m must be > 0");
  if (!positive(visibility_margin_m)) return InvalidArgument("ChangeOptions.visibility_margin_m must be > 0");
  if (!positive(gain_disc_radius_m)) return InvalidArgument("ChangeOptions.gain_disc_radius_m must be > 0");
  if (min_free_rays < 1) return InvalidArgument("ChangeOptions.min_free_rays must be >= 1");
  if (!positive(cluster_link_m)) return InvalidArgument("ChangeOptions.cluster_link_m must be > 0");
  if (min_cluster_cores < 1) return InvalidArgument("ChangeOptions.min_cluster_cores must be >= 1");
  if (!(std::isfinite(moved_max_distance_m) && moved_max_distance_m >= 0)) return InvalidArgument("ChangeOptions.moved_max_distance_m must be >= 0");
  if (!(moved_shape_tolerance >= 0 && moved_shape_tolerance < 1)) return InvalidArgument("ChangeOptions.moved_shape_tolerance must be in [0, 1)");
  if (!(min_change_m >= 0 && std::isfinite(min_change_m))) return InvalidArgument("ChangeOptions.min_change_m must be >= 0");
  if (!positive(c2c_threshold_m)) return InvalidArgument("ChangeOptions.c2c_threshold_m must be > 0");
  if (num_threads < 1 || num_threads > 256) return InvalidArgument("ChangeOptions.num_threads must be in [1, 256]");
  return Status::Ok();
}

double SigmaAlongNormal(const Matrix6d& cov, const Eigen::Vector3d& origin, const Eigen::Vector3d& p, const Eigen::Vector3d& n) {
  Eigen::Matrix<double, 1, 6> j;
  j.head<3>() = n.transpose();
  j.tail<3>() = -(n.transpose() * Skew(p - origin));
  const double v = j * cov * j.transpose();
  return v > 0 ? std::sqrt(v) : 0.0;
}

Result<ChangeReport> DetectChanges(const ChangeSessionInput& reference, const ChangeSessionInput& target,
                                   const ChangeOptions& o, const ChangeProgress& progress) {
  const auto t_start = Clock::now();
  VLMA_RETURN_IF_ERROR(o.Validate());
  VLMA_RETURN_IF_ERROR(ValidateInput(reference, "reference"));
  VLMA_RETURN_IF_ERROR(ValidateInput(target, "target"));
  const auto report = [&](const char* stage, double f) {
    if (progress) progress(stage, f);
  };
  ChangeReport out;
  out.method = o.method;

  auto t0 = Clock::now();
  report("load", 0.0);
  VLMA_ASSIGN_OR_RETURN(Cloud ref, LoadCloud(reference, o, "reference"));
  report("load", 0.2);
  VLMA_ASSIGN_OR_RETURN(Cloud tgt, LoadCloud(target, o, "target"));
  out.stages.push_back({"load", MsSince(t0)});
  out.reference_points = ref.points.size();
  out.target_points = tgt.points.size();
  out.reference_scans = ref.stamps.size();
  out.target_scans = tgt.stamps.size();
  report("index", 0.35);

  t0 = Clock::now();
  const float cell = std::max(0.2f, 2.0f * o.m3c2.cylinder_radius);
  ref.grid = SpatialGrid(ref.points, cell);
  tgt.grid = SpatialGrid(tgt.points, cell);
  Context ctx;
  ctx.o = &o;
  ctx.ref = &ref;
  ctx.tgt = &tgt;
  ctx.ref_origins = KdTree(ref.origins);
  WindowRanges(ref.stamps, FromSeconds(o.window_s), &ctx.lo, &ctx.hi);
  ctx.pair.assign(tgt.stamps.size(), -1);
  const float pair2 = static_cast<float>(o.pair_max_distance_m * o.pair_max_distance_m);
  std::vector<std::pair<TimeNs, TimeNs>> hints = target.matched_times;
  std::sort(hints.begin(), hints.end());
  const TimeNs pass = FromSeconds(o.pass_window_s);
  for (size_t j = 0; j < tgt.stamps.size(); ++j) {
    std::uint32_t idx = 0;
    float d2 = std::numeric_limits<float>::infinity();
    if (hints.empty()) {
      if (!ctx.ref_origins.NearestSearch(tgt.origins[j], &idx, &d2, pair2)) continue;
    } else {
      // The reference time matched nearest in time, then the nearest reference scan around it.
      auto it = std::lower_bound(hints.begin(), hints.end(), std::make_pair(tgt.stamps[j], TimeNs{0}));
      if (it == hints.end() || (it != hints.begin() && tgt.stamps[j] - std::prev(it)->first < it->first - tgt.stamps[j])) --it;
      const TimeNs centre = it->second + (tgt.stamps[j] - it->first);
      const auto lo = std::lower_bound(ref.stamps.begin(), ref.stamps.end(), centre - pass);
      const auto hi = std::upper_bound(ref.stamps.begin(), ref.stamps.end(), centre + pass);
      for (auto k = lo; k != hi; ++k) {
        const size_t i = static_cast<size_t>(k - ref.stamps.begin());
        const float d = (ref.origins[i] - tgt.origins[j]).squaredNorm();
        if (d < d2) {
          d2 = d;
          idx = static_cast<std::uint32_t>(i);
        }
      }
      if (!(d2 <= pair2)) continue;
    }
    ctx.pair[j] = static_cast<std::int32_t>(idx);
    ctx.by_pair.emplace_back(static_cast<std::int32_t>(idx), static_cast<std::uint32_t>(j));
    ++out.paired_target_scans;
  }
  std::sort(ctx.by_pair.begin(), ctx.by_pair.end());
  out.stages.push_back({"index", MsSince(t0)});
  if (Stopped(o)) return Cancelled("change detection cancelled");
  report("cores", 0.4);

  std::vector<CoreResult> results;
  const int threads = o.num_threads;
  if (o.method == ChangeMethod::kM3c2) {
    t0 = Clock::now();
    const std::vector<Candidate> cand = CoreCandidates(
        ctx, ref, [&](std::uint32_t s) { return ref.stamps[s]; }, [](std::uint32_t) { return true; });
    out.candidate_cores = cand.size();
    out.stages.push_back({"core_points", MsSince(t0)});
    t0 = Clock::now();
    std::vector<CoreResult> ref_results(cand.size());
    constexpr size_t kChunk = 4096;
    for (size_t first = 0; first < cand.size(); first += kChunk) {
      if (Stopped(o)) return Cancelled("change detection cancelled");
      const size_t last = std::min(cand.size(), first + kChunk);
#pragma omp parallel num_threads(threads)
      {
        std::vector<Eigen::Vector3f> rp, tp;
        std::vector<std::uint32_t> scans;
#pragma omp for schedule(dynamic, 64)
        for (size_t k = first; k < last; ++k) {
          ref_results[k] = EvaluateReferenceCore(ctx, ref.points[cand[k].point], cand[k].foot, rp, tp, scans);
        }
      }
      report("m3c2", 0.4 + 0.4 * static_cast<double>(last) / static_cast<double>(std::max<size_t>(1, cand.size())));
    }
    out.stages.push_back({"m3c2", MsSince(t0)});

    // Open gains from target points of paired scans.
    t0 = Clock::now();
    const std::vector<Candidate> tcand = CoreCandidates(
        ctx, tgt, [&](std::uint32_t s) { return ref.stamps[static_cast<size_t>(ctx.pair[s])]; },
        [&](std::uint32_t s) { return ctx.pair[s] >= 0; });
    std::vector<CoreResult> tgt_results(tcand.size());
    for (size_t first = 0; first < tcand.size(); first += kChunk) {
      if (Stopped(o)) return Cancelled("change detection cancelled");
      const size_t last = std::min(tcand.size(), first + kChunk);
#pragma omp parallel num_threads(threads)
      {
        std::vector<Eigen::Vector3f> rp, tp;
        std::vector<std::uint32_t> scans;
#pragma omp for schedule(dynamic, 64)
        for (size_t k = first; k < last; ++k) {
          tgt_results[k] = EvaluateTargetCore(ctx, tgt.points[tcand[k].point], tgt.scan_of[tcand[k].point], tcand[k].foot, rp,
                                              tp, scans);
        }
      }
      report("gains", 0.8 + 0.1 * static_cast<double>(last) / static_cast<double>(std::max<size_t>(1, tcand.size())));
    }
    out.stages.push_back({"open_gains", MsSince(t0)});
    std::vector<double> lods, sigmas;
    for (auto& r : ref_results) {
      switch (r.outcome) {
        case CoreOutcome::kMeasured:
          ++out.measured_cores;
          lods.push_back(r.core.lod);
          sigmas.push_back(r.core.registration_sigma);
          break;
        case CoreOutcome::kOpen: ++out.open_loss_cores; break;
        case CoreOutcome::kUnseen: ++out.unseen_cores; break;
        case CoreOutcome::kObstructed: ++out.obstructed_cores; break;
        case CoreOutcome::kSparse: ++out.sparse_cores; break;
        case CoreOutcome::kNone: break;
      }
      if (r.outcome == CoreOutcome::kMeasured || r.outcome == CoreOutcome::kOpen) results.push_back(r);
    }
    for (auto& r : tgt_results) {
      if (r.outcome != CoreOutcome::kOpen) continue;
      ++out.open_gain_cores;
      results.push_back(r);
    }
    out.median_lod_m = Median(lods);
    out.median_registration_sigma_m = Median(sigmas);
  } else {
    // Plain cloud-to-cloud: nearest neighbour in the whole other cloud, both ways.
    t0 = Clock::now();
    const auto all = [](std::uint32_t) { return true; };
    const auto any_time = [](std::uint32_t) { return TimeNs{0}; };
    const auto thr = static_cast<float>(o.c2c_threshold_m);
    const auto side = [&](const Cloud& from, const Cloud& to, bool gain) {
      std::vector<Candidate> cand = CoreCandidates(ctx, from, any_time, all, /*owned=*/false);
      std::vector<CoreResult> res(cand.size());
#pragma omp parallel for schedule(dynamic, 256) num_threads(threads)
      for (size_t k = 0; k < cand.size(); ++k) {
        const Eigen::Vector3f& p = from.points[cand[k].point];
        float best = std::max(3.0f * thr, 0.3f);  // distances are reported up to this cap
        const Eigen::Vector3f r = Eigen::Vector3f::Constant(best);
        to.grid.ForEachInBox(p - r, p + r, [&](std::uint32_t i) { best = std::min(best, (to.points[i] - p).norm()); });
        CoreResult& cr = res[k];
        cr.outcome = CoreOutcome::kMeasured;
        cr.core.position = p;
        cr.core.from_target = gain;
        cr.core.distance = gain ? best : -best;
        cr.core.lod = thr;
        cr.core.significant = best > thr;
        cr.foot = cand[k].foot;
      }
      return res;
    };
    for (const auto& r : side(ref, tgt, false)) results.push_back(r);
    for (const auto& r : side(tgt, ref, true)) results.push_back(r);
    out.candidate_cores = results.size();
    out.measured_cores = results.size();
    out.median_lod_m = o.c2c_threshold_m;
    out.stages.push_back({"c2c", MsSince(t0)});
  }
  if (Stopped(o)) return Cancelled("change detection cancelled");
  report("cluster", 0.9);

  // Clusters of significant cores of one sign.
  t0 = Clock::now();
  out.cores.reserve(results.size());
  for (const auto& r : results) out.cores.push_back(r.core);
  std::vector<Cluster> clusters;
  for (bool gain : {false, true}) {
    std::vector<size_t> members;
    std::vector<Eigen::Vector3f> pts;
    for (size_t i = 0; i < out.cores.size(); ++i) {
      const CorePoint& c = out.cores[i];
      if (!c.significant) continue;
      const bool is_gain = c.open ? c.from_target : c.distance > 0;
      if (is_gain != gain) continue;
      members.push_back(i);
      pts.push_back(c.position);
    }
    const std::vector<int> label = ConnectedComponents(pts, static_cast<float>(o.cluster_link_m));
    const int n_labels = label.empty() ? 0 : *std::max_element(label.begin(), label.end()) + 1;
    std::vector<Cluster> found(static_cast<size_t>(n_labels));
    for (size_t k = 0; k < members.size(); ++k) found[static_cast<size_t>(label[k])].cores.push_back(members[k]);
    for (auto& c : found) {
      if (static_cast<int>(c.cores.size()) < o.min_cluster_cores) continue;
      c.gain = gain;
      clusters.push_back(std::move(c));
    }
  }
  std::vector<Change> described;
  {
    std::vector<Cluster> kept;
    for (auto& cl : clusters) {
      Change c;
      Describe(out.cores, cl.cores, o.core_spacing_m, &results, &c);
      if (c.open_cores < c.cores && c.median_magnitude_m < o.min_change_m) {
        ++out.dropped_small_changes;
        continue;
      }
      described.push_back(c);
      kept.push_back(std::move(cl));
    }
    clusters = std::move(kept);
  }
  for (size_t i = 0; i < clusters.size(); ++i) {
    described[i].kind = clusters[i].gain ? ChangeKind::kGain : ChangeKind::kLoss;
    (clusters[i].gain ? described[i].gain_cores : described[i].loss_cores) = described[i].cores;
  }
  // Moved: a loss and a gain of the same shape nearby.
  std::vector<int> loss_idx, gain_idx;
  std::vector<ClusterShape> loss_shapes, gain_shapes;
  for (size_t i = 0; i < described.size(); ++i) {
    const ClusterShape shape{described[i].center, described[i].box, described[i].area_m2};
    if (clusters[i].gain) {
      gain_idx.push_back(static_cast<int>(i));
      gain_shapes.push_back(shape);
    } else {
      loss_idx.push_back(static_cast<int>(i));
      loss_shapes.push_back(shape);
    }
  }
  std::vector<int> merged_into(described.size(), -1);
  if (o.method == ChangeMethod::kM3c2) {
    for (const auto& [l, g] : PairMoved(loss_shapes, gain_shapes, o.moved_max_distance_m, o.moved_shape_tolerance)) {
      const int li = loss_idx[static_cast<size_t>(l)], gi = gain_idx[static_cast<size_t>(g)];
      merged_into[static_cast<size_t>(li)] = gi;
    }
  }
  for (size_t i = 0; i < described.size(); ++i) {
    if (merged_into[i] >= 0) continue;
    Change c = described[i];
    std::vector<size_t> members = clusters[i].cores;
    for (size_t l = 0; l < described.size(); ++l) {
      if (merged_into[l] != static_cast<int>(i)) continue;
      c.kind = ChangeKind::kMoved;
      c.from_center = described[l].center;
      c.loss_cores = described[l].cores;
      c.confidence = std::min(c.confidence, described[l].confidence);
      members.insert(members.end(), clusters[l].cores.begin(), clusters[l].cores.end());
      c.cores += described[l].cores;
      c.open_cores += described[l].open_cores;
    }
    for (size_t k : members) out.cores[k].change_id = static_cast<std::int32_t>(out.changes.size());
    // Before/after views: the reference scan nearest the change, the paired target scan nearest.
    const std::uint32_t foot = ctx.Foot(c.center.cast<float>());
    c.reference_time = ref.stamps[foot];
    const auto [first, last] = ctx.TargetScans(ctx.lo[foot], ctx.hi[foot]);
    float best = std::numeric_limits<float>::infinity();
    for (size_t k = first; k < last; ++k) {
      const std::uint32_t j = ctx.by_pair[k].second;
      const float d2 = (tgt.origins[j] - c.center.cast<float>()).squaredNorm();
      if (d2 < best) {
        best = d2;
        c.target_time = tgt.stamps[j];
      }
    }
    c.id = static_cast<int>(out.changes.size());
    out.changes.push_back(c);
  }
  out.stages.push_back({"cluster", MsSince(t0)});
  out.total_ms = MsSince(t_start);
  report("done", 1.0);
  return out;
}

}  // namespace vlma::changes
