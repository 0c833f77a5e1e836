#include "io/bag/convert.h"

#include <cmath>
#include <cstring>
#include <map>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace vlma::bag {
namespace {

struct EncodingInfo {
  int cv_type;
  int conversion;  ///< cv::cvtColor code to BGR/gray, or -1 for none
};

const std::map<std::string, EncodingInfo>& Encodings() {
  // ROS's bayer_<pattern> names the top-left 2x2; OpenCV names the second row's pair
  // (cv_bridge's mapping): rggb -> BayerBG, bggr -> BayerRG, gbrg -> BayerGR, grbg -> BayerGB.
  static const std::map<std::string, EncodingInfo> kEncodings = {
      {"mono8", {CV_8UC1, -1}},   {"8UC1", {CV_8UC1, -1}},   {"mono16", {CV_16UC1, -1}},
      {"16UC1", {CV_16UC1, -1}},  {"bgr8", {CV_8UC3, -1}},   {"8UC3", {CV_8UC3, -1}},
      {"rgb8", {CV_8UC3, cv::COLOR_RGB2BGR}},                {"bgra8", {CV_8UC4, cv::COLOR_BGRA2BGR}},
      {"rgba8", {CV_8UC4, cv::COLOR_RGBA2BGR}},              {"bayer_rggb8", {CV_8UC1, cv::COLOR_BayerBG2BGR}},
      {"bayer_bggr8", {CV_8UC1, cv::COLOR_BayerRG2BGR}},     {"bayer_gbrg8", {CV_8UC1, cv::COLOR_BayerGR2BGR}},
      {"bayer_grbg8", {CV_8UC1, cv::COLOR_BayerGB2BGR}},
  };
  return kEncodings;
}

Result<ImageFile> Png(const cv::Mat& mat) {
  ImageFile f;
  f.extension = ".png";
  f.width = mat.cols;
  f.height = mat.rows;
  if (!cv::imencode(".png", mat, f.bytes, {cv::IMWRITE_PNG_COMPRESSION, 1})) return Internal("PNG encoding failed");
  return f;
}

/// Reads field `f` of the point at `p` as double (little-endian host).
double ReadField(const std::uint8_t* p, const PointField& f) {
  switch (f.datatype) {
    case PointField::kInt8: return static_cast<std::int8_t>(*p);
    case PointField::kUint8: return *p;
    case PointField::kInt16: { std::int16_t v; std::memcpy(&v, p, 2); return v; }
    case PointField::kUint16: { std::uint16_t v; std::memcpy(&v, p, 2); return v; }
    case PointField::kInt32: { std::int32_t v; std::memcpy(&v, p, 4); return v; }
    case PointField::kUint32: { std::uint32_t v; std::memcpy(&v, p, 4); return v; }
    case PointField::kFloat32: { float v; std::memcpy(&v, p, 4); return v; }
    case PointField::kFloat64: { double v; std::memcpy(&v, p, 8); return v; }
    default: return 0;
  }
}

std::size_t FieldBytes(std::uint8_t datatype) {
  static constexpr std::size_t kBytes[] = {0, 1, 1, 2, 2, 4, 4, 4, 8};
  return datatype < 9 ? kBytes[datatype] : 0;
}

}  // namespace

