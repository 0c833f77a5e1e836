#pragma once
/// Checksums of the upload protocol: CRC-32 (IEEE 802.3, as zlib's crc32()) per chunk and
/// SHA-256 of the whole archive (OpenSSL). Thread-compatible.

#include <cstdint>
#include <memory>
#include <span>
#include <string>

namespace vlma::cli {

std::uint32_t Crc32(std::span<const char> data);

class Sha256 {
 public:
  Sha256();
  ~Sha256();
  Sha256(const Sha256&) = delete;
  Sha256& operator=(const Sha256&) = delete;
  void Update(std::span<const char> data);
  /// 64 lower-case hex digits; ends the computation (further Updates start over).
  std::string HexDigest();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace vlma::cli
