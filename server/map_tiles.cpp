#include "server/map_tiles.h"

#include <algorithm>
#include <cmath>
#include <condition_variable>
#include <list>
#include <map>
#include <mutex>
#include <set>
#include <unordered_map>
#include <utility>
#include <vector>

#include "align/voxel.h"
#include "server/queries.h"

namespace vlma::server {
namespace {

/// The grid: cells of base_voxel_m, index floor(v / q) + kHalf in [0, 2^21) per axis (the
/// range VoxelDownsample accepts: +-104 km at 0.1 m).
constexpr std::int64_t kHalf = std::int64_t{1} << 20;
constexpr int kMaxLevels = 14;

std::int64_t CellOf(float v, double q) { return static_cast<std::int64_t>(std::floor(static_cast<double>(v) / q)) + kHalf; }

/// Spreads the low 32 bits of v to the even bit positions.
std::uint64_t SpreadBits(std::uint64_t v) {
  v &= 0xFFFFFFFFull;
  v = (v | (v << 16)) & 0x0000FFFF0000FFFFull;
  v = (v | (v << 8)) & 0x00FF00FF00FF00FFull;
  v = (v | (v << 4)) & 0x0F0F0F0F0F0F0F0Full;
  v = (v | (v << 2)) & 0x3333333333333333ull;
  v = (v | (v << 1)) & 0x5555555555555555ull;
  return v;
}

/// Z-order key of a cell: an aligned 2^k x 2^k block of cells is one key range.
std::uint64_t Morton(std::int64_t cx, std::int64_t cy) {
  return SpreadBits(static_cast<std::uint64_t>(cx)) | (SpreadBits(static_cast<std::uint64_t>(cy)) << 1);
}


/// splitmix64: the decimation priority of a point.
std::uint64_t Mix(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

/// FNV-1a over text: the map version.
std::uint64_t Fnv(const std::string& text, std::uint64_t h = 1469598103934665603ull) {
  for (unsigned char c : text) {
    h ^= c;
    h *= 1099511628211ull;
  }
  return h;
}

std::string Hex(std::uint64_t v) {
  static const char* digits = "0123456789abcdef";
  std::string out(16, '0');
  for (int i = 15; i >= 0; --i, v >>= 4) out[static_cast<size_t>(i)] = digits[v & 15];
  return out;
}

bool IsPlaced(AlignmentState s) { return s == AlignmentState::kRoot || s == AlignmentState::kAligned; }

/// A small LRU map bounded by the bytes its values report.
template <class V>
class Lru {
 public:
  explicit Lru(size_t capacity) : capacity_(capacity) {}
  std::shared_ptr<const V> Get(const std::string& key) {
    auto it = index_.find(key);
    if (it == index_.end()) return nullptr;
    order_.splice(order_.begin(), order_, it->second);
    return it->second->value;
  }
  void Put(const std::string& key, std::shared_ptr<const V> value, size_t bytes) {
    if (auto it = index_.find(key); it != index_.end()) {
      used_ -= it->second->bytes;
      order_.erase(it->second);
      index_.erase(it);
    }
    order_.push_front({key, std::move(value), bytes});
    index_[key] = order_.begin();
    used_ += bytes;
    while (used_ > capacity_ && order_.size() > 1) {  // the newest entry always stays
      used_ -= order_.back().bytes;
      index_.erase(order_.back().key);
      order_.pop_back();
    }
  }

 private:
  struct Entry {
    std::string key;
    std::shared_ptr<const V> value;
    size_t bytes = 0;
  };
  size_t capacity_;
  size_t used_ = 0;
  std::list<Entry> order_;
  std::unordered_map<std::string, typename std::list<Entry>::iterator> index_;
};

}  // namespace

struct MapTiles::Cloud {
  std::int64_t session_id = 0;
  std::vector<Eigen::Vector3f> points;  ///< asset frame, base-voxel centroids
  Eigen::AlignedBox3f box;              ///< empty when there are no points
};

namespace {

/// A session cloud in one map state: its points ordered along the Morton curve of the
/// state's grid (cells relative to the level-0 tile's corner), so that every tile of every
/// level is one contiguous range of `order`.
struct Layer {
  std::shared_ptr<const MapTiles::Cloud> cloud;
  std::vector<std::uint32_t> order;  ///< indices into cloud->points, by Morton key
};

}  // namespace

struct MapTiles::State {
  std::string asset;
  std::string version;
  std::chrono::steady_clock::time_point checked;  ///< when the archive last matched `version` (guarded by Caches::mu)
  std::vector<Layer> layers;        ///< non-empty session clouds, by capture time
  int levels = 0;                   ///< 0: no points
  std::int64_t origin_cx = 0, origin_cy = 0;  ///< cell of the level-0 tile's minimum corner

