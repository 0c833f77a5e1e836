// The upload archive reader (server/tar.h ExtractTar), through its public entry point only
// (the reader behind it may change): the input as an uploaded .tar, extracted into a scratch
// folder that is removed after each run. Small limits so runs stay fast.
#include <cstdint>
#include <filesystem>
#include <system_error>

#include "fuzz/fuzz_input.h"
#include "server/tar.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace vlma;
  const std::filesystem::path tar = fuzz::WriteInput(data, size, "upload.tar");
  const std::filesystem::path dest = fuzz::ScratchPath("extract");
  std::error_code ec;
  std::filesystem::remove_all(dest, ec);
  server::TarReadOptions options;
  options.max_entries = 64;
  options.max_file_bytes = 1 << 20;
  options.max_total_bytes = 4 << 20;
  if (size > 0 && (data[size - 1] & 1) != 0) options.policy = nullptr;  // every safe name
  (void)server::ExtractTar(tar, dest, options);
  std::filesystem::remove_all(dest, ec);
  return 0;
}
