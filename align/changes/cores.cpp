// Core points of the reference surface and the M3C2 distance (or the open-loss test) at each
// (align/changes/detect.h, step 3); the neighbourhood queries the stages share.
#include <omp.h>

#include <algorithm>
#include <cmath>
#include <unordered_map>

#include "align/changes/detect_internal.h"

namespace vlma::changes::detail {
namespace {

/// Quantised cell key of a point (core grid).
std::uint64_t CellKey(const Eigen::Vector3f& p, float cell) {
  const auto q = [cell](float v) {
    return static_cast<std::uint64_t>(static_cast<std::int64_t>(std::floor(v / cell)) + (1 << 20)) & 0x1FFFFFull;
  };
  return (q(p.x()) << 42) | (q(p.y()) << 21) | q(p.z());
}

Eigen::Vector3f CellCentre(std::uint64_t key, float cell) {
  const auto u = [cell](std::uint64_t v) {
    return (static_cast<float>(static_cast<std::int64_t>(v & 0x1FFFFFull) - (1 << 20)) + 0.5f) * cell;
  };
  return {u(key >> 42), u(key >> 21), u(key)};
}

double SigmaAt(const Cloud& c, std::uint32_t scan, const Eigen::Vector3f& p, const Eigen::Vector3f& n) {
  if (c.covariance.empty()) return 0.0;
  return SigmaAlongNormal(c.covariance[scan], c.origins[scan].cast<double>(), p.cast<double>(), n.cast<double>());
}

/// The rays' check of a measured difference larger than their range agreement: the target's
/// rays through the reference surface (loss), the reference's rays through where the target's
/// surface now is (gain). Otherwise one session merely saw a part of the place the other did
/// not (an overhang, the far side of an edge): kUnseen.
void CheckByRays(const Context& ctx, const Eigen::Vector3f& p, const Eigen::Vector3f& n, const M3c2Distance& d,
                 ScanRun pass, const ScanRuns& tgt_runs, Scratch& s, CoreResult* r) {
  const ChangeOptions& o = *ctx.o;
  const M3c2Params& m = o.m3c2;
  RayVotes v;
  if (d.distance < 0) {
    v = Votes(*ctx.tgt, p, n, tgt_runs, o, m.cylinder_radius);
  } else {
    // The disc of the target's surface where its points are (their centroid), with its own normal.
    Eigen::Vector3f e1, e2;
    DiscBasis(n, &e1, &e2);
    const Eigen::Vector3f q = p + static_cast<float>(d.target.position) * n + static_cast<float>(d.target.centroid.x()) * e1 +
                              static_cast<float>(d.target.centroid.y()) * e2;
    Eigen::Vector3f nq;
    if (!NormalAt(*ctx.tgt, q, tgt_runs, m, &s.tgt_pts, &nq)) {
      r->outcome = CoreOutcome::kUnseen;
      return;
    }
    if (nq.dot(n) < 0) nq = -nq;
    // A reference return right where the target's surface is: the reference saw it.
    const auto gd = static_cast<float>(o.gain_disc_radius_m);
    const ScanRuns ref_runs{pass};
    if (AnyWithin(*ctx.ref, q, gd, ref_runs, &s.ref_pts)) {
      r->outcome = CoreOutcome::kUnseen;
      return;
    }
    v = Votes(*ctx.ref, q, nq, ref_runs, o, gd);
  }
  if (!TallyEmpty(v, o, r)) r->outcome = CoreOutcome::kUnseen;
}

}  // namespace

void Gather(const Cloud& cloud, const Eigen::Vector3f& lo, const Eigen::Vector3f& hi, const ScanRuns& runs,
            std::vector<Eigen::Vector3f>* out) {
  out->clear();
  cloud.grid.ForEachCellInBox(lo, hi, [&](std::span<const std::uint32_t> cell) {
    // A cell lists its points in index (= scan) order: visit only the runs' index ranges.
    auto it = cell.begin();
    for (const ScanRun& run : runs) {
      const std::uint32_t begin = cloud.scan_begin[run.first], end = cloud.scan_begin[run.last + 1];
      it = std::lower_bound(it, cell.end(), begin);
      for (; it != cell.end() && *it < end; ++it) {
        const Eigen::Vector3f& q = cloud.points[*it];
        if ((q.array() < lo.array()).any() || (q.array() > hi.array()).any()) continue;
        out->push_back(q);
      }
    }
  });
}

bool AnyWithin(const Cloud& cloud, const Eigen::Vector3f& p, float radius, const ScanRuns& runs,
               std::vector<Eigen::Vector3f>* scratch) {
  const Eigen::Vector3f r = Eigen::Vector3f::Constant(radius);
  Gather(cloud, p - r, p + r, runs, scratch);
  return std::any_of(scratch->begin(), scratch->end(), [&](const Eigen::Vector3f& x) { return (x - p).squaredNorm() <= radius * radius; });
}

bool NormalAt(const Cloud& cloud, const Eigen::Vector3f& p, const ScanRuns& runs, const M3c2Params& m,
              std::vector<Eigen::Vector3f>* pts, Eigen::Vector3f* n) {
  const Eigen::Vector3f rn = Eigen::Vector3f::Constant(m.normal_radius);
  Gather(cloud, p - rn, p + rn, runs, pts);
  const float nr2 = m.normal_radius * m.normal_radius;
  pts->erase(std::remove_if(pts->begin(), pts->end(), [&](const Eigen::Vector3f& q) { return (q - p).squaredNorm() > nr2; }),
             pts->end());
  if (m.max_normal_points > 0 && static_cast<int>(pts->size()) > m.max_normal_points) {
    const size_t stride = (pts->size() + static_cast<size_t>(m.max_normal_points) - 1) / static_cast<size_t>(m.max_normal_points);
    size_t k = 0;
    for (size_t i = 0; i < pts->size(); i += stride) (*pts)[k++] = (*pts)[i];
    pts->resize(k);
  }
  return static_cast<int>(pts->size()) >= m.min_normal_points &&
         FitSurfaceNormal(*pts, p, m.normal_radius, m.surface_band, m.min_normal_points, m.min_normal_spread * m.normal_radius,
                          m.max_normal_thickness, n);
}

bool CylinderAt(const Cloud& cloud, const Eigen::Vector3f& p, const ScanRuns& runs, const M3c2Params& m,
                const Eigen::Vector3f& sensor, std::vector<Eigen::Vector3f>* pts, Eigen::Vector3f* n,
                Eigen::Vector3f* half_extent) {
  if (!NormalAt(cloud, p, runs, m, pts, n)) return false;
  if (n->dot(sensor - p) < 0) *n = -*n;
  *half_extent = CylinderHalfExtent(*n, m.cylinder_radius, m.max_depth);
  return true;
}

Eigen::Vector3f CylinderHalfExtent(const Eigen::Vector3f& n, float r, float L) {
  Eigen::Vector3f e;
  for (int a = 0; a < 3; ++a) e[a] = L * std::abs(n[a]) + r * std::sqrt(std::max(0.0f, 1.0f - n[a] * n[a]));
  return e;
}

RayVotes Votes(const Cloud& c, const Eigen::Vector3f& p, const Eigen::Vector3f& n, const ScanRuns& runs,
               const ChangeOptions& o, float radius) {
  RayVotes v;
  for (const ScanRun& run : runs) {
    for (std::uint32_t j = run.first; j <= run.last; ++j) {
      const Eigen::Vector3f q = (c.inverse[j] * p.cast<double>()).cast<float>();
      const Eigen::Vector3f nq = c.inverse[j].linear().cast<float>() * n;
      switch (Verdict(c.ranges[j].QueryDisc(q, nq, radius, static_cast<float>(o.visibility_margin_m)))) {
        case Visibility::kFree: ++v.free; break;
        case Visibility::kSurface: ++v.surface; break;
        case Visibility::kOccluded: ++v.occluded; break;
        case Visibility::kUnknown: break;
      }
    }
  }
  return v;
}

bool TallyEmpty(const RayVotes& v, const ChangeOptions& o, CoreResult* r) {
  r->free_votes = v.free;
  r->votes = v.free + v.surface + v.occluded;
  return v.free >= o.min_free_rays && v.free > 2 * v.surface;
}

void OpenOrUnseen(const RayVotes& v, const ChangeOptions& o, CoreResult* r) {
  if (!TallyEmpty(v, o, r)) {
    r->outcome = CoreOutcome::kUnseen;
    return;
  }
  r->outcome = CoreOutcome::kOpen;
  r->core.open = true;
  r->core.significant = true;
  r->core.distance = std::numeric_limits<float>::quiet_NaN();
  r->core.lod = std::numeric_limits<float>::quiet_NaN();
}

std::vector<Candidate> CoreCandidates(const Context& ctx, const Cloud& cloud, const std::vector<TimeNs>& time_of_scan,
                                      bool owned) {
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
    const TimeNs t = time_of_scan[cloud.scan_of[i]];
    if (t == kUnusedScan) continue;
    const std::uint64_t key = CellKey(cloud.points[i], cell);
    auto it = cells.find(key);
    if (it == cells.end()) {
      const std::uint32_t foot = ctx.Foot(CellCentre(key, cell));
      it = cells.emplace(key, Best{foot, 0, std::numeric_limits<TimeNs>::max()}).first;
    }
    const TimeNs dt = std::abs(t - ctx.ref->stamps[it->second.foot]);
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

CoreResult EvaluateReferenceCore(const Context& ctx, const Eigen::Vector3f& p, std::uint32_t foot, Scratch& s) {
  const ChangeOptions& o = *ctx.o;
  const M3c2Params& m = o.m3c2;
  CoreResult r;
  r.foot = foot;
  const auto [pass, ref_runs, tgt_runs] = ctx.SiteOf(foot);
  Eigen::Vector3f n, e;
  if (!CylinderAt(*ctx.ref, p, ref_runs, m, ctx.ref->origins[foot], &s.ref_pts, &n, &e)) {
    r.outcome = CoreOutcome::kSparse;
    return r;
  }
  Gather(*ctx.ref, p - e, p + e, ref_runs, &s.ref_pts);
  Gather(*ctx.tgt, p - e, p + e, tgt_runs, &s.tgt_pts);
  // The registration sigma along n: the nearest target scan's pose and the foot's.
  double sigma2 = std::pow(SigmaAt(*ctx.ref, foot, p, n), 2);
  std::uint32_t nearest = 0;
  if (ctx.NearestTarget(pass, p, &nearest)) sigma2 += std::pow(SigmaAt(*ctx.tgt, nearest, p, n), 2);
  const double sigma = std::sqrt(sigma2);
  const M3c2Distance d = MeasureM3c2(p, n, s.ref_pts, s.tgt_pts, m, sigma);
  r.core.position = p;
  r.core.normal = n;
  r.core.registration_sigma = static_cast<float>(sigma);
  switch (d.outcome) {
    case M3c2Distance::Outcome::kNoReference: r.outcome = CoreOutcome::kSparse; return r;
    case M3c2Distance::Outcome::kObstructed:
    case M3c2Distance::Outcome::kInconsistent: r.outcome = CoreOutcome::kObstructed; return r;
    case M3c2Distance::Outcome::kMeasured:
      r.outcome = CoreOutcome::kMeasured;
      r.core.distance = static_cast<float>(d.distance);
      r.core.lod = static_cast<float>(d.lod);
      r.core.significant = d.significant();
      if (r.core.significant && std::abs(d.distance) > o.visibility_margin_m) CheckByRays(ctx, p, n, d, pass, tgt_runs, s, &r);
      return r;
    case M3c2Distance::Outcome::kNoTarget: break;
  }
  OpenOrUnseen(Votes(*ctx.tgt, p, n, tgt_runs, o, m.cylinder_radius), o, &r);
  return r;
}

bool ForEachCore(const ChangeOptions& o, size_t n, const std::function<void(size_t, Scratch&)>& eval,
                 const std::function<void(double)>& progress) {
  constexpr size_t kChunk = 4096;
  for (size_t first = 0; first < n; first += kChunk) {
    if (Stopped(o)) return false;
    const size_t last = std::min(n, first + kChunk);
#pragma omp parallel num_threads(o.num_threads)
    {
      Scratch s;
#pragma omp for schedule(dynamic, 64)
      for (size_t k = first; k < last; ++k) eval(k, s);
    }
    progress(static_cast<double>(last) / static_cast<double>(n));
  }
  return true;
}

}  // namespace vlma::changes::detail
