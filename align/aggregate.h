#pragma once
/// Scan aggregation (paper, LPR and registration sections, eq. 4.4): single VLP-16 scans are
/// too sparse for ScanContext and GICP, so 2R+1 neighbouring scans are merged with the
/// session's estimated trajectory, into the middle scan's frame (LPR) or the session's world
/// frame (registration); plus whole-session maps in the world frame.
///
/// Frames: scans are in the lidar frame L_i at their stamp; the trajectory gives T_world_Li.
/// In the middle frame a scan S_i becomes inv(T_world_Lm) * T_world_Li * S_i (eq. 4.4).
///
/// Scans come through a ScanCache: loaded lazily from the Session, cropped once at load
/// (the paper removes a +-1 m box around the sensor) and optionally voxel-downsampled, kept
/// in an LRU of whole scans so neighbouring aggregates (which share most of their scans) do
/// not reread files.

#include <cstddef>
#include <cstdint>
#include <functional>
#include <future>
#include <list>
#include <memory>
#include <mutex>
#include <unordered_map>
#include <vector>

#include "align/voxel.h"
#include "core/status.h"
#include "core/types.h"
#include "io/pointcloud.h"
#include "io/session.h"

namespace vlma {

struct ScanCacheOptions {
  /// Most scans kept in memory (least recently used are dropped first); >= 1. One VLP-16
  /// scan is ~0.5 MB, so the default is ~64 MB. One aggregate needs 2R+1 = 37.
  size_t capacity = 128;
  /// Applied to every scan at load, in the lidar frame (default: remove the +-1 m ego box).
  CropOptions crop;
  /// Per-scan voxel downsampling after the crop, metres; 0 = none.
  double scan_voxel = 0.0;

  /// INVALID_ARGUMENT naming the field (capacity, crop.*, scan_voxel).
  Status Validate() const;
};

/// Counters since construction (or the last ResetStats()).
struct ScanCacheStats {
  size_t hits = 0;         ///< Get/GetUncached served without reading the file
                           ///< (including waiting for another thread's load of that scan)
  size_t misses = 0;       ///< calls that read the file
  size_t evictions = 0;    ///< scans dropped to respect the capacity
  size_t load_errors = 0;  ///< reads or crops that failed (errors are not cached)
  size_t cached = 0;       ///< scans currently held (loaded or being loaded)
  double load_seconds = 0; ///< summed wall time of the reads + crop + downsample
};

/// Thread-safe LRU cache of cropped scans of one session.
///
/// Lifetime: holds a reference to `session`, which must outlive the cache (the cache never
/// copies or modifies it). Returned clouds are shared and immutable; they stay valid after
/// eviction or the cache's destruction for as long as the caller holds them.
/// Thread safety: every method may be called concurrently. Concurrent Gets of the same
/// missing scan wait for one load (GetUncached misses are not shared: each reads the file).
/// Files are read outside the lock, so different scans load in parallel.
class ScanCache {
 public:
  using CloudPtr = std::shared_ptr<const PointCloud>;

  /// Invalid options are not fatal here: every Get then returns their INVALID_ARGUMENT.
  explicit ScanCache(const Session& session, ScanCacheOptions options = {});
  ScanCache(const ScanCache&) = delete;
  ScanCache& operator=(const ScanCache&) = delete;

  /// The cropped (and downsampled, if configured) scan `scan_index` in its lidar frame.
  /// OUT_OF_RANGE for an index past session().scans; the reader's / crop's error (with the
  /// scan index and file as context) when the file cannot be used; that error is not cached.
  Result<CloudPtr> Get(size_t scan_index);
  /// Like Get, but a miss is not inserted (and evicts nothing): for whole-session passes
  /// that would otherwise flush the working set of the aggregates.
  Result<CloudPtr> GetUncached(size_t scan_index);

  const Session& session() const { return session_; }
  const ScanCacheOptions& options() const { return options_; }
  ScanCacheStats stats() const;
  void ResetStats();
  /// Drops every cached scan (in-flight loads finish for their callers only).
  void Clear();

 private:
  struct Entry {
    std::shared_future<Result<CloudPtr>> cloud;
    std::list<size_t>::iterator lru;
    std::uint64_t generation = 0;
  };
  Result<CloudPtr> Fetch(size_t scan_index, bool insert);
  Result<CloudPtr> Load(size_t scan_index) const;
  void EvictLocked();

