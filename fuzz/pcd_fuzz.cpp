// PCD reader (io/pointcloud.h): ascii, binary and binary_compressed (LZF) files, as the
// session loader reads scans/<t>.pcd; and the LZF decoder on its own (the first 4 bytes
// give the expected output size, capped at 1 MiB).
#include <cstdint>
#include <cstring>

#include "fuzz/fuzz_input.h"
#include "io/pointcloud.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  (void)vlma::ReadPcd(vlma::fuzz::WriteInput(data, size, "in.pcd"));
  if (size >= 4) {
    std::uint32_t expected = 0;
    std::memcpy(&expected, data, 4);
    (void)vlma::LzfDecompress(data + 4, size - 4, expected % (1u << 20));
  }
  return 0;
}
