#pragma once
/// ScanContext place descriptor (Kim & Kim, IROS 2018) and a small retrieval index.
///
/// A descriptor is a rings x sectors matrix over the sensor's xy plane: ring r covers radii
/// [r, r+1) * max_radius_m / num_rings, sector s covers azimuths [s, s+1) * 2 pi / num_sectors
/// measured counter-clockwise from the sensor's +x axis (azimuth = atan2(y, x) in [0, 2 pi)).
/// Each bin holds the maximum point height in it (see ScanContextOptions::height_reference);
/// empty bins hold 0. Points beyond max_radius_m are ignored.
///
/// Yaw convention (used by ScanContextDistance::yaw_rad and best_shift): for two scans a and
/// b of one place, yaw_rad estimates the rotation about z of b's frame relative to a's, i.e.
/// R_a_b = Rz(yaw_rad) maps b's frame into a's (p_a = R_a_b * p_b). A point seen at azimuth
/// theta in b is seen at theta + yaw in a, so column j of b lines up with column
/// (j + best_shift) mod num_sectors of a, and yaw_rad ~= best_shift * 2 pi / num_sectors
/// (wrapped to (-pi, pi], refined below one sector by a parabola through the neighbouring
/// shifts).
///
/// All free functions are pure and thread-safe. ScanContextIndex: const methods may run
/// concurrently; Add must not run concurrently with anything else.

#include <cstdint>
#include <span>
#include <vector>

#include <Eigen/Core>

#include "core/status.h"
#include "io/pointcloud.h"

namespace vlma {

/// How the height stored in a bin is referenced.
enum class ScanContextHeight {
  /// value = z + sensor_height_m (Kim & Kim: ground ~ 0 for a sensor sensor_height_m above
  /// it). Values below 0 are clamped to 0.
  kSensorHeight,
  /// value = z - z_lowest + sensor_height_m, z_lowest = lowest point within max_radius_m.
  /// Independent of the mounting height; sensitive to isolated points far below ground.
  kLowestPoint,
};

/// What the ring key (the rotation-invariant retrieval key) holds per ring.
enum class ScanContextRingKey {
  kMean,       ///< mean bin value of the ring (Kim & Kim), metres
  kOccupancy,  ///< fraction of non-empty bins of the ring, [0, 1]
};

struct ScanContextOptions {
  int num_rings = 20;           ///< radial bins (rows)
  int num_sectors = 60;         ///< azimuthal bins (columns); 6 deg each by default
  double max_radius_m = 80.0;   ///< points further than this (in xy) are ignored, metres
  double sensor_height_m = 2.0; ///< height offset added to z, metres (Kim & Kim use 2.0)
  ScanContextHeight height_reference = ScanContextHeight::kSensorHeight;
  ScanContextRingKey ring_key = ScanContextRingKey::kMean;

  /// OK, or INVALID_ARGUMENT naming the offending field.
  Status Validate() const;
};

/// One descriptor. Plain value type.
struct ScanContext {
  Eigen::MatrixXf matrix;    ///< num_rings x num_sectors, bin heights (metres), 0 = empty
  Eigen::VectorXf ring_key;  ///< num_rings, rotation invariant (see ScanContextRingKey)
  Eigen::VectorXf sector_key;  ///< num_sectors, column means; rotates with the scan

  int num_rings() const { return static_cast<int>(matrix.rows()); }
  int num_sectors() const { return static_cast<int>(matrix.cols()); }
  bool empty() const { return matrix.size() == 0; }
};

/// Descriptor of points given in the sensor frame (z up), metres. Non-finite points are
/// skipped. INVALID_ARGUMENT for invalid options. An empty cloud gives an all-zero matrix.
Result<ScanContext> MakeScanContext(std::span<const Eigen::Vector3f> points,
                                    const ScanContextOptions& options = {});
Result<ScanContext> MakeScanContext(const PointCloud& cloud,
                                    const ScanContextOptions& options = {});
/// Rebuilds ring and sector keys from a stored matrix (e.g. read back from an archive).
ScanContext ScanContextFromMatrix(Eigen::MatrixXf matrix,
                                  ScanContextRingKey ring_key = ScanContextRingKey::kMean);

struct ScanContextDistanceOptions {
  /// Columns where either descriptor is empty are skipped (Kim & Kim). When true, a column
  /// empty in exactly one descriptor counts as distance 1 instead (stricter about occupancy).
  bool penalize_one_sided_empty = false;
  /// 0: try every column shift (exact). > 0: first align the sector keys (L2, all shifts),
  /// then evaluate full distances only within +- search_radius_sectors of that shift
  /// (Kim & Kim's fast search; 10 % of the sectors is their choice).
  int search_radius_sectors = 0;
};

struct ScanContextDistance {
  /// Min over column shifts of the mean column cosine distance, in [0, 1]; 0 = identical up
  /// to a rotation. 1 when no column pair could be compared (e.g. an empty descriptor).
  double distance = 1.0;
  int best_shift = 0;     ///< columns; see the yaw convention at the top of this file
  double yaw_rad = 0.0;   ///< yaw of b relative to a (R_a_b = Rz(yaw_rad)), (-pi, pi]
  int compared_columns = 0;  ///< column pairs that entered the mean at best_shift
};

/// Distance between a and b. INVALID_ARGUMENT if their shapes differ or are empty.
Result<ScanContextDistance> Distance(const ScanContext& a, const ScanContext& b,
                                     const ScanContextDistanceOptions& options = {});

/// Brute-force ring-key retrieval with full-distance re-ranking. Owns copies of the
/// descriptors it is given. Memory ~ (rings x sectors + rings + sectors) floats each.
class ScanContextIndex {
 public:
  struct QueryOptions {
    int num_candidates = 10;  ///< ring-key nearest neighbours (L2) that get a full distance
    int max_results = 1;      ///< best re-ranked results returned
    double max_distance = 1.0;  ///< results with a larger ScanContext distance are dropped
    ScanContextDistanceOptions distance;
  };
  struct Match {
    std::uint64_t id = 0;
    double ring_key_distance = 0.0;  ///< L2 between ring keys
    ScanContextDistance distance;    ///< query = a, stored descriptor = b
  };

  /// All descriptors added later must have the shape of the first one.
  ScanContextIndex() = default;

  /// INVALID_ARGUMENT for an empty descriptor or a shape different from the first one;
  /// ALREADY_EXISTS if the id is present.
  Status Add(std::uint64_t id, ScanContext descriptor);
  size_t size() const { return ids_.size(); }
  bool empty() const { return ids_.empty(); }

  /// Best matches, sorted by ascending ScanContext distance (ties by id). Empty vector for
  /// an empty index. INVALID_ARGUMENT for a shape mismatch or invalid query options.
  Result<std::vector<Match>> Query(const ScanContext& query, const QueryOptions& options) const;
  Result<std::vector<Match>> Query(const ScanContext& query) const { return Query(query, {}); }

 private:
  std::vector<std::uint64_t> ids_;
  std::vector<ScanContext> descriptors_;
};

}  // namespace vlma
