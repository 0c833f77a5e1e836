// PCD interoperability with PCL itself (Debian's libpcl-io), the format's reference
// implementation: every encoding PCL writes is read by io/pointcloud.h, and every encoding
// io/pointcloud.h writes is read by PCL, point for point. binary_compressed exercises LZF
// both ways (PCL carries its own LZF code; ours is liblzf).
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <random>
#include <string>

#include "io/pointcloud.h"

namespace vlma {
namespace {

namespace fs = std::filesystem;

fs::path TempPath(const std::string& name) {
  const fs::path dir = fs::temp_directory_path() / ("vlma_pcd_pcl_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  return dir / name;
}

/// A cloud with structure (LZF finds repeats) and noise, intensities included.
pcl::PointCloud<pcl::PointXYZI> PclCloud(size_t n) {
  std::mt19937 rng(7);
  std::normal_distribution<float> noise(0.0f, 0.01f);
  pcl::PointCloud<pcl::PointXYZI> c;
  for (size_t i = 0; i < n; ++i) {
    pcl::PointXYZI p;
    p.x = static_cast<float>(i % 100) * 0.05f + noise(rng);
    p.y = static_cast<float>(i / 100) * 0.05f;
    p.z = 1.5f + noise(rng);
    p.intensity = static_cast<float>(i % 7);
    c.push_back(p);
  }
  return c;
}

TEST(PcdWithPcl, OursReadsEveryEncodingPclWrites) {
  const auto cloud = PclCloud(5000);
  for (const char* encoding : {"ascii", "binary", "binary_compressed"}) {
    const fs::path file = TempPath(std::string("pcl_") + encoding + ".pcd");
    pcl::PCDWriter writer;
    const std::string e = encoding;
    const int rc = e == "ascii" ? writer.writeASCII(file.string(), cloud, 8)
                   : e == "binary" ? writer.writeBinary(file.string(), cloud)
                                   : writer.writeBinaryCompressed(file.string(), cloud);
    ASSERT_EQ(rc, 0) << encoding;
    auto read = ReadPcd(file);
    ASSERT_TRUE(read.ok()) << encoding << ": " << read.status().ToString();
    ASSERT_EQ(read->size(), cloud.size()) << encoding;
    ASSERT_TRUE(read->has_intensity()) << encoding;
    const float tol = e == "ascii" ? 1e-6f : 0.0f;
    for (size_t i = 0; i < cloud.size(); ++i) {
      ASSERT_NEAR(read->points[i].x(), cloud[i].x, tol) << encoding << " point " << i;
      ASSERT_NEAR(read->points[i].y(), cloud[i].y, tol) << encoding << " point " << i;
      ASSERT_NEAR(read->points[i].z(), cloud[i].z, tol) << encoding << " point " << i;
      ASSERT_EQ(read->intensity[i], cloud[i].intensity) << encoding << " point " << i;
    }
  }
}

TEST(PcdWithPcl, PclReadsEveryEncodingOursWrites) {
  const auto ref = PclCloud(5000);
  PointCloud ours;
  for (const auto& p : ref) {
    ours.points.emplace_back(p.x, p.y, p.z);
    ours.intensity.push_back(p.intensity);
  }
  for (PcdEncoding encoding : {PcdEncoding::kAscii, PcdEncoding::kBinary, PcdEncoding::kBinaryCompressed}) {
    const int k = static_cast<int>(encoding);
    const fs::path file = TempPath("ours_" + std::to_string(k) + ".pcd");
    ASSERT_TRUE(WritePcd(file, ours, encoding).ok());
    pcl::PointCloud<pcl::PointXYZI> read;
    ASSERT_EQ(pcl::io::loadPCDFile(file.string(), read), 0) << "encoding " << k;
    ASSERT_EQ(read.size(), ref.size());
    const float tol = encoding == PcdEncoding::kAscii ? 1e-6f : 0.0f;
    for (size_t i = 0; i < ref.size(); ++i) {
      ASSERT_NEAR(read[i].x, ref[i].x, tol) << "encoding " << k << " point " << i;
      ASSERT_NEAR(read[i].z, ref[i].z, tol) << "encoding " << k << " point " << i;
      ASSERT_EQ(read[i].intensity, ref[i].intensity) << "encoding " << k << " point " << i;
    }
  }
}

}  // namespace
}  // namespace vlma
