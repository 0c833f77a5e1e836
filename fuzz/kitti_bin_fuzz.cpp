// KITTI .bin reader (io/pointcloud.h): float32 x y z intensity records, as the session
// loader reads scans/<t>.bin (any size, NaN and inf included).
#include <cstdint>

#include "fuzz/fuzz_input.h"
#include "io/pointcloud.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  (void)vlma::ReadKittiBin(vlma::fuzz::WriteInput(data, size, "in.bin"));
  return 0;
}
