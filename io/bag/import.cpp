// Bags -> session files (io/bag/import.h): the pass over images and clouds, and the sinks.
#include "io/bag/import.h"

#include <unistd.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <iterator>
#include <map>
#include <random>
#include <sstream>

#include "io/bag/convert.h"
#include "io/bag/import_plan.h"
#include "io/calibration.h"
#include "io/session.h"

namespace vlma::bag {
namespace {

namespace fs = std::filesystem;

std::vector<std::uint8_t> FileBytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

/// A private scratch folder for the small files (removed at destruction).
class Scratch {
 public:
  Scratch() {
    std::random_device rd;
    dir_ = fs::temp_directory_path() / ("vlma-import-" + std::to_string(::getpid()) + "-" + std::to_string(rd()));
    fs::create_directories(dir_);
  }
  ~Scratch() {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  const fs::path& dir() const { return dir_; }

 private:
  fs::path dir_;
};

std::span<const std::uint8_t> AsBytes(const std::vector<float>& v) {
  return {reinterpret_cast<const std::uint8_t*>(v.data()), v.size() * sizeof(float)};
}

/// The images-and-clouds pass.
class Converter {
 public:
  Converter(const Plan& p, const ImportOptions& o, const PoseModel& pose, SessionSink& sink,
            const std::optional<CameraIntrinsics>& camera, ImportSummary& s, const ImportProgress& progress)
      : p_(p), o_(o), pose_(pose), sink_(sink), camera_(camera), s_(s), progress_(progress) {
    start_ = p.bag_start + (o.start_s > 0 ? FromSeconds(o.start_s) : 0);
    end_ = o.end_s > 0 ? p.bag_start + FromSeconds(o.end_s) : std::numeric_limits<TimeNs>::max();
  }

  Status Visit(const BagMessage& m) {
    s_.bytes_read += m.size();
    if (progress_ && p_.data_bytes > 0) progress_(std::min(1.0, static_cast<double>(s_.bytes_read) / static_cast<double>(p_.data_bytes)));
    return m.topic() == p_.cloud_topic ? Cloud(m) : ImageMessage(m);
  }

  const std::map<TimeNs, Pose>& trajectory() const { return trajectory_; }

 private:
  std::string Where(const BagMessage& m) const { return m.topic() + ": " + m.where() + ": "; }

  /// Pose at `t`, or nullopt when outside the window or trajectory (counted by the caller).
  enum class Keep { kYes, kWindow, kTrajectory };
  Keep Check(TimeNs t, Pose* T_world_lidar) const {
    if (t < start_ || t > end_) return Keep::kWindow;
    auto pose = pose_.T_world_lidar(t);
    if (!pose.ok()) return Keep::kTrajectory;
    *T_world_lidar = *pose;
    return Keep::kYes;
  }

  Status Cloud(const BagMessage& m) {
    VLMA_RETURN_IF_ERROR(m.Decode(cloud_));
    Pose T_world_lidar;
    const Keep keep = Check(cloud_.header.stamp, &T_world_lidar);
    if (keep != Keep::kYes) {
      ++(keep == Keep::kWindow ? s_.scans_outside_window : s_.scans_outside_trajectory);
      return Status::Ok();
    }
    auto pts = ExtractPoints(cloud_);
    if (!pts.ok()) return InvalidArgument(Where(m) + pts.status().message());
    s_.non_finite_points += pts->non_finite;
    if (o_.clouds_in_world) {
      const Eigen::Isometry3d T_lidar_world = T_world_lidar.inverse();
      for (std::size_t i = 0; i + 3 < pts->xyzi.size(); i += 4) {
        const Eigen::Vector3d q = T_lidar_world * Eigen::Vector3d(pts->xyzi[i], pts->xyzi[i + 1], pts->xyzi[i + 2]);
        pts->xyzi[i] = static_cast<float>(q.x());
        pts->xyzi[i + 1] = static_cast<float>(q.y());
        pts->xyzi[i + 2] = static_cast<float>(q.z());
      }
    }
    const std::string name = "scans/" + std::to_string(cloud_.header.stamp) + ".bin";
    if (!scan_stamps_.insert(cloud_.header.stamp).second) {
      ++s_.duplicate_stamps;
      return Status::Ok();
    }
    VLMA_RETURN_IF_ERROR(sink_.Add(name, AsBytes(pts->xyzi)));
    s_.points += pts->xyzi.size() / 4;
    ++s_.scans;
    trajectory_[cloud_.header.stamp] = T_world_lidar;
    return Status::Ok();
  }

