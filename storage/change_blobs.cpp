#include "storage/change_blobs.h"

#include <zlib.h>

#include <algorithm>
#include <cmath>
#include <cstring>

namespace vlma {
namespace {

constexpr char kMagic[4] = {'V', 'C', 'M', '1'};
constexpr size_t kHeader = 12;
constexpr size_t kPointBytes = 3 * 4 + 2 * 4 + 4 + 3 + 1;
/// Larger maps are refused when decoding (a damaged header must not allocate gigabytes).
constexpr std::uint32_t kMaxPoints = 50'000'000;

template <class T>
void Put(std::vector<std::uint8_t>& out, T v) {
  std::uint8_t b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  out.insert(out.end(), b, b + sizeof(T));
}

template <class T>
T Get(const std::uint8_t* p) {
  T v;
  std::memcpy(&v, p, sizeof(T));
  return v;
}

std::int8_t Quantise(float v) { return static_cast<std::int8_t>(std::clamp(std::lround(v * 127.0f), -127l, 127l)); }

}  // namespace

std::vector<std::uint8_t> EncodeChangeMap(std::span<const changes::CorePoint> cores) {
  std::vector<std::uint8_t> raw;
  raw.reserve(cores.size() * kPointBytes);
  for (int axis = 0; axis < 3; ++axis) {
    for (const auto& c : cores) Put(raw, c.position[axis]);
  }
  for (const auto& c : cores) Put(raw, c.distance);
  for (const auto& c : cores) Put(raw, c.lod);
  for (const auto& c : cores) Put(raw, c.change_id);
  for (int axis = 0; axis < 3; ++axis) {
    for (const auto& c : cores) Put(raw, Quantise(c.normal[axis]));
  }
  for (const auto& c : cores) {
    Put(raw, static_cast<std::uint8_t>((c.open ? 1 : 0) | (c.from_target ? 2 : 0) | (c.significant ? 4 : 0)));
  }
  uLongf deflated = compressBound(static_cast<uLong>(raw.size()));
  std::vector<std::uint8_t> out(kHeader + deflated);
  // compress2 cannot fail on a buffer of compressBound bytes.
  compress2(out.data() + kHeader, &deflated, raw.data(), static_cast<uLong>(raw.size()), 6);
  out.resize(kHeader + deflated);
  std::memcpy(out.data(), kMagic, 4);
  const auto n = static_cast<std::uint32_t>(cores.size()), d = static_cast<std::uint32_t>(deflated);
  std::memcpy(out.data() + 4, &n, 4);
  std::memcpy(out.data() + 8, &d, 4);
  return out;
}

Result<std::vector<changes::CorePoint>> DecodeChangeMap(std::span<const std::uint8_t> bytes) {
  if (bytes.size() < kHeader) return DataLoss("change map blob truncated (" + std::to_string(bytes.size()) + " bytes)");
  if (std::memcmp(bytes.data(), kMagic, 4) != 0) return DataLoss("change map blob: wrong magic (not VCM1)");
  const auto n = Get<std::uint32_t>(bytes.data() + 4), d = Get<std::uint32_t>(bytes.data() + 8);
  if (n > kMaxPoints) return DataLoss("change map blob declares " + std::to_string(n) + " points (too many)");
  if (bytes.size() - kHeader != d) {
    return DataLoss("change map blob size mismatch: header declares " + std::to_string(d) + " deflated bytes, " +
                    std::to_string(bytes.size() - kHeader) + " present");
  }
  std::vector<std::uint8_t> raw(static_cast<size_t>(n) * kPointBytes);
  uLongf size = static_cast<uLongf>(raw.size());
  const int rc = uncompress(raw.data(), &size, bytes.data() + kHeader, d);
  if (rc != Z_OK || size != raw.size()) return DataLoss("change map blob: inflate failed or wrong size");
  std::vector<changes::CorePoint> cores(n);
  const std::uint8_t* p = raw.data();
  for (int axis = 0; axis < 3; ++axis) {
    for (auto& c : cores) c.position[axis] = Get<float>(p), p += 4;
  }
  for (auto& c : cores) c.distance = Get<float>(p), p += 4;
  for (auto& c : cores) c.lod = Get<float>(p), p += 4;
  for (auto& c : cores) c.change_id = Get<std::int32_t>(p), p += 4;
  for (int axis = 0; axis < 3; ++axis) {
    for (auto& c : cores) c.normal[axis] = static_cast<float>(Get<std::int8_t>(p++)) / 127.0f;
  }
  for (auto& c : cores) {
    const std::uint8_t f = *p++;
    c.open = f & 1;
    c.from_target = f & 2;
    c.significant = f & 4;
    c.registration_sigma = 0.0f;
    if (c.normal.squaredNorm() > 0) c.normal.normalize();
  }
  return cores;
}

}  // namespace vlma
