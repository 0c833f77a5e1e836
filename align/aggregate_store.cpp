#include "align/aggregate_store.h"

#include <algorithm>
#include <cmath>
#include <iterator>

#include "align/voxel.h"

namespace vlma::stages {
namespace {

std::shared_ptr<const GicpCloud> Prepare(const PointCloud& cloud, size_t min_points) {
  if (cloud.size() < min_points) return nullptr;
  GicpOptions g;
  g.num_threads = 1;
  auto c = GicpCloud::Create(cloud, g);
  return c.ok() ? std::make_shared<const GicpCloud>(std::move(c).value()) : nullptr;
}

}  // namespace

template <class T, class F>
std::shared_ptr<const T> AggregateStore::Item::Lazy(std::shared_ptr<const T>& slot, bool& done, const F& make) const {
  std::lock_guard<std::mutex> lock(mutex_);
  if (!done) {
    slot = make();
    done = true;
  }
  return slot;
}

std::shared_ptr<const ScanContext> AggregateStore::Item::Descriptor(const ScanContextOptions& options) const {
  return Lazy(descriptor_, descriptor_done_, [&]() -> std::shared_ptr<const ScanContext> {
    if (aggregate.cloud.empty()) return nullptr;
    auto sc = MakeScanContext(aggregate.cloud, options);
    return sc.ok() ? std::make_shared<const ScanContext>(std::move(sc).value()) : nullptr;
  });
}

std::shared_ptr<const GicpCloud> AggregateStore::Item::Fine() const {
  return Lazy(fine_, fine_done_, [&] { return Prepare(aggregate.cloud, 100); });
}

std::shared_ptr<const GicpCloud> AggregateStore::Item::Coarse() const {
  return Lazy(coarse_, coarse_done_, [&]() -> std::shared_ptr<const GicpCloud> {
    if (aggregate.cloud.size() < 100) return nullptr;
    auto down = VoxelDownsample(aggregate.cloud, kCoarseVoxel);
    return down.ok() ? Prepare(*down, 50) : nullptr;
  });
}

std::shared_ptr<const GaussianVoxelMap> AggregateStore::Item::Voxels(const GaussianVoxelOptions& options) const {
  return Lazy(voxels_, voxels_done_, [&]() -> std::shared_ptr<const GaussianVoxelMap> {
    if (aggregate.cloud.size() < 100) return nullptr;
    auto m = GaussianVoxelMap::Create(aggregate.cloud.points, options);
    return m.ok() && m->size() >= 50 ? std::make_shared<const GaussianVoxelMap>(std::move(m).value()) : nullptr;
  });
}

std::shared_ptr<const KdTree> AggregateStore::Item::Tree() const {
  return Lazy(tree_, tree_done_, [&]() -> std::shared_ptr<const KdTree> {
    if (aggregate.cloud.size() < 100) return nullptr;
    return std::make_shared<const KdTree>(aggregate.cloud.points);
  });
}

void AggregateStore::Item::ReleaseGicpData() const {
  std::lock_guard<std::mutex> lock(mutex_);
  fine_.reset();
  coarse_.reset();
  voxels_.reset();
  tree_.reset();
  fine_done_ = coarse_done_ = voxels_done_ = tree_done_ = false;
}

size_t AggregateStore::NearestScan(TimeNs t) const {
  const auto& scans = cache_.session().scans;
  auto it = std::lower_bound(scans.begin(), scans.end(), t,
                             [](const StampedFile& f, TimeNs v) { return f.stamp < v; });
  if (it == scans.end()) return scans.size() - 1;
  if (it != scans.begin() && (t - std::prev(it)->stamp) < (it->stamp - t)) --it;
  return static_cast<size_t>(it - scans.begin());
}

void AggregateStore::SetPlaces(std::vector<size_t> middles) {
  std::sort(middles.begin(), middles.end());
  middles.erase(std::unique(middles.begin(), middles.end()), middles.end());
  places_ = std::move(middles);
}

size_t AggregateStore::PlaceScan(TimeNs t) const {
  const size_t nearest = NearestScan(t);
  if (places_.empty() || !(place_snap_s_ > 0)) return nearest;
  const auto& scans = cache_.session().scans;
  auto it = std::lower_bound(places_.begin(), places_.end(), nearest);
  size_t best = nearest;
  double best_s = place_snap_s_;
  for (auto c : {it, it == places_.begin() ? it : std::prev(it)}) {
    if (c == places_.end()) continue;
    const double d = std::abs(ToSeconds(scans[*c].stamp - t));
    if (d <= best_s) {
      best_s = d;
      best = *c;
    }
  }
  return best;
}

std::shared_ptr<const AggregateStore::Item> AggregateStore::Get(size_t middle, int radius) {
  const std::pair<size_t, int> key{middle, radius};
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = items_.find(key);
    if (it != items_.end()) {
      lru_.splice(lru_.begin(), lru_, it->second.lru);
      return it->second.item;
    }
  }
  AggregateOptions o = base_;
  o.radius = radius;
  auto agg = AggregateScans(cache_, cache_.session().scans[middle].stamp, o, AggregateFrame::kMiddleScan);
  auto item = std::make_shared<Item>();
  if (agg.ok()) {
    item->aggregate = std::move(agg).value();
    item->aggregate.cloud.intensity = {};  // nothing downstream reads it
    item->aggregate.cloud.intensity.shrink_to_fit();
  }
  std::lock_guard<std::mutex> lock(mutex_);
  ++builds_;
  auto it = items_.find(key);
  if (it != items_.end()) return it->second.item;  // computed meanwhile by another thread
  lru_.push_front(key);
  items_.emplace(key, Slot{item, lru_.begin()});
  bytes_ += item->bytes();
  // Bounded memory: drop the least recently used (holders keep theirs alive).
  while (bytes_ > capacity_bytes_ && items_.size() > 1) {
    auto victim = items_.find(lru_.back());
    bytes_ -= victim->second.item->bytes();
    items_.erase(victim);
    lru_.pop_back();
  }
  return item;
}

std::shared_ptr<const AggregateStore::Item> AggregateStore::Find(size_t middle, int radius) const {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = items_.find({middle, radius});
  return it == items_.end() ? nullptr : it->second.item;
}

size_t AggregateStore::builds() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return builds_;
}

ScanCacheOptions SessionContext::CacheOptions(const PipelineOptions& o) {
  ScanCacheOptions c;
  c.capacity = static_cast<size_t>(4 * o.fitness_radius + 64);
  c.crop = o.aggregate.crop;
  c.scan_voxel = o.scan_voxel;
  return c;
}

}  // namespace vlma::stages
