#include "io/bag/cdr.h"

#include <cstring>

#include "core/se3.h"

namespace vlma::bag {
namespace {

/// Bounds-checked CDR reader with a sticky error: after the first failure every read
/// returns zero values and status() names the first field that did not fit.
class Cdr {
 public:
  explicit Cdr(std::span<const std::uint8_t> data) : data_(data) {
    if (data.size() < 4) {
      Fail("encapsulation header", 4);
      return;
    }
    // data[1]: 0x00 CDR_BE, 0x01 CDR_LE, 0x02/0x03 PL_CDR (parameter lists: not for these types).
    if (data[0] != 0 || data[1] > 1) {
      status_ = InvalidArgument("CDR payload: unsupported encapsulation 0x" + Hex(data[0]) + Hex(data[1]) +
                                " (expected plain CDR, 0x0000 or 0x0001)");
      return;
    }
    little_ = data[1] == 1;
    pos_ = 4;
  }

  const Status& status() const { return status_; }
  bool ok() const { return status_.ok(); }

  std::uint8_t U8(const char* field) { return Read<std::uint8_t>(field); }
  bool Bool(const char* field) { return Read<std::uint8_t>(field) != 0; }
  std::uint32_t U32(const char* field) { return Read<std::uint32_t>(field); }
  std::int32_t I32(const char* field) { return static_cast<std::int32_t>(Read<std::uint32_t>(field)); }
  double F64(const char* field) {
    const std::uint64_t bits = Read<std::uint64_t>(field);
    double v;
    std::memcpy(&v, &bits, sizeof v);
    return v;
  }

  std::string String(const char* field) {
    const std::uint32_t n = U32(field);  // includes the terminating NUL
    if (!ok()) return {};
    if (n > Left()) {
      Fail(field, n);
      return {};
    }
    std::string s(reinterpret_cast<const char*>(data_.data() + pos_), n);
    pos_ += n;
    while (!s.empty() && s.back() == '\0') s.pop_back();
    return s;
  }

  /// sequence<uint8>
  std::vector<std::uint8_t> Bytes(const char* field) {
    const std::uint32_t n = U32(field);
    if (!ok()) return {};
    if (n > Left()) {
      Fail(field, n);
      return {};
    }
    std::vector<std::uint8_t> v(data_.begin() + static_cast<std::ptrdiff_t>(pos_),
                                data_.begin() + static_cast<std::ptrdiff_t>(pos_ + n));
    pos_ += n;
    return v;
  }

  /// A sequence length whose elements take at least `min_element_bytes` each.
  std::uint32_t Count(const char* field, std::size_t min_element_bytes) {
    const std::uint32_t n = U32(field);
    if (ok() && static_cast<std::uint64_t>(n) * min_element_bytes > Left()) {
      Fail(field, static_cast<std::uint64_t>(n) * min_element_bytes);
      return 0;
    }
    return ok() ? n : 0;
  }

  TimeNs Time(const char* field) {
    const std::int32_t sec = I32(field);
    const std::uint32_t nsec = U32(field);
    return static_cast<TimeNs>(sec) * 1'000'000'000 + nsec;
  }

  Header ReadHeader() {
    Header h;
    h.stamp = Time("header.stamp");
    h.frame_id = String("header.frame_id");
    return h;
  }

  /// geometry_msgs/Pose or Transform: position/translation then orientation/rotation (xyzw).
  Pose ReadPose(const char* field) {
    double v[7];
    for (double& x : v) x = F64(field);
    if (!ok()) return Pose::Identity();
    const Eigen::Quaterniond q(v[6], v[3], v[4], v[5]);
    if (!(q.norm() > 0.5 && q.norm() < 1.5) || !std::isfinite(v[0] + v[1] + v[2])) {
      status_ = InvalidArgument(std::string("CDR payload: field '") + field + "' is not a valid pose (quaternion norm " +
                                std::to_string(q.norm()) + ")");
      return Pose::Identity();
    }
    return MakePose(Eigen::Vector3d(v[0], v[1], v[2]), q);
  }

  void Skip(std::size_t n, const char* field) {
    if (!ok()) return;
    if (n > Left()) {
      Fail(field, n);
      return;
    }
    pos_ += n;
  }
  void SkipF64(std::size_t n, const char* field) {
    Align(8);
    Skip(8 * n, field);
  }

 private:
  static std::string Hex(std::uint8_t b) {
    static const char* kDigits = "0123456789abcdef";
    return {kDigits[b >> 4], kDigits[b & 15]};
  }

  std::size_t Left() const { return data_.size() - pos_; }

  void Align(std::size_t n) {
    const std::size_t rel = pos_ - 4;
    const std::size_t pad = (n - rel % n) % n;
    pos_ = std::min(data_.size(), pos_ + pad);
  }

