// PLY reader (io/pointcloud.h): ascii and binary little/big endian, as the session loader
// reads scans/<t>.ply.
#include <cstdint>

#include "fuzz/fuzz_input.h"
#include "io/pointcloud.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  (void)vlma::ReadPly(vlma::fuzz::WriteInput(data, size, "in.ply"));
  return 0;
}
