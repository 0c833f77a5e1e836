#include "align/changes/timeline.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <numeric>
#include <unordered_map>

#include <Eigen/Dense>

namespace vlma::changes {
namespace {

constexpr double kNsPerYear = 365.25 * 86400.0 * 1e9;

bool Stopped(const TimelineOptions& o) { return o.cancel && o.cancel->load(); }

/// One session's points near the place (frame), with the pose and covariance of its foot.
struct Pass {
  bool seen = false;
  std::vector<Eigen::Vector3f> points;
  Eigen::Vector3d sensor = Eigen::Vector3d::Zero();  ///< foot scan's sensor position
  double sensor_distance = -1.0;
  const Matrix6d* covariance = nullptr;
  std::string note;
};

double LoadRadius(const TimelineOptions& o) {
  const double cyl = std::hypot(static_cast<double>(o.m3c2.cylinder_radius), static_cast<double>(o.m3c2.max_depth));
  return o.radius_m + std::max(static_cast<double>(o.m3c2.normal_radius), cyl);
}

Result<Pass> LoadPass(const TimelineSessionInput& in, const Eigen::Vector3d& point, const TimelineOptions& o) {
  const Session& s = *in.session;
  Pass pass;
  std::vector<Pose> poses(s.scans.size());
  std::vector<char> placed(s.scans.size(), 0);
  size_t foot = 0;
  double best = std::numeric_limits<double>::infinity();
  for (size_t i = 0; i < s.scans.size(); ++i) {
    auto pose = in.T_frame_lidar.At(s.scans[i].stamp);
    if (!pose.ok()) continue;
    poses[i] = *pose;
    placed[i] = 1;
    const double d = (pose->translation() - point).norm();
    if (d < best) {
      best = d;
      foot = i;
    }
  }
  if (!std::isfinite(best)) {
    pass.note = "no scan inside the span of its poses";
    return pass;
  }
  pass.sensor_distance = best;
  pass.sensor = poses[foot].translation();
  if (!in.covariance.empty()) pass.covariance = &in.covariance[in.T_frame_lidar.NearestIndex(s.scans[foot].stamp)];
  if (best > o.max_range_m) {
    pass.note = "its nearest sensor position is farther than max_range";
    return pass;
  }
  const TimeNs window = static_cast<TimeNs>(o.window_s * 1e9), t_foot = s.scans[foot].stamp;
  std::vector<size_t> scans;
  for (size_t i = 0; i < s.scans.size(); ++i) {
    if (placed[i] && std::llabs(s.scans[i].stamp - t_foot) <= window) scans.push_back(i);
  }
  const double r2_min = o.min_range_m * o.min_range_m, r2_max = o.max_range_m * o.max_range_m;
  const double load_r2 = LoadRadius(o) * LoadRadius(o);
  std::vector<std::vector<Eigen::Vector3f>> kept(scans.size());
  std::vector<Status> errors(scans.size());
#pragma omp parallel for schedule(dynamic, 1) num_threads(o.num_threads)
  for (size_t k = 0; k < scans.size(); ++k) {
    const size_t i = scans[k];
    auto cloud = s.LoadScan(i);
    if (!cloud.ok()) {
      errors[k] = cloud.status().WithContext("scan " + std::to_string(i));
      continue;
    }
    const Eigen::Matrix3d R = poses[i].linear();
    const Eigen::Vector3d t = poses[i].translation();
    for (const auto& p : cloud->points) {
      if (!p.allFinite()) continue;
      const Eigen::Vector3d q = p.cast<double>();
      const double r2 = q.squaredNorm();
      if (r2 < r2_min || r2 > r2_max) continue;
      const Eigen::Vector3d w = R * q + t;
      if ((w - point).squaredNorm() <= load_r2) kept[k].push_back(w.cast<float>());
    }
  }
  for (const Status& e : errors) {
    if (!e.ok()) return e;
  }
  for (auto& k : kept) pass.points.insert(pass.points.end(), k.begin(), k.end());
  pass.seen = !pass.points.empty();
  if (!pass.seen) pass.note = "no lidar return near the point";
  return pass;
}

struct Core {
  Eigen::Vector3f position, normal;
};

/// The reference's cores: one point per core_spacing cell within radius of the point (the
/// one nearest the cell centre), each with a normal oriented towards the foot sensor.
std::vector<Core> MakeCores(const Pass& ref, const Eigen::Vector3d& point, const TimelineOptions& o) {
  const float cell = static_cast<float>(o.core_spacing_m);
  const Eigen::Vector3f p0 = point.cast<float>();
  const float r2 = static_cast<float>(o.radius_m * o.radius_m);
  struct Pick {
    size_t index;
    float d2;
  };
  std::unordered_map<std::uint64_t, Pick> cells;
  for (size_t i = 0; i < ref.points.size(); ++i) {
    const Eigen::Vector3f rel = ref.points[i] - p0;
    if (rel.squaredNorm() > r2) continue;
    const Eigen::Vector3f q = rel / cell;
    const Eigen::Vector3f f(std::floor(q.x()), std::floor(q.y()), std::floor(q.z()));
    const float d2 = (q - f - Eigen::Vector3f::Constant(0.5f)).squaredNorm();
    const auto key = (static_cast<std::uint64_t>(static_cast<std::int64_t>(f.x()) + 1024) << 22) |
                     (static_cast<std::uint64_t>(static_cast<std::int64_t>(f.y()) + 1024) << 11) |
                     static_cast<std::uint64_t>(static_cast<std::int64_t>(f.z()) + 1024);
    auto [it, inserted] = cells.try_emplace(key, Pick{i, d2});
    if (!inserted && d2 < it->second.d2) it->second = Pick{i, d2};
  }
  std::vector<size_t> picks;
  for (const auto& [key, pick] : cells) picks.push_back(pick.index);
  std::sort(picks.begin(), picks.end());  // deterministic order
  const float nr2 = o.m3c2.normal_radius * o.m3c2.normal_radius;
  std::vector<Core> cores;
  std::vector<Eigen::Vector3f> near;
  for (size_t i : picks) {
    const Eigen::Vector3f& c = ref.points[i];
    near.clear();
    for (const auto& q : ref.points) {
      if ((q - c).squaredNorm() <= nr2) near.push_back(q);
    }
    if (static_cast<int>(near.size()) < o.m3c2.min_normal_points) continue;
    Eigen::Vector3f n;
    if (!FitNormal(near, &n, o.m3c2.min_normal_spread * o.m3c2.normal_radius, o.m3c2.max_normal_thickness)) continue;
    if (n.dot(ref.sensor.cast<float>() - c) < 0) n = -n;
    cores.push_back({c, n});
  }
  return cores;
}

double RegistrationSigma(const Pass& pass, const Core& core) {
  if (!pass.covariance) return 0.0;
  return SigmaAlongNormal(*pass.covariance, pass.sensor, core.position.cast<double>(), core.normal.cast<double>());
}

}  // namespace

Status TimelineOptions::Validate() const {
  if (!(radius_m > 0 && radius_m <= 5)) return InvalidArgument("timeline radius_m must be in (0, 5] m");
  if (!(core_spacing_m > 0.005 && core_spacing_m <= radius_m)) {
    return InvalidArgument("timeline core_spacing_m must be in (0.005 m, radius_m]");
  }
  if (!(min_range_m >= 0 && max_range_m > min_range_m)) return InvalidArgument("timeline needs 0 <= min_range_m < max_range_m");
  if (!(window_s > 0)) return InvalidArgument("timeline window_s must be > 0");
  if (min_cores < 1) return InvalidArgument("timeline min_cores must be >= 1");
  if (num_threads < 1) return InvalidArgument("timeline num_threads must be >= 1");
  if (!(m3c2.normal_radius > 0 && m3c2.cylinder_radius > 0 && m3c2.max_depth > 0)) {
    return InvalidArgument("timeline m3c2 normal_radius, cylinder_radius and max_depth must be > 0");
  }
  return Status::Ok();
}

TimelineTrend FitTrend(std::span<const double> years, std::span<const double> values, std::span<const double> sigmas) {
  TimelineTrend t;
  const size_t n = years.size();
  if (n < 2 || values.size() != n || sigmas.size() != n) return t;
  const auto [lo, hi] = std::minmax_element(years.begin(), years.end());
  if (!(*hi - *lo > 0)) return t;
  // Normal equations of value = a + b * year with weights 1 / sigma^2.
  double sw = 0, sx = 0, sy = 0, sxx = 0, sxy = 0;
  for (size_t i = 0; i < n; ++i) {
    const double w = 1.0 / (sigmas[i] * sigmas[i]);
    sw += w;
    sx += w * years[i];
    sy += w * values[i];
    sxx += w * years[i] * years[i];
    sxy += w * years[i] * values[i];
  }
  const double det = sw * sxx - sx * sx;
  if (!(det > 0)) return t;
  t.rate_m_per_year = (sw * sxy - sx * sy) / det;
  t.offset_m = (sxx * sy - sx * sxy) / det;
  double chi2 = 0;
  for (size_t i = 0; i < n; ++i) {
    const double r = (values[i] - t.offset_m - t.rate_m_per_year * years[i]) / sigmas[i];
    chi2 += r * r;
  }
  t.reduced_chi2 = n > 2 ? chi2 / static_cast<double>(n - 2) : 0.0;
  t.rate_sigma_m_per_year = std::sqrt(sw / det) * std::sqrt(std::max(1.0, t.reduced_chi2));
  t.sessions = static_cast<int>(n);
  t.fitted = true;
  t.significant = std::abs(t.rate_m_per_year) > 1.96 * t.rate_sigma_m_per_year;
  return t;
}

Result<Timeline> ComputeTimeline(std::span<const TimelineSessionInput> sessions, const Eigen::Vector3d& point,
                                 const TimelineOptions& o) {
  const auto t_start = std::chrono::steady_clock::now();
  VLMA_RETURN_IF_ERROR(o.Validate());
  if (!point.allFinite()) return InvalidArgument("timeline point must be finite");
  for (size_t i = 0; i < sessions.size(); ++i) {
    const auto& s = sessions[i];
    if (!s.session) return InvalidArgument("timeline session " + std::to_string(i) + " is missing");
    if (!s.covariance.empty() && s.covariance.size() != s.T_frame_lidar.size()) {
      return InvalidArgument("timeline session " + std::to_string(i) + ": " + std::to_string(s.covariance.size()) +
                             " covariances for " + std::to_string(s.T_frame_lidar.size()) + " poses");
    }
  }
  std::vector<size_t> order(sessions.size());
  std::iota(order.begin(), order.end(), size_t{0});
  std::stable_sort(order.begin(), order.end(),
                   [&](size_t a, size_t b) { return sessions[a].capture_time < sessions[b].capture_time; });

  Timeline out;
  out.point = point;
  std::vector<Pass> passes(sessions.size());
  for (size_t i : order) {
    if (Stopped(o)) return Cancelled("timeline cancelled");
    VLMA_ASSIGN_OR_RETURN(passes[i], LoadPass(sessions[i], point, o));
  }
  // The reference: the earliest session with enough cores.
  std::vector<Core> cores;
  size_t ref = sessions.size();
  for (size_t i : order) {
    if (!passes[i].seen) continue;
    cores = MakeCores(passes[i], point, o);
    if (static_cast<int>(cores.size()) >= o.min_cores) {
      ref = i;
      break;
    }
  }
  out.cores = ref < sessions.size() ? static_cast<int>(cores.size()) : 0;
  if (ref < sessions.size()) {
    Eigen::Vector3d n = Eigen::Vector3d::Zero();
    for (const Core& c : cores) n += c.normal.cast<double>();
    out.normal = n.normalized();
  }

  bool before_ref = true;
  for (size_t i : order) {
    if (Stopped(o)) return Cancelled("timeline cancelled");
    TimelineEntry e;
    e.session = i;
    e.capture_time = sessions[i].capture_time;
    e.sensor_distance_m = passes[i].sensor_distance;
    e.reference = i == ref;
    if (i == ref) before_ref = false;
    if (ref == sessions.size()) {
      e.note = passes[i].seen ? "too few surface points near the point for core points" : passes[i].note;
    } else if (!passes[i].seen) {
      e.note = passes[i].note;
    } else {
      struct Measured {
        bool ok = false;
        double distance = 0, lod = 0, sigma = 0;
      };
      std::vector<Measured> m(cores.size());
#pragma omp parallel for schedule(dynamic, 4) num_threads(o.num_threads)
      for (size_t k = 0; k < cores.size(); ++k) {
        const double sr = RegistrationSigma(passes[ref], cores[k]);
        const double st = i == ref ? 0.0 : RegistrationSigma(passes[i], cores[k]);
        const double sigma = std::sqrt(sr * sr + st * st);
        const M3c2Distance d = MeasureM3c2(cores[k].position, cores[k].normal, passes[ref].points, passes[i].points,
                                           o.m3c2, sigma);
        if (d.outcome != M3c2Distance::Outcome::kMeasured) continue;
        m[k] = {true, d.distance, d.lod, sigma};
      }
      for (const Measured& x : m) {
        if (!x.ok) continue;
        ++e.cores;
        e.distance_m += x.distance;
        e.lod_m += x.lod;
        e.registration_sigma_m += x.sigma;
      }
      if (e.cores >= o.min_cores) {
        e.observed = true;
        e.distance_m /= e.cores;
        e.lod_m /= e.cores;
        e.registration_sigma_m /= e.cores;
        if (i == ref) e.distance_m = 0.0;  // by definition (a session measured against itself)
        e.significant = i != ref && std::abs(e.distance_m) > e.lod_m;
      } else {
        e.note = "fewer than min_cores cores measured (surface gone, hidden or not scanned)";
        e.distance_m = e.lod_m = e.registration_sigma_m = 0.0;
      }
    }
    if (before_ref && e.note.empty()) e.note = "before the first session that saw the place";
    out.entries.push_back(e);
  }

  // Trend over the observed entries.
  std::vector<double> years, values, sigmas;
  double min_sigma = std::numeric_limits<double>::infinity();
  for (const auto& e : out.entries) {
    if (e.observed && !e.reference && e.lod_m > 0) min_sigma = std::min(min_sigma, e.lod_m / 1.96);
  }
  if (std::isfinite(min_sigma)) {
    for (const auto& e : out.entries) {
      if (!e.observed) continue;
      years.push_back(static_cast<double>(e.capture_time - sessions[ref].capture_time) / kNsPerYear);
      values.push_back(e.distance_m);
      sigmas.push_back(e.reference ? min_sigma : std::max(e.lod_m / 1.96, 1e-6));
    }
    out.trend = FitTrend(years, values, sigmas);
  }
  out.total_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_start).count();
  return out;
}

}  // namespace vlma::changes
