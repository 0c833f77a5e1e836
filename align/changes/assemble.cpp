// Changes from significant cores: clusters of one sign, their figures, moved-object pairs
// and the before/after scan times (align/changes/detect.h, step 5).
#include <algorithm>
#include <cmath>

#include "align/changes/clusters.h"
#include "align/changes/detect_internal.h"
#include "align/changes/grid.h"

namespace vlma::changes::detail {
namespace {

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
              const std::vector<CoreResult>& votes, Change* c) {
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
    free += votes[i].free_votes;
    all += votes[i].votes;
  }
  c->center = sum / static_cast<double>(std::max<size_t>(1, members.size()));
  c->from_center = c->center;
  c->area_m2 = static_cast<double>(members.size()) * spacing * spacing;
  double volume = 0;
  for (double m : magnitudes) volume += m * spacing * spacing;
  c->volume_m3 = volume;
  const size_t measured = magnitudes.size();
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

/// Connected components of the significant cores of one sign with at least min_cluster_cores.
std::vector<Cluster> ClustersOfSign(const std::vector<CorePoint>& cores, bool gain, const ChangeOptions& o) {
  std::vector<size_t> members;
  std::vector<Eigen::Vector3f> pts;
  for (size_t i = 0; i < cores.size(); ++i) {
    const CorePoint& c = cores[i];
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
  std::vector<Cluster> out;
  for (auto& c : found) {
    if (static_cast<int>(c.cores.size()) < o.min_cluster_cores) continue;
    c.gain = gain;
    out.push_back(std::move(c));
  }
  return out;
}

/// For each described cluster, the gain cluster a loss merged into as "moved" (or -1).
std::vector<int> MovedPairs(const std::vector<Change>& described, const std::vector<Cluster>& clusters, const ChangeOptions& o) {
  std::vector<int> merged_into(described.size(), -1);
  if (o.method != ChangeMethod::kM3c2) return merged_into;
  std::vector<int> idx[2];
  std::vector<ClusterShape> shapes[2];
  for (size_t i = 0; i < described.size(); ++i) {
    const int side = clusters[i].gain ? 1 : 0;
    idx[side].push_back(static_cast<int>(i));
    shapes[side].push_back(ClusterShape{described[i].center, described[i].box, described[i].area_m2});
  }
  for (const auto& [l, g] : PairMoved(shapes[0], shapes[1], o.moved_max_distance_m, o.moved_shape_tolerance)) {
    merged_into[static_cast<size_t>(idx[0][static_cast<size_t>(l)])] = idx[1][static_cast<size_t>(g)];
  }
  return merged_into;
}

/// Unchanged measured cores around a change are the surface it sits on (the floor under a
/// removed crate, the wall around a spall): their mean normal and median offset along it.
/// False when there are fewer than kMinBase of them within base_radius of its cores.
bool BaseSurface(const std::vector<CorePoint>& cores, const SpatialGrid& grid, const std::vector<size_t>& members,
                 float base_radius, Eigen::Vector3d* normal, double* offset) {
  constexpr int kMinBase = 5;
  std::vector<char> seen(cores.size(), 0);
  std::vector<size_t> base;
  const Eigen::Vector3f r = Eigen::Vector3f::Constant(base_radius);
  for (size_t m : members) {
    const Eigen::Vector3f& p = cores[m].position;
    grid.ForEachInBox(p - r, p + r, [&](std::uint32_t i) {
      const CorePoint& k = cores[i];
      if (seen[i] || k.significant || k.open || k.change_id >= 0 || (k.position - p).squaredNorm() > base_radius * base_radius) return;
      seen[i] = 1;
      base.push_back(i);
    });
  }
  if (static_cast<int>(base.size()) < kMinBase) return false;
  Eigen::Vector3d n = Eigen::Vector3d::Zero();
  for (size_t i : base) n += cores[i].normal.cast<double>();
  if (n.norm() < 0.5 * static_cast<double>(base.size())) return false;  // no dominant surface (a corner, an edge)
  n.normalize();
  std::vector<double> along;
  for (size_t i : base) along.push_back(cores[i].position.cast<double>().dot(n));
  *normal = n;
  *offset = Percentile(along, 0.5);
  return true;
}

/// The change's depth or height (Change::magnitude_m): the 95th percentile over its cores of
/// how far the changed surface lies from the surface the change sits on, along that surface's
/// normal (for a measured core the farther of the reference point and the target surface it
/// measured; an open core's point itself). Without a base surface: the 95th percentile of
/// |distance| of its measured cores (0 if every core is open).
double Magnitude(const std::vector<CorePoint>& cores, const SpatialGrid& grid, const std::vector<size_t>& members,
                 float base_radius) {
  Eigen::Vector3d n;
  double offset = 0;
  std::vector<double> v;
  if (BaseSurface(cores, grid, members, base_radius, &n, &offset)) {
    for (size_t i : members) {
      const CorePoint& k = cores[i];
      const Eigen::Vector3d p = k.position.cast<double>();
      double h = std::abs(p.dot(n) - offset);
      if (!k.open) h = std::max(h, std::abs((p + static_cast<double>(k.distance) * k.normal.cast<double>()).dot(n) - offset));
      v.push_back(h);
    }
  } else {
    for (size_t i : members) {
      if (!cores[i].open) v.push_back(std::abs(static_cast<double>(cores[i].distance)));
    }
  }
  return Percentile(v, 0.95);
}

}  // namespace

double Median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  const auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
  std::nth_element(v.begin(), mid, v.end());
  return *mid;
}

void AssembleChanges(const Context& ctx, const std::vector<CoreResult>& results, ChangeReport* out) {
  const ChangeOptions& o = *ctx.o;
  out->cores.reserve(results.size());
  for (const auto& r : results) out->cores.push_back(r.core);
  std::vector<Cluster> clusters;
  std::vector<Change> described;
  for (bool gain : {false, true}) {
    for (auto& cl : ClustersOfSign(out->cores, gain, o)) {
      Change c;
      Describe(out->cores, cl.cores, o.core_spacing_m, results, &c);
      if (c.area_m2 < o.min_cluster_area_m2 || (c.open_cores < c.cores && c.median_magnitude_m < o.min_change_m)) {
        ++out->dropped_small_changes;
        continue;
      }
      c.kind = gain ? ChangeKind::kGain : ChangeKind::kLoss;
      (gain ? c.gain_cores : c.loss_cores) = c.cores;
      described.push_back(c);
      clusters.push_back(std::move(cl));
    }
  }
  const std::vector<int> merged_into = MovedPairs(described, clusters, o);
  std::vector<Eigen::Vector3f> positions;
  positions.reserve(out->cores.size());
  for (const auto& k : out->cores) positions.push_back(k.position);
  const auto base_radius = static_cast<float>(o.base_radius_m);
  const SpatialGrid grid(positions, base_radius);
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
    c.magnitude_m = Magnitude(out->cores, grid, members, base_radius);
    for (size_t k : members) out->cores[k].change_id = static_cast<std::int32_t>(out->changes.size());
    // Before/after views: the reference scan nearest the change, the paired target scan nearest.
    const std::uint32_t foot = ctx.Foot(c.center.cast<float>());
    c.reference_time = ctx.ref->stamps[foot];
    std::uint32_t after = 0;
    if (ctx.NearestTarget(ctx.ReferencePass(foot), c.center.cast<float>(), &after)) c.target_time = ctx.tgt->stamps[after];
    c.id = static_cast<int>(out->changes.size());
    out->changes.push_back(c);
  }
}

}  // namespace vlma::changes::detail
