#include "pmp/preprocess/pointmap.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>
#include <map>
#include <opencv2/imgproc.hpp>
#include <set>
#include <string>
#include <type_traits>
#include <vector>
#if defined(__x86_64__)
#include <immintrin.h>
#endif

#include "pmp/core/text.hpp"
#include "pmp/formats/codec.hpp"
#include "pmp/preprocess/pipeline.hpp"

namespace pmp::preprocess {

using formats::Array;
using formats::DType;
using formats::Intrinsics;

namespace {

/// Everything per frame that does not depend on the pixel, in float for the inner loop.
struct Kernel {
  int w = 0, h = 0;
  float m[12];                    // rows 0..2 of the combined transform
  std::vector<float> ax, ay, az;  // per column u: column 0 of m times (u - cx) / fx
  float zmin = 0, zmax = 0;
  bool has_box = false;
  struct {
    std::array<float, 3> min{}, max{};
  } box;  // the box in float, as the points are compared
};

Kernel make_kernel(const Intrinsics& k, const Pose& camera_to_world, const UnprojectOptions& o) {
  Pose t = camera_to_world;
  // An OpenGL camera point is diag(1, -1, -1) times the OpenCV one: fold that into the pose.
  if (k.convention == "opengl") t = multiply(t, {1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1});
  if (o.output_transform) t = multiply(*o.output_transform, t);
  Kernel kr;
  kr.w = k.width;
  kr.h = k.height;
  for (int i = 0; i < 12; ++i) kr.m[i] = static_cast<float>(t[i]);
  kr.ax.resize(size_t(k.width));
  kr.ay.resize(size_t(k.width));
  kr.az.resize(size_t(k.width));
  for (int u = 0; u < k.width; ++u) {
    const double xf = (u - k.cx) / k.fx;
    kr.ax[size_t(u)] = static_cast<float>(t[0] * xf);
    kr.ay[size_t(u)] = static_cast<float>(t[4] * xf);
    kr.az[size_t(u)] = static_cast<float>(t[8] * xf);
  }
  // z > 0 always; NaN fails every comparison, inf fails z <= FLT_MAX.
  kr.zmin = std::max(o.min_depth, std::numeric_limits<float>::denorm_min());
  kr.zmax = std::min(o.max_depth, std::numeric_limits<float>::max());
  if (o.box) {
    kr.has_box = true;
    for (int i = 0; i < 3; ++i) {
      kr.box.min[size_t(i)] = float(o.box->min[size_t(i)]);
      kr.box.max[size_t(i)] = float(o.box->max[size_t(i)]);
    }
  }
  return kr;
}

std::atomic<int> g_simd_limit{2};

#if defined(__SSE2__)
/// The 4 valid bytes (little-endian) for each 4-bit compare mask.
constexpr uint32_t kMaskBytes[16] = {
    0x00000000, 0x00000001, 0x00000100, 0x00000101, 0x00010000, 0x00010001, 0x00010100, 0x00010101,
    0x01000000, 0x01000001, 0x01000100, 0x01000101, 0x01010000, 0x01010001, 0x01010100, 0x01010101};
#endif

/// One row: contiguous loads and stores, a select instead of a branch, SSE2 for 4 pixels at a
/// time and a scalar loop for the rest.
template <bool kBox, class Depth>
int64_t unproject_row(const Kernel& k, const Depth* __restrict depth, float scale, float yf,
                      float* __restrict out, uint8_t* __restrict valid, int start) {
  const float* m = k.m;
  // Per-row part of the direction: column 1 times (v - cy) / fy, plus column 2.
  const float bx = m[1] * yf + m[2], by = m[5] * yf + m[6], bz = m[9] * yf + m[10];
  const float tx = m[3], ty = m[7], tz = m[11];
  const float* __restrict ax = k.ax.data();
  const float* __restrict ay = k.ay.data();
  const float* __restrict az = k.az.data();
  int64_t count = 0;
  int u = start;
#if defined(__SSE2__)
  // 4 pixels at a time with SSE2 (the x86-64 baseline, so no build flags are needed): the
  // compiler does not vectorise the interleaved xyz stores at -O2 by itself.
  const __m128 vbx = _mm_set1_ps(bx), vby = _mm_set1_ps(by), vbz = _mm_set1_ps(bz);
  const __m128 vtx = _mm_set1_ps(tx), vty = _mm_set1_ps(ty), vtz = _mm_set1_ps(tz);
  const __m128 vmin = _mm_set1_ps(k.zmin), vmax = _mm_set1_ps(k.zmax);
  const __m128 vscale = _mm_set1_ps(scale);
  for (; u + 4 <= k.w; u += 4) {
    __m128 z;
    if constexpr (std::is_same_v<Depth, float>) {
      z = _mm_loadu_ps(depth + u);
    } else {
      const __m128i raw = _mm_loadl_epi64(reinterpret_cast<const __m128i*>(depth + u));
      z = _mm_mul_ps(_mm_cvtepi32_ps(_mm_unpacklo_epi16(raw, _mm_setzero_si128())), vscale);
    }
    const __m128 x = _mm_add_ps(_mm_mul_ps(z, _mm_add_ps(_mm_loadu_ps(ax + u), vbx)), vtx);
    const __m128 y = _mm_add_ps(_mm_mul_ps(z, _mm_add_ps(_mm_loadu_ps(ay + u), vby)), vty);
    const __m128 zz = _mm_add_ps(_mm_mul_ps(z, _mm_add_ps(_mm_loadu_ps(az + u), vbz)), vtz);
    // Ordered compares: NaN depth fails both.
    __m128 ok = _mm_and_ps(_mm_cmpge_ps(z, vmin), _mm_cmple_ps(z, vmax));
    if constexpr (kBox) {
      ok = _mm_and_ps(ok, _mm_and_ps(_mm_cmpge_ps(x, _mm_set1_ps(k.box.min[0])),
                                     _mm_cmple_ps(x, _mm_set1_ps(k.box.max[0]))));
      ok = _mm_and_ps(ok, _mm_and_ps(_mm_cmpge_ps(y, _mm_set1_ps(k.box.min[1])),
                                     _mm_cmple_ps(y, _mm_set1_ps(k.box.max[1]))));
      ok = _mm_and_ps(ok, _mm_and_ps(_mm_cmpge_ps(zz, _mm_set1_ps(k.box.min[2])),
                                     _mm_cmple_ps(zz, _mm_set1_ps(k.box.max[2]))));
    }
    const __m128 mx = _mm_and_ps(x, ok), my = _mm_and_ps(y, ok), mz = _mm_and_ps(zz, ok);
    // Interleave (x0..x3), (y0..y3), (z0..z3) into x0 y0 z0 x1 | y1 z1 x2 y2 | z2 x3 y3 z3.
    const __m128 xy_lo = _mm_unpacklo_ps(mx, my), xy_hi = _mm_unpackhi_ps(mx, my);
    const __m128 zx_lo = _mm_unpacklo_ps(mz, mx), zx_hi = _mm_unpackhi_ps(mz, mx);
    const __m128 yz_lo = _mm_unpacklo_ps(my, mz), yz_hi = _mm_unpackhi_ps(my, mz);
    _mm_storeu_ps(out + 3 * u, _mm_shuffle_ps(xy_lo, zx_lo, _MM_SHUFFLE(3, 0, 1, 0)));
    _mm_storeu_ps(out + 3 * u + 4, _mm_shuffle_ps(yz_lo, xy_hi, _MM_SHUFFLE(1, 0, 3, 2)));
    _mm_storeu_ps(out + 3 * u + 8, _mm_shuffle_ps(zx_hi, yz_hi, _MM_SHUFFLE(3, 2, 3, 0)));
    const int bits = _mm_movemask_ps(ok);
    const uint32_t bytes = kMaskBytes[bits];
    std::memcpy(valid + u, &bytes, 4);
    count += __builtin_popcount(static_cast<unsigned>(bits));
  }
#endif
  for (; u < k.w; ++u) {
    const float z = static_cast<float>(depth[u]) * scale;
    const float px = z * (ax[u] + bx) + tx;
    const float py = z * (ay[u] + by) + ty;
    const float pz = z * (az[u] + bz) + tz;
    bool ok = z >= k.zmin && z <= k.zmax;
    if constexpr (kBox) {
      ok = ok && px >= k.box.min[0] && px <= k.box.max[0] && py >= k.box.min[1] &&
           py <= k.box.max[1] && pz >= k.box.min[2] && pz <= k.box.max[2];
    }
    out[3 * u] = ok ? px : 0.0f;
    out[3 * u + 1] = ok ? py : 0.0f;
    out[3 * u + 2] = ok ? pz : 0.0f;
    valid[u] = ok ? 1 : 0;
    count += ok ? 1 : 0;
  }
  return count;
}

#if defined(__x86_64__) && defined(__GNUC__)
/// The first multiple-of-8 pixels of a row with AVX2, for CPUs that have it (checked at run
/// time, so the build stays baseline x86-64). Same formula as the SSE2 and scalar loops; the
/// compiler may fuse multiply-adds here, so results agree to float rounding (about 1e-7
/// relative), not bit for bit. Returns the pixels done through `done`.
template <bool kBox, class Depth>
__attribute__((target("avx2"))) int64_t unproject_row_avx2(const Kernel& k,
                                                           const Depth* __restrict depth,
                                                           float scale, float yf,
                                                           float* __restrict out,
                                                           uint8_t* __restrict valid, int& done) {
  const float* m = k.m;
  const __m256 vbx = _mm256_set1_ps(m[1] * yf + m[2]), vby = _mm256_set1_ps(m[5] * yf + m[6]),
               vbz = _mm256_set1_ps(m[9] * yf + m[10]);
  const __m256 vtx = _mm256_set1_ps(m[3]), vty = _mm256_set1_ps(m[7]), vtz = _mm256_set1_ps(m[11]);
  const __m256 vmin = _mm256_set1_ps(k.zmin), vmax = _mm256_set1_ps(k.zmax);
  const __m256 vscale = _mm256_set1_ps(scale);
  int64_t count = 0;
  int u = 0;
  for (; u + 8 <= k.w; u += 8) {
    __m256 z;
    if constexpr (std::is_same_v<Depth, float>) {
      z = _mm256_loadu_ps(depth + u);
    } else {
      const __m128i raw = _mm_loadu_si128(reinterpret_cast<const __m128i*>(depth + u));
      z = _mm256_mul_ps(_mm256_cvtepi32_ps(_mm256_cvtepu16_epi32(raw)), vscale);
    }
    const __m256 x =
        _mm256_add_ps(_mm256_mul_ps(z, _mm256_add_ps(_mm256_loadu_ps(k.ax.data() + u), vbx)), vtx);
    const __m256 y =
        _mm256_add_ps(_mm256_mul_ps(z, _mm256_add_ps(_mm256_loadu_ps(k.ay.data() + u), vby)), vty);
    const __m256 zz =
        _mm256_add_ps(_mm256_mul_ps(z, _mm256_add_ps(_mm256_loadu_ps(k.az.data() + u), vbz)), vtz);
    __m256 ok =
        _mm256_and_ps(_mm256_cmp_ps(z, vmin, _CMP_GE_OQ), _mm256_cmp_ps(z, vmax, _CMP_LE_OQ));
    if constexpr (kBox) {
      const __m256 p[3] = {x, y, zz};
      for (size_t i = 0; i < 3; ++i) {
        const __m256 lo = _mm256_set1_ps(k.box.min[i]), hi = _mm256_set1_ps(k.box.max[i]);
        ok = _mm256_and_ps(ok, _mm256_and_ps(_mm256_cmp_ps(p[i], lo, _CMP_GE_OQ),
                                             _mm256_cmp_ps(p[i], hi, _CMP_LE_OQ)));
      }
    }
    const __m256 mx = _mm256_and_ps(x, ok), my = _mm256_and_ps(y, ok), mz = _mm256_and_ps(zz, ok);
    // The SSE2 interleave within each 128-bit lane, then the lanes put in order.
    const __m256 xy_lo = _mm256_unpacklo_ps(mx, my), xy_hi = _mm256_unpackhi_ps(mx, my);
    const __m256 zx_lo = _mm256_unpacklo_ps(mz, mx), zx_hi = _mm256_unpackhi_ps(mz, mx);
    const __m256 yz_lo = _mm256_unpacklo_ps(my, mz), yz_hi = _mm256_unpackhi_ps(my, mz);
    const __m256 o0 = _mm256_shuffle_ps(xy_lo, zx_lo, _MM_SHUFFLE(3, 0, 1, 0));
    const __m256 o1 = _mm256_shuffle_ps(yz_lo, xy_hi, _MM_SHUFFLE(1, 0, 3, 2));
    const __m256 o2 = _mm256_shuffle_ps(zx_hi, yz_hi, _MM_SHUFFLE(3, 2, 3, 0));
    _mm256_storeu_ps(out + 3 * u, _mm256_permute2f128_ps(o0, o1, 0x20));
    _mm256_storeu_ps(out + 3 * u + 8, _mm256_permute2f128_ps(o2, o0, 0x30));
    _mm256_storeu_ps(out + 3 * u + 16, _mm256_permute2f128_ps(o1, o2, 0x31));
    const int bits = _mm256_movemask_ps(ok);
    const uint64_t bytes =
        uint64_t(kMaskBytes[bits & 15]) | (uint64_t(kMaskBytes[(bits >> 4) & 15]) << 32);
    std::memcpy(valid + u, &bytes, 8);
    count += __builtin_popcount(static_cast<unsigned>(bits));
  }
  done = u;
  return count;
}

/// Index tables that interleave 16 x, y, z values into 48 floats with two two-source permutes
/// per 16 outputs: first x and y into place, then z.
struct Interleave16 {
  int32_t xy[3][16], z[3][16];
};
constexpr Interleave16 make_interleave16() {
  Interleave16 t{};
  for (int c = 0; c < 3; ++c)
    for (int i = 0; i < 16; ++i) {
      const int j = 16 * c + i, pixel = j / 3, comp = j % 3;
      t.xy[c][i] = comp == 0 ? pixel : comp == 1 ? 16 + pixel : 0;
      t.z[c][i] = comp == 2 ? 16 + pixel : i;
    }
  return t;
}
constexpr Interleave16 kInterleave16 = make_interleave16();

/// A whole frame, 16 pixels at a time with AVX-512F (+BW/VL for the mask bytes); same
/// arithmetic as the other paths. One call per frame, not per row: at 128 pixels a row, the
/// per-row set-up (broadcasts, index tables, calls) cost a third of the time. Row tails that
/// are not a multiple of 16 pixels go to the scalar loop.
template <bool kBox, class Depth>
__attribute__((target("avx512f,avx512bw,avx512vl"))) int64_t unproject_frame_avx512(
    const Kernel& k, const Depth* __restrict depth, float scale, const Intrinsics& intr,
    float* __restrict out, uint8_t* __restrict valid) {
  const float* m = k.m;
  const __m512 vtx = _mm512_set1_ps(m[3]), vty = _mm512_set1_ps(m[7]), vtz = _mm512_set1_ps(m[11]);
  const __m512 vmin = _mm512_set1_ps(k.zmin), vmax = _mm512_set1_ps(k.zmax);
  const __m512 vscale = _mm512_set1_ps(scale);
  // Named registers, not arrays: GCC keeps arrays of vectors on the stack and the box test
  // then costs as much as everything else.
  const __m512 lo_x = _mm512_set1_ps(k.box.min[0]), hi_x = _mm512_set1_ps(k.box.max[0]);
  const __m512 lo_y = _mm512_set1_ps(k.box.min[1]), hi_y = _mm512_set1_ps(k.box.max[1]);
  const __m512 lo_z = _mm512_set1_ps(k.box.min[2]), hi_z = _mm512_set1_ps(k.box.max[2]);
  const __m512i ixy0 = _mm512_loadu_si512(kInterleave16.xy[0]),
                ixy1 = _mm512_loadu_si512(kInterleave16.xy[1]),
                ixy2 = _mm512_loadu_si512(kInterleave16.xy[2]);
  const __m512i iz0 = _mm512_loadu_si512(kInterleave16.z[0]),
                iz1 = _mm512_loadu_si512(kInterleave16.z[1]),
                iz2 = _mm512_loadu_si512(kInterleave16.z[2]);
  const __m128i one = _mm_set1_epi8(1);
  const float* __restrict ax = k.ax.data();
  const float* __restrict ay = k.ay.data();
  const float* __restrict az = k.az.data();
  const size_t w = size_t(k.w);
  int64_t count = 0;
  for (int v = 0; v < k.h; ++v) {
    const float yf = static_cast<float>((v - intr.cy) / intr.fy);
    const __m512 vbx = _mm512_set1_ps(m[1] * yf + m[2]), vby = _mm512_set1_ps(m[5] * yf + m[6]),
                 vbz = _mm512_set1_ps(m[9] * yf + m[10]);
    const Depth* row = depth + size_t(v) * w;
    float* row_out = out + 3 * size_t(v) * w;
    uint8_t* row_valid = valid + size_t(v) * w;
    int u = 0;
    for (; u + 16 <= k.w; u += 16) {
      __m512 z;
      if constexpr (std::is_same_v<Depth, float>) {
        z = _mm512_loadu_ps(row + u);
      } else {
        const __m256i raw = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(row + u));
        // The maskz forms: the plain ones trip a GCC 12 -Wmaybe-uninitialized false positive.
        const __m512i wide = _mm512_maskz_cvtepu16_epi32(0xFFFF, raw);
        z = _mm512_mul_ps(_mm512_maskz_cvtepi32_ps(0xFFFF, wide), vscale);
      }
      const __m512 x =
          _mm512_add_ps(_mm512_mul_ps(z, _mm512_add_ps(_mm512_loadu_ps(ax + u), vbx)), vtx);
      const __m512 y =
          _mm512_add_ps(_mm512_mul_ps(z, _mm512_add_ps(_mm512_loadu_ps(ay + u), vby)), vty);
      const __m512 zz =
          _mm512_add_ps(_mm512_mul_ps(z, _mm512_add_ps(_mm512_loadu_ps(az + u), vbz)), vtz);
      __mmask16 ok =
          _mm512_cmp_ps_mask(z, vmin, _CMP_GE_OQ) & _mm512_cmp_ps_mask(z, vmax, _CMP_LE_OQ);
      if constexpr (kBox) {
        ok = _mm512_mask_cmp_ps_mask(ok, x, lo_x, _CMP_GE_OQ);
        ok = _mm512_mask_cmp_ps_mask(ok, x, hi_x, _CMP_LE_OQ);
        ok = _mm512_mask_cmp_ps_mask(ok, y, lo_y, _CMP_GE_OQ);
        ok = _mm512_mask_cmp_ps_mask(ok, y, hi_y, _CMP_LE_OQ);
        ok = _mm512_mask_cmp_ps_mask(ok, zz, lo_z, _CMP_GE_OQ);
        ok = _mm512_mask_cmp_ps_mask(ok, zz, hi_z, _CMP_LE_OQ);
      }
      const __m512 mx = _mm512_maskz_mov_ps(ok, x), my = _mm512_maskz_mov_ps(ok, y),
                   mz = _mm512_maskz_mov_ps(ok, zz);
      _mm512_storeu_ps(row_out + 3 * u,
                       _mm512_permutex2var_ps(_mm512_permutex2var_ps(mx, ixy0, my), iz0, mz));
      _mm512_storeu_ps(row_out + 3 * u + 16,
                       _mm512_permutex2var_ps(_mm512_permutex2var_ps(mx, ixy1, my), iz1, mz));
      _mm512_storeu_ps(row_out + 3 * u + 32,
                       _mm512_permutex2var_ps(_mm512_permutex2var_ps(mx, ixy2, my), iz2, mz));
      _mm_storeu_si128(reinterpret_cast<__m128i*>(row_valid + u), _mm_maskz_mov_epi8(ok, one));
      count += __builtin_popcount(static_cast<unsigned>(ok));
    }
    if (u < k.w) count += unproject_row<kBox>(k, row, scale, yf, row_out, row_valid, u);
  }
  return count;
}

bool cpu_has_avx512() {
  static const bool has = __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
                          __builtin_cpu_supports("avx512vl");
  return has && g_simd_limit.load(std::memory_order_relaxed) >= 2;
}

bool cpu_has_avx2() {
  static const bool has = __builtin_cpu_supports("avx2");
  return has && g_simd_limit.load(std::memory_order_relaxed) >= 1;
}
#endif

template <bool kBox, class Depth>
int64_t unproject_row_any(const Kernel& k, const Depth* depth, float scale, float yf, float* out,
                          uint8_t* valid) {
  int done = 0;
  int64_t count = 0;
#if defined(__x86_64__) && defined(__GNUC__)
  if (cpu_has_avx2()) count = unproject_row_avx2<kBox>(k, depth, scale, yf, out, valid, done);
#endif
  return count + unproject_row<kBox>(k, depth, scale, yf, out, valid, done);
}

template <class Depth>
int64_t unproject_impl(const Depth* depth, const Intrinsics& intr, const Pose& pose,
                       const UnprojectOptions& o, void* points, uint8_t* valid, PointDType dtype) {
  const Kernel k = make_kernel(intr, pose, o);
  const float scale = std::is_same_v<Depth, float> ? 1.0f : o.depth_scale;
  const size_t w = size_t(k.w);
#if defined(__x86_64__) && defined(__GNUC__)
  if (dtype == PointDType::kFloat32 && cpu_has_avx512())
    return k.has_box ? unproject_frame_avx512<true>(k, depth, scale, intr,
                                                    static_cast<float*>(points), valid)
                     : unproject_frame_avx512<false>(k, depth, scale, intr,
                                                     static_cast<float*>(points), valid);
#endif
  std::vector<float> row_buffer(dtype == PointDType::kFloat16 ? 3 * w : 0);
  int64_t count = 0;
  for (int v = 0; v < k.h; ++v) {
    const float yf = static_cast<float>((v - intr.cy) / intr.fy);
    const size_t px = size_t(v) * w;
    float* out =
        dtype == PointDType::kFloat32 ? static_cast<float*>(points) + 3 * px : row_buffer.data();
    count += k.has_box ? unproject_row_any<true>(k, depth + px, scale, yf, out, valid + px)
                       : unproject_row_any<false>(k, depth + px, scale, yf, out, valid + px);
    if (dtype == PointDType::kFloat16) {
      uint16_t* half = static_cast<uint16_t*>(points) + 3 * px;
      for (size_t i = 0; i < 3 * w; ++i) half[i] = formats::float_to_half(out[i]);
    }
  }
  return count;
}

}  // namespace