  const Session& session_;
  const ScanCacheOptions options_;
  const Status options_status_;

  mutable std::mutex mutex_;
  std::list<size_t> lru_;  ///< front = most recently used
  std::unordered_map<size_t, Entry> entries_;
  std::uint64_t next_generation_ = 0;
  ScanCacheStats stats_;
};

struct AggregateOptions {
  /// R: the aggregate holds scans middle-R .. middle+R (2R+1, fewer at the session ends).
  /// 0 = the middle scan alone. In [0, 10000].
  int radius = 18;
  /// What each scan keeps, in its lidar frame. The cache has already applied its own crop;
  /// when this one differs it is applied on top (the effective crop is both), at a cost per
  /// call, so give the cache the same CropOptions.
  CropOptions crop;
  /// Voxel downsampling of the merged cloud, metres (in the output frame); 0 = none.
  double voxel = 0.1;
  /// The middle scan must lie within this of the requested time, seconds (guards against a
  /// timestamp from another session); infinity = any.
  double max_time_offset_s = 1.0;

  /// INVALID_ARGUMENT naming the field.
  Status Validate() const;
};

enum class AggregateFrame {
  kMiddleScan,  ///< the middle scan's lidar frame (LPR, eq. 4.4)
  kWorld,       ///< the session's world frame (registration)
};

struct Aggregate {
  PointCloud cloud;  ///< in `frame`; intensity kept only when every used scan has it
  AggregateFrame frame = AggregateFrame::kMiddleScan;
  size_t middle_scan = 0;      ///< index into session.scans
  TimeNs middle_stamp = 0;
  Pose T_world_middle = Pose::Identity();  ///< estimated pose of the middle scan
  size_t first_scan = 0;       ///< window after clipping to the session, inclusive
  size_t last_scan = 0;
  size_t scans_used = 0;
  size_t scans_skipped = 0;    ///< in the window but outside the trajectory span
  size_t points_before_voxel = 0;
  double seconds = 0;          ///< wall time of the call
};

/// The aggregate around time t (ns): the scan nearest to t among those inside the
/// trajectory span is the middle; scans middle-R .. middle+R (clipped to the session) are
/// transformed with the session's estimated trajectory (T_world_Li = trajectory.At(stamp))
/// into `frame`, merged in scan order, then voxel-downsampled (the same points, in the same
/// order, as VoxelDownsample of the merged cloud, computed incrementally without building
/// that cloud). Scans whose stamps lie outside
/// the trajectory are skipped and counted. Scans are fetched in parallel (OpenMP).
/// Errors: INVALID_ARGUMENT (options, naming the field, or the cache's options);
/// FAILED_PRECONDITION when no scan lies inside the trajectory; OUT_OF_RANGE when the
/// nearest such scan is more than max_time_offset_s from t; a scan's load error.
Result<Aggregate> AggregateScans(ScanCache& cache, TimeNs t, const AggregateOptions& options,
                                 AggregateFrame frame);

struct BuildMapStats {
  size_t scans_used = 0;
  size_t scans_skipped = 0;  ///< outside the trajectory span (without a pose override)
  size_t points_in = 0;      ///< points of the used (cropped) scans
  size_t points_out = 0;
  double seconds = 0;
};

/// A map in the world frame from the scans `scan_indices` (any order; duplicates count
/// twice), cropped by the cache. Poses: (*pose_override)(scan_index) when given (must be
/// T_world_lidar; called on the calling thread, once per scan, in order), otherwise the
/// session trajectory at the scan stamp (scans outside its span are skipped and counted).
/// voxel > 0: voxel-grid centroids accumulated incrementally (batches of 50 scans), so
/// memory is bounded by the occupied voxels plus one batch; the result equals
/// VoxelDownsample of the concatenated map up to float rounding (exact centroids, order of
/// first appearance). voxel = 0 concatenates (memory grows with the input).
/// Scans are read without entering the cache's LRU (GetUncached), in parallel.
/// Errors: INVALID_ARGUMENT (voxel, an override pose that is not a finite rigid transform,
/// or a point beyond 2^20 voxels from the origin);
/// OUT_OF_RANGE for an index past the session's scans; a scan's load error.
Result<PointCloud> BuildMap(ScanCache& cache, const std::vector<size_t>& scan_indices,
                            double voxel,
                            const std::function<Pose(size_t)>* pose_override = nullptr,
                            BuildMapStats* stats = nullptr);

}  // namespace vlma
