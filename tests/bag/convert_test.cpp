// Message conversions of the bag import (io/bag/convert.h), the CDR decoders' bounds checks
// (io/bag/cdr.h) and tf chains (io/bag/tf.h), on hand-made messages.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <opencv2/imgcodecs.hpp>

#include "core/se3.h"
#include "io/bag/cdr.h"
#include "io/bag/convert.h"
#include "io/bag/tf.h"

namespace vlma::bag {
namespace {

cv::Mat Decode(const ImageFile& f) {
  return cv::imdecode(cv::Mat(1, static_cast<int>(f.bytes.size()), CV_8UC1, const_cast<std::uint8_t*>(f.bytes.data())),
                      cv::IMREAD_UNCHANGED);
}

Image MakeImage(const std::string& encoding, int channels, int bytes_per_channel) {
  Image im;
  im.width = 4;
  im.height = 2;
  im.encoding = encoding;
  im.step = im.width * channels * bytes_per_channel + 3;  // padded rows
  im.data.assign(im.step * im.height, 0);
  for (std::uint32_t r = 0; r < im.height; ++r) {
    for (std::uint32_t c = 0; c < im.width * channels * bytes_per_channel; ++c) im.data[r * im.step + c] = static_cast<std::uint8_t>(10 * r + c);
  }
  return im;
}

TEST(ConvertImage, EncodingsToLosslessPng) {
  const Image rgb = MakeImage("rgb8", 3, 1);
  auto f = EncodeImage(rgb);
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_EQ(f->extension, ".png");
  cv::Mat m = Decode(*f);
  ASSERT_EQ(m.type(), CV_8UC3);
  EXPECT_EQ(m.at<cv::Vec3b>(1, 0), cv::Vec3b(12, 11, 10));  // RGB -> BGR, the row padding skipped
  m = Decode(*EncodeImage(MakeImage("bgra8", 4, 1)));
  EXPECT_EQ(m.at<cv::Vec3b>(0, 1), cv::Vec3b(4, 5, 6));
  m = Decode(*EncodeImage(MakeImage("mono8", 1, 1)));
  EXPECT_EQ(m.type(), CV_8UC1);
  EXPECT_EQ(m.at<std::uint8_t>(1, 2), 12);
  Image mono16 = MakeImage("mono16", 1, 2);
  mono16.data[0] = 0x00, mono16.data[1] = 0x80;  // 32768 little-endian -> 128
  m = Decode(*EncodeImage(mono16));
  EXPECT_EQ(m.type(), CV_8UC1);
  EXPECT_EQ(m.at<std::uint8_t>(0, 0), 128);
  for (const char* bayer : {"bayer_rggb8", "bayer_bggr8", "bayer_gbrg8", "bayer_grbg8"}) {
    auto b = EncodeImage(MakeImage(bayer, 1, 1));
    ASSERT_TRUE(b.ok()) << bayer;
    EXPECT_EQ(Decode(*b).type(), CV_8UC3) << bayer;
  }
}

TEST(ConvertImage, RefusalsSayWhy) {
  Image bad = MakeImage("yuv422", 2, 1);
  EXPECT_NE(EncodeImage(bad).status().message().find("unsupported image encoding 'yuv422'"), std::string::npos);
  Image shortdata = MakeImage("rgb8", 3, 1);
  shortdata.data.resize(10);
  EXPECT_NE(EncodeImage(shortdata).status().message().find("height x step needs"), std::string::npos);
  Image be = MakeImage("mono16", 1, 2);
  be.big_endian = true;
  EXPECT_NE(EncodeImage(be).status().message().find("big-endian"), std::string::npos);
  CompressedImage junk;
  junk.data = {1, 2, 3, 4};
  EXPECT_NE(CompressedImageFile(junk).status().message().find("neither JPEG nor PNG"), std::string::npos);
}

PointCloud2 Cloud(std::uint8_t xyz_type, std::uint32_t height, std::uint32_t width, std::uint32_t row_pad) {
  PointCloud2 c;
  const std::uint32_t s = xyz_type == PointField::kFloat64 ? 8 : 4;
  c.fields = {{"x", 0, xyz_type, 1}, {"y", s, xyz_type, 1}, {"z", 2 * s, xyz_type, 1},
              {"ring", 3 * s, PointField::kUint16, 1}, {"intensity", 3 * s + 4, PointField::kFloat32, 1}};
  c.point_step = 3 * s + 12;
  c.height = height;
  c.width = width;
  c.row_step = width * c.point_step + row_pad;
  c.data.assign(static_cast<std::size_t>(c.row_step) * height, 0);
  for (std::uint32_t r = 0; r < height; ++r) {
    for (std::uint32_t i = 0; i < width; ++i) {
      std::uint8_t* p = c.data.data() + r * c.row_step + i * c.point_step;
      const double v[3] = {r + 0.5, static_cast<double>(i), (r == 1 && i == 1) ? NAN : -1.0};
      for (int a = 0; a < 3; ++a) {
        if (s == 8) std::memcpy(p + a * 8, &v[a], 8);
        else { const float f = static_cast<float>(v[a]); std::memcpy(p + a * 4, &f, 4); }
      }
      const float intensity = 7;
      std::memcpy(p + 3 * s + 4, &intensity, 4);
    }
  }
  return c;
}

TEST(ConvertCloud, LayoutsOrganizedNanAndFloat64) {
  for (const std::uint8_t type : {PointField::kFloat32, PointField::kFloat64}) {
    auto pts = ExtractPoints(Cloud(type, 2, 3, 5));
    ASSERT_TRUE(pts.ok()) << pts.status().ToString();
    EXPECT_EQ(pts->non_finite, 1u);
    ASSERT_EQ(pts->xyzi.size(), 5u * 4);
    EXPECT_EQ(pts->xyzi[0], 0.5f);
    EXPECT_EQ(pts->xyzi[3], 7.f);
    EXPECT_EQ(pts->xyzi[3 * 4], 1.5f);  // second row, after the 5 bytes of row padding
  }
}

TEST(ConvertCloud, RefusalsSayWhy) {
  PointCloud2 c = Cloud(PointField::kFloat32, 1, 4, 0);
  c.data.resize(c.data.size() - 1);
  EXPECT_NE(ExtractPoints(c).status().message().find("shorter than 4 x 1 points"), std::string::npos);
  c = Cloud(PointField::kFloat32, 1, 4, 0);
  c.big_endian = true;
  EXPECT_NE(ExtractPoints(c).status().message().find("big-endian"), std::string::npos);
  c = Cloud(PointField::kFloat32, 1, 4, 0);
  c.fields[2].name = "w";
  EXPECT_NE(ExtractPoints(c).status().message().find("no 'z' field"), std::string::npos);
  c = Cloud(PointField::kFloat32, 1, 4, 0);
  c.fields[4].offset = 200;
  EXPECT_NE(ExtractPoints(c).status().message().find("does not fit in point_step"), std::string::npos);
  c = Cloud(PointField::kFloat32, 1, 4, 0);
  c.fields[0].datatype = PointField::kInt16;
  EXPECT_NE(ExtractPoints(c).status().message().find("not float32 or float64"), std::string::npos);
}

TEST(ConvertCameraInfo, Models) {
  CameraInfo info;
  info.width = 640;
  info.height = 480;
  info.K = {400, 0, 320, 0, 410, 240, 0, 0, 1};
  info.distortion_model = "plumb_bob";
  info.D = {0.1, -0.05, 0.001, 0.002, 0.01};
  auto cam = IntrinsicsFrom(info);
  ASSERT_TRUE(cam.ok()) << cam.status().ToString();
  EXPECT_EQ(cam->model, CameraModel::kPinhole);
  EXPECT_EQ(cam->fy, 410);
  EXPECT_EQ(cam->distortion[4], 0.01);
  info.distortion_model = "rational_polynomial";
  info.D = {0.1, -0.05, 0.001, 0.002, 0.01, 0, 0, 0};
  EXPECT_TRUE(IntrinsicsFrom(info).ok());
  info.D[6] = 0.3;
  EXPECT_NE(IntrinsicsFrom(info).status().message().find("D[6] (k4..k6) is non-zero"), std::string::npos);
  info.distortion_model = "equidistant";
  info.D = {0.1, 0.01, 0.001, 0.0001};
  cam = IntrinsicsFrom(info);
  ASSERT_TRUE(cam.ok());
  EXPECT_EQ(cam->model, CameraModel::kFisheye);
  info.distortion_model = "fov";
  EXPECT_NE(IntrinsicsFrom(info).status().message().find("unsupported CameraInfo distortion_model 'fov'"), std::string::npos);
}

/// CDR of a sensor_msgs/CompressedImage, little-endian, by hand.
std::vector<std::uint8_t> CompressedCdr(std::uint32_t data_len, std::size_t actual) {
  std::vector<std::uint8_t> b = {0, 1, 0, 0};
  auto u32 = [&](std::uint32_t v) {
    while ((b.size() - 4) % 4) b.push_back(0);
    for (int i = 0; i < 4; ++i) b.push_back(static_cast<std::uint8_t>(v >> (8 * i)));
  };
  u32(12), u32(500);        // stamp
  u32(4), b.insert(b.end(), {'c', 'a', 'm', 0});  // frame_id
  u32(5), b.insert(b.end(), {'j', 'p', 'e', 'g', 0});
  u32(data_len);
  b.insert(b.end(), actual, 0xAB);
  return b;
}

TEST(Cdr, DecodesAndBoundsEveryLength) {
  CompressedImage m;
  ASSERT_TRUE(DecodeCdr(CompressedCdr(3, 3), m).ok());
  EXPECT_EQ(m.header.stamp, 12'000'000'500);
  EXPECT_EQ(m.header.frame_id, "cam");
  EXPECT_EQ(m.format, "jpeg");
  EXPECT_EQ(m.data.size(), 3u);
  const Status s = DecodeCdr(CompressedCdr(1000, 3), m);
  EXPECT_NE(s.message().find("ends inside field 'data'"), std::string::npos) << s.message();
  EXPECT_NE(s.message().find("needs 1000 bytes"), std::string::npos) << s.message();
  const std::vector<std::uint8_t> good = CompressedCdr(3, 3);
  for (std::size_t cut = 0; cut < good.size(); ++cut) {
    EXPECT_FALSE(DecodeCdr(std::span<const std::uint8_t>(good.data(), cut), m).ok()) << cut;
  }
  std::vector<std::uint8_t> pl = good;
  pl[1] = 3;  // PL_CDR_LE
  EXPECT_NE(DecodeCdr(pl, m).message().find("unsupported encapsulation"), std::string::npos);
}

StampedPose Edge(const std::string& parent, const std::string& child, TimeNs t, const Pose& T) {
  StampedPose p;
  p.header = {t, parent};
  p.child_frame_id = child;
  p.pose = T;
  return p;
}

TEST(Tf, ChainsStaticAndDynamicEdges) {
  TfBuffer tf;
  const Pose T_base_lidar = MakePose(Eigen::Vector3d(0.3, 0, 0.2), 0, 0, 0.1);
  const Pose T_base_cam = MakePose(Eigen::Vector3d(0.4, 0.1, 0), -1.2, 0.1, 0);
  tf.Add(Edge("base", "lidar", 0, T_base_lidar), true);
  tf.Add(Edge("base", "camera", 0, T_base_cam), true);
  tf.Add(Edge("odom", "base", 2'000'000'000, MakePose(Eigen::Vector3d(2, 0, 0), 0, 0, 0)), false);
  tf.Add(Edge("odom", "base", 1'000'000'000, MakePose(Eigen::Vector3d(1, 0, 0), 0, 0, 0)), false);
  tf.Finish();
  auto T = tf.Lookup("lidar", "camera", 0);
  ASSERT_TRUE(T.ok()) << T.status().ToString();
  EXPECT_TRUE(T->isApprox(T_base_lidar.inverse() * T_base_cam, 1e-12));
  auto W = tf.Lookup("odom", "lidar", 1'500'000'000);  // interpolated, out-of-order samples sorted
  ASSERT_TRUE(W.ok()) << W.status().ToString();
  EXPECT_NEAR(W->translation().x(), 1.5 + 0.3, 1e-12);
  EXPECT_EQ(tf.Root("camera"), "odom");
  EXPECT_EQ(tf.Lookup("odom", "lidar", 3'000'000'000).status().code(), StatusCode::kOutOfRange);
  EXPECT_NE(tf.Lookup("lidar", "gps", 0).status().message().find("no tf chain joins frame 'gps' and frame 'lidar'"),
            std::string::npos);
}

}  // namespace
}  // namespace vlma::bag