int64_t unproject_depth(const float* depth, const Intrinsics& intrinsics,
                        const Pose& camera_to_world, const UnprojectOptions& options, void* points,
                        uint8_t* valid, PointDType dtype) {
  return unproject_impl(depth, intrinsics, camera_to_world, options, points, valid, dtype);
}

int64_t unproject_depth(const uint16_t* depth, const Intrinsics& intrinsics,
                        const Pose& camera_to_world, const UnprojectOptions& options, void* points,
                        uint8_t* valid, PointDType dtype) {
  return unproject_impl(depth, intrinsics, camera_to_world, options, points, valid, dtype);
}

void set_unproject_simd_limit(int level) { g_simd_limit.store(level, std::memory_order_relaxed); }

// --- Resizing ---------------------------------------------------------------------------------

void resize_nearest(const void* src, int64_t frames, int src_w, int src_h, size_t pixel_bytes,
                    int dst_w, int dst_h, void* dst) {
  // Source column of each destination column, as a byte offset, computed once.
  std::vector<size_t> col(static_cast<size_t>(dst_w));
  for (int u = 0; u < dst_w; ++u) {
    const int64_t s = (2 * int64_t(u) + 1) * src_w / (2 * int64_t(dst_w));
    col[size_t(u)] = size_t(std::min<int64_t>(s, src_w - 1)) * pixel_bytes;
  }
  const auto* in = static_cast<const uint8_t*>(src);
  auto* out = static_cast<uint8_t*>(dst);
  const size_t src_row = size_t(src_w) * pixel_bytes, src_frame = src_row * size_t(src_h);
  const size_t dst_row = size_t(dst_w) * pixel_bytes;
  for (int64_t f = 0; f < frames; ++f) {
    for (int v = 0; v < dst_h; ++v) {
      const int64_t sv =
          std::min<int64_t>((2 * int64_t(v) + 1) * src_h / (2 * int64_t(dst_h)), src_h - 1);
      const uint8_t* row = in + size_t(f) * src_frame + size_t(sv) * src_row;
      uint8_t* o = out + (size_t(f) * size_t(dst_h) + size_t(v)) * dst_row;
      for (int u = 0; u < dst_w; ++u)
        std::memcpy(o + size_t(u) * pixel_bytes, row + col[size_t(u)], pixel_bytes);
    }
  }
}

