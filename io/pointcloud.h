#pragma once
/// Point clouds and their file formats: PCD (ascii, binary, binary_compressed), PLY
/// (ascii, binary little/big endian), KITTI .bin (float32 x y z intensity).
/// Readers never crash on damaged input: truncated, garbage or inconsistent files give
/// DATA_LOSS / INVALID_ARGUMENT naming the file and what is wrong. Non-finite points are
/// dropped by readers (counted in the optional `dropped` output).

#include <array>
#include <filesystem>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "core/status.h"

namespace vlma {

struct PointCloud {
  std::vector<Eigen::Vector3f> points;  ///< metres, in the sensor (lidar) frame unless stated
  std::vector<float> intensity;         ///< empty, or one value per point (sensor units)

  size_t size() const { return points.size(); }
  bool empty() const { return points.empty(); }
  bool has_intensity() const { return !intensity.empty(); }
};

enum class PcdEncoding { kAscii, kBinary, kBinaryCompressed };
enum class PlyEncoding { kAscii, kBinaryLittleEndian };

struct CloudReadInfo {
  size_t dropped_non_finite = 0;  ///< points skipped because a coordinate was NaN/inf
};

Result<PointCloud> ReadPcd(const std::filesystem::path& path, CloudReadInfo* info = nullptr);
Status WritePcd(const std::filesystem::path& path, const PointCloud& cloud,
                PcdEncoding encoding = PcdEncoding::kBinary);

Result<PointCloud> ReadPly(const std::filesystem::path& path, CloudReadInfo* info = nullptr);
Status WritePly(const std::filesystem::path& path, const PointCloud& cloud,
                PlyEncoding encoding = PlyEncoding::kBinaryLittleEndian,
                const std::vector<std::array<unsigned char, 3>>* colors = nullptr);

Result<PointCloud> ReadKittiBin(const std::filesystem::path& path, CloudReadInfo* info = nullptr);
Status WriteKittiBin(const std::filesystem::path& path, const PointCloud& cloud);

/// Dispatch on the extension (.pcd, .ply, .bin). INVALID_ARGUMENT for anything else.
Result<PointCloud> ReadPointCloud(const std::filesystem::path& path, CloudReadInfo* info = nullptr);
Status WritePointCloud(const std::filesystem::path& path, const PointCloud& cloud);

/// In-memory LZF (the compression of PCD binary_compressed). Decompress fails with
/// DATA_LOSS on corrupt input or when the output would not be exactly `expected_size`.
std::vector<unsigned char> LzfCompress(const unsigned char* data, size_t size);
Result<std::vector<unsigned char>> LzfDecompress(const unsigned char* data, size_t size,
                                                 size_t expected_size);

}  // namespace vlma
