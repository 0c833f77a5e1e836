#include "server/files.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <fstream>
#include <sstream>

namespace vlma::server {
namespace {

namespace fs = std::filesystem;

Status Errno(const std::string& what, const fs::path& path) { return FileError(what, path, errno); }

/// Closes the descriptor on scope exit.
struct Fd {
  int fd = -1;
  ~Fd() {
    if (fd >= 0) ::close(fd);
  }
};

Status WriteAll(int fd, std::string_view data, std::uint64_t offset, const fs::path& path) {
  while (!data.empty()) {
    const ssize_t n = ::pwrite(fd, data.data(), data.size(), static_cast<off_t>(offset));
    if (n < 0) {
      if (errno == EINTR) continue;
      return Errno("cannot write", path);
    }
    data.remove_prefix(static_cast<size_t>(n));
    offset += static_cast<std::uint64_t>(n);
  }
  return Status::Ok();
}

}  // namespace

Status FileError(const std::string& what, const fs::path& path, int error) {
  if (error == ENOSPC || error == EDQUOT) return DiskFull("no space left on the data volume (" + what + " a file)");
  return Internal(what + " " + path.string() + ": " + std::strerror(error));
}

Status WriteFileAtomic(const fs::path& path, std::string_view data) {
  const fs::path tmp = path.string() + ".tmp" + std::to_string(::getpid());
  {
    Fd f{::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644)};
    if (f.fd < 0) return Errno("cannot create", tmp);
    VLMA_RETURN_IF_ERROR(WriteAll(f.fd, data, 0, tmp));
    if (::fsync(f.fd) != 0) return Errno("cannot fsync", tmp);
  }
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    const Status s = Errno("cannot rename to", path);
    ::unlink(tmp.c_str());
    return s;
  }
  const fs::path dir = path.has_parent_path() ? path.parent_path() : fs::path(".");
  Fd d{::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC)};
  if (d.fd >= 0) ::fsync(d.fd);
  return Status::Ok();
}

Result<std::string> ReadWholeFile(const fs::path& path) {
  std::error_code ec;
  if (!fs::exists(path, ec)) return NotFound(path.string() + " does not exist");
  std::ifstream in(path, std::ios::binary);
  if (!in) return Internal("cannot open " + path.string());
  std::ostringstream s;
  s << in.rdbuf();
  if (in.bad()) return Internal("cannot read " + path.string());
  return s.str();
}

Status FsyncFile(const fs::path& path) {
  Fd f{::open(path.c_str(), O_RDWR | O_CLOEXEC)};
  if (f.fd < 0) return Errno("cannot open", path);
  if (::fsync(f.fd) != 0) return Errno("cannot fsync", path);
  return Status::Ok();
}

Status WriteAt(const fs::path& path, std::uint64_t offset, std::string_view data, bool durable,
               std::uint64_t* fail_after_bytes) {
  Fd f{::open(path.c_str(), O_WRONLY | O_CREAT | O_CLOEXEC, 0644)};
  if (f.fd < 0) return Errno("cannot open", path);
  if (fail_after_bytes != nullptr) {  // testing: the disk fills after this many more bytes
    if (data.size() > *fail_after_bytes) {
      VLMA_RETURN_IF_ERROR(WriteAll(f.fd, data.substr(0, static_cast<size_t>(*fail_after_bytes)), offset, path));
      *fail_after_bytes = 0;
      errno = ENOSPC;
      return Errno("cannot write", path);
    }
    *fail_after_bytes -= data.size();
  }
  VLMA_RETURN_IF_ERROR(WriteAll(f.fd, data, offset, path));
  if (durable && ::fdatasync(f.fd) != 0) return Errno("cannot fsync", path);
  return Status::Ok();
}

Result<std::uint64_t> FreeBytes(const fs::path& dir) {
  std::error_code ec;
  const fs::space_info space = fs::space(dir, ec);
  if (ec) return Internal("cannot read the free space of " + dir.string() + ": " + ec.message());
  return static_cast<std::uint64_t>(space.available);
}

}  // namespace vlma::server
