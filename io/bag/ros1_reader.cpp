// ROS 1 bags through Debian's rosbag_storage and the message headers of sensor_msgs,
// nav_msgs, geometry_msgs and tf2_msgs (no ROS master or runtime).
#include <geometry_msgs/PoseStamped.h>
#include <geometry_msgs/PoseWithCovarianceStamped.h>
#include <geometry_msgs/TransformStamped.h>
#include <nav_msgs/Odometry.h>
#include <rosbag/bag.h>
#include <rosbag/chunked_file.h>
#include <rosbag/view.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/CompressedImage.h>
#include <sensor_msgs/Image.h>
#include <sensor_msgs/PointCloud2.h>
#include <tf2_msgs/TFMessage.h>

#include <cstring>
#include <fstream>
#include <map>
#include <optional>
#include <set>

#include "core/se3.h"
#include "io/bag/readers.h"

namespace vlma::bag {
namespace {

TimeNs Ns(const ros::Time& t) { return static_cast<TimeNs>(t.toNSec()); }

Header FromRos(const std_msgs::Header& h) { return {Ns(h.stamp), h.frame_id}; }

Result<Pose> FromRos(const geometry_msgs::Point& p, const geometry_msgs::Quaternion& q, const std::string& what) {
  const Eigen::Quaterniond quat(q.w, q.x, q.y, q.z);
  if (!(quat.norm() > 0.5 && quat.norm() < 1.5) || !std::isfinite(p.x + p.y + p.z)) {
    return InvalidArgument(what + " is not a valid pose (quaternion norm " + std::to_string(quat.norm()) + ")");
  }
  return MakePose(Eigen::Vector3d(p.x, p.y, p.z), quat);
}

Result<Pose> FromRos(const geometry_msgs::Transform& t, const std::string& what) {
  geometry_msgs::Point p;
  p.x = t.translation.x;
  p.y = t.translation.y;
  p.z = t.translation.z;
  return FromRos(p, t.rotation, what);
}

class Ros1Message : public BagMessage {
 public:
  Ros1Message(const rosbag::MessageInstance& m, std::uint64_t index)
      : m_(m), topic_(m.getTopic()), type_(m.getDataType()), index_(index) {}
  const std::string& topic() const override { return topic_; }
  const std::string& type() const override { return type_; }
  TimeNs log_time() const override { return Ns(m_.getTime()); }
  std::size_t size() const override { return m_.size(); }
  std::string where() const override {
    return "message " + std::to_string(index_) + " (recorded at " + std::to_string(m_.getTime().toSec()) + " s)";
  }

  Status Decode(Image& out) const override {
    return With<sensor_msgs::Image>([&](const sensor_msgs::Image& m) {
      out.header = FromRos(m.header);
      out.height = m.height;
      out.width = m.width;
      out.step = m.step;
      out.encoding = m.encoding;
      out.big_endian = m.is_bigendian != 0;
      out.data = m.data;
      return Status::Ok();
    });
  }
  Status Decode(CompressedImage& out) const override {
    return With<sensor_msgs::CompressedImage>([&](const sensor_msgs::CompressedImage& m) {
      out.header = FromRos(m.header);
      out.format = m.format;
      out.data = m.data;
      return Status::Ok();
    });
  }
  Status Decode(PointCloud2& out) const override {
    return With<sensor_msgs::PointCloud2>([&](const sensor_msgs::PointCloud2& m) {
      out.header = FromRos(m.header);
      out.height = m.height;
      out.width = m.width;
      out.fields.clear();
      for (const auto& f : m.fields) out.fields.push_back({f.name, f.offset, f.datatype, f.count});
      out.big_endian = m.is_bigendian;
      out.point_step = m.point_step;
      out.row_step = m.row_step;
      out.data = m.data;
      out.dense = m.is_dense;
      return Status::Ok();
    });
  }
  Status Decode(CameraInfo& out) const override {
    return With<sensor_msgs::CameraInfo>([&](const sensor_msgs::CameraInfo& m) {
      out.header = FromRos(m.header);
      out.height = m.height;
      out.width = m.width;
      out.distortion_model = m.distortion_model;
      out.D = m.D;
      std::copy(m.K.begin(), m.K.end(), out.K.begin());
      return Status::Ok();
    });
  }
  Status Decode(StampedPose& out) const override {
    out.child_frame_id.clear();
    if (type_ == "nav_msgs/Odometry") {
      return With<nav_msgs::Odometry>([&](const nav_msgs::Odometry& m) {
        out.header = FromRos(m.header);
        out.child_frame_id = m.child_frame_id;
        return Assign(out.pose, FromRos(m.pose.pose.position, m.pose.pose.orientation, "pose.pose"));
      });
    }
    if (type_ == "geometry_msgs/PoseStamped") {
      return With<geometry_msgs::PoseStamped>([&](const geometry_msgs::PoseStamped& m) {
        out.header = FromRos(m.header);
        return Assign(out.pose, FromRos(m.pose.position, m.pose.orientation, "pose"));
      });
    }
    if (type_ == "geometry_msgs/PoseWithCovarianceStamped") {
      return With<geometry_msgs::PoseWithCovarianceStamped>([&](const geometry_msgs::PoseWithCovarianceStamped& m) {
        out.header = FromRos(m.header);
        return Assign(out.pose, FromRos(m.pose.pose.position, m.pose.pose.orientation, "pose.pose"));
      });
    }
    return With<geometry_msgs::TransformStamped>([&](const geometry_msgs::TransformStamped& m) {
      out.header = FromRos(m.header);
      out.child_frame_id = m.child_frame_id;
      return Assign(out.pose, FromRos(m.transform, "transform"));
    });
  }
  Status Decode(std::vector<StampedPose>& out) const override {
    return With<tf2_msgs::TFMessage>([&](const tf2_msgs::TFMessage& m) {
      out.clear();
      for (const auto& t : m.transforms) {
        StampedPose p;
        p.header = FromRos(t.header);
        p.child_frame_id = t.child_frame_id;
        VLMA_RETURN_IF_ERROR(Assign(p.pose, FromRos(t.transform, "transforms.transform")));
        out.push_back(std::move(p));
      }
      return Status::Ok();
    });
  }

