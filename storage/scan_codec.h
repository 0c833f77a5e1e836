#pragma once
/// Compact, checksummed encoding of one lidar scan (the archive's scan blobs).
///
/// Layout (little endian), 40-byte header then the zlib-compressed payload:
///   magic "VLSC" | u8 version (1) | u8 flags | u16 delta stride | u32 point count |
///   f64 step_m | f32 intensity_offset | f32 intensity_scale | u32 raw payload bytes |
///   u32 compressed payload bytes | u32 CRC-32 (of header bytes 0..35 and the compressed
///   payload, so a flipped bit anywhere is caught)
/// Raw payload: x, y, z columns of quantised coordinates q = round(c / step_m) (int16 when
/// every |q| <= 32767, else int32; flag kWide), each column optionally delta + zigzag coded
/// (flag kDelta: q[i] - q[i - stride], the stride chosen per scan, e.g. the ring count of a
/// firing-ordered scan, so neighbours on one ring are differenced) and byte-plane shuffled (flag kShuffle: all low bytes, then the next byte
/// plane, ...), then the intensity column if present (flag kIntensity; uint8, or uint16 with
/// flag kIntensity16): intensity = offset + q * scale.
/// Point order is preserved (delta coding relies on scan order for its gain).
///
/// Accuracy: every coordinate within step_m / 2 (plus float rounding); intensity within
/// scale / 2, exact when every intensity is an integer in [0, 2^bits - 1].
/// All functions are pure and thread-safe.

#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "core/status.h"
#include "io/pointcloud.h"

namespace vlma {

struct ScanCodecOptions {
  double step_m = 0.002;    ///< quantisation step of x, y, z, metres; in [1e-6, 1]
  int intensity_bits = 8;   ///< 8 or 16; ignored for clouds without intensity
  bool delta = true;        ///< delta + zigzag code the coordinate columns
  /// Delta to the point this many places earlier; 0 = automatic (the candidate among 1, 2,
  /// 4, 8, 16, 24, 32, 40, 64, 128 with the smallest deltas); in [0, 65535].
  int delta_stride = 0;
  bool shuffle = true;      ///< byte-plane shuffle before compression
  int zlib_level = 6;       ///< 0 (store) .. 9 (smallest)

  /// INVALID_ARGUMENT naming the first out-of-range field.
  Status Validate() const;
};

/// What a blob's header declares (cheap: no decompression).
struct ScanBlobInfo {
  std::uint32_t num_points = 0;
  double step_m = 0.0;
  bool wide = false;          ///< int32 coordinates (some |q| > 32767)
  bool has_intensity = false;
  int intensity_bits = 0;     ///< 0, 8 or 16
  bool delta = false;
  int delta_stride = 0;       ///< 0 without delta coding
  bool shuffle = false;
  size_t compressed_bytes = 0;
};

/// Encodes `cloud`. Points with a non-finite coordinate (or intensity) are dropped; their
/// number goes to `*dropped` if given. INVALID_ARGUMENT for invalid options, an intensity
/// vector whose length is neither 0 nor the number of points, more than 2^32 - 1 points, or
/// a coordinate beyond 2^31 - 1 steps.
Result<std::vector<std::uint8_t>> EncodeScan(const PointCloud& cloud, const ScanCodecOptions& options = {},
                                             size_t* dropped = nullptr);

/// Decodes a blob. DATA_LOSS with a message for truncation, bad magic, unknown version or
/// flags, CRC mismatch, or sizes that do not match the header; never crashes on garbage.
Result<PointCloud> DecodeScan(std::span<const std::uint8_t> blob);

/// Checks the header, sizes and CRC without decompressing (the archive's pre-write check).
/// Same errors as DecodeScan except a payload that is checksum-correct but fails to inflate.
Result<ScanBlobInfo> InspectScan(std::span<const std::uint8_t> blob);

}  // namespace vlma
