#pragma once
/// Decoded bag messages -> session files: images (io/bag/bag.h Image, CompressedImage) to
/// image file bytes, PointCloud2 to lidar points, CameraInfo to camera intrinsics.
/// Errors are INVALID_ARGUMENT saying what is wrong with the message (the caller adds
/// topic and message). Thread safety: reentrant free functions.

#include <cstdint>
#include <string>
#include <vector>

#include "core/camera.h"
#include "io/bag/bag.h"

namespace vlma::bag {

struct ImageFile {
  std::string extension;            ///< ".png" or ".jpg"
  std::vector<std::uint8_t> bytes;  ///< the file
  int width = 0, height = 0;        ///< px
};

/// sensor_msgs/Image -> lossless PNG. Encodings: mono8, mono16 (scaled to 8 bit by 1/256),
/// rgb8, bgr8, rgba8, bgra8, 8UC1, 8UC3 and bayer_{rggb,bggr,gbrg,grbg}8 (demosaiced).
/// Refuses others, big-endian 16-bit data, and data shorter than height x step.
Result<ImageFile> EncodeImage(const Image& image);

/// sensor_msgs/CompressedImage: JPEG or PNG bytes kept as recorded (decoded once to check
/// them and to learn the size).
Result<ImageFile> CompressedImageFile(const CompressedImage& image);

/// Lidar points of a PointCloud2: x, y, z as float32 or float64 (other fields skipped at
/// their offsets; intensity kept when it is a numeric field), organized or not (row_step
/// honoured), non-finite points dropped and counted. Refuses big-endian clouds, missing
/// x/y/z, fields outside point_step, and data shorter than height x row_step (or
/// width x point_step per row).
struct CloudPoints {
  std::vector<float> xyzi;      ///< x, y, z, intensity per point (metres, sensor units)
  std::size_t non_finite = 0;   ///< points dropped for a NaN or infinite coordinate
};
Result<CloudPoints> ExtractPoints(const PointCloud2& cloud);

/// CameraInfo -> intrinsics: K's fx, fy, cx, cy; plumb_bob and rational_polynomial
/// (k1 k2 p1 p2 k3; non-zero k4..k6 refused) -> pinhole radtan; equidistant -> fisheye.
Result<CameraIntrinsics> IntrinsicsFrom(const CameraInfo& info);

}  // namespace vlma::bag
