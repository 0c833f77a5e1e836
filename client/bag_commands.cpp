#include "client/bag_commands.h"

#include <CLI/CLI.hpp>
#include <cstdio>
#include <filesystem>
#include <iomanip>
#include <iostream>
#include <map>
#include <sstream>

#include "client/format.h"
#include "client/progress.h"
#include "io/bag/tf.h"
#include "server/tar.h"

namespace vlma::cli {
namespace {

namespace fs = std::filesystem;

int Bad(const std::string& message) {
  std::cerr << "vlma: " << message << "\n";
  return 2;
}

std::vector<fs::path> Paths(const std::vector<std::string>& bags) { return {bags.begin(), bags.end()}; }

/// The session files as tar entries.
class TarSink : public bag::SessionSink {
 public:
  explicit TarSink(server::TarWriter& tar) : tar_(tar) {}
  Status Add(const std::string& name, std::span<const std::uint8_t> bytes) override {
    return tar_.AddFile(name, std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size()));
  }

 private:
  server::TarWriter& tar_;
};

std::string Quote(const std::string& s) {
  const bool plain = !s.empty() && s.find_first_of(" \t'\"$`\\") == std::string::npos;
  return plain ? s : "'" + s + "'";
}

/// The tf frames of the bags and their edges.
Result<bag::TfBuffer> ReadTf(const std::vector<fs::path>& bags) {
  bag::TfBuffer tf;
  std::vector<bag::StampedPose> transforms;
  for (const fs::path& p : bags) {
    VLMA_ASSIGN_OR_RETURN(auto reader, bag::OpenBag(p));
    const Status st = reader->Read({"/tf", "/tf_static"}, [&](const bag::BagMessage& m) -> Status {
      if (m.type() != "tf2_msgs/TFMessage") return Status::Ok();
      if (Status d = m.Decode(transforms); !d.ok()) return d;
      for (const auto& t : transforms) tf.Add(t, m.topic() == "/tf_static");
      return Status::Ok();
    });
    VLMA_RETURN_IF_ERROR(st);
  }
  tf.Finish();
  return tf;
}

}  // namespace

void AddBagImportOptions(CLI::App& app, bag::ImportOptions& o, const std::string& group) {
  app.add_option("--image-topic", o.image_topic, "sensor_msgs/Image or CompressedImage topic (default: the only one)")->group(group);
  app.add_option("--cloud-topic", o.cloud_topic, "sensor_msgs/PointCloud2 topic (default: the only one)")->group(group);
  app.add_option("--pose-topic", o.pose_topic,
                 "nav_msgs/Odometry, geometry_msgs/PoseStamped, PoseWithCovarianceStamped or TransformStamped topic, or "
                 "/tf (default: the only pose topic, else /tf)")->group(group);
  app.add_option("--trajectory", o.trajectory_file, "a trajectory file instead of a pose topic (TUM, KITTI, EuRoC)")->group(group);
  app.add_option("--camera-info-topic", o.camera_info_topic, "sensor_msgs/CameraInfo topic (default: <image namespace>/camera_info)")
      ->group(group);
  app.add_option("--calibration", o.calibration_file,
                 "vlma calibration.yaml: camera model and T_lidar_camera, instead of the camera info and tf")->group(group);
  app.add_option("--trajectory-frame", o.trajectory_frame,
                 "lidar | camera | FRAME: the frame the poses are of (e.g. camera for an ORB-SLAM3 trajectory; default: the "
                 "pose messages' child_frame_id when tf joins it to the lidar, else the lidar)")->group(group);
  app.add_flag("--clouds-in-world", o.clouds_in_world,
               "the clouds are registered in the trajectory's world frame (as LIO-SAM and FAST-LIO publish them)")->group(group);
  app.add_option("--image-rate", o.image_rate_hz, "keep at most HZ images per second (default: all)")->group(group);
  app.add_option("--start", o.start_s, "seconds after the bag's first message to start at")->group(group);
  app.add_option("--end", o.end_s, "seconds after the bag's first message to end at")->group(group);
}

bool BagImportOptionsGiven(const CLI::App& app, const std::string& group) {
  for (const CLI::Option* opt : app.get_options()) {
    if (opt->get_group() == group && opt->count() > 0) return true;
  }
  return false;
}

// --- inspect -------------------------------------------------------------------------------

void DefineInspectArgs(CLI::App& app, InspectArgs& a) {
  app.add_option("BAG", a.bags, "ROS 1 .bag, MCAP .mcap, rosbag2 .db3 or rosbag2 folder (several: one recording split)")
      ->required();
}

