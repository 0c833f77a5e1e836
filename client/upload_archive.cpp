#include "client/upload_archive.h"

#include <algorithm>
#include <string_view>
#include <system_error>
#include <vector>

#include "client/checksums.h"
#include "server/tar.h"

namespace vlma::cli {
namespace {

namespace fs = std::filesystem;

constexpr std::uint64_t kBlock = 512;
constexpr int kMaxRestarts = 10;
constexpr std::size_t kMaxListed = 10;

/// Status code of a sink that stops a pass on purpose (the server wants earlier bytes).
const char* const kRestart = "restart";

/// Buffers a pass into chunks, skipping bytes below the server's offset.
class Chunker {
 public:
  Chunker(std::uint64_t next, std::size_t chunk_bytes, const ChunkSender& send)
      : next_(next), chunk_(chunk_bytes), send_(send) {
    buf_.reserve(chunk_bytes);
  }

  Status Take(const char* data, std::size_t size) {
    while (size > 0) {
      const std::uint64_t at = pos_ + buf_.size();  // archive offset of data[0]
      if (at < next_) {                              // below the server's offset: skip
        const auto skip = static_cast<std::size_t>(std::min<std::uint64_t>(size, next_ - at));
        pos_ += skip;
        data += skip;
        size -= skip;
        continue;
      }
      const std::size_t n = std::min(size, chunk_ - buf_.size());
      buf_.insert(buf_.end(), data, data + n);
      data += n;
      size -= n;
      if (buf_.size() == chunk_) VLMA_RETURN_IF_ERROR(Flush());
    }
    return Status::Ok();
  }

  /// Sends the buffered bytes (which start at next_ == pos_).
  Status Flush() {
    if (buf_.empty()) return Status::Ok();
    VLMA_ASSIGN_OR_RETURN(const std::uint64_t want, send_(next_, buf_));
    if (want < next_) {
      restart_at_ = want;
      return Cancelled(kRestart);
    }
    const auto used = static_cast<std::size_t>(std::min<std::uint64_t>(want - next_, buf_.size()));
    buf_.erase(buf_.begin(), buf_.begin() + static_cast<std::ptrdiff_t>(used));
    pos_ += used;
    next_ = want;
    if (!buf_.empty()) {  // the server kept only part of the chunk: the rest goes first
      const std::vector<char> rest(std::move(buf_));
      buf_.clear();
      buf_.reserve(chunk_);
      return Take(rest.data(), rest.size());
    }
    return Status::Ok();
  }

  /// Sends until nothing is buffered (the server may keep only part of a chunk).
  Status FlushAll() {
    while (!buf_.empty()) VLMA_RETURN_IF_ERROR(Flush());
    return Status::Ok();
  }

  std::uint64_t produced() const { return pos_ + buf_.size(); }
  std::uint64_t restart_at() const { return restart_at_; }

 private:
  std::uint64_t next_;       ///< offset the server wants next
  std::uint64_t pos_ = 0;    ///< archive offset of buf_[0] (bytes before it are sent or skipped)
  std::size_t chunk_;
  const ChunkSender& send_;
  std::vector<char> buf_;
  std::uint64_t restart_at_ = 0;
};

}  // namespace

Status CheckSessionFolder(const fs::path& dir) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return NotFound("no such directory: " + dir.string());
  std::vector<std::string> bad;
  std::size_t count = 0;
  for (fs::recursive_directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string rel = fs::relative(it->path(), dir, ec).generic_string();
    const bool is_dir = it->symlink_status(ec).type() == fs::file_type::directory;
    if (server::SessionLayoutPolicy(rel, is_dir).ok()) continue;
    if (++count <= kMaxListed) bad.push_back(rel + (is_dir ? "/" : ""));
  }
  if (ec) return InvalidArgument("cannot list " + dir.string() + ": " + ec.message());
  if (!fs::exists(dir / "trajectory.tum", ec)) {
    return InvalidArgument(dir.string() + " is not a session folder (no trajectory.tum)");
  }
  if (count == 0) return Status::Ok();
  std::string msg = dir.string() + ": " + std::to_string(count) +
                    " entr" + (count == 1 ? "y" : "ies") + " outside the session layout, which the server refuses:";
  for (const std::string& b : bad) msg += "\n  " + b;
  if (count > bad.size()) msg += "\n  ...";
  msg += "\nallowed: trajectory.tum, calibration.yaml, metadata.yaml, ground_truth.tum, images/<file>, scans/<file>";
  return InvalidArgument(msg);
}

std::uint64_t EstimateArchiveBytes(const fs::path& dir) {
  std::uint64_t n = 2 * kBlock;
  std::error_code ec;
  for (fs::recursive_directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    n += kBlock;
    if (it->is_regular_file(ec)) n += (it->file_size(ec) + kBlock - 1) / kBlock * kBlock;
  }
  return n;
}

ArchiveSource FolderArchiveSource(const fs::path& dir) {
  ArchiveSource s;
  s.name = dir.string();
  s.estimate = EstimateArchiveBytes(dir);
  s.write = [dir](const ArchiveSink& sink) { return server::WriteTar(dir, sink); };
  return s;
}

Result<ArchiveDigest> DigestArchive(const fs::path& dir, const ArchiveProgress& progress) {
  return DigestArchive(FolderArchiveSource(dir), progress);
}

Result<ArchiveDigest> DigestArchive(const ArchiveSource& source, const ArchiveProgress& progress) {
  Sha256 sha;
  ArchiveDigest d;
  VLMA_RETURN_IF_ERROR(source.write([&](const char* data, std::size_t size) {
    sha.Update(std::span<const char>(data, size));
    d.bytes += size;
    if (progress) progress(d.bytes);
    return Status::Ok();
  }));
  d.sha256 = sha.HexDigest();
  return d;
}

Status SendArchive(const fs::path& dir, std::uint64_t expected_bytes, std::uint64_t offset, std::size_t chunk_bytes,
                   const ChunkSender& send) {
  return SendArchive(FolderArchiveSource(dir), expected_bytes, offset, chunk_bytes, send);
}

Status SendArchive(const ArchiveSource& source, std::uint64_t expected_bytes, std::uint64_t offset, std::size_t chunk_bytes,
                   const ChunkSender& send) {
  if (chunk_bytes == 0) return InvalidArgument("SendArchive: chunk_bytes must be > 0");
  const std::string changed = source.name + " changed since its checksum was computed (archive of " +
                              std::to_string(expected_bytes) + " bytes expected); upload it again";
  for (int restarts = 0; restarts <= kMaxRestarts; ++restarts) {
    if (offset >= expected_bytes) return Status::Ok();
    Chunker chunker(offset, chunk_bytes, send);
    Status st = source.write([&](const char* data, std::size_t size) {
      if (chunker.produced() + size > expected_bytes) return FailedPrecondition(changed);
      return chunker.Take(data, size);
    });
    if (st.ok()) st = chunker.FlushAll();
    if (st.code() == StatusCode::kCancelled && st.message() == kRestart) {
      offset = chunker.restart_at();
      continue;
    }
    if (!st.ok()) return st;
    if (chunker.produced() != expected_bytes) return FailedPrecondition(changed);
    return Status::Ok();
  }
  return FailedPrecondition("the server asked for earlier bytes " + std::to_string(kMaxRestarts) +
                            " times; giving up");
}

}  // namespace vlma::cli
