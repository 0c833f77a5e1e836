#pragma once
/// Internal to vlma_storage (not part of its public API): little-endian byte writer and a
/// bounds-checked reader for the archive's binary blobs. A reader never reads past its
/// span; every failed read latches `ok() == false` and further reads return zeros, so a
/// decoder checks ok() once at the end (or where a count decides an allocation).
/// Value types; not thread-safe (one per blob being coded).

#include <cstdint>
#include <cstring>
#include <span>
#include <string>
#include <string_view>
#include <vector>

namespace vlma::storage_internal {

class ByteWriter {
 public:
  explicit ByteWriter(size_t reserve = 0) { bytes_.reserve(reserve); }

  void U8(std::uint8_t v) { bytes_.push_back(v); }
  void U16(std::uint16_t v) { Fixed(v); }
  void U32(std::uint32_t v) { Fixed(v); }
  void U64(std::uint64_t v) { Fixed(v); }
  void I32(std::int32_t v) { Fixed(static_cast<std::uint32_t>(v)); }
  void I64(std::int64_t v) { Fixed(static_cast<std::uint64_t>(v)); }
  void F32(float v) {
    std::uint32_t u = 0;
    std::memcpy(&u, &v, sizeof(u));
    Fixed(u);
  }
  void F64(double v) {
    std::uint64_t u = 0;
    std::memcpy(&u, &v, sizeof(u));
    Fixed(u);
  }
  /// u32 length + bytes.
  void String(std::string_view s) {
    U32(static_cast<std::uint32_t>(s.size()));
    Raw(std::span<const std::uint8_t>(reinterpret_cast<const std::uint8_t*>(s.data()), s.size()));
  }
  void Raw(std::span<const std::uint8_t> data) { bytes_.insert(bytes_.end(), data.begin(), data.end()); }
  /// Four ASCII characters, e.g. "VTJ1".
  void Magic(const char (&m)[5]) {
    for (int i = 0; i < 4; ++i) U8(static_cast<std::uint8_t>(m[i]));
  }

  size_t size() const { return bytes_.size(); }
  std::vector<std::uint8_t>& bytes() { return bytes_; }
  std::vector<std::uint8_t> Take() { return std::move(bytes_); }

 private:
  template <class U>
  void Fixed(U v) {
    for (size_t i = 0; i < sizeof(U); ++i) bytes_.push_back(static_cast<std::uint8_t>(v >> (8 * i)));
  }
  std::vector<std::uint8_t> bytes_;
};

class ByteReader {
 public:
  explicit ByteReader(std::span<const std::uint8_t> data) : data_(data) {}

  bool ok() const { return ok_; }
  size_t remaining() const { return ok_ ? data_.size() - pos_ : 0; }
  bool at_end() const { return ok_ && pos_ == data_.size(); }

  std::uint8_t U8() { return static_cast<std::uint8_t>(Fixed<std::uint8_t>()); }
  std::uint16_t U16() { return Fixed<std::uint16_t>(); }
  std::uint32_t U32() { return Fixed<std::uint32_t>(); }
  std::uint64_t U64() { return Fixed<std::uint64_t>(); }
  std::int32_t I32() { return static_cast<std::int32_t>(Fixed<std::uint32_t>()); }
  std::int64_t I64() { return static_cast<std::int64_t>(Fixed<std::uint64_t>()); }
  float F32() {
    const std::uint32_t u = Fixed<std::uint32_t>();
    float v = 0;
    std::memcpy(&v, &u, sizeof(v));
    return v;
  }
  double F64() {
    const std::uint64_t u = Fixed<std::uint64_t>();
    double v = 0;
    std::memcpy(&v, &u, sizeof(v));
    return v;
  }
  std::string String() {
    const std::uint32_t n = U32();
    const std::span<const std::uint8_t> raw = Raw(n);
    return std::string(reinterpret_cast<const char*>(raw.data()), raw.size());
  }
  /// The next n bytes (empty span and !ok() when fewer remain).
  std::span<const std::uint8_t> Raw(size_t n) {
    if (!Need(n)) return {};
    const std::span<const std::uint8_t> out = data_.subspan(pos_, n);
    pos_ += n;
    return out;
  }
  /// True (and consumes them) when the next four bytes are `m`.
  bool Magic(const char (&m)[5]) {
    const std::span<const std::uint8_t> raw = Raw(4);
    return ok_ && std::memcmp(raw.data(), m, 4) == 0;
  }
  /// True when `count` items of `item_bytes` each can still be read (guards allocations).
  bool CanHold(std::uint64_t count, std::uint64_t item_bytes) const {
    return ok_ && (item_bytes == 0 || count <= (data_.size() - pos_) / item_bytes);
  }

 private:
  bool Need(size_t n) {
    if (!ok_ || data_.size() - pos_ < n) {
      ok_ = false;
      return false;
    }
    return true;
  }
  template <class U>
  U Fixed() {
    if (!Need(sizeof(U))) return 0;
    std::uint64_t v = 0;
    for (size_t i = 0; i < sizeof(U); ++i) v |= static_cast<std::uint64_t>(data_[pos_ + i]) << (8 * i);
    pos_ += sizeof(U);
    return static_cast<U>(v);
  }

  std::span<const std::uint8_t> data_;
  size_t pos_ = 0;
  bool ok_ = true;
};

}  // namespace vlma::storage_internal
