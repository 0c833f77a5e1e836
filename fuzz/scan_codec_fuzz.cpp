// Scan blobs of the archive (storage/scan_codec.h), as read back from SQLite. The first byte
// picks the mode: the input as a blob; or the input as a 40-byte header followed by a raw
// payload that the target compresses, with the sizes and the CRC set so that the decoder's
// column decoding (delta, zigzag, shuffle, wide, intensity) is reached past the checksum.
#include <zlib.h>

#include <cstdint>
#include <cstring>
#include <span>
#include <vector>

#include "storage/scan_codec.h"

namespace {

constexpr std::size_t kHeaderBytes = 40;
constexpr std::size_t kCrcOffset = 36;

void PutU32(std::vector<std::uint8_t>& b, std::size_t at, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) b[at + i] = static_cast<std::uint8_t>(v >> (8 * i));
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size == 0) return 0;
  const std::span<const std::uint8_t> input(data + 1, size - 1);
  if ((data[0] & 1) == 0 || input.size() < kHeaderBytes) {
    (void)vlma::InspectScan(input);
    (void)vlma::DecodeScan(input);
    return 0;
  }
  const std::span<const std::uint8_t> raw = input.subspan(kHeaderBytes);
  uLongf packed_size = compressBound(raw.size());
  std::vector<std::uint8_t> blob(kHeaderBytes + packed_size);
  if (compress2(blob.data() + kHeaderBytes, &packed_size, raw.data(), raw.size(), 1) != Z_OK) return 0;
  blob.resize(kHeaderBytes + packed_size);
  std::memcpy(blob.data(), input.data(), kHeaderBytes);
  std::memcpy(blob.data(), "VLSC", 4);
  blob[4] = 1;  // version
  if ((data[0] & 2) == 0) PutU32(blob, 28, static_cast<std::uint32_t>(raw.size()));  // else as given
  PutU32(blob, 32, static_cast<std::uint32_t>(packed_size));
  uLong crc = crc32_z(0L, Z_NULL, 0);
  crc = crc32_z(crc, blob.data(), kCrcOffset);
  crc = crc32_z(crc, blob.data() + kHeaderBytes, packed_size);
  PutU32(blob, kCrcOffset, static_cast<std::uint32_t>(crc));
  (void)vlma::InspectScan(blob);
  (void)vlma::DecodeScan(blob);
  return 0;
}
