// MCAP reader (io/bag/mcap.h) on arbitrary bytes: open, read every message, decode each
// payload as every CDR type. Must never crash, hang or read out of bounds.
#include <cstdint>
#include <span>

#include "io/bag/cdr.h"
#include "io/bag/mcap.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace vlma::bag;
  auto reader = McapReader::Open(MemorySource(std::span<const std::uint8_t>(data, size)), "fuzz.mcap");
  if (!reader.ok()) return 0;
  (void)(*reader)->ReadMessages([](const McapChannel&) { return true; }, [](const McapMessage& m) {
    Image image;
    PointCloud2 cloud;
    std::vector<StampedPose> tf;
    (void)DecodeCdr(m.data, image);
    (void)DecodeCdr(m.data, cloud);
    (void)DecodeCdr(m.data, tf);
    return vlma::Status::Ok();
  });
  return 0;
}
