#include "storage/scan_codec.h"

#include <zlib.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <limits>
#include <string>

#include "storage/bytes.h"

namespace vlma {
namespace {

using storage_internal::ByteReader;
using storage_internal::ByteWriter;

constexpr char kMagic[5] = "VLSC";
constexpr std::uint8_t kVersion = 1;
constexpr size_t kHeaderBytes = 40;
constexpr size_t kCrcOffset = 36;
constexpr std::uint64_t kMaxInflateRatio = 1032;   // deflate's limit (258-byte matches in ~2 bits)
constexpr std::uint64_t kInflateSlackBytes = 1024;  // zlib header, trailer, tiny streams  // the CRC covers header bytes [0, 36) and the payload

enum Flag : std::uint8_t {
  kWide = 1,
  kIntensity = 2,
  kIntensity16 = 4,
  kDelta = 8,
  kShuffle = 16,
};
constexpr std::uint8_t kKnownFlags = kWide | kIntensity | kIntensity16 | kDelta | kShuffle;

struct Header {
  std::uint8_t flags = 0;
  std::uint16_t stride = 0;  ///< delta stride (>= 1 with kDelta, else 0)
  std::uint32_t count = 0;
  double step_m = 0.0;
  float intensity_offset = 0.0f;
  float intensity_scale = 1.0f;
  std::uint32_t raw_bytes = 0;
  std::uint32_t compressed_bytes = 0;
};

size_t CoordBytes(std::uint8_t flags) { return (flags & kWide) ? 4 : 2; }
size_t IntensityBytes(std::uint8_t flags) {
  if (!(flags & kIntensity)) return 0;
  return (flags & kIntensity16) ? 2 : 1;
}

std::uint32_t Crc(std::span<const std::uint8_t> header, std::span<const std::uint8_t> payload) {
  uLong crc = crc32_z(0L, Z_NULL, 0);
  crc = crc32_z(crc, header.data(), header.size());
  crc = crc32_z(crc, payload.data(), payload.size());
  return static_cast<std::uint32_t>(crc);
}

// ---------------------------------------------------------------- columns

/// Quantised, finite points of a cloud (structure of arrays).
struct Quantised {
  std::vector<std::int64_t> axis[3];
  std::vector<double> intensity;
  bool wide = false;
};

Result<Quantised> Quantise(const PointCloud& cloud, double step, size_t* dropped) {
  Quantised q;
  const bool with_intensity = cloud.has_intensity();
  for (auto& a : q.axis) a.reserve(cloud.size());
  constexpr double kMaxSteps = static_cast<double>(std::numeric_limits<std::int32_t>::max());
  size_t skipped = 0;
  for (size_t i = 0; i < cloud.size(); ++i) {
    const Eigen::Vector3f& p = cloud.points[i];
    if (!p.allFinite() || (with_intensity && !std::isfinite(cloud.intensity[i]))) {
      ++skipped;
      continue;
    }
    for (int k = 0; k < 3; ++k) {
      const double s = std::round(static_cast<double>(p[k]) / step);
      if (std::abs(s) > kMaxSteps) {
        return InvalidArgument("EncodeScan: point " + std::to_string(i) + " coordinate " +
                               std::to_string(p[k]) + " m is beyond 2^31-1 steps of " +
                               std::to_string(step) + " m");
      }
      const auto v = static_cast<std::int64_t>(s);
      q.wide = q.wide || v > 32767 || v < -32767;
      q.axis[k].push_back(v);
    }
    if (with_intensity) q.intensity.push_back(cloud.intensity[i]);
  }
  if (dropped != nullptr) *dropped = skipped;
  return q;
}

/// Writes n values of `width` bytes: interleaved little endian, or byte planes.
template <class W>
void WriteColumn(const std::vector<W>& values, bool shuffle, std::vector<std::uint8_t>& out) {
  const size_t n = values.size();
  const size_t base = out.size();
  out.resize(base + n * sizeof(W));
  for (size_t i = 0; i < n; ++i) {
    for (size_t b = 0; b < sizeof(W); ++b) {
      const auto byte = static_cast<std::uint8_t>(values[i] >> (8 * b));
      out[base + (shuffle ? b * n + i : i * sizeof(W) + b)] = byte;
    }
  }
}

template <class W>
std::vector<W> ReadColumn(const std::uint8_t* in, size_t n, bool shuffle) {
  std::vector<W> values(n, 0);
  for (size_t i = 0; i < n; ++i) {
    W v = 0;
    for (size_t b = 0; b < sizeof(W); ++b) {
      v = static_cast<W>(v | static_cast<W>(in[shuffle ? b * n + i : i * sizeof(W) + b]) << (8 * b));
    }
    values[i] = v;
  }
  return values;
}

/// Modular delta (to the value `stride` places earlier; 0 before the first stride) +
/// zigzag in the width W (unsigned), so a wrap-around decodes exactly. stride 0 = raw.
template <class W>
std::vector<W> CodeAxis(const std::vector<std::int64_t>& q, size_t stride) {
  constexpr int kBits = 8 * sizeof(W);
  std::vector<W> out(q.size(), 0);
  for (size_t i = 0; i < q.size(); ++i) {
    const W v = static_cast<W>(static_cast<std::uint64_t>(q[i]));
    if (stride == 0) {
      out[i] = v;
      continue;
    }
    const W prev = i >= stride ? static_cast<W>(static_cast<std::uint64_t>(q[i - stride])) : W{0};
    const W d = static_cast<W>(v - prev);
    out[i] = static_cast<W>(static_cast<W>(d << 1) ^ static_cast<W>(0 - (d >> (kBits - 1))));
  }
  return out;
}

template <class W>
void DecodeAxis(std::vector<W>& values, size_t stride) {
  if (stride == 0) return;
  for (size_t i = 0; i < values.size(); ++i) {
    const W z = values[i];
    const W d = static_cast<W>(static_cast<W>(z >> 1) ^ static_cast<W>(0 - (z & 1)));
    values[i] = static_cast<W>((i >= stride ? values[i - stride] : W{0}) + d);
  }
}

/// Cost proxy of delta coding with `stride`: total bit length of the deltas.
std::uint64_t DeltaBits(const Quantised& q, size_t stride) {
  std::uint64_t bits = 0;
  for (const auto& axis : q.axis) {
    for (size_t i = stride; i < axis.size(); ++i) {
      const std::int64_t d = axis[i] - axis[i - stride];
      bits += static_cast<std::uint64_t>(std::bit_width(static_cast<std::uint64_t>(d < 0 ? -2 * d - 1 : 2 * d)));
    }
  }
  return bits;
}

/// The stride (among common lidar ring counts) whose deltas are smallest: the ring count
/// of an organised, firing-ordered scan, 1 for a scan stored ring by ring.
size_t ChooseStride(const Quantised& q) {
  size_t best = 1;
  std::uint64_t best_bits = DeltaBits(q, 1);
  for (size_t stride : {2, 4, 8, 16, 24, 32, 40, 64, 128}) {
    if (stride >= q.axis[0].size()) break;
    const std::uint64_t bits = DeltaBits(q, stride);
    if (bits < best_bits) {
      best = stride;
      best_bits = bits;
    }
  }
  return best;
}

template <class W>
float Dequantise(W v, double step) {
  using S = std::make_signed_t<W>;
  return static_cast<float>(static_cast<double>(static_cast<S>(v)) * step);
}

/// Intensity quantisation: exact for integers in [0, 2^bits-1], else linear min..max.
struct IntensityCode {
  float offset = 0.0f;
  float scale = 1.0f;
};

Result<IntensityCode> ChooseIntensityCode(const std::vector<double>& values, int bits) {
  const double max_q = std::ldexp(1.0, bits) - 1.0;
  IntensityCode code;
  if (values.empty()) return code;
  const auto [lo_it, hi_it] = std::minmax_element(values.begin(), values.end());
  const double lo = *lo_it, hi = *hi_it;
  const bool integral = std::all_of(values.begin(), values.end(),
                                    [](double v) { return v == std::round(v); });
  if (integral && lo >= 0.0 && hi <= max_q) return code;
  code.offset = static_cast<float>(lo);
  code.scale = hi > lo ? static_cast<float>((hi - lo) / max_q) : 1.0f;
  if (!std::isfinite(code.offset) || !std::isfinite(code.scale) || code.scale <= 0.0f) {
    return InvalidArgument("EncodeScan: intensity range [" + std::to_string(lo) + ", " +
                           std::to_string(hi) + "] cannot be quantised");
  }
  return code;
}

template <class W>
std::vector<W> QuantiseIntensity(const std::vector<double>& values, const IntensityCode& code) {
  const double max_q = static_cast<double>(std::numeric_limits<W>::max());
  std::vector<W> out(values.size(), 0);
  for (size_t i = 0; i < values.size(); ++i) {
    const double q = std::round((values[i] - code.offset) / code.scale);
    out[i] = static_cast<W>(std::clamp(q, 0.0, max_q));
  }
  return out;
}

template <class W>
void AppendAxes(const Quantised& q, size_t stride, bool shuffle, std::vector<std::uint8_t>& raw) {
  for (const auto& axis : q.axis) WriteColumn(CodeAxis<W>(axis, stride), shuffle, raw);
}

template <class W>
void ReadAxes(const std::uint8_t* in, const Header& h, PointCloud& cloud) {
  const size_t n = h.count;
  const bool shuffle = (h.flags & kShuffle) != 0;
  cloud.points.assign(n, Eigen::Vector3f::Zero());
  for (int k = 0; k < 3; ++k) {
    std::vector<W> values = ReadColumn<W>(in + k * n * sizeof(W), n, shuffle);
    DecodeAxis(values, (h.flags & kDelta) ? h.stride : 0);
    for (size_t i = 0; i < n; ++i) cloud.points[i][k] = Dequantise(values[i], h.step_m);
  }
}

template <class W>
void ReadIntensity(const std::uint8_t* in, const Header& h, PointCloud& cloud) {
  const std::vector<W> values = ReadColumn<W>(in, h.count, (h.flags & kShuffle) != 0);
  cloud.intensity.resize(values.size());
  for (size_t i = 0; i < values.size(); ++i) {
    cloud.intensity[i] = static_cast<float>(static_cast<double>(h.intensity_offset) +
                                            static_cast<double>(values[i]) * h.intensity_scale);
  }
}

// ---------------------------------------------------------------- header

std::vector<std::uint8_t> WriteHeader(const Header& h) {
  ByteWriter w(kHeaderBytes);
  w.Magic(kMagic);
  w.U8(kVersion);
  w.U8(h.flags);
  w.U16(h.stride);
  w.U32(h.count);
  w.F64(h.step_m);
  w.F32(h.intensity_offset);
  w.F32(h.intensity_scale);
  w.U32(h.raw_bytes);
  w.U32(h.compressed_bytes);
  return w.Take();
}

Result<Header> ParseHeader(std::span<const std::uint8_t> blob) {
  if (blob.size() < kHeaderBytes) {
    return DataLoss("scan blob truncated: " + std::to_string(blob.size()) + " bytes, the header alone is " +
                    std::to_string(kHeaderBytes));
  }
  ByteReader r(blob);
  if (!r.Magic(kMagic)) return DataLoss("scan blob: bad magic (not an encoded scan)");
  const std::uint8_t version = r.U8();
  if (version != kVersion) return DataLoss("scan blob: unknown version " + std::to_string(version));
  Header h;
  h.flags = r.U8();
  h.stride = r.U16();
  h.count = r.U32();
  h.step_m = r.F64();
  h.intensity_offset = r.F32();
  h.intensity_scale = r.F32();
  h.raw_bytes = r.U32();
  h.compressed_bytes = r.U32();
  const std::uint32_t stored_crc = r.U32();
  if ((h.flags & ~kKnownFlags) != 0 || ((h.flags & kIntensity16) && !(h.flags & kIntensity))) {
    return DataLoss("scan blob: unknown flags " + std::to_string(h.flags));
  }
  if (((h.flags & kDelta) != 0) != (h.stride != 0)) {
    return DataLoss("scan blob: delta stride " + std::to_string(h.stride) + " does not match the flags");
  }
  if (blob.size() - kHeaderBytes != h.compressed_bytes) {
    return DataLoss("scan blob size mismatch: header declares " + std::to_string(h.compressed_bytes) +
                    " payload bytes, blob has " + std::to_string(blob.size() - kHeaderBytes) +
                    (blob.size() - kHeaderBytes < h.compressed_bytes ? " (truncated)" : ""));
  }
  if (Crc(blob.first(kCrcOffset), blob.subspan(kHeaderBytes)) != stored_crc) {
    return DataLoss("scan blob: CRC mismatch (corrupt data)");
  }
  const std::uint64_t expected_raw =
      static_cast<std::uint64_t>(h.count) * (3 * CoordBytes(h.flags) + IntensityBytes(h.flags));
  if (expected_raw != h.raw_bytes) {
    return DataLoss("scan blob size mismatch: " + std::to_string(h.count) + " points need " +
                    std::to_string(expected_raw) + " raw bytes, header declares " + std::to_string(h.raw_bytes));
  }
  // Deflate expands at most ~1032:1, so a header whose raw size its payload cannot reach is
  // refused before the raw buffer is allocated (found by fuzz/scan_codec_fuzz.cpp: 70 bytes
  // declaring 4 GB).
  if (h.raw_bytes > kMaxInflateRatio * std::uint64_t{h.compressed_bytes} + kInflateSlackBytes) {
    return DataLoss("scan blob size mismatch: " + std::to_string(h.compressed_bytes) +
                    " compressed bytes cannot inflate to the declared " + std::to_string(h.raw_bytes));
  }
  if (!std::isfinite(h.step_m) || h.step_m <= 0.0 || !std::isfinite(h.intensity_offset) ||
      !std::isfinite(h.intensity_scale)) {
    return DataLoss("scan blob: invalid step or intensity scale in the header");
  }
  return h;
}

}  // namespace

Status ScanCodecOptions::Validate() const {
  if (!(step_m >= 1e-6 && step_m <= 1.0)) {
    return InvalidArgument("ScanCodecOptions.step_m must be in [1e-6, 1] m, got " + std::to_string(step_m));
  }
  if (intensity_bits != 8 && intensity_bits != 16) {
    return InvalidArgument("ScanCodecOptions.intensity_bits must be 8 or 16, got " +
                           std::to_string(intensity_bits));
  }
  if (delta_stride < 0 || delta_stride > 65535) {
    return InvalidArgument("ScanCodecOptions.delta_stride must be in [0, 65535], got " + std::to_string(delta_stride));
  }
  if (zlib_level < 0 || zlib_level > 9) {
    return InvalidArgument("ScanCodecOptions.zlib_level must be in [0, 9], got " + std::to_string(zlib_level));
  }
  return Status::Ok();
}

Result<std::vector<std::uint8_t>> EncodeScan(const PointCloud& cloud, const ScanCodecOptions& options,
                                             size_t* dropped) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  if (cloud.has_intensity() && cloud.intensity.size() != cloud.points.size()) {
    return InvalidArgument("EncodeScan: " + std::to_string(cloud.intensity.size()) + " intensities for " +
                           std::to_string(cloud.points.size()) + " points");
  }
  VLMA_ASSIGN_OR_RETURN(const Quantised q, Quantise(cloud, options.step_m, dropped));
  const size_t n = q.axis[0].size();
  Header h;
  h.count = static_cast<std::uint32_t>(n);
  h.step_m = options.step_m;
  h.flags = static_cast<std::uint8_t>((q.wide ? kWide : 0) | (options.delta ? kDelta : 0) |
                                      (options.shuffle ? kShuffle : 0));
  if (cloud.has_intensity()) {
    h.flags |= kIntensity | (options.intensity_bits == 16 ? kIntensity16 : 0);
  }
  const std::uint64_t raw_size = static_cast<std::uint64_t>(n) * (3 * CoordBytes(h.flags) + IntensityBytes(h.flags));
  if (n > std::numeric_limits<std::uint32_t>::max() || raw_size > std::numeric_limits<std::uint32_t>::max()) {
    return InvalidArgument("EncodeScan: " + std::to_string(n) + " points do not fit one scan blob");
  }
  std::vector<std::uint8_t> raw;
  raw.reserve(raw_size);
  if (options.delta) {
    h.stride = static_cast<std::uint16_t>(options.delta_stride > 0 ? static_cast<size_t>(options.delta_stride)
                                                                   : ChooseStride(q));
  }
  if (q.wide) {
    AppendAxes<std::uint32_t>(q, h.stride, options.shuffle, raw);
  } else {
    AppendAxes<std::uint16_t>(q, h.stride, options.shuffle, raw);
  }
  if (cloud.has_intensity()) {
    VLMA_ASSIGN_OR_RETURN(const IntensityCode code, ChooseIntensityCode(q.intensity, options.intensity_bits));
    h.intensity_offset = code.offset;
    h.intensity_scale = code.scale;
    if (options.intensity_bits == 16) {
      WriteColumn(QuantiseIntensity<std::uint16_t>(q.intensity, code), options.shuffle, raw);
    } else {
      WriteColumn(QuantiseIntensity<std::uint8_t>(q.intensity, code), false, raw);
    }
  }
  h.raw_bytes = static_cast<std::uint32_t>(raw.size());

