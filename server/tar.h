#pragma once
/// POSIX ustar archives of session directories: the upload format of vlma-server (see
/// proto/vlma/v1/vlma.proto "Uploads"), written by clients and unpacked by the server.
///
/// Writer: deterministic output for a given directory content (entries sorted by path,
/// mtime 0, uid/gid 0, mode 0644 / 0755), so re-creating the tar of an unchanged session
/// gives the same bytes and the same SHA-256 (what resuming an upload relies on). Entry
/// names are relative to the session directory ("trajectory.tum", "scans/123.bin"), never
/// prefixed by the directory's own name. Names longer than 100 bytes use the ustar prefix
/// field (up to 255 bytes in all); names that cannot be split so get a PAX 'x' header.
///
/// Reader (server/tar_reader.cpp, on libarchive): ustar, pax and GNU tar headers parsed and
/// checksummed by libarchive, no compression; old V7 tars (no ustar magic) refused. Regular
/// files and directories only: symlinks, hard links, devices, FIFOs, sparse files and any
/// other type are refused, as are absolute names, ".."
/// components, empty components, backslashes and control characters, duplicate files, and
/// names the policy rejects (by default: outside the session layout). Every error is
/// INVALID_ARGUMENT naming the entry (by its name and its 1-based position in the archive).
///
/// Thread safety: free functions are reentrant; a TarWriter is single-threaded.

#include <cstdint>
#include <filesystem>
#include <functional>
#include <string>
#include <string_view>
#include <vector>

#include "core/status.h"

namespace vlma::server {

/// Receives bytes in order; a non-OK status stops the writer (returned by it).
using ByteSink = std::function<Status(const char* data, size_t size)>;

/// Decides whether an entry name (normalised: no "./" prefix, no trailing '/') may be
/// extracted; OK or INVALID_ARGUMENT with the reason (the reader adds the entry name).
using TarNamePolicy = std::function<Status(std::string_view name, bool directory)>;

/// The session layout of io/session.h: top-level files trajectory.tum, calibration.yaml,
/// metadata.yaml, ground_truth.tum; directories images/ and scans/ holding plain files
/// (one level, no sub-directories).
Status SessionLayoutPolicy(std::string_view name, bool directory);

struct TarReadOptions {
  size_t max_entries = 500000;                    ///< headers (files + directories)
  std::uint64_t max_file_bytes = 4ull << 30;      ///< per regular file, bytes
  std::uint64_t max_total_bytes = 64ull << 30;    ///< sum of regular file sizes, bytes
  size_t max_name_bytes = 255;                    ///< normalised entry name length
  TarNamePolicy policy = SessionLayoutPolicy;     ///< null: every safe name is allowed
  Status Validate() const;  ///< INVALID_ARGUMENT naming the field
};

struct TarExtractStats {
  size_t files = 0, directories = 0;
  std::uint64_t bytes = 0;  ///< regular file bytes written
};

/// Unpacks the tar file `tar_file` into `dest` (created if missing; should be empty: an
/// existing file of the same name is an error). On error `dest` may hold part of the
/// content: the caller removes it. NOT_FOUND if tar_file cannot be opened, INTERNAL for
/// write errors under dest, INVALID_ARGUMENT for anything wrong with the archive.
Result<TarExtractStats> ExtractTar(const std::filesystem::path& tar_file, const std::filesystem::path& dest,
                                   const TarReadOptions& options = {});

/// Builds a ustar stream entry by entry. Call Finish() once at the end (writes the two
/// zero blocks). Errors from the sink are returned and stick (later calls return them).
class TarWriter {
 public:
  explicit TarWriter(ByteSink sink) : sink_(std::move(sink)) {}

  Status AddDirectory(const std::string& name);
  Status AddFile(const std::string& name, std::string_view data);
  /// Streams a file from disk (size taken when the entry starts; a file that changes
  /// size meanwhile is INTERNAL).
  Status AddFileFromDisk(const std::string& name, const std::filesystem::path& path);
  /// Any header: `typeflag` ('0' file, '5' dir, '2' symlink, ...), `linkname`, data.
  /// For tests of readers; `name` is stored as given (split into prefix/name if > 100).
  Status AddRaw(const std::string& name, char typeflag, const std::string& linkname, std::string_view data);
  Status Finish();
  std::uint64_t bytes_written() const { return written_; }

 private:
  Status Header(const std::string& name, char typeflag, const std::string& linkname, std::uint64_t size);
  Status Emit(const char* data, size_t size);
  Status Pad(std::uint64_t size);

  ByteSink sink_;
  Status error_;
  std::uint64_t written_ = 0;
  bool finished_ = false;
};

/// Writes the tar of a session directory to `sink`: every regular file and directory
/// under `dir` (recursively, sorted by relative path). Symlinks and special files are
/// INVALID_ARGUMENT naming them (the server would refuse them anyway).
Status WriteTar(const std::filesystem::path& dir, const ByteSink& sink);
/// The same in memory (sessions are ~100 MB per minute; stream large ones).
Result<std::vector<std::uint8_t>> WriteTar(const std::filesystem::path& dir);

}  // namespace vlma::server
