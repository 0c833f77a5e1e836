// Scan codec: round-trip accuracy, int16/int32 coordinates, intensity, non-finite points,
// compression figures for a realistic scan, and every kind of corruption.

#include "storage/scan_codec.h"

#include <cmath>
#include <cstdint>
#include <iostream>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <zlib.h>

#include "synthetic_scan.h"

namespace vlma {
namespace {

using storage_test::SyntheticLidarScan;

/// Max |decoded - original| over all coordinates (same order and size required).
double MaxCoordinateError(const PointCloud& a, const PointCloud& b) {
  double worst = 0.0;
  for (size_t i = 0; i < a.size(); ++i) {
    worst = std::max(worst, static_cast<double>((a.points[i] - b.points[i]).cwiseAbs().maxCoeff()));
  }
  return worst;
}

PointCloud RandomCloud(size_t n, double extent_m, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-extent_m, extent_m);
  PointCloud c;
  for (size_t i = 0; i < n; ++i) {
    c.points.emplace_back(static_cast<float>(u(rng)), static_cast<float>(u(rng)), static_cast<float>(u(rng)));
  }
  return c;
}

TEST(ScanCodec, RealisticScanRoundTripWithinHalfStepAndSize) {
  const PointCloud scan = SyntheticLidarScan(7);
  ASSERT_EQ(scan.size(), 24000u);
  const ScanCodecOptions options;
  auto blob = EncodeScan(scan, options);
  ASSERT_TRUE(blob.ok()) << blob.status().ToString();
  auto info = InspectScan(*blob);
  ASSERT_TRUE(info.ok()) << info.status().ToString();
  EXPECT_FALSE(info->wide);  // everything within +-65 m at 2 mm
  EXPECT_EQ(info->delta_stride, 16);  // firing order: the same ring is 16 points back
  EXPECT_TRUE(info->has_intensity);
  EXPECT_EQ(info->num_points, 24000u);

  auto decoded = DecodeScan(*blob);
  ASSERT_TRUE(decoded.ok()) << decoded.status().ToString();
  ASSERT_EQ(decoded->size(), scan.size());
  // Half a step plus float rounding of ~50 m coordinates.
  EXPECT_LE(MaxCoordinateError(scan, *decoded), options.step_m / 2 + 1e-5);
  ASSERT_EQ(decoded->intensity.size(), scan.size());
  for (size_t i = 0; i < scan.size(); ++i) ASSERT_EQ(decoded->intensity[i], scan.intensity[i]) << i;

  const double bytes_per_point = static_cast<double>(blob->size()) / static_cast<double>(scan.size());
  // float32 xyz + uint8 intensity would be 13 B/point; the codec must beat half of that.
  EXPECT_LT(bytes_per_point, 6.5);
  RecordProperty("bytes_per_scan", static_cast<int>(blob->size()));
  std::cout << "[scan codec] 24000-point scan: " << blob->size() << " bytes = " << bytes_per_point
            << " B/point (float32 xyz+i: 16 B/point)\n";
  struct Variant {
    const char* name;
    bool delta, shuffle;
    int stride, bits;
  };
  for (const Variant& v : {Variant{"delta (auto stride 16) + shuffle", true, true, 0, 8},
                           Variant{"delta stride 1 + shuffle", true, true, 1, 8},
                           Variant{"delta only", true, false, 0, 8}, Variant{"shuffle only", false, true, 0, 8},
                           Variant{"neither", false, false, 0, 8},
                           Variant{"delta + shuffle, 16-bit intensity", true, true, 0, 16}}) {
    ScanCodecOptions o;
    o.delta = v.delta;
    o.delta_stride = v.stride;
    o.shuffle = v.shuffle;
    o.intensity_bits = v.bits;
    auto b = EncodeScan(scan, o);
    ASSERT_TRUE(b.ok());
    auto d = DecodeScan(*b);
    ASSERT_TRUE(d.ok()) << v.name << ": " << d.status().ToString();
    EXPECT_LE(MaxCoordinateError(scan, *d), o.step_m / 2 + 1e-5) << v.name;
    std::cout << "[scan codec]   " << v.name << ": " << static_cast<double>(b->size()) / 24000.0 << " B/point\n";
  }
}

TEST(ScanCodec, StrideFollowsPointOrder) {
  // The same scan stored ring by ring: neighbours are adjacent, stride 1 wins.
  const PointCloud firing = SyntheticLidarScan(4, 16, 300);
  PointCloud by_ring;
  for (int r = 0; r < 16; ++r) {
    for (int a = 0; a < 300; ++a) by_ring.points.push_back(firing.points[static_cast<size_t>(a * 16 + r)]);
  }
  auto blob = EncodeScan(by_ring);
  ASSERT_TRUE(blob.ok());
  EXPECT_EQ(InspectScan(*blob)->delta_stride, 1);
  auto decoded = DecodeScan(*blob);
  ASSERT_TRUE(decoded.ok());
  EXPECT_LE(MaxCoordinateError(by_ring, *decoded), 0.001 + 1e-5);
  // A fixed stride larger than the cloud still round-trips (everything is "first").
  ScanCodecOptions fixed;
  fixed.delta_stride = 60000;
  auto big = EncodeScan(by_ring, fixed);
  ASSERT_TRUE(big.ok());
  EXPECT_EQ(InspectScan(*big)->delta_stride, 60000);
  EXPECT_LE(MaxCoordinateError(by_ring, *DecodeScan(*big)), 0.001 + 1e-5);
}

TEST(ScanCodec, CoarserStepAndNoIntensity) {
  PointCloud scan = SyntheticLidarScan(3);
  scan.intensity.clear();
  ScanCodecOptions options;
  options.step_m = 0.01;
  auto blob = EncodeScan(scan, options);
  ASSERT_TRUE(blob.ok());
  auto decoded = DecodeScan(*blob);
  ASSERT_TRUE(decoded.ok());
  EXPECT_FALSE(decoded->has_intensity());
  EXPECT_LE(MaxCoordinateError(scan, *decoded), 0.005 + 1e-5);
  EXPECT_GT(MaxCoordinateError(scan, *decoded), 0.002);  // the step really is coarser
}

TEST(ScanCodec, FarPointsSwitchToInt32) {
  PointCloud cloud = RandomCloud(2000, 200.0, 11);  // up to 100 000 steps
  auto blob = EncodeScan(cloud);
  ASSERT_TRUE(blob.ok());
  auto info = InspectScan(*blob);
  ASSERT_TRUE(info.ok());
  EXPECT_TRUE(info->wide);
  auto decoded = DecodeScan(*blob);
  ASSERT_TRUE(decoded.ok());
  EXPECT_LE(MaxCoordinateError(cloud, *decoded), 0.001 + 2e-5);

  // Exactly at the int16 limit stays narrow; one step beyond goes wide.
  PointCloud edge;
  edge.points = {Eigen::Vector3f(32767 * 0.002f, -32767 * 0.002f, 0.0f)};
  EXPECT_FALSE(InspectScan(*EncodeScan(edge))->wide);
  edge.points = {Eigen::Vector3f(32768 * 0.002f, 0.0f, 0.0f)};
  EXPECT_TRUE(InspectScan(*EncodeScan(edge))->wide);
  auto edge_decoded = DecodeScan(*EncodeScan(edge));
  ASSERT_TRUE(edge_decoded.ok());
  EXPECT_NEAR(edge_decoded->points[0].x(), 65.536, 1e-4);
}

TEST(ScanCodec, FractionalIntensityQuantisedWithinHalfScale) {
  PointCloud cloud = RandomCloud(1000, 20.0, 5);
  std::mt19937 rng(9);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  for (size_t i = 0; i < cloud.size(); ++i) cloud.intensity.push_back(u(rng));
  for (int bits : {8, 16}) {
    ScanCodecOptions options;
    options.intensity_bits = bits;
    auto blob = EncodeScan(cloud, options);
    ASSERT_TRUE(blob.ok());
    EXPECT_EQ(InspectScan(*blob)->intensity_bits, bits);
    auto decoded = DecodeScan(*blob);
    ASSERT_TRUE(decoded.ok());
    const double half_scale = 0.5 / (std::ldexp(1.0, bits) - 1.0);
    for (size_t i = 0; i < cloud.size(); ++i) {
      ASSERT_NEAR(decoded->intensity[i], cloud.intensity[i], half_scale + 1e-6) << "bits " << bits << " point " << i;
    }
  }
}

TEST(ScanCodec, NonFinitePointsAreDroppedAndCounted) {
  PointCloud cloud = RandomCloud(10, 5.0, 2);
  for (size_t i = 0; i < cloud.size(); ++i) cloud.intensity.push_back(static_cast<float>(i));
  cloud.points[2].x() = std::numeric_limits<float>::quiet_NaN();
  cloud.points[5].z() = std::numeric_limits<float>::infinity();
  cloud.intensity[7] = std::numeric_limits<float>::quiet_NaN();
  size_t dropped = 0;
  auto blob = EncodeScan(cloud, {}, &dropped);
  ASSERT_TRUE(blob.ok());
  EXPECT_EQ(dropped, 3u);
  auto decoded = DecodeScan(*blob);
  ASSERT_TRUE(decoded.ok());
  ASSERT_EQ(decoded->size(), 7u);
  const std::vector<float> kept = {0, 1, 3, 4, 6, 8, 9};
  for (size_t i = 0; i < kept.size(); ++i) {
    EXPECT_EQ(decoded->intensity[i], kept[i]);
    EXPECT_LE((decoded->points[i] - cloud.points[static_cast<size_t>(kept[i])]).cwiseAbs().maxCoeff(), 0.001f + 1e-6f);
  }
}

TEST(ScanCodec, EmptyCloudRoundTrips) {
  auto blob = EncodeScan(PointCloud{});
  ASSERT_TRUE(blob.ok());
  auto decoded = DecodeScan(*blob);
  ASSERT_TRUE(decoded.ok()) << decoded.status().ToString();
  EXPECT_TRUE(decoded->empty());
}

TEST(ScanCodec, InvalidInputIsRejected) {
  PointCloud cloud = RandomCloud(4, 1.0, 1);
  cloud.intensity = {1.0f, 2.0f};
  EXPECT_EQ(EncodeScan(cloud).status().code(), StatusCode::kInvalidArgument);
  cloud.intensity.clear();
  ScanCodecOptions bad;
  bad.step_m = 0.0;
  EXPECT_EQ(EncodeScan(cloud, bad).status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(EncodeScan(cloud, bad).status().message().find("step_m"), std::string::npos);
  bad = {};
  bad.intensity_bits = 12;
  EXPECT_EQ(EncodeScan(cloud, bad).status().code(), StatusCode::kInvalidArgument);
  bad = {};
  bad.delta_stride = -1;
  EXPECT_EQ(EncodeScan(cloud, bad).status().code(), StatusCode::kInvalidArgument);
  bad = {};
  bad.zlib_level = 10;
  EXPECT_EQ(EncodeScan(cloud, bad).status().code(), StatusCode::kInvalidArgument);
  cloud.points[1].x() = 1e7f;  // 5e9 steps of 2 mm
  EXPECT_EQ(EncodeScan(cloud).status().code(), StatusCode::kInvalidArgument);
}

/// Expects DATA_LOSS whose message contains `what`.
void ExpectDataLoss(const std::vector<std::uint8_t>& blob, const std::string& what, const std::string& label) {
  auto decoded = DecodeScan(blob);
  ASSERT_FALSE(decoded.ok()) << label;
  EXPECT_EQ(decoded.status().code(), StatusCode::kDataLoss) << label;
  EXPECT_NE(decoded.status().message().find(what), std::string::npos) << label << ": " << decoded.status().message();
  EXPECT_EQ(InspectScan(blob).status().code(), StatusCode::kDataLoss) << label;
}

TEST(ScanCodec, CorruptionIsDataLoss) {
  PointCloud cloud = SyntheticLidarScan(1, 4, 60);  // 240 points, small enough to flip every byte
  const std::vector<std::uint8_t> good = *EncodeScan(cloud);
  ASSERT_TRUE(DecodeScan(good).ok());

  ExpectDataLoss({}, "truncated", "empty");
  for (size_t n : {size_t{3}, size_t{39}, size_t{40}, good.size() / 2, good.size() - 1}) {
    ExpectDataLoss(std::vector<std::uint8_t>(good.begin(), good.begin() + static_cast<long>(n)),
                   n < 40 ? "truncated" : "size mismatch", "truncated to " + std::to_string(n));
  }
  std::vector<std::uint8_t> longer = good;
  longer.push_back(0);
  ExpectDataLoss(longer, "size mismatch", "trailing byte");

  std::vector<std::uint8_t> magic = good;
  magic[0] = 'X';
  ExpectDataLoss(magic, "magic", "bad magic");
  std::vector<std::uint8_t> version = good;
  version[4] = 9;
  ExpectDataLoss(version, "version", "bad version");

  // Any single flipped bit past the magic/version/size fields is caught by the CRC (or a
  // consistency check); nothing crashes.
  for (size_t i = 5; i < good.size(); ++i) {
    std::vector<std::uint8_t> bad = good;
    bad[i] ^= 0x10;
    auto decoded = DecodeScan(bad);
    ASSERT_FALSE(decoded.ok()) << "byte " << i;
    ASSERT_EQ(decoded.status().code(), StatusCode::kDataLoss) << "byte " << i;
  }
  std::vector<std::uint8_t> payload = good;
  payload[good.size() - 3] ^= 0xFF;
  ExpectDataLoss(payload, "CRC", "payload byte");
}

// fuzz/scan_codec_fuzz.cpp found it: a blob with a valid CRC whose header declares 4 GB of
// raw payload behind 30 compressed bytes made DecodeScan allocate it before inflating. Here
// 2^28 wide points (3 GiB) behind a 240-point payload: refused by DecodeScan and InspectScan.
TEST(ScanCodec, RawSizeBeyondWhatThePayloadCanInflateToIsDataLoss) {
  PointCloud cloud = SyntheticLidarScan(1, 4, 60);
  std::vector<std::uint8_t> blob = *EncodeScan(cloud);
  const auto put_u32 = [&blob](size_t at, std::uint32_t v) {
    for (int i = 0; i < 4; ++i) blob[at + i] = static_cast<std::uint8_t>(v >> (8 * i));
  };
  blob[5] = 1;  // flags: wide, no intensity, no delta
  blob[6] = blob[7] = 0;
  put_u32(8, 1u << 28);        // points
  put_u32(28, 12u << 28);      // raw bytes: 3 GiB, consistent with the point count
  const std::uint32_t crc = [&blob] {
    uLong c = crc32_z(0L, Z_NULL, 0);
    c = crc32_z(c, blob.data(), 36);
    return static_cast<std::uint32_t>(crc32_z(c, blob.data() + 40, blob.size() - 40));
  }();
  put_u32(36, crc);
  ExpectDataLoss(blob, "cannot inflate", "3 GiB declared");
  const auto info = InspectScan(blob);
  ASSERT_FALSE(info.ok());
  EXPECT_EQ(info.status().code(), StatusCode::kDataLoss);
}

}  // namespace
}  // namespace vlma
