// Block encoding: filter (shuffle / delta), then codec (zstd, lz4, png, jpeg); CRC32C; halves.
//
// decode_block runs on bytes read from disk and under a fuzzer, so every length it uses is
// checked against the spec before anything is read or written.
#include "pmp/formats/codec.hpp"

#include <lz4.h>
#include <zstd.h>

#include <algorithm>
#include <bit>
#include <cstring>
#include <limits>
#include <memory>
#include <new>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#if defined(__x86_64__) || defined(__i386__)
#include <emmintrin.h>
#include <immintrin.h>
#include <nmmintrin.h>
#define PMP_CODEC_X86 1
#endif

namespace pmp::formats {

// Delta filters and the block layouts read elements as little-endian integers in place.
static_assert(std::endian::native == std::endian::little, "pmp assumes a little-endian host");

// --------------------------------------------------------------------------------------------
// CRC32C
// --------------------------------------------------------------------------------------------

namespace internal {

// Defined with external linkage (not in the header) so the test can check both paths on a
// machine that has SSE4.2.
uint32_t crc32c_software(const void* data, size_t size, uint32_t crc);
uint32_t crc32c_sse42(const void* data, size_t size, uint32_t crc);
bool crc32c_sse42_available();

namespace {

constexpr uint32_t kCrc32cPoly = 0x82F63B78u;  // Castagnoli, reflected

struct Crc32cTables {
  // t[k][b]: CRC of byte b followed by k zero bytes, for slicing by 8.
  uint32_t t[8][256];
};

Crc32cTables make_crc32c_tables() {
  Crc32cTables tables{};
  for (uint32_t b = 0; b < 256; ++b) {
    uint32_t c = b;
    for (int bit = 0; bit < 8; ++bit) c = (c >> 1) ^ ((c & 1u) ? kCrc32cPoly : 0u);
    tables.t[0][b] = c;
  }
  for (int k = 1; k < 8; ++k) {
    for (uint32_t b = 0; b < 256; ++b) {
      const uint32_t prev = tables.t[k - 1][b];
      tables.t[k][b] = (prev >> 8) ^ tables.t[0][prev & 0xFFu];
    }
  }
  return tables;
}

const Crc32cTables& crc32c_tables() {
  // Function-local so calls from other static initializers still see built tables.
  static const Crc32cTables tables = make_crc32c_tables();
  return tables;
}

}  // namespace

uint32_t crc32c_software(const void* data, size_t size, uint32_t crc) {
  const auto& t = crc32c_tables().t;
  const auto* p = static_cast<const uint8_t*>(data);
  uint32_t c = ~crc;
  for (; size >= 8; p += 8, size -= 8) {
    uint64_t w;
    std::memcpy(&w, p, 8);
    w ^= c;
    c = t[7][w & 0xFF] ^ t[6][(w >> 8) & 0xFF] ^ t[5][(w >> 16) & 0xFF] ^ t[4][(w >> 24) & 0xFF] ^
        t[3][(w >> 32) & 0xFF] ^ t[2][(w >> 40) & 0xFF] ^ t[1][(w >> 48) & 0xFF] ^ t[0][w >> 56];
  }
  for (; size > 0; ++p, --size) c = (c >> 8) ^ t[0][(c ^ *p) & 0xFF];
  return ~c;
}

#if defined(PMP_CODEC_X86) && defined(__x86_64__)
__attribute__((target("sse4.2"))) uint32_t crc32c_sse42(const void* data, size_t size,
                                                        uint32_t crc) {
  const auto* p = static_cast<const uint8_t*>(data);
  uint64_t c = static_cast<uint32_t>(~crc);
  for (; size >= 32; p += 32, size -= 32) {
    uint64_t w[4];
    std::memcpy(w, p, 32);
    c = _mm_crc32_u64(c, w[0]);
    c = _mm_crc32_u64(c, w[1]);
    c = _mm_crc32_u64(c, w[2]);
    c = _mm_crc32_u64(c, w[3]);
  }
  for (; size >= 8; p += 8, size -= 8) {
    uint64_t w;
    std::memcpy(&w, p, 8);
    c = _mm_crc32_u64(c, w);
  }
  auto c32 = static_cast<uint32_t>(c);
  for (; size > 0; ++p, --size) c32 = _mm_crc32_u8(c32, *p);
  return ~c32;
}

bool crc32c_sse42_available() {
  static const bool available = [] {
    __builtin_cpu_init();
    return __builtin_cpu_supports("sse4.2") != 0;
  }();
  return available;
}
#else
uint32_t crc32c_sse42(const void* data, size_t size, uint32_t crc) {
  return crc32c_software(data, size, crc);
}
bool crc32c_sse42_available() { return false; }
#endif

}  // namespace internal

uint32_t crc32c(const void* data, size_t size, uint32_t crc) {
  if (internal::crc32c_sse42_available()) return internal::crc32c_sse42(data, size, crc);
  return internal::crc32c_software(data, size, crc);
}

// --------------------------------------------------------------------------------------------
// Filters
// --------------------------------------------------------------------------------------------

namespace {

template <size_t kSize>
struct UIntOf;
template <>
struct UIntOf<1> {
  using type = uint8_t;
};
template <>
struct UIntOf<2> {
  using type = uint16_t;
};
template <>
struct UIntOf<4> {
  using type = uint32_t;
};
template <>
struct UIntOf<8> {
  using type = uint64_t;
};

template <size_t kSize>
typename UIntOf<kSize>::type load(const uint8_t* p) {
  typename UIntOf<kSize>::type v;
  std::memcpy(&v, p, kSize);
  return v;
}

template <size_t kSize>
void store(uint8_t* p, typename UIntOf<kSize>::type v) {
  std::memcpy(p, &v, kSize);
}

// Layout of every shuffle: plane k (n bytes, at k * n) holds byte k of each of the n whole
// elements; the bytes after the last whole element follow unchanged.

// Scalar shuffle (with the delta folded in, so the encoder needs no temporary) of elements
// [i, n); `prev` is element i - 1 of the input, 0 for the first. Tail of the SIMD loop.
template <size_t kEs, bool kDelta>
void shuffle_scalar(const uint8_t* in, size_t n, size_t i, uint8_t* out,
                    typename UIntOf<kEs>::type prev) {
  using U = typename UIntOf<kEs>::type;
  for (; i < n; ++i) {
    U v = load<kEs>(in + i * kEs);
    if constexpr (kDelta) {
      const U cur = v;
      v = static_cast<U>(cur - prev);
      prev = cur;
    }
    for (size_t k = 0; k < kEs; ++k) out[k * n + i] = static_cast<uint8_t>(v >> (8 * k));
  }
}

void shuffle_generic(const uint8_t* in, size_t es, size_t n, uint8_t* out) {
  // Tiles keep the es input streams in cache while each plane is written.
  constexpr size_t kTile = 256;
  for (size_t i0 = 0; i0 < n; i0 += kTile) {
    const size_t i1 = std::min(n, i0 + kTile);
    for (size_t k = 0; k < es; ++k) {
      for (size_t i = i0; i < i1; ++i) out[k * n + i] = in[i * es + k];
    }
  }
}

void unshuffle_generic(const uint8_t* in, size_t es, size_t n, uint8_t* out) {
  constexpr size_t kTile = 256;
  for (size_t i0 = 0; i0 < n; i0 += kTile) {
    const size_t i1 = std::min(n, i0 + kTile);
    for (size_t k = 0; k < es; ++k) {
      for (size_t i = i0; i < i1; ++i) out[i * es + k] = in[k * n + i];
    }
  }
}

// Scalar unshuffle (+ optional prefix sum) of elements [i, n): the tail after the SIMD loop
// and the whole job on hosts without SSE2.
template <size_t kEs, bool kDelta>
void unshuffle_scalar(const uint8_t* in, size_t n, size_t i, uint8_t* out,
                      typename UIntOf<kEs>::type acc) {
  using U = typename UIntOf<kEs>::type;
  for (; i < n; ++i) {
    U v = 0;
    for (size_t k = 0; k < kEs; ++k) v |= static_cast<U>(static_cast<U>(in[k * n + i]) << (8 * k));
    if constexpr (kDelta) {
      acc = static_cast<U>(acc + v);
      v = acc;
    }
    store<kEs>(out + i * kEs, v);
  }
}

#if defined(PMP_CODEC_X86)
// SSE2 is part of x86-64, so these need no run-time dispatch.

// Reads byte k of elements [i, i + 16) from each of the kEs planes and interleaves them into
// kEs registers holding those 16 whole elements in order.
template <size_t kEs>
inline void gather16(const uint8_t* in, size_t n, size_t i, __m128i* v) {
  auto ld = [&](size_t k) {
    return _mm_loadu_si128(reinterpret_cast<const __m128i*>(in + k * n + i));
  };
  if constexpr (kEs == 2) {
    const __m128i a = ld(0), b = ld(1);
    v[0] = _mm_unpacklo_epi8(a, b);
    v[1] = _mm_unpackhi_epi8(a, b);
  } else {
    // Byte pairs (k, k+1) of each element, for k = 0, 2, ...: 16-bit lanes.
    __m128i pairs_lo[kEs / 2], pairs_hi[kEs / 2];
    for (size_t k = 0; k < kEs / 2; ++k) {
      const __m128i a = ld(2 * k), b = ld(2 * k + 1);
      pairs_lo[k] = _mm_unpacklo_epi8(a, b);  // elements 0..7
      pairs_hi[k] = _mm_unpackhi_epi8(a, b);  // elements 8..15
    }
    if constexpr (kEs == 4) {
      v[0] = _mm_unpacklo_epi16(pairs_lo[0], pairs_lo[1]);
      v[1] = _mm_unpackhi_epi16(pairs_lo[0], pairs_lo[1]);
      v[2] = _mm_unpacklo_epi16(pairs_hi[0], pairs_hi[1]);
      v[3] = _mm_unpackhi_epi16(pairs_hi[0], pairs_hi[1]);
    } else {
      static_assert(kEs == 8);
      // Bytes 0..3 (lo) and 4..7 (hi) of elements 0-3, 4-7, 8-11, 12-15.
      const __m128i q_lo[4] = {_mm_unpacklo_epi16(pairs_lo[0], pairs_lo[1]),
                               _mm_unpackhi_epi16(pairs_lo[0], pairs_lo[1]),
                               _mm_unpacklo_epi16(pairs_hi[0], pairs_hi[1]),
                               _mm_unpackhi_epi16(pairs_hi[0], pairs_hi[1])};
      const __m128i q_hi[4] = {_mm_unpacklo_epi16(pairs_lo[2], pairs_lo[3]),
                               _mm_unpackhi_epi16(pairs_lo[2], pairs_lo[3]),
                               _mm_unpacklo_epi16(pairs_hi[2], pairs_hi[3]),
                               _mm_unpackhi_epi16(pairs_hi[2], pairs_hi[3])};
      for (int j = 0; j < 4; ++j) {
        v[2 * j] = _mm_unpacklo_epi32(q_lo[j], q_hi[j]);
        v[2 * j + 1] = _mm_unpackhi_epi32(q_lo[j], q_hi[j]);
      }
    }
  }
}

// Inclusive prefix sum of the lanes of x plus `carry` (the previous total in every lane);
// updates carry to the new total.
template <size_t kEs>
inline __m128i prefix_sum(__m128i x, __m128i& carry) {
  if constexpr (kEs == 2) {
    x = _mm_add_epi16(x, _mm_slli_si128(x, 2));
    x = _mm_add_epi16(x, _mm_slli_si128(x, 4));
    x = _mm_add_epi16(x, _mm_slli_si128(x, 8));
    x = _mm_add_epi16(x, carry);
    carry = _mm_shuffle_epi32(_mm_shufflehi_epi16(x, 0xFF), 0xFF);
  } else if constexpr (kEs == 4) {
    x = _mm_add_epi32(x, _mm_slli_si128(x, 4));
    x = _mm_add_epi32(x, _mm_slli_si128(x, 8));
    x = _mm_add_epi32(x, carry);
    carry = _mm_shuffle_epi32(x, 0xFF);
  } else {
    static_assert(kEs == 8);
    x = _mm_add_epi64(x, _mm_slli_si128(x, 8));
    x = _mm_add_epi64(x, carry);
    carry = _mm_shuffle_epi32(x, 0xEE);
  }
  return x;
}

// The inverse of gather16: splits 16 whole elements (kEs registers, in order) into kEs
// registers, register k holding byte k of each element.
template <size_t kEs>
inline void scatter16(const __m128i* v, __m128i* planes) {
  if constexpr (kEs == 2) {
    const __m128i low = _mm_set1_epi16(0xFF);
    planes[0] = _mm_packus_epi16(_mm_and_si128(v[0], low), _mm_and_si128(v[1], low));
    planes[1] = _mm_packus_epi16(_mm_srli_epi16(v[0], 8), _mm_srli_epi16(v[1], 8));
  } else if constexpr (kEs == 4) {
    // Three rounds of byte interleaving sort the 64 bytes by byte index, then element.
    const __m128i t0 = _mm_unpacklo_epi8(v[0], v[1]), t1 = _mm_unpackhi_epi8(v[0], v[1]);
    const __m128i t2 = _mm_unpacklo_epi8(v[2], v[3]), t3 = _mm_unpackhi_epi8(v[2], v[3]);
    const __m128i u0 = _mm_unpacklo_epi8(t0, t1), u1 = _mm_unpackhi_epi8(t0, t1);
    const __m128i u2 = _mm_unpacklo_epi8(t2, t3), u3 = _mm_unpackhi_epi8(t2, t3);
    const __m128i w0 = _mm_unpacklo_epi8(u0, u1), w1 = _mm_unpackhi_epi8(u0, u1);
    const __m128i w2 = _mm_unpacklo_epi8(u2, u3), w3 = _mm_unpackhi_epi8(u2, u3);
    planes[0] = _mm_unpacklo_epi64(w0, w2);
    planes[1] = _mm_unpackhi_epi64(w0, w2);
    planes[2] = _mm_unpacklo_epi64(w1, w3);
    planes[3] = _mm_unpackhi_epi64(w1, w3);
  } else {
    static_assert(kEs == 8);
    // As 4-byte halves first: plane' k then alternates byte k and byte k + 4 of each element,
    // which a 2-byte split separates.
    __m128i a[4], b[4];
    scatter16<4>(v, a);      // elements 0..7
    scatter16<4>(v + 4, b);  // elements 8..15
    for (int k = 0; k < 4; ++k) {
      const __m128i pair[2] = {a[k], b[k]};
      __m128i split[2];
      scatter16<2>(pair, split);
      planes[k] = split[0];
      planes[k + 4] = split[1];
    }
  }
}

// Element-wise difference of x and the elements one position earlier (`prev` holds the
// register before x); the shift across the two registers stays within SSE2.
template <size_t kEs>
inline __m128i delta16(__m128i x, __m128i prev) {
  const __m128i earlier = _mm_or_si128(_mm_slli_si128(x, kEs), _mm_srli_si128(prev, 16 - kEs));
  if constexpr (kEs == 2) {
    return _mm_sub_epi16(x, earlier);
  } else if constexpr (kEs == 4) {
    return _mm_sub_epi32(x, earlier);
  } else {
    static_assert(kEs == 8);
    return _mm_sub_epi64(x, earlier);
  }
}

template <size_t kEs, bool kDelta>
void shuffle_fixed(const uint8_t* in, size_t n, uint8_t* out) {
  using U = typename UIntOf<kEs>::type;
  __m128i prev = _mm_setzero_si128();
  size_t i = 0;
  for (; i + 16 <= n; i += 16) {
    __m128i v[kEs];
    for (size_t j = 0; j < kEs; ++j) {
      v[j] = _mm_loadu_si128(reinterpret_cast<const __m128i*>(in + i * kEs + 16 * j));
      if constexpr (kDelta) {
        const __m128i cur = v[j];
        v[j] = delta16<kEs>(cur, prev);
        prev = cur;
      }
    }
    __m128i planes[kEs];
    scatter16<kEs>(v, planes);
    for (size_t k = 0; k < kEs; ++k) {
      _mm_storeu_si128(reinterpret_cast<__m128i*>(out + k * n + i), planes[k]);
    }
  }
  const U last = i > 0 ? load<kEs>(in + (i - 1) * kEs) : U{0};
  shuffle_scalar<kEs, kDelta>(in, n, i, out, last);
}

template <size_t kEs, bool kDelta>
void unshuffle_fixed(const uint8_t* in, size_t n, uint8_t* out) {
  using U = typename UIntOf<kEs>::type;
  __m128i carry = _mm_setzero_si128();
  size_t i = 0;
  for (; i + 16 <= n; i += 16) {
    __m128i v[kEs];
    gather16<kEs>(in, n, i, v);
    for (size_t j = 0; j < kEs; ++j) {
      if constexpr (kDelta) v[j] = prefix_sum<kEs>(v[j], carry);
      _mm_storeu_si128(reinterpret_cast<__m128i*>(out + i * kEs + 16 * j), v[j]);
    }
  }
  U acc = 0;
  if constexpr (kDelta) {
    if (i > 0) acc = load<kEs>(out + (i - 1) * kEs);
  }
  unshuffle_scalar<kEs, kDelta>(in, n, i, out, acc);
}

// Prefix sum over whole elements; in and out may be the same buffer.
template <size_t kEs>
void undo_delta_fixed(const uint8_t* in, size_t n, uint8_t* out) {
  using U = typename UIntOf<kEs>::type;
  size_t i = 0;
  if constexpr (kEs >= 2) {
    constexpr size_t kPerReg = 16 / kEs;
    __m128i carry = _mm_setzero_si128();
    for (; i + kPerReg <= n; i += kPerReg) {
      const __m128i x = _mm_loadu_si128(reinterpret_cast<const __m128i*>(in + i * kEs));
      _mm_storeu_si128(reinterpret_cast<__m128i*>(out + i * kEs), prefix_sum<kEs>(x, carry));
    }
  }
  U acc = i > 0 ? load<kEs>(out + (i - 1) * kEs) : 0;
  for (; i < n; ++i) {
    acc = static_cast<U>(acc + load<kEs>(in + i * kEs));
    store<kEs>(out + i * kEs, acc);
  }
}
#else
template <size_t kEs, bool kDelta>
void shuffle_fixed(const uint8_t* in, size_t n, uint8_t* out) {
  shuffle_scalar<kEs, kDelta>(in, n, 0, out, 0);
}

template <size_t kEs, bool kDelta>
void unshuffle_fixed(const uint8_t* in, size_t n, uint8_t* out) {
  unshuffle_scalar<kEs, kDelta>(in, n, 0, out, 0);
}

template <size_t kEs>
void undo_delta_fixed(const uint8_t* in, size_t n, uint8_t* out) {
  using U = typename UIntOf<kEs>::type;
  U acc = 0;
  for (size_t i = 0; i < n; ++i) {
    acc = static_cast<U>(acc + load<kEs>(in + i * kEs));
    store<kEs>(out + i * kEs, acc);
  }
}
#endif

// Difference of consecutive elements; in and out may be the same buffer.
template <size_t kEs>
void apply_delta_fixed(const uint8_t* in, size_t n, uint8_t* out) {
  using U = typename UIntOf<kEs>::type;
  U prev = 0;
  for (size_t i = 0; i < n; ++i) {
    const U cur = load<kEs>(in + i * kEs);
    store<kEs>(out + i * kEs, static_cast<U>(cur - prev));
    prev = cur;
  }
}

// Elements of any other size: little-endian multi-byte arithmetic with carries. Only reachable
// through the public filter functions (every dtype is 1, 2, 4 or 8 bytes).
void apply_delta_generic(const uint8_t* in, size_t es, size_t n, uint8_t* out) {
  std::vector<uint8_t> prev(es, 0), cur(es);
  for (size_t i = 0; i < n; ++i) {
    std::memcpy(cur.data(), in + i * es, es);  // before out is written: in may alias out
    unsigned borrow = 0;
    for (size_t k = 0; k < es; ++k) {
      const unsigned d = static_cast<unsigned>(cur[k]) - prev[k] - borrow;
      out[i * es + k] = static_cast<uint8_t>(d);
      borrow = (d >> 8) & 1u;
    }
    prev.swap(cur);
  }
}

void undo_delta_generic(const uint8_t* in, size_t es, size_t n, uint8_t* out) {
  for (size_t i = 0; i < n; ++i) {
    unsigned carry = 0;
    for (size_t k = 0; k < es; ++k) {
      const unsigned prev = i > 0 ? out[(i - 1) * es + k] : 0u;
      const unsigned s = static_cast<unsigned>(in[i * es + k]) + prev + carry;
      out[i * es + k] = static_cast<uint8_t>(s);
      carry = s >> 8;
    }
  }
}

void apply_delta(size_t es, const uint8_t* in, size_t n, uint8_t* out) {
  switch (es) {
    case 1:
      return apply_delta_fixed<1>(in, n, out);
    case 2:
      return apply_delta_fixed<2>(in, n, out);
    case 4:
      return apply_delta_fixed<4>(in, n, out);
    case 8:
      return apply_delta_fixed<8>(in, n, out);
    default:
      return apply_delta_generic(in, es, n, out);
  }
}

void undo_delta(size_t es, const uint8_t* in, size_t n, uint8_t* out) {
  switch (es) {
    case 1:
      return undo_delta_fixed<1>(in, n, out);
    case 2:
      return undo_delta_fixed<2>(in, n, out);
    case 4:
      return undo_delta_fixed<4>(in, n, out);
    case 8:
      return undo_delta_fixed<8>(in, n, out);
    default:
      return undo_delta_generic(in, es, n, out);
  }
}

void shuffle(size_t es, const uint8_t* in, size_t n, uint8_t* out) {
  switch (es) {
    case 1:
      std::memcpy(out, in, n);
      return;
    case 2:
      return shuffle_fixed<2, false>(in, n, out);
    case 4:
      return shuffle_fixed<4, false>(in, n, out);
    case 8:
      return shuffle_fixed<8, false>(in, n, out);
    default:
      return shuffle_generic(in, es, n, out);
  }
}

void unshuffle(size_t es, bool delta, const uint8_t* in, size_t n, uint8_t* out) {
  switch (es) {
    case 1:
      if (delta) return undo_delta_fixed<1>(in, n, out);
      std::memcpy(out, in, n);
      return;
    case 2:
      return delta ? unshuffle_fixed<2, true>(in, n, out) : unshuffle_fixed<2, false>(in, n, out);
    case 4:
      return delta ? unshuffle_fixed<4, true>(in, n, out) : unshuffle_fixed<4, false>(in, n, out);
    case 8:
      return delta ? unshuffle_fixed<8, true>(in, n, out) : unshuffle_fixed<8, false>(in, n, out);
    default:
      unshuffle_generic(in, es, n, out);
      if (delta) undo_delta_generic(out, es, n, out);
      return;
  }
}

bool overlaps(std::span<const uint8_t> a, std::span<uint8_t> b) {
  const auto a0 = reinterpret_cast<uintptr_t>(a.data());
  const auto b0 = reinterpret_cast<uintptr_t>(b.data());
  return a0 < b0 + b.size() && b0 < a0 + a.size();
}

enum class Direction { kApply, kUndo };

void run_filter(Direction dir, Filter filter, size_t elem_size, std::span<const uint8_t> in,
                std::span<uint8_t> out) {
  // The caller guarantees equal sizes; never touch more than both hold.
  const size_t size = std::min(in.size(), out.size());
  if (size == 0) return;
  const size_t es = std::max<size_t>(elem_size, 1);
  const size_t n = size / es;
  const size_t body = n * es;
  const bool is_delta = filter == Filter::kDelta || filter == Filter::kDeltaShuffle;
  const bool is_shuffle = filter == Filter::kShuffle || filter == Filter::kDeltaShuffle;
  if (!is_delta && !is_shuffle) {
    if (in.data() != out.data()) std::memmove(out.data(), in.data(), size);
    return;
  }
  // Delta alone works in place (element i is read before it is written); anything else that
  // overlaps works from a copy.
  std::vector<uint8_t> copy;
  const uint8_t* src = in.data();
  if (overlaps(in, out) && !(filter == Filter::kDelta && in.data() == out.data())) {
    copy.assign(in.begin(), in.begin() + static_cast<ptrdiff_t>(size));
    src = copy.data();
  }
  uint8_t* dst = out.data();
  if (dir == Direction::kApply) {
    if (!is_shuffle) {
      apply_delta(es, src, n, dst);
    } else if (!is_delta) {
      shuffle(es, src, n, dst);
    } else if (es == 2) {
      shuffle_fixed<2, true>(src, n, dst);
    } else if (es == 4) {
      shuffle_fixed<4, true>(src, n, dst);
    } else if (es == 8) {
      shuffle_fixed<8, true>(src, n, dst);
    } else {
      std::vector<uint8_t> tmp(body);
      apply_delta(es, src, n, tmp.data());
      shuffle(es, tmp.data(), n, dst);
    }
  } else {
    if (is_shuffle) {
      unshuffle(es, is_delta, src, n, dst);
    } else {
      undo_delta(es, src, n, dst);
    }
  }
  if (size > body && src + body != dst + body) std::memmove(dst + body, src + body, size - body);
}

}  // namespace

void apply_filter(Filter filter, size_t elem_size, std::span<const uint8_t> in,
                  std::span<uint8_t> out) {
  run_filter(Direction::kApply, filter, elem_size, in, out);
}

void undo_filter(Filter filter, size_t elem_size, std::span<const uint8_t> in,
                 std::span<uint8_t> out) {
  run_filter(Direction::kUndo, filter, elem_size, in, out);
}

// --------------------------------------------------------------------------------------------
// Blocks
// --------------------------------------------------------------------------------------------

namespace {

Status invalid(std::string message) {
  return make_error(StatusCode::kInvalidArgument, std::move(message));
}
Status corrupt(std::string message) { return make_error(StatusCode::kCorrupt, std::move(message)); }

std::string str(uint64_t v) { return std::to_string(v); }

// What a spec means for one block, after checking it.
struct Layout {
  size_t elem_size = 0;
  size_t step_bytes = 0;
  size_t total = 0;  // steps * step_bytes
  // Images only.
  int height = 0, width = 0, channels = 0, cv_depth = 0;
};

Status check_image_spec(const StreamSpec& spec, Layout& layout) {
  const std::string name(codec_name(spec.codec));
  if (spec.filter != Filter::kNone) return invalid(std::string(name) + " blocks take no filter");
  const auto& s = spec.shape;
  const bool png = spec.codec == Codec::kPng;
  int channels = 0;
  if (s.size() == 2) {
    channels = 1;
  } else if (s.size() == 3 && (s[2] == 1 || s[2] == 3 || (png && s[2] == 4))) {
    channels = static_cast<int>(s[2]);
  }
  const bool u8 = spec.dtype == DType::kUInt8;
  const bool u16 = png && spec.dtype == DType::kUInt16 && channels == 1;
  if (channels == 0 || !(u8 || u16)) {
    return invalid(png ? "png blocks hold uint8 [H,W], [H,W,1], [H,W,3], [H,W,4] or uint16 "
                         "[H,W], [H,W,1] steps"
                       : "jpeg blocks hold uint8 [H,W], [H,W,1] or [H,W,3] steps");
  }
  // OpenCV takes int sizes; keep a whole image addressable by an int too.
  constexpr int64_t kMaxSide = 1 << 20;
  if (s[0] < 1 || s[1] < 1 || s[0] > kMaxSide || s[1] > kMaxSide ||
      s[0] * s[1] > (int64_t{1} << 30)) {
    return invalid(std::string(name) + " images must be 1.." + str(kMaxSide) +
                   " pixels on a side and at most 2^30 pixels");
  }
  layout.height = static_cast<int>(s[0]);
  layout.width = static_cast<int>(s[1]);
  layout.channels = channels;
  layout.cv_depth = u16 ? CV_16U : CV_8U;
  return OkStatus();
}

Status make_layout(const StreamSpec& spec, int64_t steps, Layout& layout) {
  layout.elem_size = dtype_size(spec.dtype);
  if (layout.elem_size == 0) {
    return invalid("unknown dtype " + str(static_cast<unsigned>(spec.dtype)));
  }
  if (static_cast<unsigned>(spec.filter) > static_cast<unsigned>(Filter::kDeltaShuffle)) {
    return invalid("unknown filter " + str(static_cast<unsigned>(spec.filter)));
  }
  if (steps < 0) return invalid("negative step count " + std::to_string(steps));
  uint64_t bytes = layout.elem_size;
  for (int64_t dim : spec.shape) {
    if (dim < 0) return invalid("negative dimension " + std::to_string(dim) + " in shape");
    if (__builtin_mul_overflow(bytes, static_cast<uint64_t>(dim), &bytes)) {
      return invalid("shape is too large");
    }
  }
  uint64_t total = 0;
  if (__builtin_mul_overflow(bytes, static_cast<uint64_t>(steps), &total) ||
      total > static_cast<uint64_t>(std::numeric_limits<ptrdiff_t>::max())) {
    return invalid("block of " + std::to_string(steps) + " steps is too large");
  }
  layout.step_bytes = static_cast<size_t>(bytes);
  layout.total = static_cast<size_t>(total);
  switch (spec.codec) {
    case Codec::kNone:
    case Codec::kZstd:
      return OkStatus();
    case Codec::kLz4:
      if (layout.total > static_cast<size_t>(LZ4_MAX_INPUT_SIZE)) {
        return invalid("lz4 blocks hold at most " + str(LZ4_MAX_INPUT_SIZE) + " bytes, not " +
                       str(layout.total));
      }
      return OkStatus();
    case Codec::kPng:
    case Codec::kJpeg:
      return check_image_spec(spec, layout);
  }
  return invalid("unknown codec " + str(static_cast<unsigned>(spec.codec)));
}

// Reused per thread: contexts and scratch are costly to create for every block.
struct ZstdContexts {
  ZSTD_CCtx* cctx = nullptr;
  ZSTD_DCtx* dctx = nullptr;
  ~ZstdContexts() {
    ZSTD_freeCCtx(cctx);
    ZSTD_freeDCtx(dctx);
  }
};
thread_local ZstdContexts tls_zstd;

ZSTD_CCtx* zstd_cctx() {
  if (tls_zstd.cctx == nullptr && (tls_zstd.cctx = ZSTD_createCCtx()) == nullptr) {
    throw std::bad_alloc();
  }
  return tls_zstd.cctx;
}

ZSTD_DCtx* zstd_dctx() {
  if (tls_zstd.dctx == nullptr && (tls_zstd.dctx = ZSTD_createDCtx()) == nullptr) {
    throw std::bad_alloc();
  }
  return tls_zstd.dctx;
}

// Decode buffer for filtered blocks: uninitialized, grown on demand, freed when very large so
// one huge block does not pin memory in every reader thread.
class Scratch {
 public:
  uint8_t* get(size_t size) {
    if (size > capacity_) {
      data_.reset();
      data_.reset(new uint8_t[size]);
      capacity_ = size;
    }
    return data_.get();
  }
  void trim() {
    if (capacity_ > kKeepBytes) {
      data_.reset();
      capacity_ = 0;
    }
  }

