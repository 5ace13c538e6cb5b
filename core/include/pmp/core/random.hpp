// Portable deterministic randomness: splitmix64 and our own mappings to integers, uniforms and
// normals, so that "same seed, same episode, same dataset" holds on every standard library
// (std::uniform_*_distribution, std::normal_distribution and std::hash are implementation
// defined). Used by the reader's shuffles, the simulator's scenes, the experts and the trainer.
#pragma once

#include <cmath>
#include <cstdint>
#include <string_view>

namespace pmp {

/// One step of splitmix64: a bijective 64-bit mix with good avalanche.
constexpr uint64_t splitmix64(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

/// A key for a tuple of values: mix(mix(a, b), c) ...
constexpr uint64_t mix(uint64_t a, uint64_t b) { return splitmix64(a ^ splitmix64(b)); }

/// 64-bit FNV-1a of the bytes of `text`: a fixed hash of names (tasks, streams) for seeding.
constexpr uint64_t hash_text(std::string_view text) {
  uint64_t h = 0xCBF29CE484222325ull;
  for (unsigned char c : text) h = (h ^ c) * 0x100000001B3ull;
  return h;
}

/// A small counter-based generator: the n-th draw is splitmix64(seed + n * golden).
class Rng {
 public:
  explicit Rng(uint64_t seed) : state_(seed) {}

  /// 64 uniform bits.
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
  /// Uniform in [0, 1), 53 bits.
  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }
  /// Uniform in [lo, hi).
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform(); }
  /// Standard normal (Box-Muller; two uniforms per draw, no cached pair, so every draw
  /// consumes the same number of states).
  double normal() {
    const double u1 = (static_cast<double>(next() >> 11) + 1.0) * 0x1.0p-53;  // (0, 1]: finite log
    const double u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
  }
  /// Normal with mean `mean` and standard deviation `stddev`.
  double normal(double mean, double stddev) { return mean + stddev * normal(); }

 private:
  uint64_t state_;
};

}  // namespace pmp
