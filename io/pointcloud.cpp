#include "io/pointcloud.h"

#include <lzf.h>

#include <algorithm>
#include <cerrno>
#include <bit>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <iterator>
#include <limits>
#include <optional>
#include <string_view>

#include "io/text.h"

namespace vlma {
namespace {

using io_internal::FormatSeconds;
using io_internal::IsSpace;
using io_internal::SplitWhitespace;
using io_internal::Trim;

using Bytes = std::vector<unsigned char>;
constexpr size_t kMaxHeaderBytes = 1 << 20;  // PCD/PLY headers are a few hundred bytes

// ---------------------------------------------------------------- files

/// 'path' for messages (built by appending: GCC 12 warns falsely on "'" + temporary).
std::string Quoted(const std::filesystem::path& path) {
  std::string s(1, '\'');
  s += path.string();
  s += '\'';
  return s;
}

Result<Bytes> ReadBinaryFile(const std::filesystem::path& path) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) return NotFound(Quoted(path) + "' does not exist");
  if (std::filesystem::is_directory(path, ec)) {
    return InvalidArgument(Quoted(path) + "' is a directory, expected a file");
  }
  std::ifstream in(path, std::ios::binary | std::ios::ate);
  if (!in) return NotFound("cannot open '" + path.string() + "'");
  // One read of the whole file (a byte-wise istreambuf_iterator copy cost ~1 ms per scan).
  const std::streamoff size = in.tellg();
  if (size < 0) return DataLoss("cannot size '" + path.string() + "'");
  Bytes bytes(static_cast<size_t>(size));
  in.seekg(0);
  if (size > 0 && !in.read(reinterpret_cast<char*>(bytes.data()), size)) {
    return DataLoss("error while reading '" + path.string() + "'");
  }
  return bytes;
}

Status WriteBinaryFile(const std::filesystem::path& path, const Bytes& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) return FailedPrecondition("cannot open '" + path.string() + "' for writing");
  out.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  out.close();
  if (!out) return DataLoss("error while writing '" + path.string() + "'");
  return Status::Ok();
}

void Append(Bytes& out, std::string_view text) { out.insert(out.end(), text.begin(), text.end()); }

void AppendU32Le(Bytes& out, std::uint32_t v) {
  for (int k = 0; k < 4; ++k) out.push_back(static_cast<unsigned char>(v >> (8 * k)));
}

void AppendF32Le(Bytes& out, float f) {
  std::uint32_t u = 0;
  std::memcpy(&u, &f, 4);
  AppendU32Le(out, u);
}

void AppendNumber(Bytes& out, float v) {
  char buf[32];
  const auto [ptr, ec] = std::to_chars(buf, buf + sizeof(buf), v);
  out.insert(out.end(), buf, ec == std::errc() ? ptr : buf);
}

Status CheckCloud(const PointCloud& cloud, const std::filesystem::path& path) {
  if (cloud.has_intensity() && cloud.intensity.size() != cloud.points.size()) {
    return InvalidArgument("cannot write '" + path.string() + "': " + std::to_string(cloud.points.size()) +
                           " points but " + std::to_string(cloud.intensity.size()) + " intensities");
  }
  return Status::Ok();
}

// ---------------------------------------------------------------- scalars

struct ScalarType {
  char kind = 'F';  ///< 'I' signed integer, 'U' unsigned integer, 'F' floating point
  int size = 4;     ///< bytes
};

/// Reads one scalar of `type` at p (little or big endian), as double.
double LoadScalar(const unsigned char* p, ScalarType type, bool big_endian) {
  std::uint64_t u = 0;
  for (int k = 0; k < type.size; ++k) {
    const int shift = 8 * (big_endian ? type.size - 1 - k : k);
    u |= static_cast<std::uint64_t>(p[k]) << shift;
  }
  if (type.kind == 'F') {
    if (type.size == 4) {
      const auto u32 = static_cast<std::uint32_t>(u);
      float f = 0;
      std::memcpy(&f, &u32, 4);
      return f;
    }
    double d = 0;
    std::memcpy(&d, &u, 8);
    return d;
  }
  if (type.kind == 'I' && type.size < 8 && (u >> (8 * type.size - 1)) != 0) {
    u |= ~std::uint64_t{0} << (8 * type.size);  // sign-extend
  }
  return type.kind == 'I' ? static_cast<double>(static_cast<std::int64_t>(u)) : static_cast<double>(u);
}

std::string Quote(std::string_view s) {
  std::string out;
  for (char c : s.substr(0, 40)) out += std::isprint(static_cast<unsigned char>(c)) ? c : '?';
  return "'" + out + (s.size() > 40 ? "...'" : "'");
}