Result<ImageFile> EncodeImage(const Image& image) {
  const auto it = Encodings().find(image.encoding);
  if (it == Encodings().end()) {
    return InvalidArgument("unsupported image encoding '" + image.encoding +
                           "' (mono8, mono16, rgb8, bgr8, rgba8, bgra8, bayer_rggb8/bggr8/gbrg8/grbg8)");
  }
  const EncodingInfo info = it->second;
  if (image.width == 0 || image.height == 0 || image.width > 1 << 15 || image.height > 1 << 15) {
    return InvalidArgument("image of " + std::to_string(image.width) + " x " + std::to_string(image.height) + " px");
  }
  const std::size_t row = static_cast<std::size_t>(image.width) * CV_ELEM_SIZE(info.cv_type);
  if (image.step < row) {
    return InvalidArgument("step " + std::to_string(image.step) + " is less than width x pixel size = " + std::to_string(row));
  }
  const std::size_t need = static_cast<std::size_t>(image.step) * image.height;
  if (image.data.size() < need) {
    return InvalidArgument("image data has " + std::to_string(image.data.size()) + " bytes, height x step needs " +
                           std::to_string(need));
  }
  if (image.big_endian && CV_ELEM_SIZE1(info.cv_type) > 1) {
    return InvalidArgument("big-endian " + image.encoding + " images are not supported");
  }
  cv::Mat view(static_cast<int>(image.height), static_cast<int>(image.width), info.cv_type);
  if (image.step % CV_ELEM_SIZE1(info.cv_type) == 0) {
    view = cv::Mat(view.rows, view.cols, info.cv_type, const_cast<std::uint8_t*>(image.data.data()), image.step);
  } else {  // rows padded to an odd size: copy them out
    for (int r = 0; r < view.rows; ++r) std::memcpy(view.ptr(r), image.data.data() + static_cast<std::size_t>(r) * image.step, row);
  }
  cv::Mat out;
  if (CV_MAT_DEPTH(info.cv_type) == CV_16U) {
    view.convertTo(out, CV_8U, 1.0 / 256.0);
  } else if (info.conversion >= 0) {
    cv::cvtColor(view, out, info.conversion);
  } else {
    out = view;
  }
  return Png(out);
}

Result<ImageFile> CompressedImageFile(const CompressedImage& image) {
  if (image.data.empty()) return InvalidArgument("compressed image has no data");
  const std::vector<std::uint8_t>& d = image.data;
  ImageFile f;
  if (d.size() >= 3 && d[0] == 0xFF && d[1] == 0xD8 && d[2] == 0xFF) {
    f.extension = ".jpg";
  } else if (d.size() >= 8 && std::memcmp(d.data(), "\x89PNG\r\n\x1a\n", 8) == 0) {
    f.extension = ".png";
  } else {
    return InvalidArgument("compressed image (format '" + image.format + "') is neither JPEG nor PNG");
  }
  const cv::Mat decoded = cv::imdecode(cv::Mat(1, static_cast<int>(d.size()), CV_8UC1, const_cast<std::uint8_t*>(d.data())),
                                       cv::IMREAD_GRAYSCALE);
  if (decoded.empty()) return InvalidArgument("compressed image (format '" + image.format + "') does not decode");
  f.width = decoded.cols;
  f.height = decoded.rows;
  f.bytes = d;
  return f;
}

