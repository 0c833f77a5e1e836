#pragma once
/// Small durable-file helpers of vlma-server (POSIX). Reentrant; no shared state.

#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>

#include "core/status.h"

namespace vlma::server {

/// Writes `data` to `path` atomically: a temporary file beside it, fsync, rename, fsync of
/// the directory. Readers see the old or the new content, never a mix. INTERNAL naming the
/// path on failure.
Status WriteFileAtomic(const std::filesystem::path& path, std::string_view data);

/// The whole file. NOT_FOUND when it does not exist, INTERNAL on read errors.
Result<std::string> ReadWholeFile(const std::filesystem::path& path);

/// fsync of an existing file (its data and size). INTERNAL naming the path.
Status FsyncFile(const std::filesystem::path& path);

/// Writes `data` at byte `offset` of an existing file (pwrite, no fsync). INTERNAL.
Status WriteAt(const std::filesystem::path& path, std::uint64_t offset, std::string_view data);

}  // namespace vlma::server
