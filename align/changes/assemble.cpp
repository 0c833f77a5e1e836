// Changes from significant cores: clusters of one sign, their figures, moved-object pairs
// and the before/after scan times (align/changes/detect.h, step 5).
#include <algorithm>
#include <cmath>

#include "align/changes/clusters.h"
#include "align/changes/detect_internal.h"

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
      if (c.open_cores < c.cores && c.median_magnitude_m < o.min_change_m) {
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
