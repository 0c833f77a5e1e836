#include "align/aggregate.h"

#include <algorithm>
#include <bit>
#include <chrono>
#include <cmath>
#include <exception>
#include <iterator>
#include <memory>
#include <string>
#include <utility>

#include "align/voxel_hash.h"
#include "core/se3.h"

namespace vlma {
namespace {

using Clock = std::chrono::steady_clock;

double SecondsSince(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

bool SameCrop(const CropOptions& a, const CropOptions& b) {
  return a.ego_half_extent == b.ego_half_extent && a.max_range == b.max_range;
}

Status CheckVoxel(double voxel, const std::string& field) {
  if (!std::isfinite(voxel) || voxel < 0.0) {
    return InvalidArgument(field + " must be finite and >= 0 m (0 = none), got " +
                           std::to_string(voxel));
  }
  return Status::Ok();
}

/// Appends T * p for every point of `in` (computed in double, stored as float).
void AppendTransformed(const PointCloud& in, const Pose& T, std::vector<Eigen::Vector3f>* out) {
  const Eigen::Matrix3d R = T.linear();
  const Eigen::Vector3d t = T.translation();
  out->reserve(out->size() + in.size());
  for (const Eigen::Vector3f& p : in.points) {
    out->push_back((R * p.cast<double>() + t).cast<float>());
  }
}

/// One scan of an aggregate or a map batch: what was fetched and where it goes.
struct ScanSlot {
  size_t index = 0;
  Pose T_out_scan = Pose::Identity();  ///< output frame <- scan's lidar frame
  bool used = false;                   ///< false: outside the trajectory span
  Status status;
  PointCloud cloud;                    ///< transformed into the output frame
};

/// Fetches, crops (if `extra_crop`) and transforms the used slots in parallel.
void FillSlots(ScanCache& cache, bool uncached, const CropOptions* extra_crop,
               std::vector<ScanSlot>* slots) {
  const auto n = static_cast<std::ptrdiff_t>(slots->size());
#pragma omp parallel for schedule(dynamic, 1)
  for (std::ptrdiff_t k = 0; k < n; ++k) {
    ScanSlot& slot = (*slots)[static_cast<size_t>(k)];
    if (!slot.used) continue;
    Result<ScanCache::CloudPtr> fetched =
        uncached ? cache.GetUncached(slot.index) : cache.Get(slot.index);
    if (!fetched.ok()) {
      slot.status = fetched.status();
      continue;
    }
    const PointCloud* source = fetched->get();
    PointCloud cropped;
    if (extra_crop != nullptr) {
      Result<PointCloud> c = CropCloud(*source, *extra_crop);
      if (!c.ok()) {
        slot.status = c.status().WithContext("scan " + std::to_string(slot.index));
        continue;
      }
      cropped = std::move(c).value();
      source = &cropped;
    }
    AppendTransformed(*source, slot.T_out_scan, &slot.cloud.points);
    slot.cloud.intensity = source->intensity;
  }
}

Status FirstError(const std::vector<ScanSlot>& slots) {
  for (const ScanSlot& slot : slots) {
    if (!slot.status.ok()) return slot.status;
  }
  return Status::Ok();
}

/// Concatenates the used slots in order; intensity only when every used slot has it.
PointCloud Concatenate(std::vector<ScanSlot>* slots) {
  size_t total = 0;
  bool all_intensity = true;
  for (const ScanSlot& s : *slots) {
    if (!s.used) continue;
    total += s.cloud.size();
    // An empty scan (everything cropped) has no say in whether intensity is kept.
    all_intensity = all_intensity && (s.cloud.empty() || s.cloud.has_intensity());
  }
  PointCloud out;
  out.points.reserve(total);
  if (all_intensity) out.intensity.reserve(total);
  for (ScanSlot& s : *slots) {
    if (!s.used) continue;
    out.points.insert(out.points.end(), s.cloud.points.begin(), s.cloud.points.end());
    if (all_intensity) {
      out.intensity.insert(out.intensity.end(), s.cloud.intensity.begin(), s.cloud.intensity.end());
    }
    s.cloud = PointCloud();  // release as we go
  }
  if (out.points.empty()) out.intensity.clear();
  return out;
}

/// Voxel-grid centroids accumulated over many clouds: one entry per occupied voxel, keyed
/// like VoxelDownsample (floor(p / voxel), 21 bits per axis), output in first-hit order, so
/// adding clouds one by one gives VoxelDownsample's result on their concatenation (the same
/// additions in the same order: bit-identical). The table starts small and grows with the
/// occupied voxels, so memory is bounded by the voxels, not the points.
/// Random access into the table and the sums is the whole cost, so Add works in three passes
/// over a cloud (keys; slots, in point order; sums, in point order) and prefetches a few
/// points ahead in the last two.
class VoxelAccumulator {
 public:
  VoxelAccumulator(double voxel, std::string context)
      : inv_size_(1.0 / voxel), voxel_(voxel), context_(std::move(context)) {
    Rehash(1024);
  }

  /// Adds the cloud's points; INVALID_ARGUMENT (nothing added) if one lies beyond 2^20
  /// voxels from the origin.
  Status Add(const PointCloud& cloud) {
    const size_t n = cloud.size();
    keys_scratch_.resize(n);
    for (size_t i = 0; i < n; ++i) {
      if (!Key(cloud.points[i], &keys_scratch_[i])) {
        return InvalidArgument(context_ + ": a point lies more than 2^20 voxels of " +
                               std::to_string(voxel_) + " m from the origin");
      }
    }
    const bool with_intensity = cloud.has_intensity();
    all_intensity_ = all_intensity_ && (n == 0 || with_intensity);

    slots_scratch_.resize(n);
    for (size_t i = 0; i < n; ++i) {
      if (i + kAhead < n) __builtin_prefetch(&table_[Hash(keys_scratch_[i + kAhead]) & mask_]);
      slots_scratch_[i] = FindOrInsert(keys_scratch_[i]);
    }
    for (size_t i = 0; i < n; ++i) {
      if (i + kAhead < n) __builtin_prefetch(&sums_[slots_scratch_[i + kAhead]], 1);
      Sum& s = sums_[slots_scratch_[i]];
      s.position += cloud.points[i].cast<double>();
      if (with_intensity) s.intensity += cloud.intensity[i];
      ++s.count;
    }
    return Status::Ok();
  }

  size_t size() const { return sums_.size(); }

  PointCloud Extract() const {
    PointCloud out;
    const bool with_intensity = all_intensity_ && !sums_.empty();
    out.points.reserve(sums_.size());
    if (with_intensity) out.intensity.reserve(sums_.size());
    for (const Sum& s : sums_) {
      const double inv = 1.0 / s.count;
      out.points.push_back((s.position * inv).cast<float>());
      if (with_intensity) out.intensity.push_back(static_cast<float>(s.intensity * inv));
    }
    return out;
  }

 private:
  static constexpr std::uint64_t kEmpty = voxel_hash::kEmptyKey;
  static constexpr size_t kAhead = 8;  // prefetch distance, points
  struct Bucket {
    std::uint64_t key = kEmpty;
    std::uint32_t slot = 0;  // index into sums_
  };
  struct Sum {
    Eigen::Vector3d position = Eigen::Vector3d::Zero();
    double intensity = 0.0;
    std::uint32_t count = 0;
  };

  bool Key(const Eigen::Vector3f& p, std::uint64_t* key) const {
    return voxel_hash::VoxelKey(p, inv_size_, key);
  }
  static size_t Hash(std::uint64_t k) { return voxel_hash::HashKey(k); }
  /// Slot of `key` in sums_, appending a new voxel when unseen; load factor <= 1/2.
  std::uint32_t FindOrInsert(std::uint64_t key) {
    size_t i = Hash(key) & mask_;
    while (table_[i].key != kEmpty) {
      if (table_[i].key == key) return table_[i].slot;
      i = (i + 1) & mask_;
    }
    const auto slot = static_cast<std::uint32_t>(sums_.size());
    table_[i] = Bucket{key, slot};
    sums_.emplace_back();
    if (2 * sums_.size() > mask_ + 1) Rehash(2 * (mask_ + 1));
    return slot;
  }
  void Rehash(size_t buckets) {
    std::vector<Bucket> old = std::move(table_);
    mask_ = std::bit_ceil(buckets) - 1;
    table_.assign(mask_ + 1, Bucket{});
    for (const Bucket& b : old) {
      if (b.key == kEmpty) continue;
      size_t i = Hash(b.key) & mask_;
      while (table_[i].key != kEmpty) i = (i + 1) & mask_;
      table_[i] = b;
    }
  }

  double inv_size_;
  double voxel_;
  std::string context_;
  size_t mask_ = 0;
  std::vector<Bucket> table_;
  std::vector<Sum> sums_;
  std::vector<std::uint64_t> keys_scratch_;   // per Add call, reused
  std::vector<std::uint32_t> slots_scratch_;
  bool all_intensity_ = true;
};

/// Adds the used slots to `grid` in order, releasing their clouds.
Status AddSlots(std::vector<ScanSlot>* slots, VoxelAccumulator* grid) {
  for (ScanSlot& slot : *slots) {
    if (!slot.used) continue;
    VLMA_RETURN_IF_ERROR(grid->Add(slot.cloud));
    slot.cloud = PointCloud();
  }
  return Status::Ok();
}

/// Range [lo, hi) of scans whose stamps lie inside the trajectory span.
std::pair<size_t, size_t> InSpanRange(const Session& session) {
  if (session.trajectory.empty()) return {0, 0};
  const auto by_stamp = [](const StampedFile& f, TimeNs t) { return f.stamp < t; };
  const auto lo = std::lower_bound(session.scans.begin(), session.scans.end(),
                                   session.trajectory.begin_time(), by_stamp);
  const auto hi = std::upper_bound(session.scans.begin(), session.scans.end(),
                                   session.trajectory.end_time(),
                                   [](TimeNs t, const StampedFile& f) { return t < f.stamp; });
  return {static_cast<size_t>(lo - session.scans.begin()),
          static_cast<size_t>(std::max(lo, hi) - session.scans.begin())};
}

/// Index in [lo, hi) of the scan nearest to t (ties: the earlier); range non-empty.
size_t NearestScan(const std::vector<StampedFile>& scans, size_t lo, size_t hi, TimeNs t) {
  const auto first = scans.begin() + static_cast<std::ptrdiff_t>(lo);
  const auto last = scans.begin() + static_cast<std::ptrdiff_t>(hi);
  const auto it = std::lower_bound(first, last, t,
                                   [](const StampedFile& f, TimeNs x) { return f.stamp < x; });
  if (it == first) return lo;
  if (it == last) return hi - 1;
  const auto i = static_cast<size_t>(it - scans.begin());
  // Unsigned differences: both non-negative, no overflow.
  const auto after = static_cast<std::uint64_t>(scans[i].stamp) - static_cast<std::uint64_t>(t);
  const auto before = static_cast<std::uint64_t>(t) - static_cast<std::uint64_t>(scans[i - 1].stamp);
  return before <= after ? i - 1 : i;
}

}  // namespace

// ---------------------------------------------------------------------------------------
// ScanCache

Status ScanCacheOptions::Validate() const {
  if (capacity < 1) return InvalidArgument("ScanCacheOptions.capacity must be >= 1 scan, got 0");
  VLMA_RETURN_IF_ERROR(crop.Validate().WithContext("ScanCacheOptions.crop"));
  return CheckVoxel(scan_voxel, "ScanCacheOptions.scan_voxel");
}

ScanCache::ScanCache(const Session& session, ScanCacheOptions options)
    : session_(session), options_(std::move(options)), options_status_(options_.Validate()) {}

Result<ScanCache::CloudPtr> ScanCache::Get(size_t scan_index) { return Fetch(scan_index, true); }

Result<ScanCache::CloudPtr> ScanCache::GetUncached(size_t scan_index) {
  return Fetch(scan_index, false);
}

Result<ScanCache::CloudPtr> ScanCache::Fetch(size_t scan_index, bool insert) {
  VLMA_RETURN_IF_ERROR(options_status_);
  if (scan_index >= session_.scans.size()) {
    return OutOfRange("ScanCache: scan index " + std::to_string(scan_index) +
                      " out of range (session has " + std::to_string(session_.scans.size()) +
                      " scans)");
  }
  std::promise<Result<CloudPtr>> promise;
  std::shared_future<Result<CloudPtr>> cached;
  std::uint64_t generation = 0;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    const auto it = entries_.find(scan_index);
    if (it != entries_.end()) {
      ++stats_.hits;
      lru_.splice(lru_.begin(), lru_, it->second.lru);
      cached = it->second.cloud;
    } else {
      ++stats_.misses;
      if (insert) {  // claim the load while still holding the lock
        generation = next_generation_++;
        lru_.push_front(scan_index);
        entries_.emplace(scan_index, Entry{promise.get_future().share(), lru_.begin(), generation});
        EvictLocked();
      }
    }
  }
  // Outside the lock: waits if another thread is still loading this scan.
  if (cached.valid()) return cached.get();