  void Fail(const char* field, std::uint64_t need) {
    if (!ok()) return;
    status_ = InvalidArgument("CDR payload of " + std::to_string(data_.size()) + " bytes ends inside field '" + field +
                              "' at offset " + std::to_string(pos_) + " (needs " + std::to_string(need) + " bytes)");
  }

  template <class T>
  T Read(const char* field) {
    if (!ok()) return T{};
    Align(sizeof(T));
    if (sizeof(T) > Left()) {
      Fail(field, sizeof(T));
      return T{};
    }
    T v;
    std::memcpy(&v, data_.data() + pos_, sizeof v);
    pos_ += sizeof(T);
    if (!little_) v = Swap(v);
    return v;
  }

  template <class T>
  static T Swap(T v) {
    std::uint8_t b[sizeof(T)];
    std::memcpy(b, &v, sizeof v);
    std::reverse(b, b + sizeof(T));
    std::memcpy(&v, b, sizeof v);
    return v;
  }

  std::span<const std::uint8_t> data_;
  std::size_t pos_ = 0;
  bool little_ = true;
  Status status_;
};

}  // namespace

Status DecodeCdr(std::span<const std::uint8_t> payload, Image& out) {
  Cdr c(payload);
  out.header = c.ReadHeader();
  out.height = c.U32("height");
  out.width = c.U32("width");
  out.encoding = c.String("encoding");
  out.big_endian = c.U8("is_bigendian") != 0;
  out.step = c.U32("step");
  out.data = c.Bytes("data");
  return c.status();
}

Status DecodeCdr(std::span<const std::uint8_t> payload, CompressedImage& out) {
  Cdr c(payload);
  out.header = c.ReadHeader();
  out.format = c.String("format");
  out.data = c.Bytes("data");
  return c.status();
}

Status DecodeCdr(std::span<const std::uint8_t> payload, PointCloud2& out) {
  Cdr c(payload);
  out.header = c.ReadHeader();
  out.height = c.U32("height");
  out.width = c.U32("width");
  const std::uint32_t n = c.Count("fields", 13);  // a PointField takes >= 13 bytes
  out.fields.clear();
  for (std::uint32_t i = 0; i < n && c.ok(); ++i) {
    PointField f;
    f.name = c.String("fields.name");
    f.offset = c.U32("fields.offset");
    f.datatype = c.U8("fields.datatype");
    f.count = c.U32("fields.count");
    out.fields.push_back(std::move(f));
  }
  out.big_endian = c.Bool("is_bigendian");
  out.point_step = c.U32("point_step");
  out.row_step = c.U32("row_step");
  out.data = c.Bytes("data");
  out.dense = c.Bool("is_dense");
  return c.status();
}

Status DecodeCdr(std::span<const std::uint8_t> payload, CameraInfo& out) {
  Cdr c(payload);
  out.header = c.ReadHeader();
  out.height = c.U32("height");
  out.width = c.U32("width");
  out.distortion_model = c.String("distortion_model");
  const std::uint32_t n = c.Count("d", 8);
  out.D.resize(n);
  for (double& d : out.D) d = c.F64("d");
  for (double& k : out.K) k = c.F64("k");
  c.SkipF64(9 + 12, "r, p");
  return c.status();  // binning and roi are not used
}

Status DecodeCdr(std::span<const std::uint8_t> payload, const std::string& type, StampedPose& out) {
  Cdr c(payload);
  out.header = c.ReadHeader();
  out.child_frame_id.clear();
  if (type == "nav_msgs/Odometry") {
    out.child_frame_id = c.String("child_frame_id");
    out.pose = c.ReadPose("pose.pose");
  } else if (type == "geometry_msgs/PoseStamped" || type == "geometry_msgs/PoseWithCovarianceStamped") {
    out.pose = c.ReadPose("pose");
  } else if (type == "geometry_msgs/TransformStamped") {
    out.child_frame_id = c.String("child_frame_id");
    out.pose = c.ReadPose("transform");
  } else {
    return InvalidArgument("not a pose message type: " + type);
  }
  return c.status();
}

Status DecodeCdr(std::span<const std::uint8_t> payload, std::vector<StampedPose>& out) {
  Cdr c(payload);
  const std::uint32_t n = c.Count("transforms", 8 + 4 + 4 + 56);
  out.clear();
  for (std::uint32_t i = 0; i < n && c.ok(); ++i) {
    StampedPose t;
    t.header = c.ReadHeader();
    t.child_frame_id = c.String("transforms.child_frame_id");
    t.pose = c.ReadPose("transforms.transform");
    out.push_back(std::move(t));
  }
  return c.status();
}

}  // namespace vlma::bag
