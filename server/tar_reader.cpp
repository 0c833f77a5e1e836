// ExtractTar on libarchive (Debian libarchive-dev): libarchive parses the tar headers
// (ustar, pax, GNU; header checksums); this file keeps vlma's policy: regular files and
// directories only, safe relative names in the session layout, no duplicates, the size and
// count limits, and errors naming the entry. Files are written here, never by libarchive's
// own extraction.
#include <archive.h>
#include <archive_entry.h>
#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <fstream>
#include <memory>
#include <set>
#include <system_error>

#include "server/files.h"
#include "server/tar.h"

namespace vlma::server {
namespace {

namespace fs = std::filesystem;

/// A file descriptor closed on scope exit (unless Close() was called).
struct OutFile {
  int fd = -1;
  ~OutFile() {
    if (fd >= 0) ::close(fd);
  }
  int Close() {
    const int r = ::close(fd);
    fd = -1;
    return r;
  }
};

Status WriteAll(int fd, const char* data, size_t n, const fs::path& path) {
  while (n > 0) {
    const ssize_t w = ::write(fd, data, n);
    if (w < 0) {
      if (errno == EINTR) continue;
      return FileError("cannot write", path, errno);
    }
    data += w;
    n -= static_cast<size_t>(w);
  }
  return Status::Ok();
}

Status BadEntry(size_t index, const std::string& name, const std::string& why) {
  return InvalidArgument("tar entry " + std::to_string(index) + (name.empty() ? "" : " '" + name + "'") + ": " + why);
}

/// Strips "./" prefixes and a trailing '/', refuses unsafe names.
Result<std::string> NormaliseName(std::string name, size_t max_bytes) {
  while (name.size() >= 2 && name[0] == '.' && name[1] == '/') name.erase(0, 2);
  while (!name.empty() && name.back() == '/') name.pop_back();
  if (name == ".") name.clear();
  if (name.empty()) return name;  // the archive's root directory
  if (name.size() > max_bytes) return InvalidArgument("name longer than " + std::to_string(max_bytes) + " bytes");
  if (name.front() == '/') return InvalidArgument("absolute path");
  for (char c : name) {
    if (static_cast<unsigned char>(c) < 0x20 || c == 0x7f) return InvalidArgument("control character in the name");
    if (c == '\\') return InvalidArgument("backslash in the name");
  }
  size_t begin = 0;
  while (begin <= name.size()) {
    const size_t end = std::min(name.find('/', begin), name.size());
    const std::string_view part(name.data() + begin, end - begin);
    if (part.empty()) return InvalidArgument("empty path component");
    if (part == "..") return InvalidArgument("'..' path component (path traversal)");
    if (part == ".") return InvalidArgument("'.' path component");
    begin = end + 1;
  }
  return name;
}

const char* TypeName(mode_t type) {
  switch (type) {
    case AE_IFLNK: return "symbolic link";
    case AE_IFCHR: return "character device";
    case AE_IFBLK: return "block device";
    case AE_IFIFO: return "FIFO";
    case AE_IFSOCK: return "socket";
    default: return "unsupported entry type";
  }
}

struct ArchiveFree {
  void operator()(archive* a) const { archive_read_free(a); }
};

class Reader {
 public:
  Reader(archive* a, const fs::path& dest, const TarReadOptions& o) : a_(a), dest_(dest), o_(o) {}

  Result<TarExtractStats> Run() {
    for (;;) {
      archive_entry* entry = nullptr;
      const int r = archive_read_next_header(a_, &entry);
      if (r == ARCHIVE_EOF) return stats_;
      ++index_;
      if (r != ARCHIVE_OK) return HeaderError(r);
      if (index_ > o_.max_entries) {
        return InvalidArgument("tar has more than " + std::to_string(o_.max_entries) + " entries");
      }
      if (index_ == 1 && archive_format(a_) == ARCHIVE_FORMAT_TAR) {
        return BadEntry(index_, Name(entry), "not a POSIX ustar header (an old V7 tar without the ustar magic)");
      }
      VLMA_RETURN_IF_ERROR(Entry(entry));
    }
  }

 private:
  static std::string Name(archive_entry* e) {
    const char* name = archive_entry_pathname(e);
    if (name == nullptr) name = archive_entry_pathname_utf8(e);
    return name ? name : "";
  }

  std::string Why() const {
    const char* why = archive_error_string(a_);
    return why ? why : "unknown libarchive error";
  }

  Status HeaderError(int r) const {
    const std::string why = Why();
    if (index_ == 1 && why.find("Unrecognized archive format") != std::string::npos) {
      return BadEntry(index_, "", "not a POSIX ustar, pax or GNU tar header (wrong magic or header checksum)");
    }
    if (why.find("Damaged tar archive") != std::string::npos) {
      return BadEntry(index_, "", "damaged header (header checksum mismatch)");
    }
    if (why.find("Truncated") != std::string::npos) return BadEntry(index_, "", "tar is truncated inside a header");
    return BadEntry(index_, "", (r == ARCHIVE_WARN ? "malformed header: " : "unreadable header: ") + why);
  }