  const Clock::time_point start = Clock::now();
  Result<CloudPtr> result = Internal("ScanCache: load of scan " + std::to_string(scan_index) +
                                     " did not complete");
  try {
    result = Load(scan_index);
  } catch (const std::exception& e) {
    result = Internal("ScanCache: scan " + std::to_string(scan_index) + ": " + e.what());
  }
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stats_.load_seconds += SecondsSince(start);
    if (!result.ok()) {
      ++stats_.load_errors;
      const auto it = entries_.find(scan_index);
      if (insert && it != entries_.end() && it->second.generation == generation) {
        lru_.erase(it->second.lru);
        entries_.erase(it);
      }
    }
  }
  if (insert) promise.set_value(result);
  return result;
}

Result<ScanCache::CloudPtr> ScanCache::Load(size_t scan_index) const {
  const std::string context =
      "scan " + std::to_string(scan_index) + " (" + session_.scans[scan_index].path.string() + ")";
  Result<PointCloud> raw = session_.LoadScan(scan_index);
  if (!raw.ok()) return raw.status().WithContext(context);
  Result<PointCloud> cropped = CropCloud(*raw, options_.crop);
  if (!cropped.ok()) return cropped.status().WithContext(context);
  if (options_.scan_voxel > 0.0) {
    Result<PointCloud> reduced = VoxelDownsample(*cropped, options_.scan_voxel);
    if (!reduced.ok()) return reduced.status().WithContext(context);
    return CloudPtr(std::make_shared<const PointCloud>(std::move(reduced).value()));
  }
  return CloudPtr(std::make_shared<const PointCloud>(std::move(cropped).value()));
}

