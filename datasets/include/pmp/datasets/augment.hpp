// Per-sample augmentation of images and point maps (random shift, colour jitter, point
// noise). Each random choice is drawn from a seed derived from (loader seed, epoch, sample),
// so results do not depend on which worker thread assembles a sample.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string_view>

#include "pmp/datasets/config.hpp"

namespace pmp::datasets {

/// The seed of one sample's augmentation: a hash of (loader seed, epoch, flat sample index).
uint64_t sample_seed(uint64_t seed, int64_t epoch, int64_t flat_sample);

/// Crop offset of a random shift with padding `pad`: dx, dy in [0, 2 * pad], pixels. Output
/// pixel (u, v) takes padded pixel (u + dx, v + dy), i.e. input pixel
/// (clamp(u + dx - pad, 0, W - 1), clamp(v + dy - pad, 0, H - 1)).
struct ShiftOffset {
  int dx = 0, dy = 0;
  bool operator==(const ShiftOffset&) const = default;
};
/// The offset of `camera` for a sample; every image key of that camera uses it.
ShiftOffset draw_shift(uint64_t sample_seed, std::string_view camera, int pad);

/// Random shift of one image: pad by `pad` pixels replicating the edge, crop back to
/// height x width at `offset`. src and dst: [height, width, pixel_bytes] row-major (any
/// dtype and channel count), distinct buffers.
void shift_image(const void* src, void* dst, int height, int width, size_t pixel_bytes, int pad,
                 ShiftOffset offset);

/// Colour jitter factors of one camera for one sample (1 = unchanged).
struct ColorJitter {
  float brightness = 1, contrast = 1, saturation = 1;
};
ColorJitter draw_jitter(uint64_t sample_seed, std::string_view camera, const AugmentConfig& config);

/// Applies `jitter` in place to `pixels` uint8 RGB pixels [pixels, 3]: brightness scales each
/// value, contrast scales around the image's mean grey (Rec. 601 luma), saturation blends
/// each pixel with its grey; results are rounded and clamped to [0, 255].
void jitter_rgb(uint8_t* rgb, int64_t pixels, const ColorJitter& jitter);

/// Adds independent N(0, std^2) noise (metres) to x, y and z of every valid point of a
/// float32 point map [pixels, 3]; points equal to (0, 0, 0) are invalid and left as they are.
void add_point_noise(float* points, int64_t pixels, float std, uint64_t seed);

}  // namespace pmp::datasets
