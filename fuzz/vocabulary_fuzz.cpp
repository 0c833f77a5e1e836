// Vocabulary files (align/vocabulary.h Deserialize), as vlma-server and the offline CLI load
// them. With the first byte odd the target writes the trailing CRC-32 (zlib's polynomial,
// as the format) so the node and word tables behind the checksum are reached.
#include <zlib.h>

#include <cstdint>
#include <span>
#include <vector>

#include "align/vocabulary.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size == 0) return 0;
  std::vector<std::uint8_t> bytes(data + 1, data + size);
  if ((data[0] & 1) != 0 && bytes.size() >= 4) {
    const uLong crc = crc32_z(crc32_z(0L, Z_NULL, 0), bytes.data(), bytes.size() - 4);
    for (int i = 0; i < 4; ++i) bytes[bytes.size() - 4 + i] = static_cast<std::uint8_t>(crc >> (8 * i));
  }
  const auto vocabulary = vlma::Vocabulary::Deserialize(bytes);
  if (vocabulary.ok()) (void)vocabulary->Serialize();
  return 0;
}