void ScanCache::EvictLocked() {
  while (entries_.size() > options_.capacity && !lru_.empty()) {
    entries_.erase(lru_.back());
    lru_.pop_back();
    ++stats_.evictions;
  }
}

ScanCacheStats ScanCache::stats() const {
  std::lock_guard<std::mutex> lock(mutex_);
  ScanCacheStats s = stats_;
  s.cached = entries_.size();
  return s;
}

void ScanCache::ResetStats() {
  std::lock_guard<std::mutex> lock(mutex_);
  stats_ = ScanCacheStats();
}

void ScanCache::Clear() {
  std::lock_guard<std::mutex> lock(mutex_);
  entries_.clear();
  lru_.clear();
}

// ---------------------------------------------------------------------------------------
// Aggregates

Status AggregateOptions::Validate() const {
  constexpr int kMaxRadius = 10000;
  if (radius < 0 || radius > kMaxRadius) {
    return InvalidArgument("AggregateOptions.radius must be in [0, " + std::to_string(kMaxRadius) +
                           "] scans, got " + std::to_string(radius));
  }
  VLMA_RETURN_IF_ERROR(crop.Validate().WithContext("AggregateOptions.crop"));
  VLMA_RETURN_IF_ERROR(CheckVoxel(voxel, "AggregateOptions.voxel"));
  if (std::isnan(max_time_offset_s) || max_time_offset_s < 0.0) {
    return InvalidArgument("AggregateOptions.max_time_offset_s must be >= 0 s (infinity allowed), got " +
                           std::to_string(max_time_offset_s));
  }
  return Status::Ok();
}

