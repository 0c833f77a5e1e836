#include "align/aggregate_store.h"

#include <algorithm>
#include <iterator>

#include "align/voxel.h"

namespace vlma::stages {
namespace {

std::unique_ptr<GicpCloud> Prepare(const PointCloud& cloud, size_t min_points) {
  if (cloud.size() < min_points) return nullptr;
  GicpOptions g;
  g.num_threads = 1;
  auto c = GicpCloud::Create(cloud, g);
  return c.ok() ? std::make_unique<GicpCloud>(std::move(c).value()) : nullptr;
}

}  // namespace

const GicpCloud* AggregateStore::Item::Fine() const {
  std::call_once(fine_once_, [this] { fine_ = Prepare(aggregate.cloud, 100); });
  return fine_.get();
}

const GicpCloud* AggregateStore::Item::Coarse() const {
  std::call_once(coarse_once_, [this] {
    if (aggregate.cloud.size() < 100) return;
    if (auto down = VoxelDownsample(aggregate.cloud, kCoarseVoxel); down.ok()) coarse_ = Prepare(*down, 50);
  });
  return coarse_.get();
}

size_t AggregateStore::NearestScan(TimeNs t) const {
  const auto& scans = cache_.session().scans;
  auto it = std::lower_bound(scans.begin(), scans.end(), t,
                             [](const StampedFile& f, TimeNs v) { return f.stamp < v; });
  if (it == scans.end()) return scans.size() - 1;
  if (it != scans.begin() && (t - std::prev(it)->stamp) < (it->stamp - t)) --it;
  return static_cast<size_t>(it - scans.begin());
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
  if (agg.ok()) item->aggregate = std::move(agg).value();
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = items_.find(key);
  if (it != items_.end()) return it->second.item;  // computed meanwhile by another thread
  lru_.push_front(key);
  items_.emplace(key, Slot{item, lru_.begin()});
  // Bounded memory: drop the least recently used (holders keep theirs alive).
  while (items_.size() > capacity_) {
    items_.erase(lru_.back());
    lru_.pop_back();
  }
  return item;
}

ScanCacheOptions SessionContext::CacheOptions(const PipelineOptions& o) {
  ScanCacheOptions c;
  c.capacity = static_cast<size_t>(4 * o.fitness_radius + 64);
  c.crop = o.aggregate.crop;
  c.scan_voxel = o.scan_voxel;
  return c;
}

}  // namespace vlma::stages
