// Random shift, colour jitter and point noise on hand-made images.
#include "pmp/datasets/augment.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <numeric>
#include <vector>

namespace pmp::datasets {
namespace {

TEST(ShiftImage, PadsWithTheEdgeAndCropsAtTheOffset) {
  // 3 x 4 image of one byte per pixel: value = 10 * row + column.
  const int h = 3, w = 4;
  std::vector<uint8_t> src(h * w), dst(h * w);
  for (int v = 0; v < h; ++v)
    for (int u = 0; u < w; ++u) src[size_t(v * w + u)] = uint8_t(10 * v + u);
  // pad 2, offset (dx, dy) = (0, 3): shift right by 2 columns, up by 1 row.
  shift_image(src.data(), dst.data(), h, w, 1, 2, {0, 3});
  const std::vector<uint8_t> want = {10, 10, 10, 11,   // row 1, columns clamp(-2..1)
                                     20, 20, 20, 21,   // row 2
                                     20, 20, 20, 21};  // row 3 -> clamped to 2
  EXPECT_EQ(dst, want);
  // The centre offset is the identity; the largest moves left and down.
  shift_image(src.data(), dst.data(), h, w, 1, 2, {2, 2});
  EXPECT_EQ(dst, src);
  shift_image(src.data(), dst.data(), h, w, 1, 2, {4, 0});
  EXPECT_EQ(dst, (std::vector<uint8_t>{2, 3, 3, 3, 2, 3, 3, 3, 2, 3, 3, 3}));  // rows 0, 0, 0
}

TEST(ShiftImage, MovesWholePixelsOfAnySize) {
  const int h = 2, w = 3;
  std::vector<float> src(h * w * 3), dst(src.size());
  std::iota(src.begin(), src.end(), 0.0f);
  shift_image(src.data(), dst.data(), h, w, 3 * sizeof(float), 1, {2, 1});  // left by 1
  for (int v = 0; v < h; ++v)
    for (int u = 0; u < w; ++u)
      for (int c = 0; c < 3; ++c)
        EXPECT_EQ(dst[size_t((v * w + u) * 3 + c)],
                  src[size_t((v * w + std::min(u + 1, w - 1)) * 3 + c)]);
}

TEST(DrawShift, StaysInRangeAndDependsOnSeedAndCamera) {
  int differ = 0;
  for (uint64_t s = 0; s < 200; ++s) {
    const ShiftOffset a = draw_shift(s, "static", 4);
    EXPECT_GE(a.dx, 0);
    EXPECT_LE(a.dx, 8);
    EXPECT_GE(a.dy, 0);
    EXPECT_LE(a.dy, 8);
    EXPECT_EQ(a, draw_shift(s, "static", 4));
    differ += !(a == draw_shift(s, "gripper", 4));
  }
  EXPECT_GT(differ, 150);
  EXPECT_NE(sample_seed(1, 0, 5), sample_seed(1, 1, 5));
  EXPECT_NE(sample_seed(1, 0, 5), sample_seed(1, 0, 6));
}

TEST(JitterRgb, IdentityFactorsChangeNothingAndBrightnessScales) {
  std::vector<uint8_t> rgb = {10, 20, 30, 200, 100, 50, 0, 255, 128};
  auto copy = rgb;
  jitter_rgb(copy.data(), 3, {});
  EXPECT_EQ(copy, rgb);
  jitter_rgb(copy.data(), 3, {0.5f, 1, 1});
  EXPECT_EQ(copy, (std::vector<uint8_t>{5, 10, 15, 100, 50, 25, 0, 128, 64}));
  copy = rgb;
  jitter_rgb(copy.data(), 3, {1, 1, 0});  // grey: all channels equal
  for (int p = 0; p < 3; ++p) {
    EXPECT_EQ(copy[size_t(3 * p)], copy[size_t(3 * p + 1)]);
    EXPECT_EQ(copy[size_t(3 * p)], copy[size_t(3 * p + 2)]);
  }
  AugmentConfig c;
  c.brightness = 0.2f;
  for (uint64_t s = 0; s < 50; ++s) {
    const ColorJitter j = draw_jitter(s, "static", c);
    EXPECT_GE(j.brightness, 0.8f);
    EXPECT_LE(j.brightness, 1.2f);
    EXPECT_EQ(j.contrast, 1.0f);
  }
}

TEST(PointNoise, TouchesOnlyValidPointsWithTheRequestedSpread) {
  const int64_t n = 20000;
  std::vector<float> pts(size_t(3 * n), 1.0f);
  for (int64_t i = 0; i < n; i += 2)
    pts[size_t(3 * i)] = pts[size_t(3 * i + 1)] = pts[size_t(3 * i + 2)] = 0;
  add_point_noise(pts.data(), n, 0.01f, 3);
  double sum = 0, sq = 0;
  for (int64_t i = 0; i < n; ++i) {
    const float* p = pts.data() + 3 * i;
    if (i % 2 == 0) {
      EXPECT_EQ(p[0], 0.0f);
      EXPECT_EQ(p[2], 0.0f);
      continue;
    }
    for (int k = 0; k < 3; ++k) {
      sum += p[k] - 1.0;
      sq += (p[k] - 1.0) * (p[k] - 1.0);
    }
  }
  const double m = sum / (3.0 * n / 2), sd = std::sqrt(sq / (3.0 * n / 2) - m * m);
  EXPECT_NEAR(m, 0.0, 0.0005);
  EXPECT_NEAR(sd, 0.01, 0.0005);
}

}  // namespace
}  // namespace pmp::datasets