Array resize_nearest(const Array& frames, int new_w, int new_h) {
  Array out;
  out.dtype = frames.dtype;
  out.shape = frames.shape;
  if (frames.shape.size() < 3) return frames;  // not {T, H, W, ...}
  size_t pixel = formats::dtype_size(frames.dtype);
  for (size_t i = 3; i < frames.shape.size(); ++i) pixel *= size_t(frames.shape[i]);
  out.shape[1] = new_h;
  out.shape[2] = new_w;
  out.bytes.resize(size_t(frames.shape[0]) * size_t(new_w) * size_t(new_h) * pixel);
  resize_nearest(frames.bytes.data(), frames.shape[0], int(frames.shape[2]), int(frames.shape[1]),
                 pixel, new_w, new_h, out.bytes.data());
  return out;
}

Array resize_rgb_area(const Array& frames, int new_w, int new_h) {
  Array out;
  out.dtype = DType::kUInt8;
  out.shape = {frames.shape[0], new_h, new_w, 3};
  out.bytes.resize(size_t(frames.shape[0]) * size_t(new_w) * size_t(new_h) * 3);
  const int h = int(frames.shape[1]), w = int(frames.shape[2]);
  for (int64_t t = 0; t < frames.shape[0]; ++t) {
    // cv::Mat wraps the bytes without copying; const_cast because Mat has no const view.
    const cv::Mat src(h, w, CV_8UC3,
                      const_cast<uint8_t*>(frames.bytes.data()) + size_t(t) * size_t(h * w * 3));
    cv::Mat dst(new_h, new_w, CV_8UC3, out.bytes.data() + size_t(t) * size_t(new_h * new_w * 3));
    cv::resize(src, dst, cv::Size(new_w, new_h), 0, 0, cv::INTER_AREA);
  }
  return out;
}

