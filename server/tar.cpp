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

std::string FieldText(const Block& b, Field f) {
  const char* p = b.data() + f.offset;
  return std::string(p, strnlen(p, f.length));
}

/// Octal (space/NUL padded) or GNU base-256 (high bit of the first byte) number.
std::optional<std::uint64_t> FieldNumber(const Block& b, Field f) {
  const auto* p = reinterpret_cast<const unsigned char*>(b.data() + f.offset);
  if (p[0] & 0x80) {
    if (p[0] & 0x40) return std::nullopt;  // negative
    std::uint64_t v = p[0] & 0x3f;
    for (size_t i = 1; i < f.length; ++i) {
      if (v >> 56) return std::nullopt;
      v = (v << 8) | p[i];
    }
    return v;
  }
  size_t i = 0;
  while (i < f.length && p[i] == ' ') ++i;
  std::uint64_t v = 0;
  bool any = false;
  for (; i < f.length && p[i] >= '0' && p[i] <= '7'; ++i) {
    if (v >> 60) return std::nullopt;
    v = v * 8 + static_cast<std::uint64_t>(p[i] - '0');
    any = true;
  }
  for (; i < f.length; ++i) {
    if (p[i] != ' ' && p[i] != '\0') return std::nullopt;
  }
  if (!any) return std::nullopt;
  return v;
}

bool IsZeroBlock(const Block& b) {
  return std::all_of(b.begin(), b.end(), [](char c) { return c == 0; });
}

/// Sum of the header bytes with the checksum field counted as spaces (unsigned and signed
/// variants: old tars used signed chars).
std::pair<std::int64_t, std::int64_t> HeaderSums(const Block& b) {
  std::int64_t u = 0, s = 0;
  for (size_t i = 0; i < kBlock; ++i) {
    const bool in_checksum = i >= kChecksum.offset && i < kChecksum.offset + kChecksum.length;
    const char c = in_checksum ? ' ' : b[i];
    u += static_cast<unsigned char>(c);
    s += static_cast<signed char>(c);
  }
  return {u, s};
}

std::uint64_t Padded(std::uint64_t size) { return (size + kBlock - 1) / kBlock * kBlock; }

// ---------------------------------------------------------------- names