 private:
  static Status Assign(Pose& out, Result<Pose> r) {
    if (!r.ok()) return r.status();
    out = *r;
    return Status::Ok();
  }

  template <class T, class F>
  Status With(F&& f) const {
    const std::string want = ros::message_traits::DataType<T>::value();
    if (type_ != want) return InvalidArgument(topic_ + ": " + where() + " is " + type_ + ", not " + want);
    try {
      const boost::shared_ptr<T> m = m_.instantiate<T>();
      if (!m) return InvalidArgument(topic_ + ": " + where() + ": definition of " + type_ + " differs (md5sum)");
      Status st = f(*m);
      if (!st.ok()) return InvalidArgument(topic_ + ": " + where() + ": " + st.message());
      return st;
    } catch (const std::exception& e) {
      return InvalidArgument(topic_ + ": " + where() + ": cannot deserialize " + type_ + ": " + e.what());
    }
  }

  const rosbag::MessageInstance& m_;
  std::string topic_, type_;
  std::uint64_t index_;
};

/// index_pos of the bag header record (13 bytes in, after "#ROSBAG V2.0\n"), or -1.
std::int64_t IndexPos(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::vector<char> buf(4096);
  in.read(buf.data(), static_cast<std::streamsize>(buf.size()));
  const auto got = static_cast<std::size_t>(in.gcount());
  if (got < 17) return -1;
  std::uint32_t header_len;
  std::memcpy(&header_len, buf.data() + 13, 4);
  std::size_t pos = 17;
  const std::size_t end = std::min<std::size_t>(got, 17 + static_cast<std::size_t>(header_len));
  while (pos + 4 <= end) {
    std::uint32_t n;
    std::memcpy(&n, buf.data() + pos, 4);
    pos += 4;
    if (n > end - pos) break;
    const std::string field(buf.data() + pos, n);
    if (field.rfind("index_pos=", 0) == 0 && field.size() == 10 + 8) {
      std::int64_t v;
      std::memcpy(&v, field.data() + 10, 8);
      return v;
    }
    pos += n;
  }
  return -1;
}

/// Largest uncompressed chunk accepted (rosbag records 768 KiB chunks by default; the MCAP
/// reader's cap), bytes.
constexpr std::uint32_t kMaxChunkBytes = 256u << 20;

/// The fields of a record header (<u32 len><name>=<value>, repeated), or why not.
Result<std::map<std::string, std::string>> HeaderFields(std::string_view h) {
  std::map<std::string, std::string> out;
  while (!h.empty()) {
    std::uint32_t n;
    if (h.size() < 4) return InvalidArgument("a header field length is cut off");
    std::memcpy(&n, h.data(), 4);
    h.remove_prefix(4);
    if (n > h.size()) {
      return InvalidArgument("a header field claims " + std::to_string(n) + " bytes, the header has " +
                             std::to_string(h.size()) + " left");
    }
    const std::string_view f = h.substr(0, n);
    h.remove_prefix(n);
    const auto eq = f.find('=');
    if (eq == std::string_view::npos) return InvalidArgument("a header field has no '='");
    out[std::string(f.substr(0, eq))] = std::string(f.substr(eq + 1));
  }
  return out;
}

/// Field `name` as a little-endian integer of exactly sizeof(T) bytes.
template <class T>
std::optional<T> FieldAs(const std::map<std::string, std::string>& fields, const std::string& name) {
  const auto it = fields.find(name);
  if (it == fields.end() || it->second.size() != sizeof(T)) return std::nullopt;
  T v;
  std::memcpy(&v, it->second.data(), sizeof(T));
  return v;
}

/// rosbag_storage reads a message out of a chunk's buffer at an index entry's offset -- the
/// record there and after it while it is a connection or message definition, then the
/// message data -- without a single bounds check (a corrupt offset read past the buffer:
/// SEGV found by libFuzzer). The same walk with the checks. OK or why not.
Status CheckChunkMessage(std::string_view chunk, std::uint64_t offset) {
  for (;;) {
    if (offset > chunk.size() || chunk.size() - offset < 4) return InvalidArgument("points past the chunk's end");
    std::uint32_t header_len, data_len;
    std::memcpy(&header_len, chunk.data() + offset, 4);
    offset += 4;
    if (header_len > chunk.size() - offset) return InvalidArgument("has a record header longer than the chunk");
    Result<std::map<std::string, std::string>> fields = HeaderFields(chunk.substr(offset, header_len));
    if (!fields.ok()) return fields.status();
    offset += header_len;
    if (chunk.size() - offset < 4) return InvalidArgument("has a record cut off at the chunk's end");
    std::memcpy(&data_len, chunk.data() + offset, 4);
    offset += 4;
    const std::optional<std::uint8_t> op = FieldAs<std::uint8_t>(*fields, "op");
    if (!op) return InvalidArgument("has a record without an op field");
    if (*op == 0x01 || *op == 0x07) continue;  // message definition / connection: rosbag reads on (header only)
    if (*op != 0x02) return InvalidArgument("is not a message data record (op " + std::to_string(*op) + ")");
    if (data_len > chunk.size() - offset) return InvalidArgument("has message data longer than the chunk");
    return Status::Ok();
  }
}

/// Walks the top-level records (<u32 header_len><header><u32 data_len><data>) and checks
/// every length against the file, before rosbag_storage sizes buffers by them (it would
/// allocate what a corrupt length says); then what rosbag_storage trusts without checks:
/// every chunk's size, every index entry's offset into its chunk (the chunk decompressed
/// with rosbag_storage's own streams), every chunk info's chunk position and the index
/// position `index_pos` (rosbag_storage parses record headers wherever they point, and its
/// header parser trusts every field length). OK, or INVALID_ARGUMENT naming the offset.
Status CheckRecords(const std::filesystem::path& path, std::int64_t index_pos) {
  std::ifstream in(path, std::ios::binary);
  in.seekg(0, std::ios::end);
  const auto size = static_cast<std::uint64_t>(in.tellg());
  const auto read = [&](std::uint64_t at, std::uint64_t n, std::string* out) {
    out->resize(static_cast<size_t>(n));
    in.seekg(static_cast<std::streamoff>(at));
    in.read(out->data(), static_cast<std::streamsize>(n));
    return static_cast<bool>(in);
  };
  const auto corrupt = [&](std::uint64_t at, const std::string& why) {
    return InvalidArgument(path.string() + " is corrupt: the record at offset " + std::to_string(at) + " " + why);
  };
  std::set<std::uint64_t> chunk_positions, record_starts;
  std::vector<std::uint64_t> chunk_infos;  // chunk_pos of every chunk info record
  std::string chunk;                       // the last chunk's uncompressed bytes
  bool have_chunk = false;
  rosbag::ChunkedFile decompressor;
  std::uint64_t pos = 13;  // after "#ROSBAG V2.0\n"
  while (pos < size) {
    const std::uint64_t record = pos;
    record_starts.insert(record);
    std::uint32_t len[2];
    std::string header, data;
    for (int part = 0; part < 2; ++part) {
      if (size - pos < 4) {
        return InvalidArgument(path.string() + " is truncated: the record at offset " + std::to_string(pos) +
                               " is cut off at the end of the file (" + std::to_string(size) + " bytes)");
      }
      in.seekg(static_cast<std::streamoff>(pos));
      in.read(reinterpret_cast<char*>(&len[part]), 4);
      if (!in) return DataLoss("read error in " + path.string() + " at offset " + std::to_string(pos));
      if (len[part] > size - pos - 4) {
        return InvalidArgument(path.string() + " is truncated or corrupt: the record " + (part ? "data" : "header") +
                               " at offset " + std::to_string(pos) + " claims " + std::to_string(len[part]) +
                               " bytes, the file has " + std::to_string(size - pos - 4) + " left");
      }
      if (part == 0 && !read(pos + 4, len[0], &header)) return DataLoss("read error in " + path.string());
      pos += 4 + static_cast<std::uint64_t>(len[part]);
    }
    Result<std::map<std::string, std::string>> fields = HeaderFields(header);
    if (!fields.ok()) return corrupt(record, "has a bad header: " + fields.status().message());
    const std::optional<std::uint8_t> op = FieldAs<std::uint8_t>(*fields, "op");
    const std::uint64_t data_at = record + 8 + len[0];
    if (op == 0x05) {  // chunk: decompress it as rosbag_storage will
      const std::optional<std::uint32_t> chunk_size = FieldAs<std::uint32_t>(*fields, "size");
      const auto compression = fields->find("compression");
      if (!chunk_size || compression == fields->end()) return corrupt(record, "is a chunk without size or compression");
      if (*chunk_size > kMaxChunkBytes) {
        return corrupt(record, "is a chunk of " + std::to_string(*chunk_size) + " bytes, more than the " +
                                   std::to_string(kMaxChunkBytes) + " accepted");
      }
      if (!read(data_at, len[1], &data)) return DataLoss("read error in " + path.string());
      if (compression->second == "none") {
        if (data.size() != *chunk_size) return corrupt(record, "is an uncompressed chunk whose size field differs");
        chunk = std::move(data);
      } else {
        const rosbag::CompressionType type = compression->second == "bz2"   ? rosbag::compression::BZ2
                                             : compression->second == "lz4" ? rosbag::compression::LZ4
                                                                            : rosbag::compression::Uncompressed;
        if (type == rosbag::compression::Uncompressed) return corrupt(record, "has unknown compression '" + compression->second + "'");
        chunk.assign(*chunk_size, '\0');
        try {
          decompressor.decompress(type, reinterpret_cast<std::uint8_t*>(chunk.data()), *chunk_size,
                                  reinterpret_cast<std::uint8_t*>(data.data()), static_cast<unsigned>(data.size()));
        } catch (const std::exception& e) {
          return corrupt(record, "is a chunk that does not decompress: " + std::string(e.what()));
        }
      }
      have_chunk = true;
      chunk_positions.insert(record);
    } else if (op == 0x04 && FieldAs<std::uint32_t>(*fields, "ver") == 1u) {  // index data of the chunk before it
      const std::optional<std::uint32_t> count = FieldAs<std::uint32_t>(*fields, "count");
      if (!count || static_cast<std::uint64_t>(*count) * 12 > len[1]) return corrupt(record, "is an index without room for its count");
      if (*count > 0 && !have_chunk) return corrupt(record, "is an index before any chunk");
      if (!read(data_at, static_cast<std::uint64_t>(*count) * 12, &data)) return DataLoss("read error in " + path.string());
      for (std::uint32_t k = 0; k < *count; ++k) {
        std::uint32_t offset;
        std::memcpy(&offset, data.data() + 12 * k + 8, 4);
        if (Status s = CheckChunkMessage(chunk, offset); !s.ok()) {
          return corrupt(record, "has index entry " + std::to_string(k) + " at chunk offset " + std::to_string(offset) +
                                     " that " + s.message());
        }
      }
    } else if (op == 0x07) {  // connection: its data is a header too (topic, type, md5sum, definition)
      if (!read(data_at, len[1], &data)) return DataLoss("read error in " + path.string());
      Result<std::map<std::string, std::string>> connection = HeaderFields(data);
      if (!connection.ok()) return corrupt(record, "is a connection with a bad header: " + connection.status().message());
    } else if (op == 0x06) {  // chunk info: rosbag_storage seeks to chunk_pos
      const std::optional<std::uint64_t> chunk_pos = FieldAs<std::uint64_t>(*fields, "chunk_pos");
      if (!chunk_pos) return corrupt(record, "is a chunk info without chunk_pos");
      chunk_infos.push_back(*chunk_pos);
    }
  }
  if (index_pos > 0 && record_starts.count(static_cast<std::uint64_t>(index_pos)) == 0) {
    return InvalidArgument(path.string() + " is corrupt: its index position " + std::to_string(index_pos) +
                           " is not where a record starts");
  }
  for (const std::uint64_t p : chunk_infos) {
    if (chunk_positions.count(p) == 0) {
      return InvalidArgument(path.string() + " is corrupt: a chunk info points at offset " + std::to_string(p) +
                             ", where no chunk record starts");
    }
  }
  return Status::Ok();
}

class Ros1Bag : public BagReader {
 public:
  explicit Ros1Bag(std::filesystem::path path) : path_(std::move(path)) {}

