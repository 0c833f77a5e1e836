// Topic selection, the first pass (tf, poses, camera info) and the pose model of an import.
#include <algorithm>
#include <map>

#include "io/bag/import_plan.h"

namespace vlma::bag {
namespace {

const std::set<std::string> kImageTypes = {"sensor_msgs/Image", "sensor_msgs/CompressedImage"};
const std::set<std::string> kPoseTypes = {"nav_msgs/Odometry", "geometry_msgs/PoseStamped",
                                          "geometry_msgs/PoseWithCovarianceStamped", "geometry_msgs/TransformStamped"};

std::string Join(const std::vector<std::string>& v) {
  std::string s;
  for (const std::string& x : v) s += (s.empty() ? "" : ", ") + x;
  return s.empty() ? "none" : s;
}

std::string Listing(const std::vector<TopicInfo>& topics) {
  std::vector<std::string> v;
  for (const TopicInfo& t : topics) v.push_back(t.name + " (" + t.type + ")");
  return Join(v);
}

const TopicInfo* FindTopic(const std::vector<TopicInfo>& topics, const std::string& name) {
  for (const TopicInfo& t : topics) {
    if (t.name == name) return &t;
  }
  return nullptr;
}

/// The topic for `flag`: as given (checked), or the only one of `types` (`required`).
Result<std::string> Choose(const std::vector<TopicInfo>& topics, const std::string& given, const std::string& flag,
                           const std::set<std::string>& types, const std::string& what, bool required) {
  std::string type_list;
  for (const std::string& t : types) type_list += (type_list.empty() ? "" : " or ") + t;
  if (!given.empty()) {
    const TopicInfo* t = FindTopic(topics, given);
    if (!t) return NotFound(flag + " " + given + ": no such topic in the bag (topics: " + Listing(topics) + ")");
    if (!types.count(t->type)) {
      return InvalidArgument(flag + " " + given + ": the topic is " + t->type + ", " + flag + " needs " + type_list);
    }
    if (t->count == 0) return InvalidArgument(flag + " " + given + ": the topic has no messages");
    return given;
  }
  std::vector<std::string> found;
  for (const TopicInfo& t : topics) {
    if (types.count(t.type) && t.count > 0) found.push_back(t.name);
  }
  if (found.size() == 1) return found.front();
  if (found.size() > 1) return InvalidArgument("the bag has " + std::to_string(found.size()) + " " + what + " topics (" +
                                               Join(found) + "): choose one with " + flag);
  if (required) return NotFound("the bag has no " + what + " topic with messages (" + type_list + "); topics: " + Listing(topics));
  return std::string();
}

std::string ImageNamespace(const std::string& topic) {
  std::string ns = topic;
  if (ns.size() > 11 && ns.compare(ns.size() - 11, 11, "/compressed") == 0) ns.resize(ns.size() - 11);
  const std::size_t slash = ns.rfind('/');
  return slash == std::string::npos ? "" : ns.substr(0, slash);
}

/// A sorted, de-duplicated trajectory from pose samples.
Trajectory Sorted(std::vector<std::pair<TimeNs, Pose>> samples) {
  std::stable_sort(samples.begin(), samples.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  Trajectory t;
  for (const auto& [s, p] : samples) {
    if (!t.empty() && t.stamps.back() == s) continue;
    t.stamps.push_back(s);
    t.poses.push_back(p);
  }
  return t;
}

/// A status that stops a Read on purpose.
Status Enough() { return Cancelled("enough"); }
bool IsEnough(const Status& s) { return s.code() == StatusCode::kCancelled && s.message() == "enough"; }

}  // namespace

Result<std::unique_ptr<BagReader>> OpenOne(const std::filesystem::path& bag) { return OpenBag(bag); }

Result<std::vector<TopicInfo>> MergedTopics(const std::vector<std::filesystem::path>& bags) {
  std::map<std::string, TopicInfo> merged;
  for (const auto& path : bags) {
    VLMA_ASSIGN_OR_RETURN(auto reader, OpenOne(path));
    VLMA_ASSIGN_OR_RETURN(const auto topics, reader->Topics());
    for (const TopicInfo& t : topics) {
      TopicInfo& m = merged[t.name];
      if (!m.name.empty() && m.type != t.type) {
        return InvalidArgument("topic " + t.name + " is " + m.type + " in one bag and " + t.type + " in " + path.string());
      }
      MergeTopicInfo(m, t);
    }
  }
  std::vector<TopicInfo> out;
  for (auto& [n, t] : merged) out.push_back(std::move(t));
  return out;
}

Result<Plan> MakePlan(const std::vector<std::filesystem::path>& bags, const ImportOptions& o) {
  Plan p;
  p.bags = bags;
  VLMA_ASSIGN_OR_RETURN(p.topics, MergedTopics(bags));
  bool any = false;
  for (const TopicInfo& t : p.topics) {
    if (t.count == 0) continue;
    p.bag_start = any ? std::min(p.bag_start, t.first) : t.first;
    p.bag_end = any ? std::max(p.bag_end, t.last) : t.last;
    any = true;
  }
  if (!any) return InvalidArgument("the bag has no messages");
  VLMA_ASSIGN_OR_RETURN(p.cloud_topic, Choose(p.topics, o.cloud_topic, "--cloud-topic", {"sensor_msgs/PointCloud2"}, "point cloud", true));
  VLMA_ASSIGN_OR_RETURN(p.image_topic, Choose(p.topics, o.image_topic, "--image-topic", kImageTypes, "image", false));
  if (!p.image_topic.empty()) p.image_type = FindTopic(p.topics, p.image_topic)->type;
  if (o.trajectory_file.empty()) {
    if (o.pose_topic == "/tf" || o.pose_topic == "tf") {
      p.pose_from_tf = true;
    } else {
      auto pose = Choose(p.topics, o.pose_topic, "--pose-topic", kPoseTypes, "pose", false);
      if (!pose.ok()) return pose.status();
      p.pose_topic = *pose;
      if (p.pose_topic.empty()) {
        const TopicInfo* tf = FindTopic(p.topics, "/tf");
        if (!tf || tf->count == 0) {
          return NotFound("the bag has no pose topic (nav_msgs/Odometry, geometry_msgs/PoseStamped, "
                          "PoseWithCovarianceStamped, TransformStamped) and no /tf: pass --pose-topic or --trajectory "
                          "FILE; topics: " + Listing(p.topics));
        }
        p.pose_from_tf = true;
      } else {
        p.pose_type = FindTopic(p.topics, p.pose_topic)->type;
      }
    }
  }
  if (!p.image_topic.empty() && o.calibration_file.empty()) {
    std::string info = o.camera_info_topic;
    if (info.empty()) {
      const std::string guess = ImageNamespace(p.image_topic) + "/camera_info";
      const TopicInfo* t = FindTopic(p.topics, guess);
      if (t && t->type == "sensor_msgs/CameraInfo" && t->count > 0) info = guess;
    }
    if (info.empty()) {
      auto only = Choose(p.topics, "", "--camera-info-topic", {"sensor_msgs/CameraInfo"}, "camera info", false);
      if (!only.ok()) return only.status();
      info = *only;
    }
    if (info.empty()) {
      return NotFound("no camera info for " + p.image_topic + " (" + ImageNamespace(p.image_topic) +
                      "/camera_info is not in the bag): pass --camera-info-topic T or --calibration FILE");
    }
    VLMA_ASSIGN_OR_RETURN(p.camera_info_topic, Choose(p.topics, info, "--camera-info-topic", {"sensor_msgs/CameraInfo"}, "camera info", true));
  }
  for (const TopicInfo& t : p.topics) {
    if (t.name == p.image_topic || t.name == p.cloud_topic) p.data_bytes += t.bytes;
  }
  if (p.data_bytes == 0) {  // ROS 1 indexes do not say: the files' sizes (images and clouds dominate)
    std::error_code ec;
    for (const auto& b : bags) p.data_bytes += std::filesystem::is_regular_file(b, ec) ? std::filesystem::file_size(b, ec) : 0;
  }
  return p;
}

Status ReadContext(const Plan& p, const ImportOptions& o, Context& ctx) {
  std::set<std::string> small = {"/tf", "/tf_static"};
  if (!p.pose_topic.empty()) small.insert(p.pose_topic);
  if (!p.camera_info_topic.empty()) small.insert(p.camera_info_topic);
  std::vector<std::pair<TimeNs, Pose>> samples;
  std::vector<StampedPose> tfs;
  StampedPose pose;
  for (const auto& path : p.bags) {
    VLMA_ASSIGN_OR_RETURN(auto reader, OpenOne(path));
    const Status first = reader->Read(small, [&](const BagMessage& m) -> Status {
      if (m.topic() == p.pose_topic) {
        VLMA_RETURN_IF_ERROR(m.Decode(pose));
        if (samples.empty()) {
          ctx.pose_frame = pose.header.frame_id;
          ctx.pose_child_frame = pose.child_frame_id;
        }
        samples.emplace_back(pose.header.stamp, pose.pose);
      } else if (m.topic() == p.camera_info_topic) {
        if (!ctx.camera_info) {
          CameraInfo info;
          VLMA_RETURN_IF_ERROR(m.Decode(info));
          ctx.camera_info = std::move(info);
        }
      } else if (m.type() == "tf2_msgs/TFMessage") {
        VLMA_RETURN_IF_ERROR(m.Decode(tfs));
        for (const StampedPose& t : tfs) ctx.tf.Add(t, m.topic() == "/tf_static");
      }
      return Status::Ok();
    });
    VLMA_RETURN_IF_ERROR(first);
    // The frames of the sensors: the first image and cloud (stop as soon as both are seen).
    std::set<std::string> sensors = {p.cloud_topic};
    if (!p.image_topic.empty()) sensors.insert(p.image_topic);
    bool image_seen = p.image_topic.empty() || !ctx.camera_frame.empty(), cloud_seen = !ctx.lidar_frame.empty();
    Status st = reader->Read(sensors, [&](const BagMessage& m) -> Status {
      if (m.topic() == p.cloud_topic && !cloud_seen) {
        PointCloud2 c;
        VLMA_RETURN_IF_ERROR(m.Decode(c));
        ctx.lidar_frame = c.header.frame_id;
        ctx.first_cloud = c.header.stamp;
        cloud_seen = true;
      } else if (m.topic() == p.image_topic && !image_seen) {
        Header h;
        if (p.image_type == "sensor_msgs/Image") {
          Image i;
          VLMA_RETURN_IF_ERROR(m.Decode(i));
          h = i.header;
        } else {
          CompressedImage i;
          VLMA_RETURN_IF_ERROR(m.Decode(i));
          h = i.header;
        }
        ctx.camera_frame = h.frame_id;
        ctx.first_image = h.stamp;
        image_seen = true;
      }
      return image_seen && cloud_seen ? Enough() : Status::Ok();
    });
    if (!st.ok() && !IsEnough(st)) return st;
  }
  ctx.tf.Finish();
  if (!p.pose_topic.empty()) ctx.poses = Sorted(std::move(samples));
  if (!o.trajectory_file.empty()) {
    VLMA_ASSIGN_OR_RETURN(ctx.poses, ReadTrajectory(o.trajectory_file));
  }
  return Status::Ok();
}

Result<PoseModel> MakePoseModel(const Plan& p, const ImportOptions& o, const Context& ctx,
                                const std::optional<Pose>& calib_T_lidar_camera) {
  PoseModel m;
  // The trajectory frame F.
  std::string F = o.trajectory_frame;
  if (F == "lidar") F = ctx.lidar_frame;
  if (F == "camera") {
    if (p.image_topic.empty()) return InvalidArgument("--trajectory-frame camera, but the import has no image topic");
    F = ctx.camera_frame;
  }
  if (F.empty()) {
    const bool child_known = !ctx.pose_child_frame.empty() && ctx.tf.Has(ctx.pose_child_frame) &&
                             ctx.tf.Lookup(ctx.pose_child_frame, ctx.lidar_frame, ctx.first_cloud).ok();
    F = child_known ? ctx.pose_child_frame : ctx.lidar_frame;
  }
  m.trajectory_frame = F;
  // T_F_lidar: identity, from --calibration (camera), or from tf.
  Pose T_F_lidar = Pose::Identity();
  if (F != ctx.lidar_frame) {
    if (F == ctx.camera_frame && calib_T_lidar_camera) {
      T_F_lidar = calib_T_lidar_camera->inverse();
    } else {
      auto t = ctx.tf.Lookup(F, ctx.lidar_frame, ctx.first_cloud);
      if (!t.ok()) {
        return Status(t.status().code(), "trajectory frame '" + F + "' to the lidar frame '" + ctx.lidar_frame +
                                             "': " + t.status().message());
      }
      T_F_lidar = *t;
    }
  }
  if (p.pose_from_tf) {
    const std::string world = ctx.tf.Root(F);
    if (world == F) return NotFound("pose from /tf: frame '" + F + "' has no parent in /tf (frames: " + Join(ctx.tf.Frames()) + ")");
    m.world_frame = world;
    m.source = "/tf (" + world + " -> " + F + ")";
    const TfBuffer* tf = &ctx.tf;
    m.T_world_lidar = [tf, world, F, T_F_lidar](TimeNs t) -> Result<Pose> {
      VLMA_ASSIGN_OR_RETURN(const Pose T_world_F, tf->Lookup(world, F, t));
      return T_world_F * T_F_lidar;
    };
    return m;
  }
  if (ctx.poses.empty()) return InvalidArgument("the pose source " + (p.pose_topic.empty() ? o.trajectory_file.string() : p.pose_topic) + " has no poses");
  m.world_frame = ctx.pose_frame.empty() ? "world" : ctx.pose_frame;
  m.source = p.pose_topic.empty() ? o.trajectory_file.string() : p.pose_topic + " (" + p.pose_type + ")";
  const Trajectory* poses = &ctx.poses;
  m.T_world_lidar = [poses, T_F_lidar](TimeNs t) -> Result<Pose> {
    VLMA_ASSIGN_OR_RETURN(const Pose T_world_F, poses->At(t));
    return T_world_F * T_F_lidar;
  };
  return m;
}

}  // namespace vlma::bag
