#pragma once
/// Small durable-file helpers of vlma-server (POSIX). Reentrant; no shared state.
/// Errors: a full disk (ENOSPC, EDQUOT) is RESOURCE_EXHAUSTED "disk full: ..." (core
/// status.h DiskFull) without the path; other failures INTERNAL naming it.

#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>

#include "core/status.h"

namespace vlma::server {

/// The status of a failed file operation `what` ("cannot write") on `path` with errno
/// `error`: ENOSPC / EDQUOT are DiskFull without the path, the rest INTERNAL naming it.
Status FileError(const std::string& what, const std::filesystem::path& path, int error);

/// Writes `data` to `path` atomically: a temporary file beside it, fsync, rename, fsync of
/// the directory. Readers see the old or the new content, never a mix. INTERNAL naming the
/// path on failure.
Status WriteFileAtomic(const std::filesystem::path& path, std::string_view data);

/// The whole file. NOT_FOUND when it does not exist, INTERNAL on read errors.
Result<std::string> ReadWholeFile(const std::filesystem::path& path);

/// fsync of an existing file (its data and size). INTERNAL naming the path.
Status FsyncFile(const std::filesystem::path& path);

/// Writes `data` at byte `offset` of a file (created if missing; pwrite), then fdatasync
/// when `durable`. `fail_after_bytes` (testing): when set, the write fails as on a full
/// disk once that many more bytes were written (the count is decremented).
Status WriteAt(const std::filesystem::path& path, std::uint64_t offset, std::string_view data, bool durable = false,
               std::uint64_t* fail_after_bytes = nullptr);

/// Bytes an unprivileged process may still write on the file system of `dir` (statvfs).
Result<std::uint64_t> FreeBytes(const std::filesystem::path& dir);

}  // namespace vlma::server
