#include "io/bag/tf.h"

#include <algorithm>
#include <numeric>
#include <set>

namespace vlma::bag {

void TfBuffer::Add(const StampedPose& t, bool is_static) {
  if (t.child_frame_id.empty() || t.header.frame_id.empty() || t.child_frame_id == t.header.frame_id) return;
  auto [it, inserted] = edges_.try_emplace(t.child_frame_id);
  Edge& e = it->second;
  if (inserted) {
    e.parent = t.header.frame_id;
    e.is_static = is_static;
  }
  if (e.parent != t.header.frame_id) return;  // a second parent: tf forbids it; keep the first
  if (is_static && e.is_static) {
    e.T_parent_child = t.pose;
  } else if (!is_static) {
    e.is_static = false;
    e.series.stamps.push_back(t.header.stamp);
    e.series.poses.push_back(t.pose);
  }
}

void TfBuffer::Finish() {
  for (auto& [child, e] : edges_) {
    if (e.is_static) continue;
    Trajectory& s = e.series;
    std::vector<std::size_t> order(s.size());
    std::iota(order.begin(), order.end(), 0);
    std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) { return s.stamps[a] < s.stamps[b]; });
    Trajectory sorted;
    for (const std::size_t i : order) {
      if (!sorted.empty() && sorted.stamps.back() == s.stamps[i]) continue;  // repeated stamp: keep the first
      sorted.stamps.push_back(s.stamps[i]);
      sorted.poses.push_back(s.poses[i]);
    }
    s = std::move(sorted);
  }
}

std::vector<std::string> TfBuffer::Chain(const std::string& frame) const {
  std::vector<std::string> chain = {frame};
  for (std::size_t hops = 0; hops <= edges_.size(); ++hops) {
    const auto it = edges_.find(chain.back());
    if (it == edges_.end()) break;
    chain.push_back(it->second.parent);
  }
  return chain;
}

Result<Pose> TfBuffer::ToAncestor(const std::string& frame, const std::string& ancestor, TimeNs t) const {
  Pose T_ancestor_frame = Pose::Identity();
  std::string f = frame;
  for (std::size_t hops = 0; f != ancestor; ++hops) {
    const auto it = edges_.find(f);
    if (it == edges_.end() || hops > edges_.size()) return InvalidArgument("tf has a cycle through frame '" + frame + "'");
    const Edge& e = it->second;
    Pose T_parent_child = e.T_parent_child;
    if (!e.is_static) {
      auto p = e.series.At(t);
      if (!p.ok()) {
        return OutOfRange("tf " + e.parent + " -> " + f + " has no samples around " + std::to_string(ToSeconds(t)) +
                          " s (it spans " + std::to_string(ToSeconds(e.series.begin_time())) + " .. " +
                          std::to_string(ToSeconds(e.series.end_time())) + " s)");
      }
      T_parent_child = *p;
    }
    T_ancestor_frame = T_parent_child * T_ancestor_frame;
    f = e.parent;
  }
  return T_ancestor_frame;
}

Result<Pose> TfBuffer::Lookup(const std::string& target, const std::string& source, TimeNs t) const {
  if (target == source) return Pose::Identity();
  const std::vector<std::string> up_source = Chain(source), up_target = Chain(target);
  // The lowest common ancestor: the first frame above the source that is above the target too.
  const auto common = std::find_first_of(up_source.begin(), up_source.end(), up_target.begin(), up_target.end());
  if (common == up_source.end()) {
    std::string frames;
    for (const std::string& f : Frames()) frames += (frames.empty() ? "" : ", ") + f;
    return NotFound("no tf chain joins frame '" + source + "' and frame '" + target + "' (frames in /tf_static and /tf: " +
                    (frames.empty() ? "none" : frames) + ")");
  }
  VLMA_ASSIGN_OR_RETURN(const Pose T_as, ToAncestor(source, *common, t));
  VLMA_ASSIGN_OR_RETURN(const Pose T_at, ToAncestor(target, *common, t));
  return T_at.inverse() * T_as;
}

std::string TfBuffer::Root(const std::string& frame) const {
  std::string f = frame;
  for (std::size_t hops = 0; hops <= edges_.size(); ++hops) {
    const auto it = edges_.find(f);
    if (it == edges_.end()) return f;
    f = it->second.parent;
  }
  return f;
}

std::vector<std::string> TfBuffer::Frames() const {
  std::set<std::string> all;
  for (const auto& [child, e] : edges_) {
    all.insert(child);
    all.insert(e.parent);
  }
  return {all.begin(), all.end()};
}

bool TfBuffer::Has(const std::string& frame) const {
  if (edges_.count(frame)) return true;
  return std::any_of(edges_.begin(), edges_.end(), [&](const auto& kv) { return kv.second.parent == frame; });
}

std::vector<std::string> TfBuffer::Describe() const {
  std::vector<std::string> out;
  for (const auto& [child, e] : edges_) {
    out.push_back(e.parent + " -> " + child + (e.is_static ? " (static)" : " (dynamic, " + std::to_string(e.series.size()) + " samples)"));
  }
  return out;
}

}  // namespace vlma::bag
