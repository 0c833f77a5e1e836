#pragma once
/// Sensor models of the simulated rig: a global-shutter camera rendered by ray casting
/// (shading, auto exposure, vignetting, noise, optional lens distortion) and a VLP-16-like
/// spinning lidar (16 beams over +-15 deg, 0.2 deg azimuth, 2 cm range noise, no returns
/// from sky or water). Scans are motion-compensated: every point is in the lidar frame at
/// the scan's timestamp. Render/Scan are const and parallel inside (OpenMP); outputs are
/// bit-identical for the same inputs whatever the thread count.

#include <cstdint>
#include <vector>

#include "core/camera.h"
#include "core/types.h"
#include "io/image.h"
#include "io/pointcloud.h"
#include "sim/scene.h"

namespace vlma::sim {

struct CameraModelOptions {
  float noise_sigma = 2.0f;      ///< read noise, grey levels (8-bit)
  float vignetting = 0.25f;      ///< brightness loss at the image corner
  float target_mean = 0.45f;     ///< auto-exposure target (linear, 0..1)
  float min_gain = 0.5f, max_gain = 3.0f;
};

class CameraRenderer {
 public:
  explicit CameraRenderer(const CameraIntrinsics& intrinsics, CameraModelOptions options = {});

  /// Renders a gray image seen from T_asset_camera. `gain` scales radiance; when `mean` is
  /// given it receives the mean linear brightness before gain (for auto exposure). `ids`
  /// (optional) receives the primitive index per pixel (-1 = sky).
  Image Render(const Scene& scene, const Pose& T_asset_camera, float time_s, float gain,
               std::uint64_t noise_seed, float* mean = nullptr,
               std::vector<std::int32_t>* ids = nullptr) const;
  /// Next auto-exposure gain after a frame with linear mean `mean` rendered at `gain`.
  float NextGain(float gain, float mean, float session_exposure) const;
  const CameraIntrinsics& intrinsics() const { return intrinsics_; }

 private:
  CameraIntrinsics intrinsics_;
  CameraModelOptions options_;
  std::vector<Eigen::Vector3f> rays_;  ///< unit bearing per pixel, camera frame
  std::vector<float> pixel_angle_;     ///< angular size of each pixel, rad
};

struct LidarModel {
  int beams = 16;
  double fov_down_deg = -15.0, fov_up_deg = 15.0;
  int columns = 1800;            ///< 0.2 deg azimuth steps
  double min_range = 0.5, max_range = 100.0;  ///< m
  double range_noise = 0.02;     ///< m, 1 sigma
  double dropout = 0.0;          ///< fraction of returns lost at random
  double beam_divergence = 0.003;  ///< rad, for the reflectivity footprint
};

/// One sweep from T_asset_lidar. `ids` (optional) receives each point's primitive index.
PointCloud ScanLidar(const Scene& scene, const Pose& T_asset_lidar, const LidarModel& model,
                     std::uint64_t seed, std::vector<std::int32_t>* ids = nullptr);

/// The rig's fixed extrinsic: camera 8 cm ahead and 12 cm below the lidar, looking forward,
/// pitched up 12 deg (camera frame x right, y down, z forward).
Pose DefaultLidarCamera();

}  // namespace vlma::sim