Result<Aggregate> AggregateScans(ScanCache& cache, TimeNs t, const AggregateOptions& options,
                                 AggregateFrame frame) {
  const Clock::time_point start = Clock::now();
  VLMA_RETURN_IF_ERROR(options.Validate());
  VLMA_RETURN_IF_ERROR(cache.options().Validate());
  const Session& session = cache.session();
  const auto [lo, hi] = InSpanRange(session);
  if (lo >= hi) {
    return FailedPrecondition("AggregateScans: no scan of session '" + session.root.string() +
                              "' lies inside its trajectory span");
  }

  Aggregate agg;
  agg.frame = frame;
  agg.middle_scan = NearestScan(session.scans, lo, hi, t);
  agg.middle_stamp = session.scans[agg.middle_scan].stamp;
  // In double: the integer difference could overflow for absurd t.
  const double offset_s =
      std::abs(static_cast<double>(agg.middle_stamp) - static_cast<double>(t)) * 1e-9;
  if (offset_s > options.max_time_offset_s) {
    return OutOfRange("AggregateScans: the scan nearest to t = " + std::to_string(ToSeconds(t)) +
                      " s inside the trajectory is " + std::to_string(offset_s) +
                      " s away (AggregateOptions.max_time_offset_s = " +
                      std::to_string(options.max_time_offset_s) + ")");
  }
  VLMA_ASSIGN_OR_RETURN(agg.T_world_middle, session.trajectory.At(agg.middle_stamp));

  const auto r = static_cast<size_t>(options.radius);
  agg.first_scan = agg.middle_scan >= r ? agg.middle_scan - r : 0;
  agg.last_scan = std::min(agg.middle_scan + r, session.scans.size() - 1);

  const Pose T_out_world =
      frame == AggregateFrame::kMiddleScan ? agg.T_world_middle.inverse() : Pose::Identity();
  std::vector<ScanSlot> slots(agg.last_scan - agg.first_scan + 1);
  for (size_t k = 0; k < slots.size(); ++k) {
    ScanSlot& slot = slots[k];
    slot.index = agg.first_scan + k;
    Result<Pose> T_world_scan = session.trajectory.At(session.scans[slot.index].stamp);
    slot.used = T_world_scan.ok();
    if (slot.used) {
      slot.T_out_scan = T_out_world * *T_world_scan;  // eq. 4.4 for the middle frame
      ++agg.scans_used;
    } else {
      ++agg.scans_skipped;
    }
  }
  const bool extra_crop = !SameCrop(options.crop, cache.options().crop);
  FillSlots(cache, /*uncached=*/false, extra_crop ? &options.crop : nullptr, &slots);
  VLMA_RETURN_IF_ERROR(FirstError(slots).WithContext("AggregateScans"));

  for (const ScanSlot& slot : slots) agg.points_before_voxel += slot.cloud.size();
  if (options.voxel > 0.0) {
    VoxelAccumulator grid(options.voxel, "AggregateScans");
    VLMA_RETURN_IF_ERROR(AddSlots(&slots, &grid));
    agg.cloud = grid.Extract();
  } else {
    agg.cloud = Concatenate(&slots);
  }
  agg.seconds = SecondsSince(start);
  return agg;
}

