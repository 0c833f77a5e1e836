#pragma once
/// Recorded bags as vlma reads them: ROS 1 bags (.bag, through Debian's rosbag_storage),
/// ROS 2 MCAP files (.mcap) and rosbag2 SQLite bags (.db3, or their folder with
/// metadata.yaml). The messages vlma uses are decoded into the plain structs below (no
/// ROS type leaves io/bag/): sensor_msgs/Image, CompressedImage, PointCloud2, CameraInfo,
/// nav_msgs/Odometry, geometry_msgs/PoseStamped, PoseWithCovarianceStamped,
/// TransformStamped and tf2_msgs/TFMessage.
///
/// Type names are given ROS 1 style ("sensor_msgs/Image"); ROS 2's "sensor_msgs/msg/Image"
/// is normalised to it. Times are integer nanoseconds since the epoch (header stamps as
/// recorded; log_time is the recorder's receive time).
/// Thread safety: a BagReader is single-threaded; messages are valid during the callback.

#include <array>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "core/status.h"
#include "core/types.h"

namespace vlma::bag {

struct Header {
  TimeNs stamp = 0;  ///< ns since the epoch
  std::string frame_id;
};

struct Image {
  Header header;
  std::uint32_t height = 0, width = 0, step = 0;  ///< px, px, bytes per row
  std::string encoding;                           ///< "mono8", "rgb8", "bayer_rggb8", ...
  bool big_endian = false;
  std::vector<std::uint8_t> data;
};

struct CompressedImage {
  Header header;
  std::string format;  ///< "jpeg", "png", "rgb8; jpeg compressed bgr8", ...
  std::vector<std::uint8_t> data;
};

struct PointField {
  enum Type : std::uint8_t { kInt8 = 1, kUint8, kInt16, kUint16, kInt32, kUint32, kFloat32, kFloat64 };
  std::string name;
  std::uint32_t offset = 0;  ///< bytes from the start of the point
  std::uint8_t datatype = 0;
  std::uint32_t count = 0;
};

struct PointCloud2 {
  Header header;
  std::uint32_t height = 0, width = 0;  ///< height 1: unorganized
  std::vector<PointField> fields;
  bool big_endian = false;
  std::uint32_t point_step = 0, row_step = 0;  ///< bytes
  std::vector<std::uint8_t> data;
  bool dense = false;
};

struct CameraInfo {
  Header header;
  std::uint32_t height = 0, width = 0;
  std::string distortion_model;  ///< plumb_bob | rational_polynomial | equidistant | ""
  std::vector<double> D;
  std::array<double, 9> K{};  ///< row-major 3x3
};

/// Any stamped pose message: T_frame_child, where frame is header.frame_id and child is
/// child_frame_id (Odometry, TransformStamped) or empty (PoseStamped,
/// PoseWithCovarianceStamped).
struct StampedPose {
  Header header;
  std::string child_frame_id;
  Pose pose = Pose::Identity();
};

/// One recorded message; decoding is lazy, by the reader's serialization (ROS 1 or CDR).
/// Decode* fail with INVALID_ARGUMENT naming topic, message and offset (where()) when the
/// payload is not of that type or is malformed.
class BagMessage {
 public:
  virtual ~BagMessage() = default;
  virtual const std::string& topic() const = 0;
  virtual const std::string& type() const = 0;
  virtual TimeNs log_time() const = 0;
  virtual std::size_t size() const = 0;  ///< serialized bytes
  /// Where it sits, for messages: "message 17 (file offset 123456)".
  virtual std::string where() const = 0;

  virtual Status Decode(Image& out) const = 0;
  virtual Status Decode(CompressedImage& out) const = 0;
  virtual Status Decode(PointCloud2& out) const = 0;
  virtual Status Decode(CameraInfo& out) const = 0;
  /// Odometry, PoseStamped, PoseWithCovarianceStamped or TransformStamped (by type()).
  virtual Status Decode(StampedPose& out) const = 0;
  /// tf2_msgs/TFMessage: its transforms.
  virtual Status Decode(std::vector<StampedPose>& out) const = 0;
};

struct TopicInfo {
  std::string name, type;
  std::uint64_t count = 0;     ///< messages
  TimeNs first = 0, last = 0;  ///< log times of the first and last message (0 when none)
  std::uint64_t bytes = 0;     ///< serialized payload bytes (0 when the index does not say)
};

/// Adds `from` (the same topic, e.g. another channel or another bag) into `into`: counts and
/// bytes added, the time span widened; an empty `into` becomes `from`.
void MergeTopicInfo(TopicInfo& into, const TopicInfo& from);

using MessageVisitor = std::function<Status(const BagMessage&)>;

class BagReader {
 public:
  virtual ~BagReader() = default;
  /// "ROS 1 bag v2.0", "MCAP (indexed, zstd chunks)", "rosbag2 SQLite", ...
  virtual std::string format() const = 0;
  virtual const std::filesystem::path& path() const = 0;
  /// Every topic, also those without messages; sorted by name.
  virtual Result<std::vector<TopicInfo>> Topics() = 0;
  /// Calls `visit` for each message on `topics` (all when empty), in file order (roughly
  /// log-time order); stops at the first error (returned). Bounded memory: one message or
  /// one chunk at a time.
  virtual Status Read(const std::set<std::string>& topics, const MessageVisitor& visit) = 0;
};

/// Opens a bag by its content: "#ROSBAG V2.0" (ROS 1), the MCAP magic, an SQLite file, or a
/// rosbag2 folder (metadata.yaml + one .db3 or .mcap file). NOT_FOUND when missing;
/// INVALID_ARGUMENT saying what the file is not (and, for an unindexed ROS 1 bag, how to
/// reindex it).
Result<std::unique_ptr<BagReader>> OpenBag(const std::filesystem::path& path);

/// True when `path` looks like a bag (by extension, or a folder with a rosbag2
/// metadata.yaml), as opposed to a session folder.
bool LooksLikeBag(const std::filesystem::path& path);

/// "sensor_msgs/msg/Image" -> "sensor_msgs/Image".
std::string NormalizeType(const std::string& type);

}  // namespace vlma::bag