  uLongf compressed_size = compressBound(static_cast<uLong>(raw.size()));
  std::vector<std::uint8_t> blob(kHeaderBytes + compressed_size);
  const int rc = compress2(blob.data() + kHeaderBytes, &compressed_size, raw.data(),
                           static_cast<uLong>(raw.size()), options.zlib_level);
  if (rc != Z_OK) return Internal("EncodeScan: zlib compress2 failed with code " + std::to_string(rc));
  if (compressed_size > std::numeric_limits<std::uint32_t>::max()) {
    return InvalidArgument("EncodeScan: compressed scan exceeds 4 GiB");
  }
  blob.resize(kHeaderBytes + compressed_size);
  h.compressed_bytes = static_cast<std::uint32_t>(compressed_size);
  const std::vector<std::uint8_t> header = WriteHeader(h);
  std::copy(header.begin(), header.end(), blob.begin());
  const std::uint32_t crc = Crc(std::span<const std::uint8_t>(blob).first(kCrcOffset),
                                std::span<const std::uint8_t>(blob).subspan(kHeaderBytes));
  for (size_t i = 0; i < 4; ++i) blob[kCrcOffset + i] = static_cast<std::uint8_t>(crc >> (8 * i));
  return blob;
}

Result<ScanBlobInfo> InspectScan(std::span<const std::uint8_t> blob) {
  VLMA_ASSIGN_OR_RETURN(const Header h, ParseHeader(blob));
  ScanBlobInfo info;
  info.num_points = h.count;
  info.step_m = h.step_m;
  info.wide = (h.flags & kWide) != 0;
  info.has_intensity = (h.flags & kIntensity) != 0;
  info.intensity_bits = static_cast<int>(8 * IntensityBytes(h.flags));
  info.delta = (h.flags & kDelta) != 0;
  info.delta_stride = h.stride;
  info.shuffle = (h.flags & kShuffle) != 0;
  info.compressed_bytes = h.compressed_bytes;
  return info;
}

