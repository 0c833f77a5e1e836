#include "server/tar.h"

#include <algorithm>
#include <array>
#include <cstring>
#include <fstream>
#include <map>
#include <optional>
#include <set>
#include <system_error>

namespace vlma::server {
namespace {

namespace fs = std::filesystem;

constexpr size_t kBlock = 512;
using Block = std::array<char, kBlock>;

// ---------------------------------------------------------------- header fields

struct Field {
  size_t offset, length;
};
constexpr Field kName{0, 100}, kMode{100, 8}, kUid{108, 8}, kGid{116, 8}, kSize{124, 12}, kMtime{136, 12},
    kChecksum{148, 8}, kType{156, 1}, kLinkname{157, 100}, kMagic{257, 6}, kVersion{263, 2}, kPrefix{345, 155};

/// Sum of the header bytes (unsigned) with the checksum field counted as spaces.
std::uint64_t HeaderSum(const Block& b) {
  std::uint64_t sum = 0;
  for (size_t i = 0; i < kBlock; ++i) {
    const bool in_checksum = i >= kChecksum.offset && i < kChecksum.offset + kChecksum.length;
    sum += in_checksum ? static_cast<unsigned char>(' ') : static_cast<unsigned char>(b[i]);
  }
  return sum;
}

std::uint64_t Padded(std::uint64_t size) { return (size + kBlock - 1) / kBlock * kBlock; }

// ---------------------------------------------------------------- writer helpers

void PutText(Block& b, Field f, const std::string& s) { std::memcpy(b.data() + f.offset, s.data(), std::min(s.size(), f.length)); }

/// Octal, zero padded to length-1 digits, NUL terminated. false if it does not fit.
bool PutOctal(Block& b, Field f, std::uint64_t v) {
  std::string digits(f.length - 1, '0');
  for (size_t i = digits.size(); i-- > 0;) {
    digits[i] = static_cast<char>('0' + (v & 7));
    v >>= 3;
  }
  if (v != 0) return false;
  PutText(b, f, digits);
  b[f.offset + f.length - 1] = '\0';
  return true;
}

/// Splits a name into ustar prefix + name (name <= 100, prefix <= 155, cut at a '/').
std::optional<std::pair<std::string, std::string>> SplitName(const std::string& name) {
  if (name.size() <= kName.length) return std::make_pair(std::string(), name);
  for (size_t cut = std::min(name.size() - 1, kPrefix.length); cut > 0; --cut) {
    if (name[cut] == '/' && name.size() - cut - 1 <= kName.length && name.size() - cut - 1 > 0) {
      return std::make_pair(name.substr(0, cut), name.substr(cut + 1));
    }
  }
  return std::nullopt;
}

}  // namespace

// ---------------------------------------------------------------- policy, options

Status SessionLayoutPolicy(std::string_view name, bool directory) {
  static const std::set<std::string_view> kTopFiles = {"trajectory.tum", "calibration.yaml", "metadata.yaml",
                                                       "ground_truth.tum"};
  static const std::set<std::string_view> kDirs = {"images", "scans"};
  const std::string expected =
      "outside the session layout (expected trajectory.tum, calibration.yaml, metadata.yaml, ground_truth.tum, "
      "images/<file>, scans/<file>, with names relative to the session directory)";
  const size_t slash = name.find('/');
  if (slash == std::string_view::npos) {
    if (directory ? kDirs.count(name) != 0 : kTopFiles.count(name) != 0) return Status::Ok();
    return InvalidArgument(expected);
  }
  const std::string_view dir = name.substr(0, slash), rest = name.substr(slash + 1);
  if (kDirs.count(dir) == 0 || rest.find('/') != std::string_view::npos || directory) {
    return InvalidArgument(expected);
  }
  return Status::Ok();
}

Status TarReadOptions::Validate() const {
  if (max_entries == 0) return InvalidArgument("TarReadOptions.max_entries must be > 0");
  if (max_file_bytes == 0) return InvalidArgument("TarReadOptions.max_file_bytes must be > 0");
  if (max_total_bytes == 0) return InvalidArgument("TarReadOptions.max_total_bytes must be > 0");
  if (max_name_bytes == 0 || max_name_bytes > 4096) return InvalidArgument("TarReadOptions.max_name_bytes must be in [1, 4096]");
  return Status::Ok();
}

// ---------------------------------------------------------------- writer

Status TarWriter::Emit(const char* data, size_t size) {
  if (!error_.ok()) return error_;
  if (size == 0) return Status::Ok();
  error_ = sink_(data, size);
  if (error_.ok()) written_ += size;
  return error_;
}

Status TarWriter::Pad(std::uint64_t size) {
  static const Block kZero{};
  const std::uint64_t pad = Padded(size) - size;
  return Emit(kZero.data(), static_cast<size_t>(pad));
}

Status TarWriter::Header(const std::string& name, char typeflag, const std::string& linkname, std::uint64_t size) {
  if (finished_) return FailedPrecondition("TarWriter: entry after Finish()");
  if (linkname.size() > kLinkname.length) return InvalidArgument("tar link name '" + linkname + "' is too long");
  auto split = SplitName(name);
  if (!split) {
    // No ustar split: a PAX extended header carries the full name (POSIX.1-2001).
    const std::string body = "path=" + name + "\n";
    size_t len = body.size() + 2;
    while (std::to_string(len).size() + 1 + body.size() != len) ++len;
    const std::string record = std::to_string(len) + " " + body;
    VLMA_RETURN_IF_ERROR(Header("PaxHeader/" + name.substr(name.rfind('/') + 1).substr(0, 80), 'x', "", record.size()));
    VLMA_RETURN_IF_ERROR(Emit(record.data(), record.size()));
    VLMA_RETURN_IF_ERROR(Pad(record.size()));
    split = std::make_pair(std::string(), name.substr(0, kName.length));
  }
  Block b{};
  PutText(b, kName, split->second);
  PutText(b, kPrefix, split->first);
  PutOctal(b, kMode, typeflag == '5' ? 0755 : 0644);
  PutOctal(b, kUid, 0);
  PutOctal(b, kGid, 0);
  if (!PutOctal(b, kSize, size)) return InvalidArgument("tar entry '" + name + "' is larger than 8 GiB");
  PutOctal(b, kMtime, 0);
  b[kType.offset] = typeflag;
  PutText(b, kLinkname, linkname);
  std::memcpy(b.data() + kMagic.offset, "ustar", 6);  // with its NUL
  std::memcpy(b.data() + kVersion.offset, "00", 2);
  PutOctal(b, Field{kChecksum.offset, 7}, HeaderSum(b));  // 6 digits + NUL
  b[kChecksum.offset + 7] = ' ';
  return Emit(b.data(), b.size());
}

Status TarWriter::AddDirectory(const std::string& name) {
  return Header(name.empty() || name.back() == '/' ? name : name + "/", '5', "", 0);
}

Status TarWriter::AddFile(const std::string& name, std::string_view data) { return AddRaw(name, '0', "", data); }

Status TarWriter::AddRaw(const std::string& name, char typeflag, const std::string& linkname, std::string_view data) {
  VLMA_RETURN_IF_ERROR(Header(name, typeflag, linkname, data.size()));
  VLMA_RETURN_IF_ERROR(Emit(data.data(), data.size()));
  return Pad(data.size());
}

Status TarWriter::AddFileFromDisk(const std::string& name, const fs::path& path) {
  std::error_code ec;
  const std::uint64_t size = fs::file_size(path, ec);
  if (ec) return NotFound("cannot stat " + path.string() + ": " + ec.message());
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFound("cannot open " + path.string());
  VLMA_RETURN_IF_ERROR(Header(name, '0', "", size));
  std::vector<char> buf(1 << 20);
  std::uint64_t left = size;
  while (left > 0) {
    const auto n = static_cast<std::streamsize>(std::min<std::uint64_t>(left, buf.size()));
    in.read(buf.data(), n);
    if (in.gcount() != n) return Internal(path.string() + " shrank while it was being archived");
    VLMA_RETURN_IF_ERROR(Emit(buf.data(), static_cast<size_t>(n)));
    left -= static_cast<std::uint64_t>(n);
  }
  return Pad(size);
}

Status TarWriter::Finish() {
  if (finished_) return error_;
  static const Block kZero{};
  VLMA_RETURN_IF_ERROR(Emit(kZero.data(), kZero.size()));
  VLMA_RETURN_IF_ERROR(Emit(kZero.data(), kZero.size()));
  finished_ = true;
  return Status::Ok();
}

Status WriteTar(const fs::path& dir, const ByteSink& sink) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return NotFound(dir.string() + " is not a directory");
  // Relative path (generic form) -> is directory; sorted.
  std::map<std::string, bool> entries;
  fs::recursive_directory_iterator it(dir, fs::directory_options::none, ec);
  if (ec) return Internal("cannot list " + dir.string() + ": " + ec.message());
  for (const fs::recursive_directory_iterator end; it != end; it.increment(ec)) {
    if (ec) return Internal("cannot list " + dir.string() + ": " + ec.message());
    const fs::file_status st = it->symlink_status(ec);
    const std::string rel = fs::relative(it->path(), dir, ec).generic_string();
    if (fs::is_symlink(st)) return InvalidArgument(it->path().string() + " is a symbolic link");
    if (fs::is_directory(st)) {
      entries[rel] = true;
    } else if (fs::is_regular_file(st)) {
      entries[rel] = false;
    } else {
      return InvalidArgument(it->path().string() + " is not a regular file or directory");
    }
  }
  TarWriter w(sink);
  for (const auto& [rel, is_dir] : entries) {
    VLMA_RETURN_IF_ERROR(is_dir ? w.AddDirectory(rel) : w.AddFileFromDisk(rel, dir / rel));
  }
  return w.Finish();
}

Result<std::vector<std::uint8_t>> WriteTar(const fs::path& dir) {
  std::vector<std::uint8_t> out;
  VLMA_RETURN_IF_ERROR(WriteTar(dir, [&out](const char* data, size_t size) {
    out.insert(out.end(), reinterpret_cast<const std::uint8_t*>(data), reinterpret_cast<const std::uint8_t*>(data) + size);
    return Status::Ok();
  }));
  return out;
}

}  // namespace vlma::server