std::optional<std::uint64_t> ParseUnsigned(std::string_view s) {
  std::uint64_t v = 0;
  const auto [ptr, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (s.empty() || ec != std::errc() || ptr != s.data() + s.size()) return std::nullopt;
  return v;
}

/// Any decimal number, including "nan"/"inf" (readers drop non-finite points).
std::optional<double> ParseNumber(std::string_view s) {
  if (!s.empty() && s.front() == '+') s.remove_prefix(1);
  double v = 0;
  const auto [ptr, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (s.empty() || ptr != s.data() + s.size()) return std::nullopt;
  if (ec == std::errc::result_out_of_range) return std::nullopt;
  if (ec != std::errc()) return std::nullopt;
  return v;
}

/// Splits the text header of a PCD/PLY file into lines ending at the line `is_last` accepts.
/// Returns the lines and the byte offset just after that line; nullopt if there is none.
struct HeaderLines {
  std::vector<std::string_view> lines;
  size_t data_offset = 0;
};
template <class IsLast>
std::optional<HeaderLines> SplitHeader(const Bytes& bytes, IsLast&& is_last) {
  HeaderLines header;
  const char* text = reinterpret_cast<const char*>(bytes.data());
  const size_t limit = std::min(bytes.size(), kMaxHeaderBytes);
  size_t start = 0;
  while (start < limit) {
    const void* nl = std::memchr(text + start, '\n', limit - start);
    const size_t end = nl ? static_cast<size_t>(static_cast<const char*>(nl) - text) : limit;
    const std::string_view line = Trim(std::string_view(text + start, end - start));
    header.lines.push_back(line);
    header.data_offset = std::min(end + 1, bytes.size());
    if (is_last(line)) return header;
    start = end + 1;
  }
  return std::nullopt;
}

bool FitsFloat(double v) { return std::isfinite(v) && std::abs(v) <= std::numeric_limits<float>::max(); }

class CloudBuilder {
 public:
  CloudBuilder(bool with_intensity, size_t expected, size_t max_reserve) : with_intensity_(with_intensity) {
    const size_t n = std::min(expected, max_reserve);  // never trust a header count blindly
    cloud_.points.reserve(n);
    if (with_intensity) cloud_.intensity.reserve(n);
  }
  /// Drops points with a coordinate that is not a finite float (NaN, inf, or beyond float range).
  void Add(double x, double y, double z, double intensity) {
    if (!FitsFloat(x) || !FitsFloat(y) || !FitsFloat(z)) {
      ++dropped_;
      return;
    }
    cloud_.points.emplace_back(static_cast<float>(x), static_cast<float>(y), static_cast<float>(z));
    if (with_intensity_) {
      constexpr double kMax = std::numeric_limits<float>::max();
      cloud_.intensity.push_back(std::isnan(intensity) ? std::numeric_limits<float>::quiet_NaN()
                                                       : static_cast<float>(std::clamp(intensity, -kMax, kMax)));
    }
  }
  PointCloud Take(CloudReadInfo* info) {
    if (info) info->dropped_non_finite = dropped_;
    return std::move(cloud_);
  }

 private:
  bool with_intensity_;
  PointCloud cloud_;
  size_t dropped_ = 0;
};

}  // namespace

// ---------------------------------------------------------------- LZF (liblzf)

std::vector<unsigned char> LzfCompress(const unsigned char* data, size_t size) {
  if (size == 0) return {};
  // liblzf's worst case is a little over the input (literal-run headers); 0 = did not fit.
  std::vector<unsigned char> out(size + size / 16 + 64);
  const unsigned n = lzf_compress(data, static_cast<unsigned>(size), out.data(), static_cast<unsigned>(out.size()));
  out.resize(n);
  return out;
}

Result<std::vector<unsigned char>> LzfDecompress(const unsigned char* data, size_t size,
                                                 size_t expected_size) {
  // A 3-byte back-reference yields at most 264 bytes: anything beyond ~88x is corrupt, and
  // checking first keeps a lying size header from allocating gigabytes.
  if (expected_size / 88 > size) {
    return DataLoss("LZF: " + std::to_string(size) + " compressed bytes cannot expand to " +
                    std::to_string(expected_size) + " bytes");
  }
  if (size > std::numeric_limits<unsigned>::max() || expected_size > std::numeric_limits<unsigned>::max()) {
    return DataLoss("LZF: blocks over 4 GiB are not PCD binary_compressed");
  }
  if (expected_size == 0) {
    if (size == 0) return std::vector<unsigned char>{};
    return DataLoss("LZF: decompressed to more than the expected 0 bytes");
  }
  std::vector<unsigned char> out(expected_size);
  errno = 0;
  const unsigned n = lzf_decompress(data, static_cast<unsigned>(size), out.data(), static_cast<unsigned>(out.size()));
  if (n == 0) {
    if (errno == E2BIG) return DataLoss("LZF: output longer than the expected " + std::to_string(expected_size) + " bytes");
    return DataLoss("LZF: corrupt compressed data (a literal run or back-reference past the end of the input, or "
                    "a back-reference before the start of the output)");
  }
  if (n != expected_size) {
    return DataLoss("LZF: decompressed to " + std::to_string(n) + " bytes, expected " + std::to_string(expected_size));
  }
  return out;
}

// ---------------------------------------------------------------- PCD

namespace {

struct PcdField {
  std::string name;
  ScalarType type;
  size_t count = 1;
  size_t offset = 0;  ///< bytes before this field within one point (= sum of earlier sizes*counts)
  size_t column = 0;  ///< index of its first value within an ascii line
};

struct PcdHeader {
  std::vector<PcdField> fields;
  size_t point_size = 0;   ///< bytes
  size_t values = 0;       ///< numbers per point (ascii columns)
  std::uint64_t points = 0;
  PcdEncoding encoding = PcdEncoding::kAscii;
  size_t data_offset = 0;
  int data_line = 0;  ///< 1-based line number of the DATA line

  const PcdField* Find(std::string_view name) const {
    for (const auto& f : fields) {
      if (f.name == name) return &f;
    }
    return nullptr;
  }
};

Result<PcdHeader> ParsePcdHeader(const Bytes& bytes, const std::string& src) {
  const auto split = SplitHeader(bytes, [](std::string_view line) { return line.substr(0, 5) == "DATA "; });
  if (!split) return DataLoss(src + ": not a PCD file or truncated header (no DATA line)");
  PcdHeader h;
  h.data_offset = split->data_offset;
  h.data_line = static_cast<int>(split->lines.size());
  std::vector<std::string_view> names, sizes, types, counts;
  std::optional<std::uint64_t> width, height, points;
  for (size_t i = 0; i < split->lines.size(); ++i) {
    const std::string at = src + ":" + std::to_string(i + 1) + ": ";
    auto tokens = SplitWhitespace(split->lines[i]);
    if (tokens.empty() || tokens[0].front() == '#') continue;
    const std::string_view key = tokens[0];
    tokens.erase(tokens.begin());
    const auto number = [&](std::optional<std::uint64_t>& target) -> Status {
      const auto v = tokens.size() == 1 ? ParseUnsigned(tokens[0]) : std::nullopt;
      if (!v) return DataLoss(at + "field '" + std::string(key) + "': expected one non-negative integer");
      target = v;
      return Status::Ok();
    };
    if (key == "VERSION" || key == "VIEWPOINT") {
      continue;
    } else if (key == "FIELDS") {
      names = tokens;
    } else if (key == "SIZE") {
      sizes = tokens;
    } else if (key == "TYPE") {
      types = tokens;
    } else if (key == "COUNT") {
      counts = tokens;
    } else if (key == "WIDTH") {
      VLMA_RETURN_IF_ERROR(number(width));
    } else if (key == "HEIGHT") {
      VLMA_RETURN_IF_ERROR(number(height));
    } else if (key == "POINTS") {
      VLMA_RETURN_IF_ERROR(number(points));
    } else if (key == "DATA") {
      const std::string_view enc = tokens.empty() ? std::string_view() : tokens[0];
      if (enc == "ascii") {
        h.encoding = PcdEncoding::kAscii;
      } else if (enc == "binary") {
        h.encoding = PcdEncoding::kBinary;
      } else if (enc == "binary_compressed") {
        h.encoding = PcdEncoding::kBinaryCompressed;
      } else {
        return InvalidArgument(at + "field 'DATA': unsupported encoding " + Quote(enc) +
                               " (expected ascii, binary or binary_compressed)");
      }
    } else {
      return DataLoss(at + "not a PCD header line: unknown keyword " + Quote(key));
    }
  }
  if (names.empty()) return DataLoss(src + ": PCD header has no FIELDS");
  if (sizes.size() != names.size() || types.size() != names.size()) {
    return DataLoss(src + ": PCD header lists " + std::to_string(names.size()) + " FIELDS but " +
                    std::to_string(sizes.size()) + " SIZE and " + std::to_string(types.size()) + " TYPE entries");
  }
  if (!counts.empty() && counts.size() != names.size()) {
    return DataLoss(src + ": PCD header lists " + std::to_string(names.size()) + " FIELDS but " +
                    std::to_string(counts.size()) + " COUNT entries");
  }
  if (!width) return DataLoss(src + ": PCD header has no WIDTH");
  if (!height) height = 1;
  if (*height != 0 && *width > std::numeric_limits<std::uint64_t>::max() / *height) {
    return DataLoss(src + ": WIDTH * HEIGHT overflows");
  }
  if (!points) points = *width * *height;
  if (*width * *height != *points) {
    return DataLoss(src + ": WIDTH * HEIGHT = " + std::to_string(*width * *height) + " but POINTS = " +
                    std::to_string(*points));
  }
  h.points = *points;
  for (size_t i = 0; i < names.size(); ++i) {
    PcdField f;
    f.name = std::string(names[i]);
    const auto size = ParseUnsigned(sizes[i]);
    const auto count = counts.empty() ? std::optional<std::uint64_t>(1) : ParseUnsigned(counts[i]);
    const std::string field = "field '" + f.name + "': ";
    if (!size || (*size != 1 && *size != 2 && *size != 4 && *size != 8)) {
      return DataLoss(src + ": " + field + "SIZE " + Quote(sizes[i]) + " is not 1, 2, 4 or 8");
    }
    if (types[i] != "I" && types[i] != "U" && types[i] != "F") {
      return DataLoss(src + ": " + field + "TYPE " + Quote(types[i]) + " is not I, U or F");
    }
    if (types[i] == "F" && *size != 4 && *size != 8) {
      return DataLoss(src + ": " + field + "TYPE F needs SIZE 4 or 8, got " + std::to_string(*size));
    }
    if (!count || *count == 0 || *count > (1u << 20)) {
      return DataLoss(src + ": " + field + "COUNT " + Quote(counts.empty() ? "" : counts[i]) + " is invalid");
    }
    f.type = {types[i][0], static_cast<int>(*size)};
    f.count = *count;
    f.offset = h.point_size;
    f.column = h.values;
    h.point_size += *size * *count;
    h.values += *count;
    h.fields.push_back(std::move(f));
  }
  for (const char* axis : {"x", "y", "z"}) {
    if (!h.Find(axis)) return InvalidArgument(src + ": PCD has no field '" + axis + "'");
  }
  return h;
}

/// Reads binary (array of structs) or decompressed binary_compressed (struct of arrays) data.
/// `stride_of(field)` is the distance between two points' values of that field and
/// `base_of(field)` the start of the first one.
template <class BaseOf, class StrideOf>
PointCloud ExtractBinary(const PcdHeader& h, BaseOf&& base_of, StrideOf&& stride_of, CloudReadInfo* info) {
  const PcdField* fx = h.Find("x");
  const PcdField* fy = h.Find("y");
  const PcdField* fz = h.Find("z");
  const PcdField* fi = h.Find("intensity");
  CloudBuilder builder(fi != nullptr, h.points, h.points);
  for (size_t i = 0; i < h.points; ++i) {
    const auto load = [&](const PcdField* f) {
      return LoadScalar(base_of(f) + i * stride_of(f), f->type, /*big_endian=*/false);
    };
    builder.Add(load(fx), load(fy), load(fz), fi ? load(fi) : 0.0);
  }
  return builder.Take(info);
}

Result<PointCloud> ReadPcdAscii(const Bytes& bytes, const PcdHeader& h, const std::string& src,
                                CloudReadInfo* info) {
  const PcdField* fi = h.Find("intensity");
  const size_t cx = h.Find("x")->column, cy = h.Find("y")->column, cz = h.Find("z")->column;
  const size_t remaining = bytes.size() - h.data_offset;
  CloudBuilder builder(fi != nullptr, h.points, remaining / 2);
  const std::string_view text(reinterpret_cast<const char*>(bytes.data()) + h.data_offset, remaining);
  std::uint64_t seen = 0;
  int line = h.data_line;
  size_t start = 0;
  while (start < text.size()) {
    size_t end = text.find('\n', start);
    if (end == std::string_view::npos) end = text.size();
    ++line;
    const auto tokens = SplitWhitespace(text.substr(start, end - start));
    start = end + 1;
    if (tokens.empty()) continue;
    const std::string at = src + ":" + std::to_string(line) + ": ";
    if (seen == h.points) return DataLoss(at + "more data lines than POINTS " + std::to_string(h.points));
    if (tokens.size() != h.values) {
      return DataLoss(at + "expected " + std::to_string(h.values) + " values per point, got " +
                      std::to_string(tokens.size()));
    }
    double v[4] = {0, 0, 0, 0};
    const size_t cols[4] = {cx, cy, cz, fi ? fi->column : cx};
    const char* names[4] = {"x", "y", "z", "intensity"};
    for (int k = 0; k < (fi ? 4 : 3); ++k) {
      const auto parsed = ParseNumber(tokens[cols[k]]);
      if (!parsed) return DataLoss(at + "field '" + names[k] + "': not a number " + Quote(tokens[cols[k]]));
      v[k] = *parsed;
    }
    builder.Add(v[0], v[1], v[2], v[3]);
    ++seen;
  }
  if (seen != h.points) {
    return DataLoss(src + ": truncated: header says POINTS " + std::to_string(h.points) + " but the file has " +
                    std::to_string(seen));
  }
  return builder.Take(info);
}

}  // namespace

Result<PointCloud> ReadPcd(const std::filesystem::path& path, CloudReadInfo* info) {
  VLMA_ASSIGN_OR_RETURN(const Bytes bytes, ReadBinaryFile(path));
  const std::string src = path.string();
  VLMA_ASSIGN_OR_RETURN(const PcdHeader h, ParsePcdHeader(bytes, src));
  const size_t remaining = bytes.size() - h.data_offset;
  const unsigned char* data = bytes.data() + h.data_offset;
  // points * point_size, guarded against overflow (the header may claim 10^12 points).
  const bool fits = h.points <= remaining / h.point_size;

  switch (h.encoding) {
    case PcdEncoding::kAscii:
      return ReadPcdAscii(bytes, h, src, info);
    case PcdEncoding::kBinary: {
      if (!fits) {
        return DataLoss(src + ": truncated: POINTS " + std::to_string(h.points) + " x " +
                        std::to_string(h.point_size) + " bytes need more than the " +
                        std::to_string(remaining) + " bytes after the header");
      }
      return ExtractBinary(
          h, [&](const PcdField* f) { return data + f->offset; }, [&](const PcdField*) { return h.point_size; },
          info);
    }
    case PcdEncoding::kBinaryCompressed: {
      if (remaining < 8) return DataLoss(src + ": truncated: missing binary_compressed size header");
      const auto u32 = [&](size_t at) {
        return static_cast<size_t>(LoadScalar(data + at, {'U', 4}, /*big_endian=*/false));
      };
      const size_t compressed = u32(0), uncompressed = u32(4);
      if (compressed > remaining - 8) {
        return DataLoss(src + ": truncated: binary_compressed header says " + std::to_string(compressed) +
                        " compressed bytes but only " + std::to_string(remaining - 8) + " follow");
      }
      // Compared by division: POINTS * point_size may overflow for a lying header.
      if (uncompressed % h.point_size != 0 || uncompressed / h.point_size != h.points) {
        return DataLoss(src + ": binary_compressed uncompressed size " + std::to_string(uncompressed) +
                        " != POINTS " + std::to_string(h.points) + " x " + std::to_string(h.point_size) + " bytes");
      }
      auto raw = LzfDecompress(data + 8, compressed, uncompressed);
      if (!raw.ok()) return raw.status().WithContext(src);
      const unsigned char* soa = raw->data();
      return ExtractBinary(
          h, [&](const PcdField* f) { return soa + h.points * f->offset; },
          [&](const PcdField* f) { return f->type.size * f->count; }, info);
    }
  }
  return Internal(src + ": unknown PCD encoding");
}

Status WritePcd(const std::filesystem::path& path, const PointCloud& cloud, PcdEncoding encoding) {
  VLMA_RETURN_IF_ERROR(CheckCloud(cloud, path));
  const size_t n = cloud.size();
  const bool with_i = cloud.has_intensity();
  const std::string count = std::to_string(n);
  Bytes out;
  Append(out, "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n");
  Append(out, with_i ? "FIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
                     : "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n");
  Append(out, "WIDTH " + count + "\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS " + count + "\n");
  const auto value = [&](size_t i, int k) { return k < 3 ? cloud.points[i][k] : cloud.intensity[i]; };
  const int fields = with_i ? 4 : 3;
  switch (encoding) {
    case PcdEncoding::kAscii:
      Append(out, "DATA ascii\n");
      for (size_t i = 0; i < n; ++i) {
        for (int k = 0; k < fields; ++k) {
          if (k > 0) out.push_back(' ');
          AppendNumber(out, value(i, k));
        }
        out.push_back('\n');
      }
      break;
    case PcdEncoding::kBinary:
      Append(out, "DATA binary\n");
      for (size_t i = 0; i < n; ++i) {
        for (int k = 0; k < fields; ++k) AppendF32Le(out, value(i, k));
      }
      break;
    case PcdEncoding::kBinaryCompressed: {
      Append(out, "DATA binary_compressed\n");
      Bytes soa;  // struct of arrays: all x, then all y, ...
      soa.reserve(n * 4 * fields);
      for (int k = 0; k < fields; ++k) {
        for (size_t i = 0; i < n; ++i) AppendF32Le(soa, value(i, k));
      }
      if (soa.size() > std::numeric_limits<std::uint32_t>::max()) {
        return InvalidArgument("cannot write '" + path.string() + "': too many points for binary_compressed");
      }
      const Bytes packed = LzfCompress(soa.data(), soa.size());
      AppendU32Le(out, static_cast<std::uint32_t>(packed.size()));
      AppendU32Le(out, static_cast<std::uint32_t>(soa.size()));
      out.insert(out.end(), packed.begin(), packed.end());
      break;
    }
  }
  return WriteBinaryFile(path, out);
}

// ---------------------------------------------------------------- PLY

namespace {

enum class PlyFormat { kAscii, kLittle, kBig };

struct PlyProperty {
  std::string name;
  ScalarType type;
  bool is_list = false;
  ScalarType count_type;  ///< for lists
};

struct PlyElement {
  std::string name;
  std::uint64_t count = 0;
  std::vector<PlyProperty> properties;
};

struct PlyHeader {
  PlyFormat format = PlyFormat::kAscii;
  std::vector<PlyElement> elements;
  size_t data_offset = 0;
  int lines = 0;
};

std::optional<ScalarType> PlyType(std::string_view name) {
  static const std::pair<std::string_view, ScalarType> kTypes[] = {
      {"char", {'I', 1}},  {"int8", {'I', 1}},    {"uchar", {'U', 1}},   {"uint8", {'U', 1}},
      {"short", {'I', 2}}, {"int16", {'I', 2}},   {"ushort", {'U', 2}},  {"uint16", {'U', 2}},
      {"int", {'I', 4}},   {"int32", {'I', 4}},   {"uint", {'U', 4}},    {"uint32", {'U', 4}},
      {"float", {'F', 4}}, {"float32", {'F', 4}}, {"double", {'F', 8}},  {"float64", {'F', 8}},
  };
  for (const auto& [n, t] : kTypes) {
    if (n == name) return t;
  }
  return std::nullopt;
}

Result<PlyHeader> ParsePlyHeader(const Bytes& bytes, const std::string& src) {
  if (bytes.size() < 4 || std::memcmp(bytes.data(), "ply", 3) != 0 || !IsSpace(static_cast<char>(bytes[3]))) {
    return DataLoss(src + ": not a PLY file (no 'ply' magic)");
  }
  const auto split = SplitHeader(bytes, [](std::string_view line) { return line == "end_header"; });
  if (!split) return DataLoss(src + ": truncated PLY header (no end_header)");
  PlyHeader h;
  h.data_offset = split->data_offset;
  h.lines = static_cast<int>(split->lines.size());
  bool have_format = false;
  for (size_t i = 1; i + 1 < split->lines.size(); ++i) {
    const std::string at = src + ":" + std::to_string(i + 1) + ": ";
    const auto t = SplitWhitespace(split->lines[i]);
    if (t.empty() || t[0] == "comment" || t[0] == "obj_info") continue;
    if (t[0] == "format") {
      if (t.size() < 2) return DataLoss(at + "format line without a format");
      if (t[1] == "ascii") {
        h.format = PlyFormat::kAscii;
      } else if (t[1] == "binary_little_endian") {
        h.format = PlyFormat::kLittle;
      } else if (t[1] == "binary_big_endian") {
        h.format = PlyFormat::kBig;
      } else {
        return InvalidArgument(at + "unsupported PLY format " + Quote(t[1]));
      }
      have_format = true;
    } else if (t[0] == "element") {
      const auto count = t.size() == 3 ? ParseUnsigned(t[2]) : std::nullopt;
      if (!count) return DataLoss(at + "expected 'element <name> <count>'");
      h.elements.push_back({std::string(t[1]), *count, {}});
    } else if (t[0] == "property") {
      if (h.elements.empty()) return DataLoss(at + "property before any element");
      PlyProperty p;
      if (t.size() == 5 && t[1] == "list") {
        const auto ct = PlyType(t[2]);
        const auto it = PlyType(t[3]);
        if (!ct || !it || ct->kind == 'F') return DataLoss(at + "bad list property types");
        p = {std::string(t[4]), *it, true, *ct};
      } else if (t.size() == 3) {
        const auto type = PlyType(t[1]);
        if (!type) return DataLoss(at + "unknown property type " + Quote(t[1]));
        p = {std::string(t[2]), *type, false, {}};
      } else {
        return DataLoss(at + "expected 'property <type> <name>' or 'property list <ct> <type> <name>'");
      }
      h.elements.back().properties.push_back(std::move(p));
    } else {
      return DataLoss(at + "not a PLY header line: unknown keyword " + Quote(t[0]));
    }
  }
  if (!have_format) return DataLoss(src + ": PLY header has no format line");
  return h;
}

/// Sequential reader of PLY element data (binary or ascii tokens).
class PlyData {
 public:
  PlyData(const Bytes& bytes, const PlyHeader& h, std::string src)
      : bytes_(bytes), pos_(h.data_offset), line_(h.lines + 1), format_(h.format), src_(std::move(src)) {}

  size_t remaining() const { return bytes_.size() - pos_; }
  std::string Where() const {
    return format_ == PlyFormat::kAscii ? src_ + ":" + std::to_string(line_) : src_ + ": byte " + std::to_string(pos_);
  }

  /// Reads one scalar of `type`; nullopt (with `error` set) on truncation or a bad number.
  std::optional<double> Read(ScalarType type, std::string* error) {
    if (format_ != PlyFormat::kAscii) {
      if (static_cast<size_t>(type.size) > remaining()) {
        *error = "truncated data";
        return std::nullopt;
      }
      const double v = LoadScalar(bytes_.data() + pos_, type, format_ == PlyFormat::kBig);
      pos_ += type.size;
      return v;
    }
    const auto token = NextToken();
    if (token.empty()) {
      *error = "truncated data";
      return std::nullopt;
    }
    const auto v = ParseNumber(token);
    if (!v) *error = "not a number " + Quote(token);
    return v;
  }

  /// Skips one property value (a whole list for list properties).
  bool Skip(const PlyProperty& p, std::string* error) {
    if (!p.is_list) return Read(p.type, error).has_value();
    const auto n = Read(p.count_type, error);
    if (!n) return false;
    if (*n < 0 || *n != std::floor(*n)) {
      *error = "bad list length";
      return false;
    }
    if (format_ != PlyFormat::kAscii) {
      if (*n * p.type.size > static_cast<double>(remaining())) {
        *error = "truncated data (list of " + std::to_string(static_cast<std::uint64_t>(*n)) + " items)";
        return false;
      }
      pos_ += static_cast<size_t>(*n) * p.type.size;
      return true;
    }
    for (double k = 0; k < *n; ++k) {
      if (!Read(p.type, error)) return false;
    }
    return true;
  }

 private:
  std::string_view NextToken() {
    while (pos_ < bytes_.size() && IsSpace(static_cast<char>(bytes_[pos_]))) {
      if (bytes_[pos_++] == '\n') ++line_;
    }
    const size_t start = pos_;
    while (pos_ < bytes_.size() && !IsSpace(static_cast<char>(bytes_[pos_]))) ++pos_;
    return {reinterpret_cast<const char*>(bytes_.data()) + start, pos_ - start};
  }

  const Bytes& bytes_;
  size_t pos_;
  int line_;
  PlyFormat format_;
  std::string src_;
};

/// Smallest number of bytes one instance of `e` occupies (lists count as empty).
size_t MinElementBytes(const PlyElement& e, PlyFormat format) {
  size_t n = 0;
  for (const auto& p : e.properties) {
    n += format == PlyFormat::kAscii ? 1 : static_cast<size_t>(p.is_list ? p.count_type.size : p.type.size);
  }
  return n;
}

}  // namespace

Result<PointCloud> ReadPly(const std::filesystem::path& path, CloudReadInfo* info) {
  VLMA_ASSIGN_OR_RETURN(const Bytes bytes, ReadBinaryFile(path));
  const std::string src = path.string();
  VLMA_ASSIGN_OR_RETURN(const PlyHeader h, ParsePlyHeader(bytes, src));
  const auto vertex = std::find_if(h.elements.begin(), h.elements.end(),
                                   [](const PlyElement& e) { return e.name == "vertex"; });
  if (vertex == h.elements.end()) return InvalidArgument(src + ": PLY has no 'vertex' element");
  // Indices of the properties we want within the vertex element.
  const auto index_of = [&](std::initializer_list<std::string_view> names) -> std::optional<size_t> {
    for (std::string_view name : names) {
      for (size_t k = 0; k < vertex->properties.size(); ++k) {
        if (vertex->properties[k].name == name && !vertex->properties[k].is_list) return k;
      }
    }
    return std::nullopt;
  };
  const auto ix = index_of({"x"}), iy = index_of({"y"}), iz = index_of({"z"});
  const auto ii = index_of({"intensity", "scalar_intensity"});
  if (!ix || !iy || !iz) return InvalidArgument(src + ": PLY vertex element lacks x, y or z");

  PlyData data(bytes, h, src);
  std::string error;
  for (auto e = h.elements.begin(); e != vertex; ++e) {  // elements before the vertices
    if (e->properties.empty()) continue;
    if (e->count > data.remaining() / MinElementBytes(*e, h.format)) {
      return DataLoss(src + ": truncated: element '" + e->name + "' claims " + std::to_string(e->count) +
                      " entries, more than the file holds");
    }
    for (std::uint64_t i = 0; i < e->count; ++i) {
      for (const auto& p : e->properties) {
        if (!data.Skip(p, &error)) return DataLoss(data.Where() + ": element '" + e->name + "': " + error);
      }
    }
  }
  const size_t min_bytes = MinElementBytes(*vertex, h.format);
  if (vertex->count > data.remaining() / min_bytes) {
    return DataLoss(src + ": truncated: header says " + std::to_string(vertex->count) + " vertices (at least " +
                    std::to_string(min_bytes) + " bytes each) but only " + std::to_string(data.remaining()) +
                    " bytes follow the header");
  }
  CloudBuilder builder(ii.has_value(), vertex->count, vertex->count);
  std::vector<double> values(vertex->properties.size(), 0.0);
  for (std::uint64_t i = 0; i < vertex->count; ++i) {
    for (size_t k = 0; k < vertex->properties.size(); ++k) {
      const PlyProperty& p = vertex->properties[k];
      const bool ok = p.is_list ? data.Skip(p, &error) : [&] {
        const auto v = data.Read(p.type, &error);
        if (v) values[k] = *v;
        return v.has_value();
      }();
      if (!ok) {
        return DataLoss(data.Where() + ": vertex " + std::to_string(i) + " of " + std::to_string(vertex->count) +
                        ", property '" + p.name + "': " + error);
      }
    }
    builder.Add(values[*ix], values[*iy], values[*iz], ii ? values[*ii] : 0.0);
  }
  // Elements after the vertices (faces, ...) are not needed and not read.
  return builder.Take(info);
}

Status WritePly(const std::filesystem::path& path, const PointCloud& cloud, PlyEncoding encoding,
                const std::vector<std::array<unsigned char, 3>>* colors) {
  VLMA_RETURN_IF_ERROR(CheckCloud(cloud, path));
  if (colors && colors->size() != cloud.size()) {
    return InvalidArgument("cannot write '" + path.string() + "': " + std::to_string(cloud.size()) +
                           " points but " + std::to_string(colors->size()) + " colours");
  }
  const bool ascii = encoding == PlyEncoding::kAscii;
  Bytes out;
  Append(out, std::string("ply\nformat ") + (ascii ? "ascii" : "binary_little_endian") +
                  " 1.0\ncomment written by vlma\nelement vertex " + std::to_string(cloud.size()) +
                  "\nproperty float x\nproperty float y\nproperty float z\n");
  if (cloud.has_intensity()) Append(out, "property float intensity\n");
  if (colors) Append(out, "property uchar red\nproperty uchar green\nproperty uchar blue\n");
  Append(out, "end_header\n");
  for (size_t i = 0; i < cloud.size(); ++i) {
    std::vector<float> values(cloud.points[i].data(), cloud.points[i].data() + 3);
    if (cloud.has_intensity()) values.push_back(cloud.intensity[i]);
    for (size_t k = 0; k < values.size(); ++k) {
      if (!ascii) {
        AppendF32Le(out, values[k]);
        continue;
      }
      if (k > 0) out.push_back(' ');
      AppendNumber(out, values[k]);
    }
    if (colors) {
      for (unsigned char c : (*colors)[i]) {
        if (!ascii) {
          out.push_back(c);
          continue;
        }
        out.push_back(' ');
        Append(out, std::to_string(c));
      }
    }
    if (ascii) out.push_back('\n');
  }
  return WriteBinaryFile(path, out);
}

// ---------------------------------------------------------------- KITTI .bin

Result<PointCloud> ReadKittiBin(const std::filesystem::path& path, CloudReadInfo* info) {
  VLMA_ASSIGN_OR_RETURN(const Bytes bytes, ReadBinaryFile(path));
  if (bytes.size() % 16 != 0) {
    return DataLoss(path.string() + ": size " + std::to_string(bytes.size()) +
                    " bytes is not a multiple of 16 (float32 x y z intensity per point)");
  }
  const size_t n = bytes.size() / 16;
  CloudBuilder builder(true, n, n);
  const ScalarType f32{'F', 4};
  for (size_t i = 0; i < n; ++i) {
    const unsigned char* p = bytes.data() + 16 * i;
    if constexpr (std::endian::native == std::endian::little) {  // the file's order: copy
      float v[4];
      std::memcpy(v, p, sizeof v);
      builder.Add(v[0], v[1], v[2], v[3]);
    } else {
      builder.Add(LoadScalar(p, f32, false), LoadScalar(p + 4, f32, false), LoadScalar(p + 8, f32, false),
                  LoadScalar(p + 12, f32, false));
    }
  }
  return builder.Take(info);
}

Status WriteKittiBin(const std::filesystem::path& path, const PointCloud& cloud) {
  VLMA_RETURN_IF_ERROR(CheckCloud(cloud, path));
  Bytes out;
  out.reserve(cloud.size() * 16);
  for (size_t i = 0; i < cloud.size(); ++i) {
    for (int k = 0; k < 3; ++k) AppendF32Le(out, cloud.points[i][k]);
    AppendF32Le(out, cloud.has_intensity() ? cloud.intensity[i] : 0.0f);
  }
  return WriteBinaryFile(path, out);
}

// ---------------------------------------------------------------- dispatch

namespace {
std::string LowerExtension(const std::filesystem::path& path) {
  std::string ext = path.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  return ext;
}
}  // namespace

Result<PointCloud> ReadPointCloud(const std::filesystem::path& path, CloudReadInfo* info) {
  const std::string ext = LowerExtension(path);
  if (ext == ".pcd") return ReadPcd(path, info);
  if (ext == ".ply") return ReadPly(path, info);
  if (ext == ".bin") return ReadKittiBin(path, info);
  return InvalidArgument(Quoted(path) + "': unsupported point cloud extension '" + ext +
                         "' (expected .pcd, .ply or .bin)");
}

Status WritePointCloud(const std::filesystem::path& path, const PointCloud& cloud) {
  const std::string ext = LowerExtension(path);
  if (ext == ".pcd") return WritePcd(path, cloud);
  if (ext == ".ply") return WritePly(path, cloud);
  if (ext == ".bin") return WriteKittiBin(path, cloud);
  return InvalidArgument(Quoted(path) + "': unsupported point cloud extension '" + ext +
                         "' (expected .pcd, .ply or .bin)");
}

}  // namespace vlma