  Status Open() {
    const std::int64_t index = IndexPos(path_);
    if (index == 0) {
      return InvalidArgument(path_.string() + " is an unindexed ROS 1 bag (the recorder did not close it): reindex it "
                                              "with `rosbag reindex " + path_.string() + "` and run again");
    }
    std::error_code ec;
    if (index > 0 && static_cast<std::uint64_t>(index) >= std::filesystem::file_size(path_, ec)) {
      return InvalidArgument(path_.string() + " is truncated: its index should start at offset " + std::to_string(index) +
                             " but the file ends at " + std::to_string(std::filesystem::file_size(path_, ec)) +
                             " bytes; `rosbag reindex " + path_.string() + "` recovers the messages before the cut");
    }
    VLMA_RETURN_IF_ERROR(CheckRecords(path_, index));
    try {
      bag_.open(path_.string(), rosbag::bagmode::Read);
    } catch (const rosbag::BagUnindexedException&) {
      return InvalidArgument(path_.string() + " is an unindexed ROS 1 bag (the recorder did not close it): reindex it "
                                              "with `rosbag reindex " + path_.string() + "` and run again");
    } catch (const std::exception& e) {
      return InvalidArgument(path_.string() + ": not a readable ROS 1 bag: " + e.what());
    }
    compression_ = "uncompressed";
    return Status::Ok();
  }