 private:
  static constexpr size_t kKeepBytes = size_t{64} << 20;
  std::unique_ptr<uint8_t[]> data_;
  size_t capacity_ = 0;
};
thread_local Scratch tls_scratch;

// Non-null pointers for empty buffers, which zstd and lz4 do not all accept as null.
uint8_t g_empty[1];
const uint8_t* nonnull(const uint8_t* p) { return p != nullptr ? p : g_empty; }
uint8_t* nonnull(uint8_t* p) { return p != nullptr ? p : g_empty; }

int zstd_level(int level) { return std::clamp(level, 1, 19); }
int jpeg_quality(int level) {
  // Levels below 10 are the StreamSpec default meant for zstd: use a good JPEG default.
  return level < 10 ? 95 : std::min(level, 100);
}

std::string zstd_error(size_t code) { return ZSTD_getErrorName(code); }

Result<std::vector<uint8_t>> zstd_compress(std::span<const uint8_t> src, int level) {
  std::vector<uint8_t> dst(ZSTD_compressBound(src.size()));
  const size_t n = ZSTD_compressCCtx(zstd_cctx(), dst.data(), dst.size(), nonnull(src.data()),
                                     src.size(), zstd_level(level));
  if (ZSTD_isError(n)) return invalid("zstd compression failed: " + zstd_error(n));
  dst.resize(n);
  return dst;
}

Status zstd_decompress(std::span<const uint8_t> src, std::span<uint8_t> dst) {
  const unsigned long long declared = ZSTD_getFrameContentSize(nonnull(src.data()), src.size());
  if (declared == ZSTD_CONTENTSIZE_ERROR) return corrupt("not a zstd frame");
  if (declared == ZSTD_CONTENTSIZE_UNKNOWN) {
    return corrupt("zstd frame does not declare its size, expected " + str(dst.size()));
  }
  if (declared != dst.size()) {
    return corrupt("zstd frame declares " + str(declared) + " bytes, expected " + str(dst.size()));
  }
  const size_t frame = ZSTD_findFrameCompressedSize(src.data(), src.size());
  if (ZSTD_isError(frame)) return corrupt("zstd frame is damaged: " + zstd_error(frame));
  if (frame != src.size()) {
    return corrupt("zstd block has " + str(src.size() - frame) + " bytes after its frame");
  }
  const size_t n =
      ZSTD_decompressDCtx(zstd_dctx(), nonnull(dst.data()), dst.size(), src.data(), src.size());
  if (ZSTD_isError(n)) return corrupt("zstd frame does not decode: " + zstd_error(n));
  if (n != dst.size()) {
    return corrupt("zstd frame decodes to " + str(n) + " bytes, expected " + str(dst.size()));
  }
  return OkStatus();
}

Result<std::vector<uint8_t>> lz4_compress(std::span<const uint8_t> src) {
  const int size = static_cast<int>(src.size());  // bounded by make_layout
  std::vector<uint8_t> dst(static_cast<size_t>(LZ4_compressBound(size)));
  const int n =
      LZ4_compress_default(reinterpret_cast<const char*>(nonnull(src.data())),
                           reinterpret_cast<char*>(dst.data()), size, static_cast<int>(dst.size()));
  if (n <= 0) return invalid("lz4 compression failed");
  dst.resize(static_cast<size_t>(n));
  return dst;
}

Status lz4_decompress(std::span<const uint8_t> src, std::span<uint8_t> dst) {
  if (src.empty()) return corrupt("lz4 block is empty");
  if (src.size() > static_cast<size_t>(std::numeric_limits<int>::max())) {
    return corrupt("lz4 block of " + str(src.size()) + " bytes is too large");
  }
  const int n = LZ4_decompress_safe(reinterpret_cast<const char*>(src.data()),
                                    reinterpret_cast<char*>(nonnull(dst.data())),
                                    static_cast<int>(src.size()), static_cast<int>(dst.size()));
  if (n < 0) return corrupt("lz4 block does not decode to " + str(dst.size()) + " bytes");
  if (static_cast<size_t>(n) != dst.size()) {
    return corrupt("lz4 block decodes to " + str(n) + " bytes, expected " + str(dst.size()));
  }
  return OkStatus();
}

// --- Images --------------------------------------------------------------------------------

int cv_type(const Layout& l) { return CV_MAKETYPE(l.cv_depth, l.channels); }

void put_u32(std::vector<uint8_t>& out, uint32_t v) {
  for (int k = 0; k < 4; ++k) out.push_back(static_cast<uint8_t>(v >> (8 * k)));
}

uint32_t get_u32(const uint8_t* p) {
  return uint32_t{p[0]} | uint32_t{p[1]} << 8 | uint32_t{p[2]} << 16 | uint32_t{p[3]} << 24;
}

uint32_t get_be16(const uint8_t* p) { return uint32_t{p[0]} << 8 | p[1]; }
uint32_t get_be32(const uint8_t* p) { return get_be16(p) << 16 | get_be16(p + 2); }

// Reads the image size from the header before decoding, so a damaged header cannot make
// OpenCV allocate for a huge image (and so no other format OpenCV knows is tried).
Status peek_png_size(const uint8_t* p, size_t n, uint32_t& width, uint32_t& height) {
  static constexpr uint8_t kSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1A, '\n'};
  if (n < 8 || std::memcmp(p, kSignature, 8) != 0) return corrupt("not a png image");
  if (n < 24 || std::memcmp(p + 12, "IHDR", 4) != 0) return corrupt("png header is missing");
  width = get_be32(p + 16);
  height = get_be32(p + 20);
  return OkStatus();
}

Status peek_jpeg_size(const uint8_t* p, size_t n, uint32_t& width, uint32_t& height) {
  if (n < 4 || p[0] != 0xFF || p[1] != 0xD8) return corrupt("not a jpeg image");
  size_t pos = 2;
  while (pos < n) {
    if (p[pos] != 0xFF) return corrupt("jpeg marker expected at byte " + str(pos));
    while (pos < n && p[pos] == 0xFF) ++pos;  // fill bytes
    if (pos >= n) break;
    const uint8_t marker = p[pos++];
    if (marker == 0x01 || (marker >= 0xD0 && marker <= 0xD7)) continue;  // no length
    if (marker == 0xD8 || marker == 0xD9 || marker == 0xDA || marker == 0x00) {
      return corrupt("jpeg image has no frame header before its data");
    }
    if (pos + 2 > n) break;
    const size_t length = get_be16(p + pos);
    if (length < 2 || pos + length > n) return corrupt("jpeg segment runs past the image");
    const bool sof =
        marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC;
    if (sof) {
      if (length < 8) return corrupt("jpeg frame header is too short");
      height = get_be16(p + pos + 3);
      width = get_be16(p + pos + 5);
      return OkStatus();
    }
    pos += length;
  }
  return corrupt("jpeg image is truncated before its frame header");
}

Result<std::vector<uint8_t>> encode_images(const StreamSpec& spec, const Layout& l,
                                           std::span<const uint8_t> raw, int64_t steps) {
  const bool png = spec.codec == Codec::kPng;
  const char* ext = png ? ".png" : ".jpg";
  std::vector<int> params;
  if (!png) params = {cv::IMWRITE_JPEG_QUALITY, jpeg_quality(spec.level)};
  std::vector<uint8_t> out;
  std::vector<uint8_t> encoded;
  cv::Mat bgr;
  try {
    for (int64_t step = 0; step < steps; ++step) {
      // OpenCV does not write through this header; it only lacks a const constructor.
      const cv::Mat rgb(
          l.height, l.width, cv_type(l),
          const_cast<uint8_t*>(raw.data() + static_cast<size_t>(step) * l.step_bytes));
      // pmp stores RGB, OpenCV writes BGR: swap so the embedded files are ordinary images.
      const cv::Mat* img = &rgb;
      if (l.channels == 3 || l.channels == 4) {
        cv::cvtColor(rgb, bgr, l.channels == 3 ? cv::COLOR_RGB2BGR : cv::COLOR_RGBA2BGRA);
        img = &bgr;
      }
      encoded.clear();
      if (!cv::imencode(ext, *img, encoded, params)) {
        return invalid(std::string(codec_name(spec.codec)) + " step " + std::to_string(step) +
                       ": encoding failed");
      }
      if (encoded.size() > std::numeric_limits<uint32_t>::max()) {
        return invalid(std::string(codec_name(spec.codec)) + " step " + std::to_string(step) +
                       ": encoded image exceeds 4 GiB");
      }
      put_u32(out, static_cast<uint32_t>(encoded.size()));
      out.insert(out.end(), encoded.begin(), encoded.end());
    }
  } catch (const cv::Exception& e) {
    return invalid(std::string(codec_name(spec.codec)) + " encoding failed: " + e.err);
  }
  return out;
}

Status decode_images(const StreamSpec& spec, const Layout& l, std::span<const uint8_t> stored,
                     int64_t steps, std::span<uint8_t> out) {
  const bool png = spec.codec == Codec::kPng;
  const std::string name(codec_name(spec.codec));
  size_t pos = 0;
  cv::Mat img;
  for (int64_t step = 0; step < steps; ++step) {
    const std::string where = name + " step " + std::to_string(step) + ": ";
    if (stored.size() - pos < 4) return corrupt(where + "block ends before the image length");
    const size_t length = get_u32(stored.data() + pos);
    pos += 4;
    if (length > stored.size() - pos) {
      return corrupt(where + "length " + str(length) + " past end of block (" +
                     str(stored.size() - pos) + " bytes left)");
    }
    if (length > static_cast<size_t>(std::numeric_limits<int>::max())) {
      return corrupt(where + "length " + str(length) + " is too large for an image");
    }
    const uint8_t* data = stored.data() + pos;
    pos += length;

    uint32_t width = 0, height = 0;
    Status peek = png ? peek_png_size(data, length, width, height)
                      : peek_jpeg_size(data, length, width, height);
    if (!peek.ok()) return corrupt(where + peek.message);
    if (width != static_cast<uint32_t>(l.width) || height != static_cast<uint32_t>(l.height)) {
      return corrupt(where + "image is " + str(width) + "x" + str(height) + ", expected " +
                     str(l.width) + "x" + str(l.height));
    }
    uint8_t* dst_ptr = out.data() + static_cast<size_t>(step) * l.step_bytes;
    try {
      const cv::Mat buf(1, static_cast<int>(length), CV_8UC1, const_cast<uint8_t*>(data));
      img = cv::imdecode(buf, cv::IMREAD_UNCHANGED);
      if (img.empty()) return corrupt(where + "image does not decode");
      if (img.rows != l.height || img.cols != l.width || img.channels() != l.channels ||
          img.depth() != l.cv_depth) {
        return corrupt(where + "decoded image is " + str(img.cols) + "x" + str(img.rows) + "x" +
                       str(img.channels()) + (img.depth() == CV_16U ? " uint16" : "") +
                       ", expected " + str(l.width) + "x" + str(l.height) + "x" + str(l.channels) +
                       (l.cv_depth == CV_16U ? " uint16" : ""));
      }
      // A header over the caller's buffer: OpenCV writes in place since size and type match.
      cv::Mat dst(l.height, l.width, cv_type(l), dst_ptr);
      if (l.channels == 3) {
        cv::cvtColor(img, dst, cv::COLOR_BGR2RGB);
      } else if (l.channels == 4) {
        cv::cvtColor(img, dst, cv::COLOR_BGRA2RGBA);
      } else {
        img.copyTo(dst);
      }
      if (dst.data != dst_ptr) return corrupt(where + "decoded image has an unexpected layout");
    } catch (const cv::Exception& e) {
      return corrupt(where + "image does not decode: " + e.err);
    }
  }
  if (pos != stored.size()) {
    return corrupt(name + " block has " + str(stored.size() - pos) + " bytes after its " +
                   std::to_string(steps) + " images");
  }
  return OkStatus();
}

}  // namespace

