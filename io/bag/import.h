#pragma once
/// Bags -> a vlma session (io/session.h): images, scans, the trajectory at every image and
/// scan time, calibration.yaml and metadata.yaml, written file by file to a SessionSink (a
/// folder, or an upload's tar stream). Memory: one message at a time, plus the poses and
/// tf transforms (a few hundred bytes per pose message).
///
/// Topics: with one topic of a kind in the bags its option may be left empty. The pose
/// source is --pose-topic (nav_msgs/Odometry, geometry_msgs/PoseStamped,
/// PoseWithCovarianceStamped, TransformStamped), /tf (when it is the only source), or a
/// trajectory file (TUM / KITTI / EuRoC). It gives T_world_F for the trajectory frame F
/// (lidar: the clouds' frame_id; camera: the images' frame_id; or a named frame; by default
/// the pose messages' child_frame_id when tf joins it to the lidar, else the lidar), and
/// T_world_lidar(t) = T_world_F(t) * T_F_lidar with T_F_lidar from tf (or from
/// --calibration for the camera). Sensor times are header stamps; poses are interpolated
/// to each image and scan time (translation linear, rotation SLERP, as Trajectory::At);
/// messages outside the trajectory, outside --start/--end or above --image-rate are
/// dropped and counted. T_lidar_camera: --calibration, else tf between the clouds' and the
/// images' frame_ids (chains through /tf_static and /tf resolved).
/// Errors: INVALID_ARGUMENT / NOT_FOUND naming the bag, topic, message and offset.
/// Thread safety: reentrant.

#include <cstdint>
#include <filesystem>
#include <functional>
#include <span>
#include <string>
#include <vector>

#include "io/bag/bag.h"

namespace vlma::bag {

struct ImportOptions {
  std::string image_topic;        ///< sensor_msgs/Image or CompressedImage; "" = the only one (or none)
  std::string cloud_topic;        ///< sensor_msgs/PointCloud2; "" = the only one
  std::string pose_topic;         ///< "" = the only pose topic, else /tf
  std::string camera_info_topic;  ///< "" = <image namespace>/camera_info, else the only one
  std::filesystem::path trajectory_file;   ///< instead of a pose topic
  std::filesystem::path calibration_file;  ///< vlma calibration.yaml: intrinsics + T_lidar_camera
  std::string trajectory_frame;   ///< "lidar", "camera" or a frame id; "" = see above
  bool clouds_in_world = false;   ///< clouds are registered in the pose source's world frame
  double image_rate_hz = 0;       ///< keep at most this many images per second; 0 = all
  double start_s = 0;             ///< seconds after the bags' first message; 0 = from the start
  double end_s = 0;               ///< seconds after the bags' first message; 0 = to the end
  Status Validate() const;
};

struct ImportSummary {
  std::string image_topic, cloud_topic, pose_source, camera_info_source, extrinsic_source;
  std::string lidar_frame, camera_frame, trajectory_frame, world_frame;
  std::size_t images = 0, scans = 0, poses = 0;  ///< written
  std::size_t images_outside_trajectory = 0, scans_outside_trajectory = 0;
  std::size_t images_outside_window = 0, scans_outside_window = 0;
  std::size_t images_over_rate = 0, duplicate_stamps = 0;
  std::size_t non_finite_points = 0, points = 0;
  std::uint64_t bytes_read = 0;  ///< serialized image + cloud bytes
  std::string ToString() const;
};

/// Receives the session's files in order: images/<ns>.<ext> and scans/<ns>.bin as they
/// come, then trajectory.tum, calibration.yaml (when there are images), metadata.yaml.
class SessionSink {
 public:
  virtual ~SessionSink() = default;
  virtual Status Add(const std::string& name, std::span<const std::uint8_t> bytes) = 0;
};

/// Fraction done in [0, 1] (bytes of image and cloud messages read).
using ImportProgress = std::function<void(double)>;

Result<ImportSummary> ImportBags(const std::vector<std::filesystem::path>& bags, const ImportOptions& options,
                                 SessionSink& sink, const ImportProgress& progress = {});

/// Into the folder `out` (must not exist, or be empty): written to a temporary folder
/// beside it and renamed at the end, so a failed import leaves nothing at `out`.
Result<ImportSummary> ImportBagsToFolder(const std::vector<std::filesystem::path>& bags, const ImportOptions& options,
                                         const std::filesystem::path& out, const ImportProgress& progress = {});

/// `options` with the topics an import would read filled in (image, cloud, pose or "/tf",
/// camera info); the errors ImportBags would give for the choice.
Result<ImportOptions> ResolveTopics(const std::vector<std::filesystem::path>& bags, const ImportOptions& options);

/// The topics of all the bags together (same topic in several bags: counts added).
Result<std::vector<TopicInfo>> MergedTopics(const std::vector<std::filesystem::path>& bags);

}  // namespace vlma::bag