  Status Entry(archive_entry* e) {
    const std::string raw = Name(e);
    if (raw.empty() && archive_entry_pathname_utf8(e) == nullptr) return BadEntry(index_, raw, "unreadable name");
    const mode_t type = archive_entry_filetype(e);
    if (archive_entry_hardlink(e) != nullptr) return BadEntry(index_, raw, "hard links are not allowed");
    if (type != AE_IFREG && type != AE_IFDIR) return BadEntry(index_, raw, std::string(TypeName(type)) + "s are not allowed");
    if (archive_entry_sparse_count(e) > 0) return BadEntry(index_, raw, "sparse files are not allowed");
    Result<std::string> name = NormaliseName(raw, o_.max_name_bytes);
    if (!name.ok()) return BadEntry(index_, raw, name.status().message());
    if (type == AE_IFDIR) return MakeDirectory(*name, raw);
    if (!archive_entry_size_is_set(e) || archive_entry_size(e) < 0) return BadEntry(index_, raw, "no size");
    return ExtractFile(*name, raw, static_cast<std::uint64_t>(archive_entry_size(e)));
  }

  Status CheckPolicy(const std::string& name, const std::string& raw, bool directory) {
    if (!o_.policy) return Status::Ok();
    Status s = o_.policy(name, directory);
    return s.ok() ? s : BadEntry(index_, raw, s.message());
  }

  Status MakeDirectory(const std::string& name, const std::string& raw) {
    if (name.empty()) return Status::Ok();  // "./"
    VLMA_RETURN_IF_ERROR(CheckPolicy(name, raw, true));
    if (files_.count(name)) return BadEntry(index_, raw, "a file of that name was extracted before");
    std::error_code ec;
    fs::create_directories(dest_ / name, ec);
    if (ec) return FileError("cannot create", dest_ / name, ec.value());
    ++stats_.directories;
    return Status::Ok();
  }

  Status ExtractFile(const std::string& name, const std::string& raw, std::uint64_t size) {
    if (name.empty()) return BadEntry(index_, raw, "a regular file without a name");
    VLMA_RETURN_IF_ERROR(CheckPolicy(name, raw, false));
    if (!files_.insert(name).second) return BadEntry(index_, raw, "duplicate entry");
    if (size > o_.max_file_bytes) {
      return BadEntry(index_, raw, "file of " + std::to_string(size) + " bytes exceeds the limit of " +
                                       std::to_string(o_.max_file_bytes));
    }
    if (stats_.bytes + size > o_.max_total_bytes) {
      return BadEntry(index_, raw, "unpacked content would exceed " + std::to_string(o_.max_total_bytes) + " bytes");
    }
    const fs::path target = dest_ / name;
    std::error_code ec;
    fs::create_directories(target.parent_path(), ec);
    if (ec) return FileError("cannot create", target.parent_path(), ec.value());
    if (fs::exists(fs::symlink_status(target, ec))) return BadEntry(index_, raw, "exists already (directory?)");
    OutFile out{::open(target.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644)};
    if (out.fd < 0) return FileError("cannot create", target, errno);
    std::uint64_t written = 0;
    for (;;) {
      const void* data = nullptr;
      size_t n = 0;
      la_int64_t offset = 0;
      const int r = archive_read_data_block(a_, &data, &n, &offset);
      if (r == ARCHIVE_EOF) break;
      if (r != ARCHIVE_OK) {
        const std::string why = Why();
        if (why.find("Truncated") != std::string::npos) {
          return BadEntry(index_, raw, "truncated: " + std::to_string(written) + " of " + std::to_string(size) +
                                           " bytes present");
        }
        return BadEntry(index_, raw, "unreadable data: " + why);
      }
      if (offset < 0 || static_cast<std::uint64_t>(offset) != written || written + n > size) {
        return BadEntry(index_, raw, "data does not match its declared size (sparse?)");
      }
      VLMA_RETURN_IF_ERROR(WriteAll(out.fd, static_cast<const char*>(data), n, target));
      written += n;
    }
    if (out.Close() != 0) return FileError("cannot write", target, errno);
    if (written != size) {
      return BadEntry(index_, raw, "truncated: " + std::to_string(written) + " of " + std::to_string(size) +
                                       " bytes present");
    }
    ++stats_.files;
    stats_.bytes += size;
    return Status::Ok();
  }

  archive* a_;
  const fs::path& dest_;
  const TarReadOptions& o_;
  size_t index_ = 0;
  std::set<std::string> files_;
  TarExtractStats stats_;
};

}  // namespace

Result<TarExtractStats> ExtractTar(const fs::path& tar_file, const fs::path& dest, const TarReadOptions& options) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  std::unique_ptr<archive, ArchiveFree> a(archive_read_new());
  if (!a) return Internal("libarchive: out of memory");
  // Tar formats only (ustar, pax, GNU, and V7, refused above); no compression filters.
  if (archive_read_support_format_tar(a.get()) != ARCHIVE_OK) return Internal("libarchive has no tar support");
  {
    std::ifstream probe(tar_file, std::ios::binary);
    if (!probe) return NotFound("cannot open " + tar_file.string());
  }
  std::error_code ec;
  fs::create_directories(dest, ec);
  if (ec) return FileError("cannot create", dest, ec.value());
  if (archive_read_open_filename(a.get(), tar_file.c_str(), 64 * 1024) != ARCHIVE_OK) {
    const char* why = archive_error_string(a.get());
    const std::string text = why ? why : "";
    if (text.find("Unrecognized archive format") != std::string::npos) {
      if (fs::file_size(tar_file, ec) == 0) return TarExtractStats{};  // an empty tar: no entries
      return BadEntry(1, "", "not a POSIX ustar, pax or GNU tar header (wrong magic or header checksum)");
    }
    return InvalidArgument("cannot read the tar: " + text);
  }
  Reader reader(a.get(), dest, options);
  return reader.Run();
}

}  // namespace vlma::server
