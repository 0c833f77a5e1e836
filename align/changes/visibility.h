#pragma once
/// Visibility from lidar rays: what one scan says about a small surface patch (a disc
/// with centre p, unit normal n and a radius, in the scan's lidar frame). The scan's
/// returns are binned by direction into a range image (beam rows x azimuth columns). Every
/// ray of the scan that pierces the disc (meets its plane within the radius of p, at range
/// t along the ray) and has a return at range R votes:
///   kFree      R > t + margin   (the ray went through the patch: nothing is there),
///   kSurface   |R - t| <= margin (the patch is there),
///   kOccluded  R < t - margin   (something in front hid it);
/// rays without a return (sky, absorbed, dropped) say nothing. A ray that passes near p
/// but misses the disc (e.g. grazing the ground just above it) does not vote, so "unseen"
/// is never mistaken for "removed". Rows come from the sensor's beam elevations (found
/// from the data: a spinning lidar's beams are discrete elevations); lidars without
/// discrete beams get uniform 0.5 degree rows.
///
/// Frames: scans and query points in the lidar frame of that scan, metres.
/// Value types; immutable after construction; const members are thread-safe.

#include <cstdint>
#include <memory>
#include <vector>

#include <Eigen/Core>

#include "io/pointcloud.h"

namespace vlma::changes {

/// Elevation rows of a lidar (radians, increasing) with the tolerance of each.
class BeamTable {
 public:
  /// Beam elevations from a scan's returns: clusters of elevation separated by gaps
  /// > 0.3 deg when there are at most `max_beams`; otherwise uniform 0.5 deg rows spanning
  /// the data. An empty scan gives a single row at 0.
  static BeamTable FromScan(const PointCloud& scan, int max_beams = 128);
  static BeamTable Uniform(double min_elevation_rad, double max_elevation_rad, double step_rad);

  int rows() const { return static_cast<int>(elevation_.size()); }
  const std::vector<double>& elevations() const { return elevation_; }
  /// Row whose elevation is nearest `elevation_rad` if within `tolerance_rad`, else -1.
  int RowOf(double elevation_rad, double tolerance_rad) const;

 private:
  std::vector<double> elevation_;
};

/// The votes of one scan's rays on one disc.
struct RayVotes {
  int free = 0, surface = 0, occluded = 0;
};

/// One scan's verdict on a disc: kSurface if any ray saw it, else kFree if any ray went
/// through it, else kOccluded if any ray was stopped in front of it, else kUnknown.
enum class Visibility : std::uint8_t { kUnknown, kFree, kOccluded, kSurface };
Visibility Verdict(const RayVotes& votes);

class RangeImage {
 public:
  RangeImage() = default;
  /// Bins the scan's returns (lidar frame) by beam row and azimuth column (`columns` over
  /// 360 deg). A cell keeps its nearest return. Ranges are stored to 1 cm (<= 655 m).
  /// Shares `beams` (one table per sensor).
  RangeImage(const PointCloud& scan, std::shared_ptr<const BeamTable> beams, int columns = 1800);

  /// Votes of this scan's rays on the disc (centre p, unit normal n, radius metres; lidar
  /// frame). `margin`: metres of range agreement (noise + surface thickness).
  RayVotes QueryDisc(const Eigen::Vector3f& p, const Eigen::Vector3f& n, float radius, float margin) const;

  bool empty() const { return range_cm_.empty(); }
  size_t bytes() const { return range_cm_.size() * sizeof(std::uint16_t); }

 private:
  std::shared_ptr<const BeamTable> beams_;
  int columns_ = 0;
  std::vector<std::uint16_t> range_cm_;  ///< rows x columns, 0 = no return
};

}  // namespace vlma::changes