Result<CloudPoints> ExtractPoints(const PointCloud2& cloud) {
  if (cloud.big_endian) return InvalidArgument("big-endian PointCloud2 is not supported");
  const PointField* xyz[3] = {nullptr, nullptr, nullptr};
  const PointField* intensity = nullptr;
  for (const PointField& f : cloud.fields) {
    const std::size_t bytes = FieldBytes(f.datatype);
    if (bytes == 0) return InvalidArgument("field '" + f.name + "' has unknown datatype " + std::to_string(f.datatype));
    if (static_cast<std::uint64_t>(f.offset) + bytes * std::max<std::uint32_t>(1, f.count) > cloud.point_step) {
      return InvalidArgument("field '" + f.name + "' at offset " + std::to_string(f.offset) +
                             " does not fit in point_step " + std::to_string(cloud.point_step));
    }
    if (f.name == "x") xyz[0] = &f;
    if (f.name == "y") xyz[1] = &f;
    if (f.name == "z") xyz[2] = &f;
    if (f.name == "intensity" || (f.name == "i" && !intensity)) intensity = &f;
  }
  for (int a = 0; a < 3; ++a) {
    if (!xyz[a]) return InvalidArgument(std::string("PointCloud2 has no '") + "xyz"[a] + "' field");
    if (xyz[a]->datatype != PointField::kFloat32 && xyz[a]->datatype != PointField::kFloat64) {
      return InvalidArgument(std::string("field '") + "xyz"[a] + "' is not float32 or float64");
    }
  }
  const std::uint64_t row_bytes = static_cast<std::uint64_t>(cloud.width) * cloud.point_step;
  if (cloud.height > 1 && cloud.row_step < row_bytes) {
    return InvalidArgument("row_step " + std::to_string(cloud.row_step) + " is less than width x point_step = " +
                           std::to_string(row_bytes));
  }
  const std::uint64_t stride = cloud.height > 1 ? cloud.row_step : row_bytes;
  const std::uint64_t need = cloud.height == 0 ? 0 : stride * (cloud.height - 1) + row_bytes;
  if (cloud.data.size() < need) {
    return InvalidArgument("PointCloud2 data has " + std::to_string(cloud.data.size()) + " bytes, shorter than " +
                           std::to_string(cloud.width) + " x " + std::to_string(cloud.height) + " points of " +
                           std::to_string(cloud.point_step) + " bytes (" + std::to_string(need) + ")");
  }
  CloudPoints out;
  out.xyzi.reserve(static_cast<std::size_t>(cloud.width) * cloud.height * 4);
  for (std::uint32_t r = 0; r < cloud.height; ++r) {
    const std::uint8_t* row = cloud.data.data() + r * stride;
    for (std::uint32_t c = 0; c < cloud.width; ++c) {
      const std::uint8_t* p = row + static_cast<std::size_t>(c) * cloud.point_step;
      const double x = ReadField(p + xyz[0]->offset, *xyz[0]), y = ReadField(p + xyz[1]->offset, *xyz[1]),
                   z = ReadField(p + xyz[2]->offset, *xyz[2]);
      if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(z)) {
        ++out.non_finite;
        continue;
      }
      const double i = intensity ? ReadField(p + intensity->offset, *intensity) : 0.0;
      out.xyzi.insert(out.xyzi.end(), {static_cast<float>(x), static_cast<float>(y), static_cast<float>(z),
                                       std::isfinite(i) ? static_cast<float>(i) : 0.f});
    }
  }
  return out;
}

Result<CameraIntrinsics> IntrinsicsFrom(const CameraInfo& info) {
  CameraIntrinsics cam;
  cam.width = static_cast<int>(info.width);
  cam.height = static_cast<int>(info.height);
  const auto& K = info.K;
  cam.fx = K[0];
  cam.cx = K[2];
  cam.fy = K[4];
  cam.cy = K[5];
  if (std::abs(K[1]) > 1e-9 * std::abs(K[0])) return InvalidArgument("CameraInfo K has a skew term; not supported");
  const std::string& m = info.distortion_model;
  const std::vector<double>& D = info.D;
  if (m == "equidistant") {
    cam.model = CameraModel::kFisheye;
    if (D.size() != 4) return InvalidArgument("equidistant CameraInfo needs 4 coefficients in D, got " + std::to_string(D.size()));
    std::copy(D.begin(), D.end(), cam.distortion.begin());
  } else if (m == "plumb_bob" || m == "rational_polynomial" || (m.empty() && D.empty())) {
    cam.model = CameraModel::kPinhole;
    if (!D.empty() && D.size() < 4) {
      return InvalidArgument(m + " CameraInfo needs 4 or 5 coefficients in D, got " + std::to_string(D.size()));
    }
    for (std::size_t i = 5; i < D.size(); ++i) {
      if (D[i] != 0) return InvalidArgument(m + " coefficient D[" + std::to_string(i) + "] (k4..k6) is non-zero: not supported");
    }
    std::copy(D.begin(), D.begin() + static_cast<std::ptrdiff_t>(std::min<std::size_t>(D.size(), 5)), cam.distortion.begin());
  } else {
    return InvalidArgument("unsupported CameraInfo distortion_model '" + m +
                           "' (plumb_bob, rational_polynomial or equidistant)");
  }
  VLMA_RETURN_IF_ERROR(cam.Validate());
  return cam;
}

}  // namespace vlma::bag