Result<PointCloud> DecodeScan(std::span<const std::uint8_t> blob) {
  VLMA_ASSIGN_OR_RETURN(const Header h, ParseHeader(blob));
  if (h.count == 0) return PointCloud{};
  std::vector<std::uint8_t> raw(h.raw_bytes);
  uLongf raw_size = h.raw_bytes;
  const int rc = uncompress(raw.data(), &raw_size, blob.data() + kHeaderBytes, h.compressed_bytes);
  if (rc != Z_OK || raw_size != h.raw_bytes) {
    return DataLoss("scan blob: payload does not inflate to the declared " + std::to_string(h.raw_bytes) +
                    " bytes (zlib code " + std::to_string(rc) + ")");
  }
  PointCloud cloud;
  if (h.flags & kWide) {
    ReadAxes<std::uint32_t>(raw.data(), h, cloud);
  } else {
    ReadAxes<std::uint16_t>(raw.data(), h, cloud);
  }
  const std::uint8_t* intensity = raw.data() + 3 * CoordBytes(h.flags) * h.count;
  if (IntensityBytes(h.flags) == 2) {
    ReadIntensity<std::uint16_t>(intensity, h, cloud);
  } else if (IntensityBytes(h.flags) == 1) {
    ReadIntensity<std::uint8_t>(intensity, h, cloud);
  }
  return cloud;
}

}  // namespace vlma