  std::string format() const override { return "ROS 1 bag v" + std::to_string(bag_.getMajorVersion()) + "." +
                                               std::to_string(bag_.getMinorVersion()); }
  const std::filesystem::path& path() const override { return path_; }

  Result<std::vector<TopicInfo>> Topics() override {
    try {
      std::map<std::string, TopicInfo> by_name;
      rosbag::View all(bag_);
      for (const rosbag::ConnectionInfo* c : all.getConnections()) {
        TopicInfo& t = by_name[c->topic];
        t.name = c->topic;
        t.type = c->datatype;
      }
      for (auto& [name, t] : by_name) {
        rosbag::View v(bag_, rosbag::TopicQuery(name));
        t.count = v.size();
        if (t.count > 0) {
          t.first = Ns(v.getBeginTime());
          t.last = Ns(v.getEndTime());
        }
      }
      std::vector<TopicInfo> out;
      for (auto& [n, t] : by_name) out.push_back(std::move(t));
      return out;
    } catch (const std::exception& e) {
      return InvalidArgument(path_.string() + ": " + e.what());
    }
  }

  Status Read(const std::set<std::string>& topics, const MessageVisitor& visit) override {
    std::uint64_t index = 0;
    try {
      std::unique_ptr<rosbag::View> view =
          topics.empty() ? std::make_unique<rosbag::View>(bag_)
                         : std::make_unique<rosbag::View>(bag_, rosbag::TopicQuery(std::vector<std::string>(topics.begin(), topics.end())));
      for (const rosbag::MessageInstance& m : *view) {
        const Ros1Message msg(m, index++);
        VLMA_RETURN_IF_ERROR(visit(msg));
      }
    } catch (const std::exception& e) {
      return InvalidArgument(path_.string() + ": cannot read message " + std::to_string(index) + ": " + e.what() +
                             " (truncated or corrupt bag?)");
    }
    return Status::Ok();
  }

 private:
  std::filesystem::path path_;
  rosbag::Bag bag_;
  std::string compression_;
};

}  // namespace

Result<std::unique_ptr<BagReader>> OpenRos1(const std::filesystem::path& path) {
  auto bag = std::make_unique<Ros1Bag>(path);
  VLMA_RETURN_IF_ERROR(bag->Open());
  return std::unique_ptr<BagReader>(std::move(bag));
}

}  // namespace vlma::bag
