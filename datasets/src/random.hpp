// Deterministic randomness for the reader, private to pmp_datasets. Everything derives from
// splitmix64 with our own mappings, so sequences are identical across standard libraries
// (std::uniform_int_distribution and friends are not).
#pragma once

#include <cstdint>

namespace pmp::datasets::detail {

inline uint64_t splitmix64(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

/// A key for a tuple of values: mix(mix(a, b), c) ...
inline uint64_t mix(uint64_t a, uint64_t b) { return splitmix64(a ^ splitmix64(b)); }

/// A small counter-based generator: the n-th draw is splitmix64(seed + n * golden).
class Rng {
 public:
  explicit Rng(uint64_t seed) : state_(seed) {}
  uint64_t next() {
    state_ += 0x9E3779B97F4A7C15ull;
    uint64_t x = state_;
    x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
    x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
    return x ^ (x >> 31);
  }
  /// Uniform in [0, n), n >= 1 (multiply-shift below 2^32, where the bias is under 2^-32).
  uint64_t below(uint64_t n) {
    if (n >= (1ull << 32)) return next() % n;
    return ((next() >> 32) * n) >> 32;
  }
  /// Uniform in [0, 1).
  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform(); }

 private:
  uint64_t state_;
};

}  // namespace pmp::datasets::detail
