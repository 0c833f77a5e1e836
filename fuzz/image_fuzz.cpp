// Image decoding (io/image.h) as upload validation and the session loader use it: the
// header probe of PNG/JPEG files and the full decode (gray and colour).
#include <cstdint>
#include <vector>

#include "fuzz/fuzz_input.h"
#include "io/image.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace vlma;
  if (size == 0) return 0;
  const bool png = size >= 1 && data[0] == 0x89;
  (void)ProbeImageSize(fuzz::WriteInput(data, size, png ? "in.png" : "in.jpg"));
  const std::vector<std::uint8_t> bytes(data, data + size);
  (void)DecodeImage(bytes, /*grayscale=*/(size % 2) == 0);
  return 0;
}
