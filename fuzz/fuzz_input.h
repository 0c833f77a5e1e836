#pragma once
/// Helpers of the fuzz targets (fuzz/*_fuzz.cpp): readers that take a path get the input as
/// a file of this process, under /dev/shm when it exists (no disk I/O per run).
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>
#include <system_error>

namespace vlma::fuzz {

/// A scratch path unique to this process: <dir>/vlma-fuzz-<pid>-<tag>.
inline std::filesystem::path ScratchPath(const std::string& tag) {
  std::error_code ec;
  const std::filesystem::path dir =
      std::filesystem::is_directory("/dev/shm", ec) ? std::filesystem::path("/dev/shm")
                                                    : std::filesystem::temp_directory_path();
  return dir / ("vlma-fuzz-" + std::to_string(::getpid()) + "-" + tag);
}

/// Writes `size` bytes to ScratchPath(tag) (tag carries the extension the reader dispatches
/// on, e.g. "in.pcd") and returns the path.
inline std::filesystem::path WriteInput(const std::uint8_t* data, std::size_t size, const std::string& tag) {
  const std::filesystem::path path = ScratchPath(tag);
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
  return path;
}

}  // namespace vlma::fuzz
