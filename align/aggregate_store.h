#pragma once
/// Internal to the pipeline: the aggregates (eq. 4.4) of one session for the duration of one
/// call. Each place's aggregate is built once and shared by the ScanContext index, the LPR
/// check, registration and the fitness check: once the session's index is known
/// (SetPlaces), a candidate's aggregate is that of the indexed place nearest to its time
/// (within place_snap_s), so its ScanContext is the index's and its cloud is kept.

#include <cstddef>
#include <list>
#include <map>
#include <memory>
#include <mutex>
#include <utility>
#include <vector>

#include "align/aggregate.h"
#include "align/gaussian_voxels.h"
#include "align/gicp.h"
#include "align/kdtree.h"
#include "align/pipeline_options.h"
#include "align/scancontext.h"
#include "io/session.h"

namespace vlma::stages {

/// Voxel of the coarse registration clouds, m.
constexpr double kCoarseVoxel = 0.3;

/// Middle-frame aggregates by (middle scan, radius), with their ScanContext and, computed
/// on first use, their GICP preprocessing. Thread-safe; a key computed twice concurrently
/// is harmless (same result). Keeps aggregates up to a byte budget (least recently used
/// dropped first; holders keep theirs alive).
class AggregateStore {
 public:
  /// One aggregate. Its ScanContext is kept with it; the GICP data (each computed on first
  /// request, independently) can be released once a registration is done with it: the
  /// reference side needs the VGICP voxels (or the fine GICP cloud) and the KD-tree of the
  /// fitness check, the target side the coarse cloud. Every accessor is thread-safe and
  /// returns null when the aggregate is too small for it.
  class Item {
   public:
    Aggregate aggregate;  ///< cloud in the middle scan's lidar frame (no intensity)

    std::shared_ptr<const ScanContext> Descriptor(const ScanContextOptions& options) const;
    /// Fine (the aggregate's voxel) GICP cloud.
    std::shared_ptr<const GicpCloud> Fine() const;
    /// Coarse (kCoarseVoxel) GICP cloud.
    std::shared_ptr<const GicpCloud> Coarse() const;
    /// Per-voxel Gaussians (VGICP target) with `options` (the same for every call).
    std::shared_ptr<const GaussianVoxelMap> Voxels(const GaussianVoxelOptions& options) const;
    /// KD-tree of the cloud (fitness check).
    std::shared_ptr<const KdTree> Tree() const;
    /// Drops the GICP data (not the cloud or descriptor); holders keep theirs.
    void ReleaseGicpData() const;
    size_t bytes() const { return aggregate.cloud.size() * sizeof(Eigen::Vector3f) + sizeof(Item); }

   private:
    template <class T, class F>
    std::shared_ptr<const T> Lazy(std::shared_ptr<const T>& slot, bool& done, const F& make) const;

    mutable std::mutex mutex_;
    mutable bool descriptor_done_ = false, fine_done_ = false, coarse_done_ = false, voxels_done_ = false,
                 tree_done_ = false;
    mutable std::shared_ptr<const ScanContext> descriptor_;
    mutable std::shared_ptr<const GicpCloud> fine_, coarse_;
    mutable std::shared_ptr<const GaussianVoxelMap> voxels_;
    mutable std::shared_ptr<const KdTree> tree_;
  };

  /// capacity_bytes: budget of the kept aggregates (clouds), >= 1 aggregate is always kept.
  /// place_snap_s: how far (s) a requested time may be from an indexed place to use it.
  AggregateStore(ScanCache& cache, const AggregateOptions& base, size_t capacity_bytes, double place_snap_s)
      : cache_(cache), base_(base), capacity_bytes_(capacity_bytes), place_snap_s_(place_snap_s) {}

  const Session& session() const { return cache_.session(); }

  /// Index of the scan nearest to t (sessions keep scans sorted by stamp).
  size_t NearestScan(TimeNs t) const;

  /// The session's indexed places (middle scans of its ScanContext entries, any order).
  /// Not thread-safe: call before the concurrent Gets.
  void SetPlaces(std::vector<size_t> middles);
  /// The middle scan of the aggregate to use for time t: the indexed place nearest to t if
  /// it lies within place_snap_s, else NearestScan(t).
  size_t PlaceScan(TimeNs t) const;

  /// The aggregate of radius `radius` around scan `middle` (empty cloud if it cannot be
  /// built); computed on first request, then shared until evicted.
  std::shared_ptr<const Item> Get(size_t middle, int radius);

  /// The aggregate if it is kept, else null (builds nothing).
  std::shared_ptr<const Item> Find(size_t middle, int radius) const;

  /// Aggregates built so far (each build reads its scans and voxelises them).
  size_t builds() const;

 private:
  using Key = std::pair<size_t, int>;
  struct Slot {
    std::shared_ptr<const Item> item;
    std::list<Key>::iterator lru;
  };
  ScanCache& cache_;
  AggregateOptions base_;
  size_t capacity_bytes_;
  double place_snap_s_;
  std::vector<size_t> places_;  ///< sorted middle scans
  mutable std::mutex mutex_;
  std::list<Key> lru_;  ///< front = most recently used
  std::map<Key, Slot> items_;
  size_t bytes_ = 0, builds_ = 0;
};

/// A session's scans and aggregates for the duration of one call.
struct SessionContext {
  SessionContext(const Session& s, const PipelineOptions& o)
      : cache(s, CacheOptions(o)),
        store(cache, o.aggregate, o.aggregate_memory_mb << 20, o.place_snap_s) {}
  static ScanCacheOptions CacheOptions(const PipelineOptions& o);
  ScanCache cache;
  AggregateStore store;
};

}  // namespace vlma::stages
