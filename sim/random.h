#pragma once
/// Deterministic, platform-independent randomness for the simulator: SplitMix64 streams and
/// stateless hashes (so parallel rendering gives bit-identical output for a seed).

#include <cmath>
#include <cstdint>

namespace vlma::sim {

/// Stateless 64-bit mix (SplitMix64 finaliser).
inline std::uint64_t Mix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}
inline std::uint64_t Hash(std::uint64_t a, std::uint64_t b) { return Mix64(a ^ Mix64(b)); }
inline std::uint64_t Hash(std::uint64_t a, std::uint64_t b, std::uint64_t c) {
  return Hash(Hash(a, b), c);
}
/// Uniform in [0, 1) from a hash.
inline float HashToUnit(std::uint64_t h) { return static_cast<float>(h >> 40) * (1.0f / 16777216.0f); }
/// 2-D integer lattice hash -> [0, 1).
inline float Lattice(std::int32_t x, std::int32_t y, std::uint32_t seed) {
  const std::uint64_t k = (static_cast<std::uint64_t>(static_cast<std::uint32_t>(x)) << 32) |
                          static_cast<std::uint32_t>(y);
  return HashToUnit(Hash(k, seed));
}

/// A seeded stream of random numbers.
class Rng {
 public:
  explicit Rng(std::uint64_t seed) : state_(Mix64(seed)) {}
  std::uint64_t Next() { return Mix64(state_++); }
  double Uniform() { return static_cast<double>(Next() >> 11) * (1.0 / 9007199254740992.0); }
  double Uniform(double lo, double hi) { return lo + (hi - lo) * Uniform(); }
  int UniformInt(int lo, int hi) {  ///< inclusive
    return lo + static_cast<int>(Next() % static_cast<std::uint64_t>(hi - lo + 1));
  }
  bool Bernoulli(double p) { return Uniform() < p; }
  double Normal() {  ///< Box-Muller, standard normal
    const double u1 = std::max(Uniform(), 1e-300), u2 = Uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
  }
  double Normal(double mean, double sigma) { return mean + sigma * Normal(); }
  double Sign() { return Bernoulli(0.5) ? 1.0 : -1.0; }

 private:
  std::uint64_t state_;
};

}  // namespace vlma::sim