  Status ImageMessage(const BagMessage& m) {
    Result<ImageFile> file = InvalidArgument("");
    TimeNs t = 0;
    if (p_.image_type == "sensor_msgs/Image") {
      VLMA_RETURN_IF_ERROR(m.Decode(raw_));
      t = raw_.header.stamp;
      if (!Wanted(t)) return Status::Ok();
      file = EncodeImage(raw_);
    } else {
      VLMA_RETURN_IF_ERROR(m.Decode(compressed_));
      t = compressed_.header.stamp;
      if (!Wanted(t)) return Status::Ok();
      file = CompressedImageFile(compressed_);
    }
    if (!file.ok()) return InvalidArgument(Where(m) + file.status().message());
    if (camera_ && (file->width != camera_->width || file->height != camera_->height)) {
      return InvalidArgument(Where(m) + "image of " + std::to_string(file->width) + " x " + std::to_string(file->height) +
                             " px, but the camera calibration says " + std::to_string(camera_->width) + " x " +
                             std::to_string(camera_->height));
    }
    if (!image_stamps_.insert(t).second) {
      ++s_.duplicate_stamps;
      return Status::Ok();
    }
    VLMA_RETURN_IF_ERROR(sink_.Add("images/" + std::to_string(t) + file->extension, file->bytes));
    ++s_.images;
    last_image_ = t;
    trajectory_[t] = pending_;
    return Status::Ok();
  }

  /// Window, trajectory and rate checks of an image at t (counts the drops).
  bool Wanted(TimeNs t) {
    const Keep keep = Check(t, &pending_);
    if (keep != Keep::kYes) {
      ++(keep == Keep::kWindow ? s_.images_outside_window : s_.images_outside_trajectory);
      return false;
    }
    if (o_.image_rate_hz > 0 && last_image_ && t - *last_image_ < FromSeconds(1.0 / o_.image_rate_hz) - 1'000'000) {
      ++s_.images_over_rate;
      return false;
    }
    return true;
  }

  const Plan& p_;
  const ImportOptions& o_;
  const PoseModel& pose_;
  SessionSink& sink_;
  const std::optional<CameraIntrinsics>& camera_;
  ImportSummary& s_;
  const ImportProgress& progress_;
  TimeNs start_ = 0, end_ = 0;
  std::optional<TimeNs> last_image_;
  Pose pending_ = Pose::Identity();
  std::map<TimeNs, Pose> trajectory_;
  std::set<TimeNs> scan_stamps_, image_stamps_;
  PointCloud2 cloud_;
  Image raw_;
  CompressedImage compressed_;
};

/// Writes the files of a folder sink.
class FolderSink : public SessionSink {
 public:
  explicit FolderSink(fs::path dir) : dir_(std::move(dir)) {}
  Status Add(const std::string& name, std::span<const std::uint8_t> bytes) override {
    const fs::path path = dir_ / name;
    std::error_code ec;
    fs::create_directories(path.parent_path(), ec);
    std::ofstream f(path, std::ios::binary | std::ios::trunc);
    f.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
    f.close();
    if (!f) return DataLoss("cannot write " + path.string());
    return Status::Ok();
  }