Result<PointCloud> BuildMap(ScanCache& cache, const std::vector<size_t>& scan_indices, double voxel,
                            const std::function<Pose(size_t)>* pose_override, BuildMapStats* stats) {
  const Clock::time_point start = Clock::now();
  VLMA_RETURN_IF_ERROR(CheckVoxel(voxel, "BuildMap voxel"));
  const Session& session = cache.session();
  for (const size_t i : scan_indices) {
    if (i >= session.scans.size()) {
      return OutOfRange("BuildMap: scan index " + std::to_string(i) + " out of range (session has " +
                        std::to_string(session.scans.size()) + " scans)");
    }
  }
  const bool override_poses = pose_override != nullptr && *pose_override;
  constexpr size_t kBatch = 50;  // scans between two merges into the voxel grid

  BuildMapStats local;
  std::unique_ptr<VoxelAccumulator> grid;
  if (voxel > 0.0) grid = std::make_unique<VoxelAccumulator>(voxel, "BuildMap");
  std::vector<ScanSlot> concatenated;  // voxel = 0: every batch's slots, merged at the end

  for (size_t begin = 0; begin < scan_indices.size(); begin += kBatch) {
    const size_t end = std::min(begin + kBatch, scan_indices.size());
    std::vector<ScanSlot> slots(end - begin);
    for (size_t k = 0; k < slots.size(); ++k) {
      ScanSlot& slot = slots[k];
      slot.index = scan_indices[begin + k];
      if (override_poses) {
        slot.T_out_scan = (*pose_override)(slot.index);
        if (!IsValidPose(slot.T_out_scan, 1e-4)) {
          return InvalidArgument("BuildMap: pose_override gave a non-finite or non-rigid pose for scan " +
                                 std::to_string(slot.index));
        }
        slot.used = true;
      } else {
        Result<Pose> T_world_scan = session.trajectory.At(session.scans[slot.index].stamp);
        slot.used = T_world_scan.ok();
        if (slot.used) slot.T_out_scan = *T_world_scan;
      }
      ++(slot.used ? local.scans_used : local.scans_skipped);
    }
    FillSlots(cache, /*uncached=*/true, nullptr, &slots);
    VLMA_RETURN_IF_ERROR(FirstError(slots).WithContext("BuildMap"));
    for (const ScanSlot& slot : slots) {
      if (slot.used) local.points_in += slot.cloud.size();
    }
    if (grid) {
      VLMA_RETURN_IF_ERROR(AddSlots(&slots, grid.get()));
    } else {
      std::move(slots.begin(), slots.end(), std::back_inserter(concatenated));
    }
  }

  PointCloud map = grid ? grid->Extract() : Concatenate(&concatenated);
  local.points_out = map.size();
  local.seconds = SecondsSince(start);
  if (stats != nullptr) *stats = local;
  return map;
}

}  // namespace vlma
