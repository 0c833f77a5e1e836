#pragma once
// Helpers shared by the vpr tests: seeded random descriptors and the real-data folder.

#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <random>

#include "align/features.h"

namespace vlma::testing {

inline Descriptor RandomDescriptor(std::mt19937_64& rng) {
  Descriptor d;
  for (auto& byte : d) byte = static_cast<std::uint8_t>(rng());
  return d;
}

/// Copy of d with exactly `flips` distinct bits inverted.
inline Descriptor FlipBits(const Descriptor& d, int flips, std::mt19937_64& rng) {
  Descriptor out = d;
  std::vector<int> bits(256);
  for (int i = 0; i < 256; ++i) bits[i] = i;
  for (int i = 0; i < flips; ++i) {
    const int j = i + static_cast<int>(rng() % static_cast<std::uint64_t>(256 - i));
    std::swap(bits[i], bits[j]);
    out[bits[i] / 8] = static_cast<std::uint8_t>(out[bits[i] / 8] ^ (1u << (bits[i] % 8)));
  }
  return out;
}

/// $VLMA_REAL_DATA, or empty when unset.
inline std::filesystem::path RealDataDir() {
  const char* env = std::getenv("VLMA_REAL_DATA");
  return env == nullptr || *env == '\0' ? std::filesystem::path() : std::filesystem::path(env);
}

}  // namespace vlma::testing