 private:
  fs::path dir_;
};

}  // namespace

Status ImportOptions::Validate() const {
  if (!pose_topic.empty() && !trajectory_file.empty()) return InvalidArgument("--pose-topic and --trajectory exclude each other");
  if (!(image_rate_hz >= 0) || !std::isfinite(image_rate_hz)) return InvalidArgument("--image-rate must be >= 0 Hz");
  if (!(start_s >= 0) || !(end_s >= 0) || !std::isfinite(start_s) || !std::isfinite(end_s)) {
    return InvalidArgument("--start and --end are seconds >= 0 after the bag's first message");
  }
  if (end_s > 0 && end_s <= start_s) return InvalidArgument("--end must be after --start");
  return Status::Ok();
}

std::string ImportSummary::ToString() const {
  std::ostringstream o;
  o << "images: " << images << " from " << (image_topic.empty() ? "(none)" : image_topic) << " (dropped: "
    << images_outside_trajectory << " outside the trajectory, " << images_outside_window << " outside --start/--end, "
    << images_over_rate << " above --image-rate)\n"
    << "scans:  " << scans << " from " << cloud_topic << ", " << points << " points (dropped: " << scans_outside_trajectory
    << " outside the trajectory, " << scans_outside_window << " outside --start/--end; " << non_finite_points
    << " non-finite points)\n"
    << "poses:  " << poses << " (at every image and scan time) from " << pose_source << ", trajectory frame '"
    << trajectory_frame << "', world frame '" << world_frame << "'\n";
  if (!image_topic.empty()) {
    o << "camera: " << camera_info_source << "; T_lidar_camera from " << extrinsic_source << " ('" << lidar_frame
      << "' <- '" << camera_frame << "')\n";
  }
  if (duplicate_stamps) o << "dropped " << duplicate_stamps << " messages repeating an earlier stamp\n";
  return o.str();
}

Result<ImportSummary> ImportBags(const std::vector<fs::path>& bags, const ImportOptions& options, SessionSink& sink,
                                 const ImportProgress& progress) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  if (bags.empty()) return InvalidArgument("no bag given");
  VLMA_ASSIGN_OR_RETURN(const Plan plan, MakePlan(bags, options));
  Context ctx;
  VLMA_RETURN_IF_ERROR(ReadContext(plan, options, ctx));
  if (options.clouds_in_world) {
    // Registered clouds are in the world frame: the lidar frame is the frame the poses are of.
    std::string lidar = options.trajectory_frame == "camera" ? ctx.camera_frame : options.trajectory_frame;
    if (lidar.empty() || lidar == "lidar") lidar = ctx.pose_child_frame;
    if (lidar.empty()) {
      return InvalidArgument("--clouds-in-world: the clouds of " + plan.cloud_topic + " are in '" + ctx.lidar_frame +
                             "' and the pose messages name no child frame: name the frame the poses are of with "
                             "--trajectory-frame FRAME (e.g. the lidar's frame_id)");
    }
    ctx.lidar_frame = lidar;
  }
  ImportSummary s;
  s.image_topic = plan.image_topic;
  s.cloud_topic = plan.cloud_topic;
  s.lidar_frame = ctx.lidar_frame;
  s.camera_frame = ctx.camera_frame;

  std::optional<Calibration> calibration;
  std::optional<Pose> calib_extrinsic;
  if (!options.calibration_file.empty()) {
    VLMA_ASSIGN_OR_RETURN(Calibration c, ReadCalibration(options.calibration_file));
    calib_extrinsic = c.T_lidar_camera;
    calibration = std::move(c);
  }
  std::optional<CameraIntrinsics> camera;
  if (!plan.image_topic.empty()) {
    if (calibration) {
      camera = calibration->camera;
      s.camera_info_source = options.calibration_file.string();
      s.extrinsic_source = options.calibration_file.string();
    } else {
      if (!ctx.camera_info) return InvalidArgument(plan.camera_info_topic + ": no CameraInfo message could be read");
      auto cam = IntrinsicsFrom(*ctx.camera_info);
      if (!cam.ok()) return InvalidArgument(plan.camera_info_topic + ": " + cam.status().message());
      camera = *cam;
      auto T = ctx.tf.Lookup(ctx.lidar_frame, ctx.camera_frame, ctx.first_image);
      if (!T.ok()) {
        return Status(T.status().code(), "T_lidar_camera: " + T.status().message() + "; the clouds of " + plan.cloud_topic +
                                             " are in '" + ctx.lidar_frame + "', the images of " + plan.image_topic +
                                             " in '" + ctx.camera_frame + "' (or pass --calibration FILE)");
      }
      calibration = Calibration{ctx.camera_frame.empty() ? "cam0" : ctx.camera_frame, *cam, *T};
      s.camera_info_source = plan.camera_info_topic;
      s.extrinsic_source = "tf";
    }
  }
  VLMA_ASSIGN_OR_RETURN(const PoseModel pose, MakePoseModel(plan, options, ctx, calib_extrinsic));
  s.pose_source = pose.source;
  s.trajectory_frame = pose.trajectory_frame;
  s.world_frame = pose.world_frame;