Result<std::vector<uint8_t>> encode_block(const StreamSpec& spec, std::span<const uint8_t> raw,
                                          int64_t steps) {
  Layout l;
  PMP_RETURN_IF_ERROR(make_layout(spec, steps, l));
  if (raw.size() != l.total) {
    return invalid("raw data has " + str(raw.size()) + " bytes, expected " + str(l.total) + " (" +
                   std::to_string(steps) + " steps of " + str(l.step_bytes) + " bytes)");
  }
  if (spec.codec == Codec::kPng || spec.codec == Codec::kJpeg) {
    return encode_images(spec, l, raw, steps);
  }
  std::vector<uint8_t> filtered;
  std::span<const uint8_t> src = raw;
  if (spec.filter != Filter::kNone) {
    filtered.resize(raw.size());
    apply_filter(spec.filter, l.elem_size, raw, filtered);
    src = filtered;
  }
  switch (spec.codec) {
    case Codec::kNone:
      if (filtered.empty()) filtered.assign(raw.begin(), raw.end());
      return filtered;
    case Codec::kZstd:
      return zstd_compress(src, spec.level);
    case Codec::kLz4:
      return lz4_compress(src);
    default:
      break;  // rejected by make_layout
  }
  return invalid("unknown codec");
}

Status decode_block(const StreamSpec& spec, std::span<const uint8_t> stored, int64_t steps,
                    std::span<uint8_t> out) {
  Layout l;
  PMP_RETURN_IF_ERROR(make_layout(spec, steps, l));
  if (out.size() != l.total) {
    return invalid("output buffer has " + str(out.size()) + " bytes, expected " + str(l.total) +
                   " (" + std::to_string(steps) + " steps of " + str(l.step_bytes) + " bytes)");
  }
  if (spec.codec == Codec::kPng || spec.codec == Codec::kJpeg) {
    return decode_images(spec, l, stored, steps, out);
  }
  if (spec.codec == Codec::kNone) {
    if (stored.size() != l.total) {
      return corrupt("uncompressed block has " + str(stored.size()) + " bytes, expected " +
                     str(l.total));
    }
    undo_filter(spec.filter, l.elem_size, stored, out);
    return OkStatus();
  }
  // Unfiltered blocks decode straight into the caller's buffer.
  const bool filtered = spec.filter != Filter::kNone;
  std::span<uint8_t> dst = out;
  if (filtered) dst = std::span<uint8_t>(tls_scratch.get(l.total), l.total);
  Status status =
      spec.codec == Codec::kZstd ? zstd_decompress(stored, dst) : lz4_decompress(stored, dst);
  if (status.ok() && filtered) undo_filter(spec.filter, l.elem_size, dst, out);
  if (filtered) tls_scratch.trim();
  return status;
}