Intrinsics rescale_intrinsics(const Intrinsics& k, int new_w, int new_h) {
  Intrinsics out = k;
  const double sx = double(new_w) / k.width, sy = double(new_h) / k.height;
  out.fx = k.fx * sx;
  out.fy = k.fy * sy;
  out.cx = (k.cx + 0.5) * sx - 0.5;
  out.cy = (k.cy + 0.5) * sy - 0.5;
  out.width = new_w;
  out.height = new_h;
  return out;
}

// --- The dataset operation --------------------------------------------------------------------

namespace {

Status bad(const std::string& dataset, const formats::EpisodeInfo* e, const std::string& camera,
           const std::string& what) {
  std::string m = "dataset " + dataset + ": ";
  if (e) m += formats::episode_label(*e) + ", ";
  m += "camera '" + camera + "': " + what;
  return pmp::make_error(StatusCode::kInvalidArgument, m);
}

/// What one source camera reads and writes.
struct CameraPlan {
  std::string camera, out_camera;      // out_camera = camera, or camera_WxH with --size
  std::string depth, extrinsics, rgb;  // input stream names (rgb, extrinsics may be empty)
  const formats::StreamSpec* depth_spec = nullptr;
  int out_w = 0, out_h = 0;
  std::vector<formats::StreamSpec> outputs;
};

Result<Pose> pose_at(const Array& extrinsics, int64_t t) {
  Pose m;
  if (extrinsics.dtype == DType::kFloat64) {
    const double* p = extrinsics.as<double>().data() + 16 * t;
    std::copy(p, p + 16, m.begin());
  } else {
    const float* p = extrinsics.as<float>().data() + 16 * t;
    std::copy(p, p + 16, m.begin());
  }
  return m;
}

}  // namespace

