#include "align/support.h"

#include <algorithm>
#include <cmath>

namespace vlma {

const char* SupportStatusName(SupportStatus s) {
  switch (s) {
    case SupportStatus::kSupported: return "supported";
    case SupportStatus::kExtrapolated: return "extrapolated";
    case SupportStatus::kUnsupported: return "unsupported";
  }
  return "?";
}

Result<SupportStatus> ParseSupportStatus(const std::string& name) {
  for (SupportStatus s : {SupportStatus::kSupported, SupportStatus::kExtrapolated, SupportStatus::kUnsupported}) {
    if (name == SupportStatusName(s)) return s;
  }
  return InvalidArgument("unknown support status '" + name + "' (supported | extrapolated | unsupported)");
}

Status SupportOptions::Validate() const {
  if (!(std::isfinite(max_gap_s) && max_gap_s > 0)) return InvalidArgument("support.max_gap_s must be > 0 s");
  if (!(std::isfinite(max_sigma_m) && max_sigma_m > 0)) return InvalidArgument("support.max_sigma_m must be > 0 m");
  return Status::Ok();
}

std::vector<PoseSupport> ComputeSupport(std::span<const TimeNs> relative_times, std::span<const TimeNs> stamps,
                                        const SupportOptions& options, std::span<const double> sigma_m) {
  std::vector<TimeNs> rel(relative_times.begin(), relative_times.end());
  std::sort(rel.begin(), rel.end());
  std::vector<PoseSupport> out(stamps.size());
  for (size_t i = 0; i < stamps.size(); ++i) {
    PoseSupport& s = out[i];
    const TimeNs t = stamps[i];
    if (sigma_m.size() == stamps.size()) s.sigma_m = sigma_m[i];
    if (rel.empty()) {
      s.status = SupportStatus::kExtrapolated;
      continue;
    }
    const auto it = std::lower_bound(rel.begin(), rel.end(), t);
    double gap = std::numeric_limits<double>::infinity();
    if (it != rel.end()) gap = ToSeconds(*it - t);
    if (it != rel.begin()) gap = std::min(gap, ToSeconds(t - *std::prev(it)));
    s.gap_s = gap;
    const bool sigma_ok = std::isnan(s.sigma_m) || s.sigma_m <= options.max_sigma_m;
    if (gap <= options.max_gap_s && sigma_ok) s.status = SupportStatus::kSupported;
    else if (t < rel.front() || t > rel.back()) s.status = SupportStatus::kExtrapolated;
    else s.status = SupportStatus::kUnsupported;
  }
  return out;
}

SupportSummary Summarize(std::span<const PoseSupport> support) {
  SupportSummary s;
  for (const PoseSupport& p : support) {
    switch (p.status) {
      case SupportStatus::kSupported: ++s.supported; break;
      case SupportStatus::kExtrapolated: ++s.extrapolated; break;
      case SupportStatus::kUnsupported: ++s.unsupported; break;
    }
    s.max_gap_s = std::max(s.max_gap_s, p.gap_s);
  }
  return s;
}

}  // namespace vlma
