#include "align/kdtree.h"

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <utility>

namespace vlma {
namespace {

/// (distance, index) lexicographic order: the tie-break rule of every query.
inline bool Before(float d, std::uint32_t i, float worst_d, std::uint32_t worst_i) {
  return d < worst_d || (d == worst_d && i < worst_i);
}

/// (distance, index) packed so that one integer comparison is the lexicographic order:
/// the bit pattern of a non-negative float is monotonic in its value.
inline std::uint64_t PackKey(float d, std::uint32_t index) {
  return (static_cast<std::uint64_t>(std::bit_cast<std::uint32_t>(d)) << 32) | index;
}
inline float KeyDistance(std::uint64_t key) {
  return std::bit_cast<float>(static_cast<std::uint32_t>(key >> 32));
}

/// Up to k best hits kept sorted by packed key (insertion sort; k is small).
class KnnResults {
 public:
  KnnResults(size_t k, float max_sq, std::uint64_t* keys)
      : k_(k), keys_(keys), worst_key_(PackKey(max_sq, ~std::uint32_t{0})), worst_(max_sq) {}

  float worst() const { return worst_; }
  void Offer(float d, std::uint32_t index) {
    const std::uint64_t key = PackKey(d, index);
    if (key >= worst_key_) return;
    size_t pos = count_ < k_ ? count_++ : k_ - 1;
    while (pos > 0 && key < keys_[pos - 1]) {
      keys_[pos] = keys_[pos - 1];
      --pos;
    }
    keys_[pos] = key;
    if (count_ == k_) {
      worst_key_ = keys_[k_ - 1];
      worst_ = KeyDistance(worst_key_);
    }
  }
  size_t count() const { return count_; }

 private:
  size_t k_;
  std::uint64_t* keys_;
  size_t count_ = 0;
  std::uint64_t worst_key_;
  float worst_;
};

class NearestResult {
 public:
  explicit NearestResult(float max_sq) : dist_(max_sq) {}
  float worst() const { return dist_; }
  void Offer(float d, std::uint32_t index) {
    if (Before(d, index, dist_, index_)) {
      dist_ = d;
      index_ = index;
      found_ = true;
    }
  }
  bool found() const { return found_; }
  float distance() const { return dist_; }
  std::uint32_t index() const { return index_; }

 private:
  float dist_;
  std::uint32_t index_ = std::numeric_limits<std::uint32_t>::max();
  bool found_ = false;
};

class RadiusResults {
 public:
  RadiusResults(float radius_sq, std::vector<Neighbor>* out) : radius_sq_(radius_sq), out_(out) {}
  float worst() const { return radius_sq_; }
  void Offer(float d, std::uint32_t index) {
    if (d <= radius_sq_) out_->push_back({index, d});
  }

