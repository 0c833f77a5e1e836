#pragma once
/// Internal to io/bag/import*.cpp: which topics an import reads (from the options and the
/// bags' topics), and the pose source it builds from them.

#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "core/camera.h"
#include "io/bag/import.h"
#include "io/bag/tf.h"
#include "io/trajectory.h"

namespace vlma::bag {

struct Plan {
  std::vector<std::filesystem::path> bags;
  std::vector<TopicInfo> topics;
  TimeNs bag_start = 0, bag_end = 0;  ///< first and last log time of any message
  std::string image_topic, image_type;  ///< empty: lidar-only
  std::string cloud_topic;
  std::string pose_topic, pose_type;  ///< empty with a trajectory file or /tf
  bool pose_from_tf = false;
  std::string camera_info_topic;  ///< empty with --calibration or no images
  std::uint64_t data_bytes = 0;   ///< serialized bytes of the image and cloud topics (progress)
};

/// Chooses the topics (errors name the flag, the topic, its type and the bags' topics).
Result<Plan> MakePlan(const std::vector<std::filesystem::path>& bags, const ImportOptions& options);

/// What the first pass over the small topics gathered.
struct Context {
  TfBuffer tf;
  Trajectory poses;  ///< T_world_F samples (pose topic or trajectory file); empty with tf
  std::string pose_frame, pose_child_frame;  ///< header.frame_id / child_frame_id of the pose messages
  std::optional<CameraInfo> camera_info;
  std::string camera_frame, lidar_frame;  ///< frame_ids of the first image / cloud
  TimeNs first_image = 0, first_cloud = 0;
};

/// Reads tf, the pose topic and the camera info (all bags), and peeks at the first image and
/// cloud for their frame_ids.
Status ReadContext(const Plan& plan, const ImportOptions& options, Context& ctx);

/// T_world_lidar(t) for the scans and images, and what it is made of.
struct PoseModel {
  std::function<Result<Pose>(TimeNs)> T_world_lidar;
  std::string source, trajectory_frame, world_frame;
};
Result<PoseModel> MakePoseModel(const Plan& plan, const ImportOptions& options, const Context& ctx,
                                const std::optional<Pose>& calibration_T_lidar_camera);

/// Opens one bag; errors name it.
Result<std::unique_ptr<BagReader>> OpenOne(const std::filesystem::path& bag);

}  // namespace vlma::bag