  std::uint64_t Key(const Eigen::Vector3f& p, double q) const {
    return Morton(CellOf(p.x(), q) - origin_cx, CellOf(p.y(), q) - origin_cy);
  }
  std::int64_t root_cells = 0;      ///< level-0 tile side, cells
  Eigen::AlignedBox3f box;
};

struct MapTiles::Caches {
  explicit Caches(const MapTileOptions& o) : clouds(o.cloud_cache_bytes), tiles(o.tile_cache_bytes) {}
  std::mutex mu;
  std::condition_variable built;
  std::set<std::string> building;  ///< cloud keys being built now
  Lru<Cloud> clouds;
  Lru<v1::MapTile> tiles;
  std::map<std::string, std::shared_ptr<State>> states;  ///< latest state per asset
};

Status MapTileOptions::Validate() const {
  if (!(base_voxel_m >= 0.01 && base_voxel_m <= 10)) return InvalidArgument("MapTileOptions.base_voxel_m must be in [0.01, 10] m");
  if (tile_grid < 16 || tile_grid > 1024 || (tile_grid & (tile_grid - 1)) != 0) {
    return InvalidArgument("MapTileOptions.tile_grid must be a power of two in [16, 1024]");
  }
  if (!(max_range_m > 1.0)) return InvalidArgument("MapTileOptions.max_range_m must be > 1 m");
  if (max_tile_points < 1) return InvalidArgument("MapTileOptions.max_tile_points must be >= 1");
  if (revalidate_after.count() < 0) return InvalidArgument("MapTileOptions.revalidate_after must be >= 0");
  return Status::Ok();
}

MapTiles::MapTiles(Archive& archive, MapTileOptions options)
    : archive_(archive), options_(options), caches_(std::make_unique<Caches>(options)) {}

MapTiles::~MapTiles() = default;

// ---------------------------------------------------------------- session clouds

namespace {

Result<std::vector<Eigen::Vector3f>> BuildCloudPoints(Archive& archive, const SessionRecord& s, const MapTileOptions& o,
                                                     const MapTiles::CancelFn& cancelled) {
  VLMA_ASSIGN_OR_RETURN(const std::optional<SE3Spline> spline, AssetSpline(archive, s));
  if (!spline) return FailedPrecondition("session " + std::to_string(s.id) + " has no place in the asset frame");
  CropOptions crop;
  crop.max_range = o.max_range_m;
  const auto T_asset_lidar = [&spline](TimeNs t, const Pose& T_world_lidar) { return spline->Evaluate(t) * T_world_lidar; };
  // VoxelDownsample refuses points beyond 2^20 voxels, so every point has a cell of the grid.
  VLMA_ASSIGN_OR_RETURN(PointCloud cloud, PlacedScans(archive, s, T_asset_lidar, o.base_voxel_m, &crop, cancelled));
  return std::move(cloud.points);
}

}  // namespace

Result<std::shared_ptr<const MapTiles::Cloud>> MapTiles::SessionCloud(const SessionRecord& s, const std::string& identity,
                                                                      const CancelFn& cancelled) {
  const std::string key = std::to_string(s.id) + "@" + identity;
  {
    std::unique_lock lock(caches_->mu);
    for (;;) {
      if (auto hit = caches_->clouds.Get(key)) return hit;
      if (!caches_->building.count(key)) break;
      caches_->built.wait(lock);  // another call builds it; a failed build leaves it to us
    }
    caches_->building.insert(key);
  }
  Result<std::vector<Eigen::Vector3f>> points = BuildCloudPoints(archive_, s, options_, cancelled);
  std::shared_ptr<Cloud> cloud;
  if (points.ok()) {
    cloud = std::make_shared<Cloud>();
    cloud->session_id = s.id;
    cloud->points = std::move(points).value();
    for (const Eigen::Vector3f& p : cloud->points) cloud->box.extend(p);
  }
  {
    std::lock_guard lock(caches_->mu);
    caches_->building.erase(key);
    if (cloud) caches_->clouds.Put(key, cloud, cloud->points.size() * sizeof(Eigen::Vector3f) + 256);
  }
  caches_->built.notify_all();
  if (!cloud) return points.status().WithContext("session " + std::to_string(s.id) + " map points");
  return std::shared_ptr<const Cloud>(cloud);
}

// ---------------------------------------------------------------- map state

Result<std::shared_ptr<const MapTiles::State>> MapTiles::CurrentState(const std::string& asset_name,
                                                                      const CancelFn& cancelled) {
  if (asset_name.empty()) return InvalidArgument("asset is required");
  VLMA_ASSIGN_OR_RETURN(const AssetRecord asset, archive_.FindAsset(asset_name));
  // Identity of each placed session's placement (a re-alignment stores a new record): one
  // cheap query decides whether the cached state is still the map.
  VLMA_ASSIGN_OR_RETURN(const std::vector<PlacementStamp> stamps, archive_.ListPlacementStamps(asset.id));
  std::map<std::int64_t, std::string> identities;
  std::string fingerprint = std::to_string(asset.id) + "|" + std::to_string(options_.base_voxel_m) + "|" +
                            std::to_string(options_.tile_grid) + "|" + std::to_string(options_.max_range_m);
  for (const PlacementStamp& p : stamps) {
    if (!IsPlaced(p.state)) continue;
    std::string identity = AlignmentStateName(p.state);
    identity.append(".").append(std::to_string(p.alignment_created_at)).append(".").append(std::to_string(p.alignment_job_id));
    fingerprint.append("|").append(std::to_string(p.session_id)).append(":").append(identity);
    identities.emplace(p.session_id, std::move(identity));
  }
  const std::string version = Hex(Fnv(fingerprint));
  const auto now = std::chrono::steady_clock::now();
  {
    std::lock_guard lock(caches_->mu);
    auto it = caches_->states.find(asset.name);
    if (it != caches_->states.end() && it->second->version == version) {
      it->second->checked = now;
      return std::shared_ptr<const State>(it->second);
    }
  }
  auto state = std::make_shared<State>();
  state->asset = asset.name;
  state->version = version;
  state->checked = now;
  VLMA_ASSIGN_OR_RETURN(const std::vector<SessionRecord> sessions, SessionsByCaptureTime(archive_, asset.id));
  std::vector<std::pair<const SessionRecord*, std::string>> placed;
  for (const SessionRecord& s : sessions) {
    auto it = identities.find(s.id);
    if (it != identities.end()) placed.emplace_back(&s, it->second);
  }
  for (const auto& [session, identity] : placed) {
    VLMA_ASSIGN_OR_RETURN(std::shared_ptr<const Cloud> cloud, SessionCloud(*session, identity, cancelled));
    if (cloud->points.empty()) continue;
    state->box.extend(cloud->box);
    state->layers.push_back({std::move(cloud), {}});
  }
  if (!state->layers.empty()) {
    // The level-0 tile starts at the points' minimum corner and doubles until it holds them.
    const double q = options_.base_voxel_m;
    state->origin_cx = CellOf(state->box.min().x(), q);
    state->origin_cy = CellOf(state->box.min().y(), q);
    const std::int64_t extent = std::max(CellOf(state->box.max().x(), q) - state->origin_cx,
                                         CellOf(state->box.max().y(), q) - state->origin_cy);
    std::int64_t side = options_.tile_grid;
    int levels = 1;
    while (side <= extent && levels < kMaxLevels) {
      side *= 2;
      ++levels;
    }
    state->levels = levels;
    state->root_cells = side;
    for (Layer& layer : state->layers) {
      const std::vector<Eigen::Vector3f>& points = layer.cloud->points;
      std::vector<std::pair<std::uint64_t, std::uint32_t>> keyed(points.size());
      for (size_t i = 0; i < points.size(); ++i) keyed[i] = {state->Key(points[i], q), static_cast<std::uint32_t>(i)};
      std::sort(keyed.begin(), keyed.end());
      layer.order.reserve(keyed.size());
      for (const auto& [key, index] : keyed) layer.order.push_back(index);
    }
  }
  std::lock_guard lock(caches_->mu);
  caches_->states[asset.name] = state;
  return std::shared_ptr<const State>(state);
}

Result<v1::AssetMap> MapTiles::Map(const std::string& asset, const CancelFn& cancelled) {
  VLMA_ASSIGN_OR_RETURN(const std::shared_ptr<const State> st, CurrentState(asset, cancelled));
  const double q = options_.base_voxel_m;
  v1::AssetMap out;
  out.set_asset(st->asset);
  out.set_version(st->version);
  std::int64_t total = 0;
  for (const Layer& layer : st->layers) {
    v1::MapSession* m = out.add_sessions();
    m->set_session_id(layer.cloud->session_id);
    m->set_point_count(static_cast<std::int64_t>(layer.cloud->points.size()));
    total += m->point_count();
  }
  out.set_point_count(total);
  out.set_base_voxel_m(q);
  out.set_tile_grid(options_.tile_grid);
  out.set_levels(st->levels);
  out.set_max_range_m(options_.max_range_m);
  if (st->levels > 0) {
    out.set_origin_x(static_cast<double>(st->origin_cx - kHalf) * q);
    out.set_origin_y(static_cast<double>(st->origin_cy - kHalf) * q);
    out.set_root_size_m(static_cast<double>(st->root_cells) * q);
    out.set_min_x(st->box.min().x());
    out.set_min_y(st->box.min().y());
    out.set_min_z(st->box.min().z());
    out.set_max_x(st->box.max().x());
    out.set_max_y(st->box.max().y());
    out.set_max_z(st->box.max().z());
  }
  return out;
}

// ---------------------------------------------------------------- tiles

namespace {

/// Positions in layer.order of the points whose key lies in [k0, k1).
std::pair<size_t, size_t> KeyRange(const MapTiles::State& st, const Layer& layer, std::uint64_t k0, std::uint64_t k1,
                                   double q) {
  const std::vector<Eigen::Vector3f>& points = layer.cloud->points;
  const auto below = [&](std::uint64_t k) {
    return [&, k](std::uint32_t i) { return st.Key(points[i], q) < k; };
  };
  const auto lo = std::partition_point(layer.order.begin(), layer.order.end(), below(k0));
  const auto hi = std::partition_point(lo, layer.order.end(), below(k1));
  return {static_cast<size_t>(lo - layer.order.begin()), static_cast<size_t>(hi - layer.order.begin())};
}

struct Pick {
  std::uint64_t voxel = 0;
  std::uint64_t priority = 0;
  std::uint32_t source = 0;  ///< index into the tile's session list
  std::uint32_t index = 0;   ///< point index in that session's cloud
};

void AppendBytes(std::string* out, const void* data, size_t n) { out->append(static_cast<const char*>(data), n); }

}  // namespace

Result<v1::MapTile> MapTiles::Tile(const v1::GetMapTileRequest& r, const CancelFn& cancelled) {
  std::shared_ptr<const State> st;
  if (!r.version().empty()) {
    std::lock_guard lock(caches_->mu);
    auto it = caches_->states.find(r.asset());
    if (it != caches_->states.end() && it->second->version == r.version() &&
        std::chrono::steady_clock::now() - it->second->checked < options_.revalidate_after) {
      st = it->second;
    }
  }
  if (!st) {
    VLMA_ASSIGN_OR_RETURN(st, CurrentState(r.asset(), cancelled));
    if (!r.version().empty() && st->version != r.version()) {
      return FailedPrecondition("the map of asset '" + st->asset + "' has changed (version " + r.version() + " is now " +
                                st->version + "); fetch GetAssetMap again");
    }
  }
  if (st->levels == 0) return InvalidArgument("asset '" + st->asset + "' has no map points yet (no placed session with scans)");
  if (r.level() < 0 || r.level() >= st->levels) {
    return InvalidArgument("level " + std::to_string(r.level()) + " is out of range (the map has levels 0.." +
                           std::to_string(st->levels - 1) + ")");
  }
  const std::int64_t tiles = std::int64_t{1} << r.level();
  if (r.x() < 0 || r.x() >= tiles || r.y() < 0 || r.y() >= tiles) {
    return InvalidArgument("tile x " + std::to_string(r.x()) + ", y " + std::to_string(r.y()) + " is outside level " +
                           std::to_string(r.level()) + " (0.." + std::to_string(tiles - 1) + ")");
  }
  // The sessions to draw from, in map order.
  std::vector<const Layer*> sources;
  if (r.session_ids().empty()) {
    for (const Layer& layer : st->layers) sources.push_back(&layer);
  } else {
    const std::set<std::int64_t> wanted(r.session_ids().begin(), r.session_ids().end());
    for (std::int64_t id : wanted) {
      const bool known = std::any_of(st->layers.begin(), st->layers.end(), [id](const Layer& l) { return l.cloud->session_id == id; });
      if (!known) return InvalidArgument("session " + std::to_string(id) + " is not on the map of asset '" + st->asset + "'");
    }
    for (const Layer& layer : st->layers) {
      if (wanted.count(layer.cloud->session_id)) sources.push_back(&layer);
    }
  }
  if (sources.size() > 65535) return InvalidArgument("a tile can draw from at most 65535 sessions");
  std::string cache_key = st->version + "/" + std::to_string(r.level()) + "/" + std::to_string(r.x()) + "/" + std::to_string(r.y());
  for (const Layer* l : sources) cache_key.append(",").append(std::to_string(l->cloud->session_id));
  {
    std::lock_guard lock(caches_->mu);
    if (auto hit = caches_->tiles.Get(cache_key)) return *hit;
  }
  if (cancelled && cancelled()) return Cancelled("tile cancelled");

  const double q = options_.base_voxel_m;
  const std::int64_t n = st->root_cells >> r.level();  // tile side, cells
  const std::int64_t cx0 = st->origin_cx + r.x() * n, cy0 = st->origin_cy + r.y() * n;
  const std::int64_t v = n / options_.tile_grid;       // voxel side, cells (>= 1)
  const std::uint64_t k0 = Morton(r.x() * n, r.y() * n), k1 = k0 + static_cast<std::uint64_t>(n) * static_cast<std::uint64_t>(n);
  std::unordered_map<std::uint64_t, Pick> picks;
  for (std::uint32_t s = 0; s < sources.size(); ++s) {
    const Layer& layer = *sources[s];
    const Cloud& c = *layer.cloud;
    const auto [lo, hi] = KeyRange(*st, layer, k0, k1, q);
    picks.reserve(picks.size() + (hi - lo));
    for (size_t j = lo; j < hi; ++j) {
      const std::uint32_t i = layer.order[j];
      const Eigen::Vector3f& p = c.points[i];
      const std::uint64_t vx = static_cast<std::uint64_t>((CellOf(p.x(), q) - cx0) / v);
      const std::uint64_t vy = static_cast<std::uint64_t>((CellOf(p.y(), q) - cy0) / v);
      const std::uint64_t vz = static_cast<std::uint64_t>(CellOf(p.z(), q) / v);
      const std::uint64_t voxel = vx | (vy << 11) | (vz << 22);
      const std::uint64_t priority = Mix((static_cast<std::uint64_t>(c.session_id) << 32) ^ i);
      auto [it, inserted] = picks.try_emplace(voxel, Pick{voxel, priority, s, i});
      if (!inserted && priority < it->second.priority) it->second = Pick{voxel, priority, s, i};
    }
  }
  std::vector<Pick> kept;
  kept.reserve(picks.size());
  for (const auto& [voxel, pick] : picks) kept.push_back(pick);
  if (kept.size() > options_.max_tile_points) {
    const auto by_priority = [](const Pick& a, const Pick& b) { return a.priority < b.priority; };
    std::nth_element(kept.begin(), kept.begin() + static_cast<std::ptrdiff_t>(options_.max_tile_points), kept.end(), by_priority);
    kept.resize(options_.max_tile_points);
  }
  std::sort(kept.begin(), kept.end(), [](const Pick& a, const Pick& b) { return a.voxel < b.voxel; });

  v1::MapTile out;
  out.set_level(r.level());
  out.set_x(r.x());
  out.set_y(r.y());
  out.set_min_x(static_cast<double>(cx0 - kHalf) * q);
  out.set_min_y(static_cast<double>(cy0 - kHalf) * q);
  out.set_size_m(static_cast<double>(n) * q);
  out.set_voxel_m(static_cast<double>(v) * q);
  out.set_point_count(static_cast<int>(kept.size()));
  out.set_version(st->version);
  for (const Layer* l : sources) out.add_session_ids(l->cloud->session_id);
  std::string positions, index;
  positions.reserve(kept.size() * 12);
  index.reserve(kept.size() * 2);
  for (const Pick& k : kept) {
    const Eigen::Vector3f& p = sources[k.source]->cloud->points[k.index];
    AppendBytes(&positions, p.data(), 12);  // x86-64 and aarch64 are little-endian
    const std::uint16_t source = static_cast<std::uint16_t>(k.source);
    AppendBytes(&index, &source, 2);
  }
  out.set_positions(std::move(positions));
  out.set_session_index(std::move(index));
  if (r.level() + 1 < st->levels) {
    std::uint32_t children = 0;
    const std::int64_t half = n / 2;
    for (int child = 0; child < 4; ++child) {
      const std::uint64_t c0 = Morton(r.x() * n + (child & 1) * half, r.y() * n + (child >> 1) * half);
      const std::uint64_t c1 = c0 + static_cast<std::uint64_t>(half) * static_cast<std::uint64_t>(half);
      for (const Layer* l : sources) {
        const auto [lo, hi] = KeyRange(*st, *l, c0, c1, q);
        if (lo < hi) {
          children |= 1u << child;
          break;
        }
      }
    }
    out.set_children(children);
  }
  auto cached = std::make_shared<v1::MapTile>(out);
  std::lock_guard lock(caches_->mu);
  caches_->tiles.Put(cache_key, cached, out.ByteSizeLong() + cache_key.size() + 256);
  return out;
}

}  // namespace vlma::server