int InspectCommand(const InspectArgs& a) {
  const std::vector<fs::path> bags = Paths(a.bags);
  for (const fs::path& p : bags) {
    auto reader = bag::OpenBag(p);
    if (!reader.ok()) return Bad(reader.status().message());
    std::error_code ec;
    const auto size = fs::is_directory(p, ec) ? 0 : fs::file_size(p, ec);
    std::cout << "bag:      " << p.string() << "  (" << (*reader)->format() << (size ? ", " + FormatBytes(size) : "") << ")\n";
  }
  auto topics = bag::MergedTopics(bags);
  if (!topics.ok()) return Bad(topics.status().message());
  TimeNs start = 0, end = 0;
  bool any = false;
  for (const auto& t : *topics) {
    if (t.count == 0) continue;
    start = any ? std::min(start, t.first) : t.first;
    end = any ? std::max(end, t.last) : t.last;
    any = true;
  }
  const double span = any ? ToSeconds(end - start) : 0;
  if (any) {
    std::cout << "start:    " << FormatUtc(start / 1'000'000'000, static_cast<int>(start % 1'000'000'000)) << "  ("
              << std::fixed << std::setprecision(3) << ToSeconds(start) << ")\n"
              << "end:      " << FormatUtc(end / 1'000'000'000, static_cast<int>(end % 1'000'000'000)) << "\n"
              << "duration: " << std::setprecision(1) << span << " s\n";
  }
  Table table({{"TOPIC"}, {"TYPE"}, {"MESSAGES", true}, {"RATE Hz", true}, {"SIZE", true}});
  for (const auto& t : *topics) {
    const double rate = t.count > 1 && t.last > t.first ? static_cast<double>(t.count - 1) / ToSeconds(t.last - t.first) : 0;
    table.AddRow({t.name, t.type, std::to_string(t.count), t.count > 1 ? FormatFixed(rate, 1) : "-",
                  t.bytes ? FormatBytes(t.bytes) : "-"});
  }
  std::cout << "\n" << table.ToString();
  auto tf = ReadTf(bags);
  if (!tf.ok()) return Bad(tf.status().message());
  const auto edges = tf->Describe();
  std::cout << "\ntf frames: " << (edges.empty() ? "none" : "") << "\n";
  for (const auto& e : edges) std::cout << "  " << e << "\n";
  std::cout << "\n";
  auto resolved = bag::ResolveTopics(bags, bag::ImportOptions{});
  if (!resolved.ok()) {
    std::cout << "import: " << resolved.status().message() << "\n";
    return 0;
  }
  std::string cmd = "vlma import bag";
  for (const auto& b : a.bags) cmd += " " + Quote(b);
  cmd += " --out SESSION_DIR";
  if (!resolved->image_topic.empty()) cmd += " --image-topic " + Quote(resolved->image_topic);
  cmd += " --cloud-topic " + Quote(resolved->cloud_topic);
  cmd += " --pose-topic " + Quote(resolved->pose_topic);
  if (!resolved->camera_info_topic.empty()) cmd += " --camera-info-topic " + Quote(resolved->camera_info_topic);
  std::cout << "suggested import:\n  " << cmd << "\n"
            << "(add --clouds-in-world for registered clouds, --trajectory-frame camera for camera poses)\n";
  return 0;
}

// --- import bag ----------------------------------------------------------------------------

void DefineImportBagArgs(CLI::App& app, ImportBagArgs& a) {
  app.add_option("BAG", a.bags, "ROS 1 .bag, MCAP .mcap, rosbag2 .db3 or rosbag2 folder (several: one recording split)")
      ->required();
  app.add_option("--out", a.out, "the session folder to write (must not exist, or be empty)")->required();
  app.add_flag("--quiet", a.quiet, "no progress bar");
  AddBagImportOptions(app, a.options, "Import");
}

int ImportBagCommand(const ImportBagArgs& a) {
  if (Status st = a.options.Validate(); !st.ok()) return Bad(st.message());
  std::uint64_t total = 0;
  std::error_code ec;
  for (const auto& b : a.bags) total += fs::is_regular_file(b, ec) ? fs::file_size(b, ec) : 0;
  TransferProgress bar("import", total, 0, !a.quiet && StderrIsTerminal());
  auto summary = bag::ImportBagsToFolder(Paths(a.bags), a.options, a.out, [&](double f) {
    bar.Update(static_cast<std::uint64_t>(f * static_cast<double>(total)));
  });
  bar.Finish();
  if (!summary.ok()) return Bad(summary.status().message() + "\nnothing was written to " + a.out);
  std::cout << summary->ToString() << "session written to " << a.out << "\n";
  return 0;
}

// --- upload source -------------------------------------------------------------------------

ArchiveSource BagArchiveSource(const std::vector<std::string>& bags, const bag::ImportOptions& options,
                               bag::ImportSummary* summary) {
  ArchiveSource s;
  s.name = bags.empty() ? "" : bags.front();
  std::error_code ec;
  for (const auto& b : bags) s.estimate += fs::is_regular_file(b, ec) ? fs::file_size(b, ec) : 0;
  const std::vector<fs::path> paths = Paths(bags);
  s.write = [paths, options, summary](const ArchiveSink& sink) -> Status {
    server::TarWriter tar([&sink](const char* data, std::size_t size) { return sink(data, size); });
    VLMA_RETURN_IF_ERROR(tar.AddDirectory("images"));
    VLMA_RETURN_IF_ERROR(tar.AddDirectory("scans"));
    TarSink files(tar);
    VLMA_ASSIGN_OR_RETURN(bag::ImportSummary done, bag::ImportBags(paths, options, files));
    if (summary) *summary = done;
    return tar.Finish();
  };
  return s;
}

}  // namespace vlma::cli