Result<PointmapJobReport> compute_pointmaps(const std::filesystem::path& path,
                                            const PointmapJobOptions& options) {
  const std::string ds_name = path.string();
  auto opened = formats::Dataset::open(path);
  if (!opened.ok()) return opened.status();
  const formats::Dataset& ds = **opened;
  PointmapJobReport report;
  report.version_before = ds.version();

  if (options.frame != "world" && options.frame != "base" && options.frame != "camera")
    return pmp::make_error(StatusCode::kInvalidArgument,
                           "frame must be world, base or camera, not '" + options.frame + "'");
  if (options.frame == "base" && !options.base_transform)
    return pmp::make_error(StatusCode::kInvalidArgument,
                           "frame 'base' needs the world-to-base transform");
  if (!(options.min_depth >= 0) || !(options.max_depth > options.min_depth))
    return pmp::make_error(StatusCode::kInvalidArgument, "need 0 <= min_depth < max_depth");
  if (options.size && (options.size->first <= 0 || options.size->second <= 0))
    return pmp::make_error(StatusCode::kInvalidArgument, "size must be positive");

  // Cameras: as asked, or every camera with a depth stream.
  std::vector<std::string> cameras = options.cameras;
  const std::string prefix = options.depth_prefix + "/";
  if (cameras.empty())
    for (const auto& [name, spec] : ds.manifest().streams)
      if (name.rfind(prefix, 0) == 0) cameras.push_back(name.substr(prefix.size()));
  if (cameras.empty())
    return pmp::make_error(StatusCode::kNotFound,
                           "dataset " + ds_name + ": no '" + prefix + "<camera>' depth streams");

  const auto& episodes = ds.episodes();
  std::vector<CameraPlan> plans;
  std::set<std::string> out_names;
  for (const auto& cam : cameras) {
    CameraPlan p;
    p.camera = cam;
    p.depth = prefix + cam;
    p.depth_spec = ds.stream(p.depth);
    if (!p.depth_spec) return bad(ds_name, nullptr, cam, "no stream '" + p.depth + "'");
    const auto& ds_spec = *p.depth_spec;
    if (ds_spec.shape.size() != 2 ||
        (ds_spec.dtype != DType::kFloat32 && ds_spec.dtype != DType::kUInt16))
      return bad(ds_name, nullptr, cam,
                 "stream '" + p.depth + "' must be float32 or uint16 [H,W], is " +
                     std::string(formats::dtype_name(ds_spec.dtype)) + " " +
                     shape_text(ds_spec.shape));
    if (ds_spec.dtype == DType::kUInt16 && !ds_spec.attrs.contains("depth_scale"))
      return bad(ds_name, nullptr, cam, "uint16 stream '" + p.depth + "' has no depth_scale");
    if (options.frame != "camera") {
      p.extrinsics = "extrinsics/" + cam;
      const auto* es = ds.stream(p.extrinsics);
      if (!es)
        return bad(ds_name, nullptr, cam,
                   "no stream '" + p.extrinsics +
                       "' (camera poses); use --frame camera for camera-frame point maps");
      if (es->shape != std::vector<int64_t>{4, 4} ||
          (es->dtype != DType::kFloat64 && es->dtype != DType::kFloat32))
        return bad(ds_name, nullptr, cam,
                   "stream '" + p.extrinsics + "' must be float32 or float64 [4,4], is " +
                       std::string(formats::dtype_name(es->dtype)) + " " + shape_text(es->shape));
    }
    const int h = int(ds_spec.shape[0]), w = int(ds_spec.shape[1]);
    p.out_w = options.size ? options.size->first : w;
    p.out_h = options.size ? options.size->second : h;
    p.out_camera =
        options.size ? cam + "_" + std::to_string(p.out_w) + "x" + std::to_string(p.out_h) : cam;
    // Resized RGB only when every episode has it, since every output must exist everywhere.
    if (options.size && ds.stream("rgb/" + cam)) {
      bool all = true;
      for (const auto& e : episodes) all = all && e.has_stream("rgb/" + cam);
      if (all) p.rgb = "rgb/" + cam;
    }

    nlohmann::json attrs = {
        {"frame", options.frame},
        {"source", p.depth},
        {"unit", "m"},
        {"min_depth", options.min_depth},
        {"max_depth", std::isfinite(options.max_depth) ? nlohmann::json(options.max_depth)
                                                       : nlohmann::json(nullptr)}};
    if (options.box)
      attrs["box"] = {options.box->min[0], options.box->min[1], options.box->min[2],
                      options.box->max[0], options.box->max[1], options.box->max[2]};
    if (options.frame == "base") attrs["base_transform"] = *options.base_transform;
    if (options.size) attrs["resized_from"] = cam;
    formats::StreamSpec pm;
    pm.name = "pointmap/" + p.out_camera;
    pm.dtype = options.dtype == PointDType::kFloat16 ? DType::kFloat16 : DType::kFloat32;
    pm.shape = {p.out_h, p.out_w, 3};
    pm.filter = formats::Filter::kShuffle;
    pm.attrs = attrs;
    formats::StreamSpec valid;
    valid.name = "pointmap_valid/" + p.out_camera;
    valid.dtype = DType::kUInt8;
    valid.shape = {p.out_h, p.out_w};
    valid.attrs = {{"source", p.depth}};
    p.outputs = {pm, valid};
    if (options.size) {
      formats::StreamSpec d = ds_spec;
      d.name = prefix + p.out_camera;
      d.shape = {p.out_h, p.out_w};
      d.attrs["resized_from"] = p.depth;
      d.attrs["interpolation"] = "nearest";
      p.outputs.push_back(d);
      if (!p.rgb.empty()) {
        formats::StreamSpec r = *ds.stream(p.rgb);
        r.name = "rgb/" + p.out_camera;
        r.shape = {p.out_h, p.out_w, 3};
        r.attrs["resized_from"] = p.rgb;
        r.attrs["interpolation"] = "area";
        p.outputs.push_back(r);
      }
      if (!p.extrinsics.empty()) {
        formats::StreamSpec x = *ds.stream(p.extrinsics);
        x.name = "extrinsics/" + p.out_camera;
        p.outputs.push_back(x);
      }
    }
    for (const auto& s : p.outputs)
      if (!out_names.insert(s.name).second)
        return bad(ds_name, nullptr, cam, "output stream '" + s.name + "' twice");
    plans.push_back(std::move(p));
  }

  // Cheap check of every episode's inputs, before anything is written.
  for (const auto& e : episodes) {
    for (const auto& p : plans) {
      if (!e.has_stream(p.depth)) return bad(ds_name, &e, p.camera, "no stream '" + p.depth + "'");
      auto it = e.cameras.find(p.camera);
      if (it == e.cameras.end())
        return bad(ds_name, &e, p.camera, "no intrinsics (stream '" + p.depth + "')");
      const Intrinsics& k = it->second;
      if (k.width != p.depth_spec->shape[1] || k.height != p.depth_spec->shape[0])
        return bad(ds_name, &e, p.camera,
                   "stream '" + p.depth + "' is " + shape_text(p.depth_spec->shape) +
                       " but the intrinsics are " + std::to_string(k.width) + "x" +
                       std::to_string(k.height) + " (W x H)");
      if (!(k.fx > 0) || !(k.fy > 0))
        return bad(ds_name, &e, p.camera, "intrinsics need fx, fy > 0");
      if (k.convention != "opencv" && k.convention != "opengl")
        return bad(ds_name, &e, p.camera, "unknown camera convention '" + k.convention + "'");
      if (!p.extrinsics.empty() && !e.has_stream(p.extrinsics))
        return bad(ds_name, &e, p.camera, "no stream '" + p.extrinsics + "'");
    }
  }

  std::vector<formats::StreamSpec> outputs;
  for (const auto& p : plans) {
    report.cameras.push_back(p.camera);
    for (const auto& s : p.outputs) {
      outputs.push_back(s);
      report.streams.push_back(s.name);
    }
  }

  UnprojectOptions base;
  base.min_depth = options.min_depth;
  base.max_depth = options.max_depth;
  base.box = options.box;
  if (options.frame == "base") base.output_transform = options.base_transform;

  auto compute = [&](const formats::Dataset& d,
                     const formats::EpisodeInfo& e) -> Result<EpisodeOutputs> {
    EpisodeOutputs out;
    const int64_t steps = e.num_steps;
    auto where = [&](const CameraPlan& p, const std::string& what) {
      return pmp::make_error(StatusCode::kInvalidArgument,
                             formats::episode_label(e) + ", camera '" + p.camera + "': " + what);
    };
    for (const auto& p : plans) {
      auto depth = d.read_array(e.index, p.depth);
      if (!depth.ok()) return depth.status();
      Array extr;
      if (!p.extrinsics.empty()) {
        auto x = d.read_array(e.index, p.extrinsics);
        if (!x.ok()) return x.status();
        extr = std::move(x).value();
      }
      Intrinsics k = e.cameras.at(p.camera);
      UnprojectOptions o = base;
      if (depth->dtype == DType::kUInt16)
        o.depth_scale = p.depth_spec->attrs.value("depth_scale", 1.0f);
      // Resize the depth first (nearest), then unproject with the rescaled intrinsics: the
      // same points as unprojecting and resizing the point map, at a fraction of the work.
      if (options.size) {
        *depth = resize_nearest(*depth, p.out_w, p.out_h);
        k = rescale_intrinsics(k, p.out_w, p.out_h);
        out.cameras[p.out_camera] = k;
      }
      const size_t frame = size_t(p.out_w) * size_t(p.out_h);
      Array pm, valid;
      pm.dtype = p.outputs[0].dtype;
      pm.shape = {steps, p.out_h, p.out_w, 3};
      pm.bytes.resize(size_t(steps) * frame * 3 * formats::dtype_size(pm.dtype));
      valid.dtype = DType::kUInt8;
      valid.shape = {steps, p.out_h, p.out_w};
      valid.bytes.resize(size_t(steps) * frame);
      for (int64_t t = 0; t < steps; ++t) {
        Pose pose = identity_pose();
        if (!p.extrinsics.empty()) pose = *pose_at(extr, t);
        const bool finite =
            std::all_of(pose.begin(), pose.end(), [](double x) { return std::isfinite(x); });
        if (!finite)
          return where(
              p, "stream '" + p.extrinsics + "' step " + std::to_string(t) + " is not finite");
        void* pts = pm.bytes.data() + size_t(t) * frame * 3 * formats::dtype_size(pm.dtype);
        uint8_t* val = valid.bytes.data() + size_t(t) * frame;
        int64_t n = 0;
        if (depth->dtype == DType::kFloat32)
          n = unproject_depth(depth->as<float>().data() + size_t(t) * frame, k, pose, o, pts, val,
                              options.dtype);
        else
          n = unproject_depth(depth->as<uint16_t>().data() + size_t(t) * frame, k, pose, o, pts,
                              val, options.dtype);
        report.valid_points += n;
        report.points += int64_t(frame);
      }
      out.streams[p.outputs[0].name] = std::move(pm);
      out.streams[p.outputs[1].name] = std::move(valid);
      if (options.size) {
        out.streams[prefix + p.out_camera] = std::move(depth).value();
        if (!p.rgb.empty()) {
          auto rgb = d.read_array(e.index, p.rgb);
          if (!rgb.ok()) return rgb.status();
          out.streams["rgb/" + p.out_camera] = resize_rgb_area(*rgb, p.out_w, p.out_h);
        }
        if (!p.extrinsics.empty()) out.streams["extrinsics/" + p.out_camera] = std::move(extr);
      }
    }
    return out;
  };

  PipelineOptions po;
  po.writer = "pmp preprocess pointmaps";
  po.progress = options.progress;
  po.validate_all_first = false;
  auto written = add_streams(path, outputs, compute, po);
  if (!written.ok()) return written.status();
  report.episodes_written = *written;
  auto after = formats::Dataset::open(path);
  if (!after.ok()) return after.status();
  report.version_after = (*after)->version();
  return report;
}

}  // namespace pmp::preprocess
