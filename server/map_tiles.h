#pragma once
/// The asset map of vlma-server (proto "The asset map"): the points of every placed session
/// of an asset in the asset frame, as a quadtree of level-of-detail tiles over x-y.
///
/// Session clouds: every scan of a ROOT / ALIGNED session placed with T_asset_lidar(t) =
/// T_asset_session(t) * T_world_lidar(t), cropped (align/voxel.h CropCloud: the ego box and
/// max_range_m), voxel-downsampled to base_voxel_m. A map state (one version) orders each
/// cloud along the Morton (Z-order) curve of a grid of base_voxel_m cells whose origin is the
/// level-0 tile's corner (the points' minimum x, y); tiles are power-of-two blocks of that
/// grid, so every tile of every level is one contiguous range of each ordered cloud and
/// cutting a tile reads only its own points.
/// Decimation: one point per cubic voxel of side tile side / tile_grid, the one with the
/// smallest hash of (session id, point index): a uniform random pick among the sessions'
/// points in the voxel, the same on every call.
///
/// Caches (both LRU, bounded in bytes): session clouds keyed by (session, alignment
/// identity), so a new alignment of one session rebuilds only that cloud; cut tiles keyed by
/// (map version, level, x, y, sessions).
/// Cost: the first GetAssetMap of an asset builds every session cloud (decoding all scans:
/// seconds per session-minute); later calls and tiles are served from memory.
///
/// Errors: NOT_FOUND unknown asset; INVALID_ARGUMENT naming a bad level / x / y or a session
/// that is not on the map; FAILED_PRECONDITION when the client's version is no longer the
/// map's; CANCELLED when `cancelled` turns true; archive errors as they come.
/// Thread safety: all methods may be called concurrently; one cloud is built once even
/// when several calls need it at the same time. Ownership: the Archive must outlive this.

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include "core/status.h"
#include "storage/archive.h"
#include "vlma/v1/vlma.pb.h"

namespace vlma::server {

struct MapTileOptions {
  double base_voxel_m = 0.10;   ///< finest voxel, metres, in [0.01, 10]
  int tile_grid = 256;          ///< voxels per tile side: a power of two in [16, 1024]
  double max_range_m = 50.0;    ///< returns farther from the sensor are dropped, metres (> 1)
  size_t max_tile_points = 1u << 17;  ///< a tile with more voxels keeps a random subset
  size_t cloud_cache_bytes = 512u << 20;  ///< session clouds kept in memory (3 floats a point)
  size_t tile_cache_bytes = 64u << 20;    ///< cut tiles kept in memory
  /// A tile request naming the map's current version is served from memory for this long
  /// after the archive was last checked for changes; later ones check again (one query per
  /// asset, Archive::ListPlacementStamps), so a changed map is noticed within this delay.
  std::chrono::milliseconds revalidate_after{2000};
  Status Validate() const;  ///< INVALID_ARGUMENT naming the field
};

class MapTiles {
 public:
  using CancelFn = std::function<bool()>;  ///< polled during long work; true = stop

  MapTiles(Archive& archive, MapTileOptions options);
  ~MapTiles();
  MapTiles(const MapTiles&) = delete;
  MapTiles& operator=(const MapTiles&) = delete;

  /// GetAssetMap: the map's version, sessions, geometry (builds missing session clouds).
  Result<v1::AssetMap> Map(const std::string& asset, const CancelFn& cancelled = {});
  /// GetMapTile.
  Result<v1::MapTile> Tile(const v1::GetMapTileRequest& request, const CancelFn& cancelled = {});

  struct State;  ///< one version of an asset's map (map_tiles.cpp)
  struct Cloud;  ///< one session's sorted cloud (map_tiles.cpp)

 private:
  Result<std::shared_ptr<const State>> CurrentState(const std::string& asset, const CancelFn& cancelled);
  Result<std::shared_ptr<const Cloud>> SessionCloud(const SessionRecord& session, const std::string& identity,
                                                    const CancelFn& cancelled);

  struct Caches;
  Archive& archive_;
  MapTileOptions options_;
  std::unique_ptr<Caches> caches_;
};

}  // namespace vlma::server