 private:
  float radius_sq_;
  std::vector<Neighbor>* out_;
};

/// Squared distance from q to the box per axis, and their sum.
float BoxDistance(const Eigen::Vector3f& q, const Eigen::Vector3f& lo, const Eigen::Vector3f& hi,
                  Eigen::Vector3f& offsets) {
  float sum = 0.0f;
  for (int a = 0; a < 3; ++a) {
    float d = 0.0f;
    if (q[a] < lo[a]) d = lo[a] - q[a];
    if (q[a] > hi[a]) d = q[a] - hi[a];
    offsets[a] = d * d;
    sum += offsets[a];
  }
  return sum;
}

}  // namespace

KdTree::KdTree(std::vector<Eigen::Vector3f> points, int max_leaf_size)
    : points_(std::move(points)) {
  if (points_.size() > kMaxPoints) points_.resize(kMaxPoints);
  if (points_.empty()) return;
  max_leaf_size = std::clamp(max_leaf_size, 1, kMaxLeafSize);
  const auto n = static_cast<std::uint32_t>(points_.size());

  std::vector<BuildItem> items(n);
  for (std::uint32_t i = 0; i < n; ++i) items[i] = {points_[i], i};
  const auto leaf_size = static_cast<std::uint32_t>(max_leaf_size);
  nodes_.reserve(4 * (n / leaf_size + 1));
  Build(items, 0, n, leaf_size);

  leaf_x_.resize(n);
  leaf_y_.resize(n);
  leaf_z_.resize(n);
  leaf_indices_.resize(n);
  for (std::uint32_t i = 0; i < n; ++i) {
    leaf_x_[i] = items[i].p.x();
    leaf_y_[i] = items[i].p.y();
    leaf_z_[i] = items[i].p.z();
    leaf_indices_[i] = items[i].index;
  }
  bounds_min_ = bounds_max_ = points_[0];
  for (const auto& p : points_) {
    bounds_min_ = bounds_min_.cwiseMin(p);
    bounds_max_ = bounds_max_.cwiseMax(p);
  }
}

std::uint32_t KdTree::Build(std::vector<BuildItem>& items, std::uint32_t begin, std::uint32_t end,
                            std::uint32_t max_leaf_size) {
  const auto id = static_cast<std::uint32_t>(nodes_.size());
  nodes_.push_back({kLeaf, begin, end, 0.0f, 0.0f});
  if (end - begin <= max_leaf_size) return id;

  Eigen::Vector3f lo = items[begin].p, hi = items[begin].p;
  for (std::uint32_t i = begin + 1; i < end; ++i) {
    lo = lo.cwiseMin(items[i].p);
    hi = hi.cwiseMax(items[i].p);
  }
  Eigen::Index axis = 0;
  (hi - lo).maxCoeff(&axis);
  if (!(hi[axis] > lo[axis])) return id;  // all points identical (or non-finite): one leaf

  const std::uint32_t mid = begin + (end - begin) / 2;
  const auto by_axis = [axis](const BuildItem& a, const BuildItem& b) { return a.p[axis] < b.p[axis]; };
  std::nth_element(items.begin() + begin, items.begin() + mid, items.begin() + end, by_axis);
  float low = items[begin].p[axis];
  for (std::uint32_t i = begin + 1; i < mid; ++i) low = std::max(low, items[i].p[axis]);
  const float high = items[mid].p[axis];

  Build(items, begin, mid, max_leaf_size);  // left child is id + 1
  const std::uint32_t right = Build(items, mid, end, max_leaf_size);
  nodes_[id] = {static_cast<std::uint32_t>(axis), right, 0, low, high};
  return id;
}

template <class Results>
void KdTree::Search(std::uint32_t node_id, const Eigen::Vector3f& query, float box_distance,
                    Eigen::Vector3f& offsets, Results& results) const {
  const Node& node = nodes_[node_id];
  if (node.axis == kLeaf) {
    // Distances first (a vectorisable loop over the SoA arrays), then the offers.
    const std::uint32_t begin = node.right_or_begin;
    const std::uint32_t count = node.end - begin;
    const float* x = leaf_x_.data() + begin;
    const float* y = leaf_y_.data() + begin;
    const float* z = leaf_z_.data() + begin;
    std::array<float, kMaxLeafSize> d;
    for (std::uint32_t i = 0; i < count; ++i) {
      const float dx = x[i] - query.x();
      const float dy = y[i] - query.y();
      const float dz = z[i] - query.z();
      d[i] = dx * dx + dy * dy + dz * dz;
    }
    for (std::uint32_t i = 0; i < count; ++i) {
      if (d[i] <= results.worst()) results.Offer(d[i], leaf_indices_[begin + i]);
    }
    return;
  }
  const std::uint32_t axis = node.axis;
  const float diff_low = query[axis] - node.low;
  const float diff_high = query[axis] - node.high;
  std::uint32_t near = node_id + 1, far = node.right_or_begin;
  float cut = diff_high * diff_high;
  if (diff_low + diff_high >= 0.0f) {
    std::swap(near, far);
    cut = diff_low * diff_low;
  }
  Search(near, query, box_distance, offsets, results);
  const float saved = offsets[axis];
  const float far_distance = box_distance - saved + cut;
  if (far_distance <= results.worst()) {
    offsets[axis] = cut;
    Search(far, query, far_distance, offsets, results);
    offsets[axis] = saved;
  }
}

size_t KdTree::KnnSearch(const Eigen::Vector3f& query, size_t k, std::uint32_t* indices,
                         float* squared_distances, float max_squared_distance) const {
  if (k == 0 || empty() || !(max_squared_distance >= 0.0f)) return 0;
  k = std::min(k, size());
  constexpr size_t kStack = 128;
  std::array<std::uint64_t, kStack> stack_keys;
  std::vector<std::uint64_t> heap_keys;
  std::uint64_t* keys = stack_keys.data();
  if (k > kStack) {
    heap_keys.resize(k);
    keys = heap_keys.data();
  }
  KnnResults results(k, max_squared_distance, keys);
  Eigen::Vector3f offsets;
  const float d0 = BoxDistance(query, bounds_min_, bounds_max_, offsets);
  if (d0 <= max_squared_distance) Search(0, query, d0, offsets, results);
  const size_t found = results.count();
  for (size_t i = 0; i < found; ++i) {
    if (indices != nullptr) indices[i] = static_cast<std::uint32_t>(keys[i]);
    if (squared_distances != nullptr) squared_distances[i] = KeyDistance(keys[i]);
  }
  return found;
}

std::vector<Neighbor> KdTree::KnnSearch(const Eigen::Vector3f& query, size_t k,
                                        float max_squared_distance) const {
  k = std::min(k, size());
  std::vector<std::uint32_t> idx(k);
  std::vector<float> dst(k);
  const size_t found = KnnSearch(query, k, idx.data(), dst.data(), max_squared_distance);
  std::vector<Neighbor> out(found);
  for (size_t i = 0; i < found; ++i) out[i] = {idx[i], dst[i]};
  return out;
}

bool KdTree::NearestSearch(const Eigen::Vector3f& query, std::uint32_t* index,
                           float* squared_distance, float max_squared_distance) const {
  if (empty()) return false;
  NearestResult result(max_squared_distance);
  Eigen::Vector3f offsets;
  const float d0 = BoxDistance(query, bounds_min_, bounds_max_, offsets);
  if (d0 <= max_squared_distance) Search(0, query, d0, offsets, result);
  if (!result.found()) return false;
  if (index != nullptr) *index = result.index();
  if (squared_distance != nullptr) *squared_distance = result.distance();
  return true;
}

void KdTree::RadiusSearch(const Eigen::Vector3f& query, float radius,
                          std::vector<Neighbor>* out) const {
  out->clear();
  if (empty() || !(radius >= 0.0f)) return;
  const float radius_sq = radius * radius;
  RadiusResults results(radius_sq, out);
  Eigen::Vector3f offsets;
  const float d0 = BoxDistance(query, bounds_min_, bounds_max_, offsets);
  if (d0 <= radius_sq) Search(0, query, d0, offsets, results);
  std::sort(out->begin(), out->end(), [](const Neighbor& a, const Neighbor& b) {
    return Before(a.squared_distance, a.index, b.squared_distance, b.index);
  });
}

}  // namespace vlma