  Converter conv(plan, options, pose, sink, camera, s, progress);
  std::set<std::string> data = {plan.cloud_topic};
  if (!plan.image_topic.empty()) data.insert(plan.image_topic);
  for (const auto& path : plan.bags) {
    VLMA_ASSIGN_OR_RETURN(auto reader, OpenOne(path));
    VLMA_RETURN_IF_ERROR(reader->Read(data, [&](const BagMessage& m) { return conv.Visit(m); }));
  }
  if (s.scans == 0) {
    return InvalidArgument("no scan of " + plan.cloud_topic + " lies within the trajectory of " + pose.source + " (" +
                           std::to_string(s.scans_outside_trajectory) + " outside it, " +
                           std::to_string(s.scans_outside_window) + " outside --start/--end)");
  }
  if (!plan.image_topic.empty() && s.images == 0) {
    return InvalidArgument("no image of " + plan.image_topic + " lies within the trajectory of " + pose.source + " (" +
                           std::to_string(s.images_outside_trajectory) + " outside it)");
  }

  Trajectory traj;
  for (const auto& [t, T] : conv.trajectory()) {
    traj.stamps.push_back(t);
    traj.poses.push_back(T);
  }
  s.poses = traj.size();
  Scratch scratch;
  VLMA_RETURN_IF_ERROR(WriteTum(scratch.dir() / "trajectory.tum", traj));
  VLMA_RETURN_IF_ERROR(sink.Add("trajectory.tum", FileBytes(scratch.dir() / "trajectory.tum")));
  if (calibration) {
    VLMA_RETURN_IF_ERROR(WriteCalibration(scratch.dir() / "calibration.yaml", *calibration));
    VLMA_RETURN_IF_ERROR(sink.Add("calibration.yaml", FileBytes(scratch.dir() / "calibration.yaml")));
  }
  SessionMetadata meta;
  meta.camera = ctx.camera_frame;
  meta.lidar = ctx.lidar_frame;
  const std::time_t secs = static_cast<std::time_t>(plan.bag_start / 1'000'000'000);
  char date[16];
  if (std::tm tm{}; gmtime_r(&secs, &tm) && std::strftime(date, sizeof date, "%Y-%m-%d", &tm)) meta.capture_date = date;
  meta.extra["source_bag"] = plan.bags.front().filename().string();
  meta.extra["pose_source"] = pose.source;
  VLMA_RETURN_IF_ERROR(WriteMetadata(scratch.dir() / "metadata.yaml", meta));
  VLMA_RETURN_IF_ERROR(sink.Add("metadata.yaml", FileBytes(scratch.dir() / "metadata.yaml")));
  return s;
}

Result<ImportOptions> ResolveTopics(const std::vector<fs::path>& bags, const ImportOptions& options) {
  VLMA_ASSIGN_OR_RETURN(const Plan plan, MakePlan(bags, options));
  ImportOptions o = options;
  o.image_topic = plan.image_topic;
  o.cloud_topic = plan.cloud_topic;
  o.pose_topic = plan.pose_from_tf ? "/tf" : plan.pose_topic;
  o.camera_info_topic = plan.camera_info_topic;
  return o;
}

Result<ImportSummary> ImportBagsToFolder(const std::vector<fs::path>& bags, const ImportOptions& options,
                                         const fs::path& out, const ImportProgress& progress) {
  std::error_code ec;
  if (fs::exists(out, ec) && !(fs::is_directory(out, ec) && fs::is_empty(out, ec))) {
    return FailedPrecondition(out.string() + " exists and is not an empty folder; choose a new --out");
  }
  const fs::path abs = fs::absolute(out).lexically_normal();
  const fs::path parent = abs.has_filename() ? abs.parent_path() : abs.parent_path().parent_path();
  fs::create_directories(parent, ec);
  if (ec) return FailedPrecondition("cannot create " + parent.string() + ": " + ec.message());
  const fs::path tmp = parent / ("." + abs.filename().string() + ".partial-" + std::to_string(::getpid()));
  fs::remove_all(tmp, ec);
  fs::create_directories(tmp, ec);
  if (ec) return FailedPrecondition("cannot create " + tmp.string() + ": " + ec.message());
  FolderSink sink(tmp);
  auto summary = ImportBags(bags, options, sink, progress);
  if (!summary.ok()) {
    fs::remove_all(tmp, ec);
    return summary.status();
  }
  if (fs::exists(out, ec)) fs::remove(out, ec);  // the empty folder
  fs::rename(tmp, out, ec);
  if (ec) {
    std::error_code ignore;
    fs::remove_all(tmp, ignore);
    return DataLoss("cannot rename " + tmp.string() + " to " + out.string() + ": " + ec.message());
  }
  return summary;
}

}  // namespace vlma::bag
