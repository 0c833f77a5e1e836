#pragma once
/// The upload archive of a session folder, in passes: the ustar stream itself is
/// server/tar.h WriteTar (the server's own writer: deterministic bytes for unchanged
/// content, so a checksum pass and later send passes agree); this adds what the client
/// needs around it: a layout check before anything is sent, the size/SHA-256 pass, and
/// send passes cut into chunks that start at any offset (resumed uploads) and restart
/// when the server asks for earlier bytes.
/// Thread safety: reentrant free functions.

#include <cstdint>
#include <filesystem>
#include <functional>
#include <span>
#include <string>

#include "core/status.h"

namespace vlma::cli {

/// Problems the server would refuse at commit (server/tar.h SessionLayoutPolicy: only
/// trajectory.tum, calibration.yaml, metadata.yaml, ground_truth.tum, images/<file>,
/// scans/<file>), plus a missing trajectory.tum; INVALID_ARGUMENT listing up to 10 paths.
/// NOT_FOUND when `dir` is not a directory.
Status CheckSessionFolder(const std::filesystem::path& dir);

/// Archive size from a walk of the folder (for a progress bar before the first pass).
std::uint64_t EstimateArchiveBytes(const std::filesystem::path& dir);

struct ArchiveDigest {
  std::uint64_t bytes = 0;
  std::string sha256;  ///< 64 lower-case hex digits
};

/// An upload archive's bytes, written to `sink` the same on every call (deterministic): a
/// session folder's tar (server/tar.h WriteTar), or a bag converted on the fly.
using ArchiveSink = std::function<Status(const char* data, std::size_t size)>;
struct ArchiveSource {
  std::string name;            ///< for messages: the folder or bag
  std::uint64_t estimate = 0;  ///< expected bytes, for the first progress bar
  std::function<Status(const ArchiveSink& sink)> write;
};
/// The tar of a session folder (no layout check: CheckSessionFolder does that).
ArchiveSource FolderArchiveSource(const std::filesystem::path& dir);

/// Called with the bytes produced so far (for progress).
using ArchiveProgress = std::function<void(std::uint64_t done)>;

/// First pass: size and SHA-256 of the archive. Errors: WriteTar's (symlinks, special
/// files, files above 8 GiB, names too long: INVALID_ARGUMENT naming the path).
Result<ArchiveDigest> DigestArchive(const std::filesystem::path& dir, const ArchiveProgress& progress = {});
Result<ArchiveDigest> DigestArchive(const ArchiveSource& source, const ArchiveProgress& progress = {});

/// Receives the chunk at `offset`; returns the offset the server wants next: normally
/// offset + data.size(); more (bytes it already had) skips ahead; less restarts the pass
/// there. An error stops the pass and is returned.
using ChunkSender = std::function<Result<std::uint64_t>(std::uint64_t offset, std::span<const char> data)>;

/// A send pass: the archive bytes from `offset` to the end, in chunks of `chunk_bytes`
/// (the last one shorter). Errors: the sender's; FAILED_PRECONDITION when the archive no
/// longer has `expected_bytes` (the folder changed since DigestArchive), or after too many
/// restarts.
Status SendArchive(const std::filesystem::path& dir, std::uint64_t expected_bytes, std::uint64_t offset,
                   std::size_t chunk_bytes, const ChunkSender& send);
Status SendArchive(const ArchiveSource& source, std::uint64_t expected_bytes, std::uint64_t offset,
                   std::size_t chunk_bytes, const ChunkSender& send);

}  // namespace vlma::cli