Status BadEntry(size_t index, const std::string& name, const std::string& why) {
  return InvalidArgument("tar entry " + std::to_string(index) + " '" + name + "': " + why);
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

const char* TypeName(char type) {
  switch (type) {
    case '1': return "hard link";
    case '2': return "symbolic link";
    case '3': return "character device";
    case '4': return "block device";
    case '6': return "FIFO";
    case '7': return "contiguous file";
    case 'K': return "GNU long link name";
    case 'S': return "GNU sparse file";
    case 'V': return "GNU volume header";
    default: return "unsupported entry type";
  }
}

/// PAX records "len key=value\n"; returns path / size overrides.
Status ParsePax(const std::string& data, std::optional<std::string>* path, std::optional<std::uint64_t>* size) {
  size_t pos = 0;
  while (pos < data.size()) {
    size_t sp = data.find(' ', pos);
    if (sp == std::string::npos) return InvalidArgument("malformed PAX record");
    size_t len = 0;
    for (size_t i = pos; i < sp; ++i) {
      if (data[i] < '0' || data[i] > '9' || len > data.size()) return InvalidArgument("malformed PAX record length");
      len = len * 10 + static_cast<size_t>(data[i] - '0');
    }
    if (len <= sp - pos || pos + len > data.size() || data[pos + len - 1] != '\n') {
      return InvalidArgument("malformed PAX record");
    }
    const std::string record = data.substr(sp + 1, pos + len - 1 - (sp + 1));
    const size_t eq = record.find('=');
    if (eq == std::string::npos) return InvalidArgument("PAX record without '='");
    const std::string key = record.substr(0, eq), value = record.substr(eq + 1);
    if (key == "path") {
      *path = value;
    } else if (key == "size") {
      std::uint64_t v = 0;
      if (value.empty() || value.size() > 19) return InvalidArgument("bad PAX size");
      for (char c : value) {
        if (c < '0' || c > '9') return InvalidArgument("bad PAX size");
        v = v * 10 + static_cast<std::uint64_t>(c - '0');
      }
      *size = v;
    }
    pos += len;
  }
  return Status::Ok();
}

// ---------------------------------------------------------------- reader

class Reader {
 public:
  Reader(std::ifstream& in, const fs::path& dest, const TarReadOptions& o) : in_(in), dest_(dest), o_(o) {}

  Result<TarExtractStats> Run() {
    std::optional<std::string> long_name, pax_path;
    std::optional<std::uint64_t> pax_size;
    for (;;) {
      Block b{};
      VLMA_ASSIGN_OR_RETURN(const bool got, ReadBlock(&b));
      if (!got) return stats_;  // end of file at a block boundary without the zero blocks
      if (IsZeroBlock(b)) return stats_;
      ++index_;
      if (index_ > o_.max_entries) {
        return InvalidArgument("tar has more than " + std::to_string(o_.max_entries) + " entries");
      }
      VLMA_RETURN_IF_ERROR(CheckHeader(b));
      const char type = b[kType.offset];
      std::string raw = FieldText(b, kName);
      const std::string prefix = FieldText(b, kPrefix);
      if (!prefix.empty() && FieldText(b, kMagic).rfind("ustar", 0) == 0 && FieldText(b, kVersion) == "00") {
        raw = prefix + "/" + raw;
      }
      const auto header_size = FieldNumber(b, kSize);
      if (!header_size) return BadEntry(index_, raw, "bad size field");
      std::uint64_t size = *header_size;

      if (type == 'x' || type == 'g' || type == 'L') {  // meta entries describing the next one
        if (size > (1u << 20)) return BadEntry(index_, raw, "extended header larger than 1 MiB");
        VLMA_ASSIGN_OR_RETURN(std::string data, ReadSmall(size, raw));
        if (type == 'L') {
          long_name = std::string(data.c_str());
        } else if (type == 'x') {
          Status s = ParsePax(data, &pax_path, &pax_size);
          if (!s.ok()) return BadEntry(index_, raw, s.message());
        }
        continue;
      }
      if (long_name) raw = *std::exchange(long_name, std::nullopt);
      if (pax_path) raw = *std::exchange(pax_path, std::nullopt);
      if (pax_size) size = *std::exchange(pax_size, std::nullopt);

      const bool directory = type == '5';
      const bool regular = type == '0' || type == '\0';
      if (!directory && !regular) return BadEntry(index_, raw, std::string(TypeName(type)) + "s are not allowed");
      Result<std::string> name = NormaliseName(raw, o_.max_name_bytes);
      if (!name.ok()) return BadEntry(index_, raw, name.status().message());
      if (directory) {
        if (size != 0) VLMA_RETURN_IF_ERROR(Skip(size, raw));
        VLMA_RETURN_IF_ERROR(MakeDirectory(*name, raw));
        continue;
      }
      VLMA_RETURN_IF_ERROR(ExtractFile(*name, raw, size));
    }
  }

 private:
  Result<bool> ReadBlock(Block* b) {
    in_.read(b->data(), kBlock);
    const auto got = static_cast<size_t>(in_.gcount());
    if (got == 0) return false;
    if (got != kBlock) return InvalidArgument("tar is truncated inside a header (" + std::to_string(got) + " of 512 bytes)");
    return true;
  }

  Status CheckHeader(const Block& b) {
    const std::string magic = FieldText(b, kMagic);
    if (magic.rfind("ustar", 0) != 0) {
      return BadEntry(index_, FieldText(b, kName), "not a POSIX ustar header (magic '" + magic + "')");
    }
    const auto stored = FieldNumber(b, kChecksum);
    const auto [u, s] = HeaderSums(b);
    if (!stored || (static_cast<std::int64_t>(*stored) != u && static_cast<std::int64_t>(*stored) != s)) {
      return BadEntry(index_, FieldText(b, kName), "header checksum mismatch");
    }
    return Status::Ok();
  }

  Result<std::string> ReadSmall(std::uint64_t size, const std::string& raw) {
    std::string data(static_cast<size_t>(Padded(size)), '\0');
    in_.read(data.data(), static_cast<std::streamsize>(data.size()));
    if (static_cast<size_t>(in_.gcount()) != data.size()) return BadEntry(index_, raw, "truncated extended header");
    data.resize(static_cast<size_t>(size));
    return data;
  }

  Status Skip(std::uint64_t size, const std::string& raw) {
    std::vector<char> buf(64 * 1024);
    std::uint64_t left = Padded(size);
    while (left > 0) {
      const auto n = static_cast<std::streamsize>(std::min<std::uint64_t>(left, buf.size()));
      in_.read(buf.data(), n);
      if (in_.gcount() != n) return BadEntry(index_, raw, "truncated entry data");
      left -= static_cast<std::uint64_t>(n);
    }
    return Status::Ok();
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
    if (ec) return Internal("cannot create " + (dest_ / name).string() + ": " + ec.message());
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
    if (ec) return Internal("cannot create " + target.parent_path().string() + ": " + ec.message());
    if (fs::exists(fs::symlink_status(target, ec))) return BadEntry(index_, raw, "exists already (directory?)");
    std::ofstream out(target, std::ios::binary | std::ios::trunc);
    if (!out) return Internal("cannot create " + target.string());
    std::vector<char> buf(256 * 1024);
    std::uint64_t left = size;
    while (left > 0) {
      const auto n = static_cast<std::streamsize>(std::min<std::uint64_t>(left, buf.size()));
      in_.read(buf.data(), n);
      if (in_.gcount() != n) {
        return BadEntry(index_, raw, "truncated: " + std::to_string(size - left + static_cast<std::uint64_t>(in_.gcount())) +
                                         " of " + std::to_string(size) + " bytes present");
      }
      out.write(buf.data(), n);
      left -= static_cast<std::uint64_t>(n);
    }
    out.close();
    if (!out) return Internal("cannot write " + target.string());
    const std::uint64_t pad = Padded(size) - size;
    if (pad > 0) {
      in_.read(buf.data(), static_cast<std::streamsize>(pad));
      if (static_cast<std::uint64_t>(in_.gcount()) != pad) return BadEntry(index_, raw, "truncated padding");
    }
    ++stats_.files;
    stats_.bytes += size;
    return Status::Ok();
  }

  std::ifstream& in_;
  const fs::path& dest_;
  const TarReadOptions& o_;
  size_t index_ = 0;
  std::set<std::string> files_;
  TarExtractStats stats_;
};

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

Result<TarExtractStats> ExtractTar(const fs::path& tar_file, const fs::path& dest, const TarReadOptions& options) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  std::ifstream in(tar_file, std::ios::binary);
  if (!in) return NotFound("cannot open " + tar_file.string());
  std::error_code ec;
  fs::create_directories(dest, ec);
  if (ec) return Internal("cannot create " + dest.string() + ": " + ec.message());
  Reader reader(in, dest, options);
  return reader.Run();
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
  const auto sums = HeaderSums(b);
  PutOctal(b, Field{kChecksum.offset, 7}, static_cast<std::uint64_t>(sums.first));  // 6 digits + NUL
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
