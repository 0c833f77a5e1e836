// Open gains: target points with no reference surface near them, where the reference's rays
// passed through (an object added where there was air; align/changes/detect.h, step 4).
#include "align/changes/detect_internal.h"

namespace vlma::changes::detail {

CoreResult EvaluateTargetCore(const Context& ctx, const Eigen::Vector3f& q, std::uint32_t tgt_scan, std::uint32_t foot,
                              Scratch& s) {
  const ChangeOptions& o = *ctx.o;
  const M3c2Params& m = o.m3c2;
  CoreResult r;
  r.foot = foot;
  const auto site = ctx.SiteOf(foot);
  const ScanRuns& ref_runs = site.ref_runs;
  // A reference surface right there: the reference cores cover this place.
  if (AnyWithin(*ctx.ref, q, std::max(m.cylinder_radius, static_cast<float>(o.core_spacing_m)), ref_runs, &s.ref_pts)) return r;
  Eigen::Vector3f n, e;
  if (!CylinderAt(*ctx.tgt, q, site.tgt_runs, m, ctx.tgt->origins[tgt_scan], &s.tgt_pts, &n, &e)) {
    r.outcome = CoreOutcome::kSparse;
    return r;
  }
  Gather(*ctx.ref, q - e, q + e, ref_runs, &s.ref_pts);
  std::vector<AxisPoint> h;
  ProjectOntoAxis(s.ref_pts, q, n, m.cylinder_radius, m.max_depth, &h);
  if (static_cast<int>(h.size()) >= m.min_points) return r;  // a reference surface along n: measured by its cores
  OpenOrUnseen(Votes(*ctx.ref, q, n, ref_runs, o, static_cast<float>(o.gain_disc_radius_m)), o, &r);
  r.core.position = q;
  r.core.normal = n;
  r.core.from_target = true;
  return r;
}

}  // namespace vlma::changes::detail