// --------------------------------------------------------------------------------------------
// Half precision
// --------------------------------------------------------------------------------------------

float half_to_float(uint16_t h) {
  const uint32_t sign = static_cast<uint32_t>(h & 0x8000u) << 16;
  const uint32_t exp = (h >> 10) & 0x1Fu;
  uint32_t mant = h & 0x3FFu;
  uint32_t bits;
  if (exp == 0x1F) {
    // Inf, or NaN with its payload kept and the quiet bit set, as F16C does.
    bits = sign | 0x7F800000u | (mant << 13) | (mant != 0 ? 0x00400000u : 0u);
  } else if (exp != 0) {
    bits = sign | ((exp + (127 - 15)) << 23) | (mant << 13);
  } else if (mant == 0) {
    bits = sign;
  } else {
    // Subnormal half: normalize, every one is a normal float.
    int e = 127 - 15 + 1;
    while ((mant & 0x400u) == 0) {
      mant <<= 1;
      --e;
    }
    bits = sign | (static_cast<uint32_t>(e) << 23) | ((mant & 0x3FFu) << 13);
  }
  return std::bit_cast<float>(bits);
}

uint16_t float_to_half(float f) {
  const uint32_t bits = std::bit_cast<uint32_t>(f);
  const auto sign = static_cast<uint16_t>((bits >> 16) & 0x8000u);
  const uint32_t abs = bits & 0x7FFFFFFFu;
  if (abs > 0x7F800000u) {
    // NaN: quiet, with the top of the payload kept.
    return static_cast<uint16_t>(sign | 0x7E00u | ((abs >> 13) & 0x3FFu));
  }
  // 65520 and above round to infinity (65504 is the largest half; ties go to even = up).
  if (abs >= 0x477FF000u) return static_cast<uint16_t>(sign | 0x7C00u);
  auto round_shift = [](uint32_t v, int shift) {
    const uint32_t q = v >> shift;
    const uint32_t r = v & ((1u << shift) - 1);
    const uint32_t half = 1u << (shift - 1);
    return q + ((r > half || (r == half && (q & 1u))) ? 1u : 0u);
  };
  if (abs >= 0x38800000u) {
    // Normal half: rebias the exponent; a mantissa carry moves into the exponent correctly.
    return static_cast<uint16_t>(sign | round_shift(abs - 0x38000000u, 13));
  }
  // Subnormal half (or zero): units of 2^-24. Below 2^-25 everything rounds to zero.
  const int e = static_cast<int>(abs >> 23);
  if (e < 102) return sign;
  const uint32_t mant = (abs & 0x7FFFFFu) | 0x800000u;
  return static_cast<uint16_t>(sign | round_shift(mant, 126 - e));
}

}  // namespace pmp::formats
