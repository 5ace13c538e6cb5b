// Random shift, colour jitter and point noise.
#include "pmp/datasets/augment.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "pmp/core/random.hpp"

namespace pmp::datasets {

namespace {

uint8_t to_u8(float x) { return static_cast<uint8_t>(std::clamp(std::lround(x), 0L, 255L)); }

}  // namespace

uint64_t sample_seed(uint64_t seed, int64_t epoch, int64_t flat_sample) {
  return pmp::mix(pmp::mix(seed ^ 0xA5A5A5A5ull, uint64_t(epoch)), uint64_t(flat_sample));
}

ShiftOffset draw_shift(uint64_t seed, std::string_view camera, int pad) {
  if (pad <= 0) return {pad, pad};  // the identity crop
  pmp::Rng rng(pmp::mix(seed, hash_text(camera) ^ 0x5157ull));
  const auto span = uint64_t(2 * pad + 1);
  ShiftOffset o;
  o.dx = int(rng.below(span));
  o.dy = int(rng.below(span));
  return o;
}

void shift_image(const void* src, void* dst, int height, int width, size_t pixel_bytes, int pad,
                 ShiftOffset offset) {
  const auto* in = static_cast<const uint8_t*>(src);
  auto* out = static_cast<uint8_t*>(dst);
  const int sx = offset.dx - pad, sy = offset.dy - pad;  // source = destination + shift
  const size_t row = size_t(width) * pixel_bytes;
  // Columns [lo, hi) of the output read a contiguous run of the input row.
  const int lo = std::clamp(-sx, 0, width), hi = std::clamp(width - sx, lo, width);
  for (int v = 0; v < height; ++v) {
    const uint8_t* s = in + size_t(std::clamp(v + sy, 0, height - 1)) * row;
    uint8_t* d = out + size_t(v) * row;
    for (int u = 0; u < lo; ++u) std::memcpy(d + size_t(u) * pixel_bytes, s, pixel_bytes);
    if (hi > lo)
      std::memcpy(d + size_t(lo) * pixel_bytes, s + size_t(lo + sx) * pixel_bytes,
                  size_t(hi - lo) * pixel_bytes);
    const uint8_t* last = s + size_t(width - 1) * pixel_bytes;
    for (int u = hi; u < width; ++u) std::memcpy(d + size_t(u) * pixel_bytes, last, pixel_bytes);
  }
}

ColorJitter draw_jitter(uint64_t seed, std::string_view camera, const AugmentConfig& c) {
  pmp::Rng rng(pmp::mix(seed, hash_text(camera) ^ 0xC010ull));
  ColorJitter j;
  // Always three draws, so enabling one factor does not change the others' values.
  const double b = rng.uniform(), k = rng.uniform(), s = rng.uniform();
  j.brightness = float(1 + c.brightness * (2 * b - 1));
  j.contrast = float(1 + c.contrast * (2 * k - 1));
  j.saturation = float(1 + c.saturation * (2 * s - 1));
  return j;
}

void jitter_rgb(uint8_t* rgb, int64_t pixels, const ColorJitter& j) {
  if (pixels <= 0) return;
  auto luma = [](float r, float g, float b) { return 0.299f * r + 0.587f * g + 0.114f * b; };
  double sum = 0;
  for (int64_t i = 0; i < pixels; ++i) {
    const uint8_t* p = rgb + 3 * i;
    sum += luma(p[0], p[1], p[2]);
  }
  const float mean = float(sum / double(pixels)) * j.brightness;
  for (int64_t i = 0; i < pixels; ++i) {
    uint8_t* p = rgb + 3 * i;
    float c[3];
    for (int k = 0; k < 3; ++k) c[k] = (float(p[k]) * j.brightness - mean) * j.contrast + mean;
    const float g = luma(c[0], c[1], c[2]);
    for (int k = 0; k < 3; ++k) p[k] = to_u8(g + (c[k] - g) * j.saturation);
  }
}

void add_point_noise(float* points, int64_t pixels, float std, uint64_t seed) {
  if (!(std > 0)) return;
  pmp::Rng rng(seed);
  // Box-Muller gives two normals per pair of uniforms; keep the spare.
  double spare = 0;
  bool have_spare = false;
  auto normal = [&] {
    if (have_spare) {
      have_spare = false;
      return spare;
    }
    const double u = 1.0 - rng.uniform(), v = 6.283185307179586 * rng.uniform();
    const double r = std::sqrt(-2.0 * std::log(u));
    spare = r * std::sin(v);
    have_spare = true;
    return r * std::cos(v);
  };
  for (int64_t i = 0; i < pixels; ++i) {
    float* p = points + 3 * i;
    if (p[0] == 0 && p[1] == 0 && p[2] == 0) continue;
    for (int k = 0; k < 3; ++k) p[k] += float(std * normal());
  }
}

}  // namespace pmp::datasets
