#pragma once
/// Internal to the pipeline: the aggregates (eq. 4.4) of one session for the duration of one
/// call, with their GICP preprocessing, shared by the ScanContext index, the LPR check,
/// registration and the fitness check.

#include <cstddef>
#include <list>
#include <map>
#include <memory>
#include <mutex>
#include <utility>

#include "align/aggregate.h"
#include "align/gicp.h"
#include "align/pipeline_options.h"
#include "io/session.h"

namespace vlma::stages {

/// Voxel of the coarse registration clouds, m.
constexpr double kCoarseVoxel = 0.3;

/// Middle-frame aggregates (eq. 4.4) by (middle scan, radius, voxel), with their GICP
/// preprocessing (KD-tree + covariances), shared by every candidate that needs them.
/// Thread-safe; a key computed twice concurrently is harmless (same result). Keeps at most
/// kCapacity aggregates (least recently used dropped first).
class AggregateStore {
 public:
  /// One aggregate and, computed on first use (each independently), its GICP preprocessing
  /// at two resolutions: the reference side needs the fine one (registration target, fitness
  /// check), the target side only the coarse one (registration source).
  class Item {
   public:
    Aggregate aggregate;  ///< cloud in the middle scan's lidar frame
    /// Fine (the aggregate's voxel) GICP cloud; null if too small.
    const GicpCloud* Fine() const;
    /// Coarse (kCoarseVoxel) GICP cloud; null if too small.
    const GicpCloud* Coarse() const;

   private:
    mutable std::once_flag fine_once_, coarse_once_;
    mutable std::unique_ptr<GicpCloud> fine_, coarse_;
  };

  AggregateStore(ScanCache& cache, const AggregateOptions& base, size_t capacity)
      : cache_(cache), base_(base), capacity_(std::max<size_t>(1, capacity)) {}

  const Session& session() const { return cache_.session(); }

  /// Index of the scan nearest to t (sessions keep scans sorted by stamp).
  size_t NearestScan(TimeNs t) const;

  /// The aggregate of radius `radius` around scan `middle` (empty cloud if it cannot be
  /// built); computed on first request, then shared until evicted.
  std::shared_ptr<const Item> Get(size_t middle, int radius);

 private:
  using Key = std::pair<size_t, int>;
  struct Slot {
    std::shared_ptr<const Item> item;
    std::list<Key>::iterator lru;
  };
  ScanCache& cache_;
  AggregateOptions base_;
  size_t capacity_;  ///< aggregates kept (a few MB each with GICP data)
  std::mutex mutex_;
  std::list<Key> lru_;  ///< front = most recently used
  std::map<Key, Slot> items_;
};

/// A session's scans and aggregates for the duration of one call.
struct SessionContext {
  SessionContext(const Session& s, const PipelineOptions& o)
      : cache(s, CacheOptions(o)), store(cache, o.aggregate, o.aggregate_capacity) {}
  static ScanCacheOptions CacheOptions(const PipelineOptions& o);
  ScanCache cache;
  AggregateStore store;
};

}  // namespace vlma::stages
