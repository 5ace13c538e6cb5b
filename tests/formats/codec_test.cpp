#include "pmp/formats/codec.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#if defined(__x86_64__)
#include <cpuid.h>
#include <immintrin.h>
#endif

// Both CRC paths have external linkage in codec.cpp but are not part of the public header.
namespace pmp::formats::internal {
uint32_t crc32c_software(const void* data, size_t size, uint32_t crc);
uint32_t crc32c_sse42(const void* data, size_t size, uint32_t crc);
bool crc32c_sse42_available();
}  // namespace pmp::formats::internal

namespace pmp::formats {
namespace {

using Bytes = std::vector<uint8_t>;

constexpr DType kAllDTypes[] = {DType::kUInt8, DType::kUInt16,  DType::kInt16,   DType::kInt32,
                                DType::kInt64, DType::kFloat16, DType::kFloat32, DType::kFloat64};
constexpr Filter kAllFilters[] = {Filter::kNone, Filter::kShuffle, Filter::kDelta,
                                  Filter::kDeltaShuffle};

StreamSpec make_spec(DType dtype, std::vector<int64_t> shape, Codec codec,
                     Filter filter = Filter::kNone, int level = 3) {
  StreamSpec spec;
  spec.name = "test";
  spec.dtype = dtype;
  spec.shape = std::move(shape);
  spec.codec = codec;
  spec.filter = filter;
  spec.level = level;
  return spec;
}

size_t step_size(const StreamSpec& spec) {
  size_t n = dtype_size(spec.dtype);
  for (int64_t d : spec.shape) n *= static_cast<size_t>(d);
  return n;
}

Bytes random_bytes(std::mt19937_64& rng, size_t n) {
  Bytes b(n);
  for (auto& x : b) x = static_cast<uint8_t>(rng());
  return b;
}

// Half random, half slowly varying values: exercises both literal and match paths.
Bytes mixed_bytes(std::mt19937_64& rng, size_t n) {
  Bytes b(n);
  for (size_t i = 0; i < n; ++i) b[i] = i < n / 2 ? static_cast<uint8_t>(rng()) : (i / 7) & 0xFF;
  return b;
}

Bytes decode_or_die(const StreamSpec& spec, const Bytes& stored, int64_t steps) {
  Bytes out(static_cast<size_t>(steps) * step_size(spec));
  Status s = decode_block(spec, stored, steps, out);
  EXPECT_TRUE(s.ok()) << s.message;
  return out;
}

// ---------------------------------------------------------------------------------------
// CRC32C

uint32_t crc32c_bitwise(const uint8_t* p, size_t n, uint32_t crc) {
  crc = ~crc;
  for (size_t i = 0; i < n; ++i) {
    crc ^= p[i];
    for (int k = 0; k < 8; ++k) crc = (crc >> 1) ^ ((crc & 1u) ? 0x82F63B78u : 0u);
  }
  return ~crc;
}

TEST(Crc32cTest, MatchesPublishedCheckValues) {
  EXPECT_EQ(crc32c("123456789", 9), 0xE3069283u);
  EXPECT_EQ(crc32c(nullptr, 0), 0u);
  // iSCSI test vectors (RFC 3720, B.4).
  Bytes zeros(32, 0), ones(32, 0xFF), ascending(32), descending(32);
  for (int i = 0; i < 32; ++i) {
    ascending[i] = static_cast<uint8_t>(i);
    descending[i] = static_cast<uint8_t>(31 - i);
  }
  EXPECT_EQ(crc32c(zeros.data(), 32), 0x8A9136AAu);
  EXPECT_EQ(crc32c(ones.data(), 32), 0x62A8AB43u);
  EXPECT_EQ(crc32c(ascending.data(), 32), 0x46DD794Eu);
  EXPECT_EQ(crc32c(descending.data(), 32), 0x113FDB5Cu);
  EXPECT_EQ(internal::crc32c_software("123456789", 9, 0), 0xE3069283u);
}

TEST(Crc32cTest, ChainingEqualsTheCrcOfTheConcatenation) {
  std::mt19937_64 rng(1);
  const Bytes data = random_bytes(rng, 1000);
  const uint32_t whole = crc32c(data.data(), data.size());
  for (size_t split : {0, 1, 7, 8, 9, 500, 999, 1000}) {
    const uint32_t first = crc32c(data.data(), split);
    EXPECT_EQ(crc32c(data.data() + split, data.size() - split, first), whole) << split;
    EXPECT_EQ(internal::crc32c_software(data.data() + split, data.size() - split,
                                        internal::crc32c_software(data.data(), split, 0)),
              whole);
  }
}

TEST(Crc32cTest, HardwareAndSoftwarePathsAgreeWithABitwiseReference) {
  std::mt19937_64 rng(2);
  const Bytes data = random_bytes(rng, (1 << 20) + 77);
  const bool hw = internal::crc32c_sse42_available();
  for (int trial = 0; trial < 300; ++trial) {
    // Sizes around the 8- and 32-byte strides, odd offsets for unaligned starts.
    const size_t offset = rng() % 64;
    const size_t size = trial < 200 ? static_cast<size_t>(trial) : rng() % (data.size() - 64);
    const auto seed = static_cast<uint32_t>(rng());
    const uint32_t expected = crc32c_bitwise(data.data() + offset, size, seed);
    EXPECT_EQ(internal::crc32c_software(data.data() + offset, size, seed), expected) << size;
    if (hw) {
      EXPECT_EQ(internal::crc32c_sse42(data.data() + offset, size, seed), expected) << size;
    }
    EXPECT_EQ(crc32c(data.data() + offset, size, seed), expected) << size;
  }
  if (!hw) GTEST_SKIP() << "no SSE4.2 here: only the software path was checked";
}

// ---------------------------------------------------------------------------------------
// Filters

// Straightforward versions of the documented layouts, element sizes 1..8.
Bytes reference_delta(const Bytes& in, size_t es) {
  Bytes out = in;
  const size_t n = in.size() / es;
  const uint64_t mask = es == 8 ? ~uint64_t{0} : (uint64_t{1} << (8 * es)) - 1;
  uint64_t prev = 0;
  for (size_t i = 0; i < n; ++i) {
    uint64_t cur = 0;
    std::memcpy(&cur, in.data() + i * es, es);
    const uint64_t d = (cur - prev) & mask;
    std::memcpy(out.data() + i * es, &d, es);
    prev = cur;
  }
  return out;
}

Bytes reference_shuffle(const Bytes& in, size_t es) {
  Bytes out = in;
  const size_t n = in.size() / es;
  for (size_t i = 0; i < n; ++i) {
    for (size_t k = 0; k < es; ++k) out[k * n + i] = in[i * es + k];
  }
  return out;
}

Bytes reference_filter(Filter f, const Bytes& in, size_t es) {
  switch (f) {
    case Filter::kNone:
      return in;
    case Filter::kShuffle:
      return reference_shuffle(in, es);
    case Filter::kDelta:
      return reference_delta(in, es);
    case Filter::kDeltaShuffle:
      return reference_shuffle(reference_delta(in, es), es);
  }
  return {};
}

constexpr size_t kOddSizes[] = {0,  1,  2,  3,   7,   15,  16,  17,   31,   33,
                                63, 64, 65, 127, 129, 255, 257, 1000, 4099, 16 * 8 * 3 + 5};

TEST(FilterTest, ApplyMatchesTheDocumentedLayoutForEveryElementSize) {
  std::mt19937_64 rng(3);
  for (Filter f : kAllFilters) {
    for (size_t es = 1; es <= 8; ++es) {
      for (size_t size : kOddSizes) {
        const Bytes in = random_bytes(rng, size);
        Bytes out(size);
        apply_filter(f, es, in, out);
        ASSERT_EQ(out, reference_filter(f, in, es))
            << "filter " << int(f) << " es " << es << " size " << size;
      }
    }
  }
}

TEST(FilterTest, UndoInvertsApplyForOddSizesAndElementSizes) {
  std::mt19937_64 rng(4);
  for (Filter f : kAllFilters) {
    for (size_t es : {1, 2, 3, 4, 5, 6, 7, 8, 9, 12, 16}) {
      for (size_t size : kOddSizes) {
        const Bytes in = random_bytes(rng, size);
        Bytes filtered(size), back(size);
        apply_filter(f, es, in, filtered);
        undo_filter(f, es, filtered, back);
        ASSERT_EQ(back, in) << "filter " << int(f) << " es " << es << " size " << size;
      }
    }
  }
}

TEST(FilterTest, DeltaWrapsAroundAsUnsignedIntegers) {
  const std::vector<uint16_t> values = {65535, 0, 1, 65534, 65535, 65535};
  Bytes in(values.size() * 2), out(in.size());
  std::memcpy(in.data(), values.data(), in.size());
  apply_filter(Filter::kDelta, 2, in, out);
  std::vector<uint16_t> deltas(values.size());
  std::memcpy(deltas.data(), out.data(), out.size());
  EXPECT_EQ(deltas, (std::vector<uint16_t>{65535, 1, 1, 65533, 1, 0}));
  Bytes back(in.size());
  undo_filter(Filter::kDelta, 2, out, back);
  EXPECT_EQ(back, in);
}

TEST(FilterTest, ShuffleKeepsTrailingBytesThatDoNotFormAnElement) {
  const Bytes in = {0, 1, 2, 3, 10, 11, 12, 13, 99, 98};
  Bytes out(in.size());
  apply_filter(Filter::kShuffle, 4, in, out);
  EXPECT_EQ(out, (Bytes{0, 10, 1, 11, 2, 12, 3, 13, 99, 98}));
}

TEST(FilterTest, ApplyAndUndoWorkInPlace) {
  std::mt19937_64 rng(5);
  for (Filter f : kAllFilters) {
    for (size_t es : {1, 2, 3, 4, 8}) {
      const Bytes original = random_bytes(rng, 1003);
      Bytes buf = original;
      apply_filter(f, es, buf, buf);
      ASSERT_EQ(buf, reference_filter(f, original, es)) << int(f) << " " << es;
      undo_filter(f, es, buf, buf);
      ASSERT_EQ(buf, original) << int(f) << " " << es;
    }
  }
}

// ---------------------------------------------------------------------------------------
// Blocks

TEST(CodecTest, RoundTripsEveryDtypeCodecFilterShapeAndStepCount) {
  std::mt19937_64 rng(6);
  const std::vector<std::vector<int64_t>> shapes = {{}, {7}, {4, 5, 3}};
  for (DType dtype : kAllDTypes) {
    for (Codec codec : {Codec::kNone, Codec::kZstd, Codec::kLz4}) {
      for (Filter filter : kAllFilters) {
        for (const auto& shape : shapes) {
          for (int64_t steps : {0, 1, 2, 33}) {
            const StreamSpec spec = make_spec(dtype, shape, codec, filter);
            const Bytes raw = mixed_bytes(rng, static_cast<size_t>(steps) * step_size(spec));
            auto stored = encode_block(spec, raw, steps);
            ASSERT_TRUE(stored.ok()) << stored.status().message;
            Bytes out(raw.size());
            const Status s = decode_block(spec, *stored, steps, out);
            ASSERT_TRUE(s.ok()) << s.message;
            ASSERT_EQ(out, raw) << "dtype " << int(dtype) << " codec " << int(codec) << " filter "
                                << int(filter) << " steps " << steps;
          }
        }
      }
    }
  }
}

TEST(CodecTest, LargeBlocksRoundTripAndCompressSmoothData) {
  // 16-bit depth-like ramp: large enough for the SIMD paths and to show each codec works.
  const int64_t steps = 4;
  const StreamSpec base = make_spec(DType::kUInt16, {120, 160}, Codec::kZstd);
  Bytes raw(static_cast<size_t>(steps) * step_size(base));
  for (size_t i = 0; i < raw.size() / 2; ++i) {
    const auto v = static_cast<uint16_t>(1000 + (i % 160) * 3 + (i / 160) % 120);
    std::memcpy(raw.data() + 2 * i, &v, 2);
  }
  for (Codec codec : {Codec::kZstd, Codec::kLz4}) {
    for (Filter filter : kAllFilters) {
      StreamSpec spec = base;
      spec.codec = codec;
      spec.filter = filter;
      auto stored = encode_block(spec, raw, steps);
      ASSERT_TRUE(stored.ok()) << stored.status().message;
      EXPECT_LT(stored->size(), raw.size() / 2) << int(codec) << " " << int(filter);
      EXPECT_EQ(decode_or_die(spec, *stored, steps), raw);
    }
  }
}

TEST(CodecTest, ZstdLevelIsClampedToTheSupportedRange) {
  std::mt19937_64 rng(7);
  for (int level : {-5, 0, 1, 19, 22, 1000}) {
    const StreamSpec spec = make_spec(DType::kFloat32, {16}, Codec::kZstd, Filter::kNone, level);
    const Bytes raw = mixed_bytes(rng, 10 * step_size(spec));
    auto stored = encode_block(spec, raw, 10);
    ASSERT_TRUE(stored.ok()) << stored.status().message;
    EXPECT_EQ(decode_or_die(spec, *stored, 10), raw);
  }
}

TEST(CodecTest, PngRoundTripsExactly) {
  std::mt19937_64 rng(8);
  const std::vector<StreamSpec> specs = {
      make_spec(DType::kUInt8, {24, 32, 3}, Codec::kPng),
      make_spec(DType::kUInt8, {24, 32}, Codec::kPng),
      make_spec(DType::kUInt8, {24, 32, 1}, Codec::kPng),
      make_spec(DType::kUInt8, {5, 3, 4}, Codec::kPng),
      make_spec(DType::kUInt16, {24, 32}, Codec::kPng),
      make_spec(DType::kUInt16, {1, 1, 1}, Codec::kPng),
  };
  for (const auto& spec : specs) {
    for (int64_t steps : {0, 1, 3}) {
      const Bytes raw = mixed_bytes(rng, static_cast<size_t>(steps) * step_size(spec));
      auto stored = encode_block(spec, raw, steps);
      ASSERT_TRUE(stored.ok()) << stored.status().message;
      EXPECT_EQ(decode_or_die(spec, *stored, steps), raw) << spec.shape.size();
    }
  }
}

// A minimal standard PNG (8-bit RGB, stored deflate blocks), written here independently of
// OpenCV, to check that pmp reads ordinary images as RGB.
uint32_t png_crc(const uint8_t* p, size_t n) {
  uint32_t c = ~0u;
  for (size_t i = 0; i < n; ++i) {
    c ^= p[i];
    for (int k = 0; k < 8; ++k) c = (c >> 1) ^ ((c & 1u) ? 0xEDB88320u : 0u);
  }
  return ~c;
}

void put_be32(Bytes& b, uint32_t v) {
  for (int k = 3; k >= 0; --k) b.push_back(static_cast<uint8_t>(v >> (8 * k)));
}

void put_chunk(Bytes& png, const char* type, const Bytes& data) {
  put_be32(png, static_cast<uint32_t>(data.size()));
  Bytes body(type, type + 4);
  body.insert(body.end(), data.begin(), data.end());
  png.insert(png.end(), body.begin(), body.end());
  put_be32(png, png_crc(body.data(), body.size()));
}

Bytes standard_rgb_png(int width, int height, const Bytes& rgb) {
  Bytes png = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1A, '\n'};
  Bytes ihdr;
  put_be32(ihdr, static_cast<uint32_t>(width));
  put_be32(ihdr, static_cast<uint32_t>(height));
  ihdr.insert(ihdr.end(), {8, 2, 0, 0, 0});  // 8-bit, truecolor RGB
  put_chunk(png, "IHDR", ihdr);
  Bytes scanlines;
  for (int y = 0; y < height; ++y) {
    scanlines.push_back(0);  // filter type None
    const auto row = rgb.begin() + static_cast<ptrdiff_t>(y) * width * 3;
    scanlines.insert(scanlines.end(), row, row + width * 3);
  }
  Bytes z = {0x78, 0x01, 0x01};  // zlib header, one final stored block
  const auto len = static_cast<uint16_t>(scanlines.size());
  z.insert(z.end(), {static_cast<uint8_t>(len), static_cast<uint8_t>(len >> 8),
                     static_cast<uint8_t>(~len), static_cast<uint8_t>(~len >> 8)});
  z.insert(z.end(), scanlines.begin(), scanlines.end());
  uint32_t a = 1, b = 0;  // Adler-32
  for (uint8_t x : scanlines) {
    a = (a + x) % 65521;
    b = (b + a) % 65521;
  }
  put_be32(z, b << 16 | a);
  put_chunk(png, "IDAT", z);
  put_chunk(png, "IEND", {});
  return png;
}

TEST(CodecTest, PngBlocksHoldStandardRgbImages) {
  const int w = 4, h = 3;
  Bytes rgb(w * h * 3);
  for (size_t i = 0; i < rgb.size(); ++i) rgb[i] = static_cast<uint8_t>(i * 17 + 3);
  const Bytes png = standard_rgb_png(w, h, rgb);
  Bytes block = {static_cast<uint8_t>(png.size()), static_cast<uint8_t>(png.size() >> 8), 0, 0};
  block.insert(block.end(), png.begin(), png.end());
  const StreamSpec spec = make_spec(DType::kUInt8, {h, w, 3}, Codec::kPng);
  EXPECT_EQ(decode_or_die(spec, block, 1), rgb);
  // And what pmp writes decodes to the same pixels, so it is standard too.
  auto stored = encode_block(spec, rgb, 1);
  ASSERT_TRUE(stored.ok());
  EXPECT_EQ(decode_or_die(spec, *stored, 1), rgb);
  EXPECT_EQ((*stored)[4 + 25], 2) << "pmp should write truecolor RGB PNGs";  // IHDR color type
}

TEST(CodecTest, JpegRoundTripsApproximately) {
  for (const auto& shape : std::vector<std::vector<int64_t>>{{48, 64, 3}, {48, 64}, {48, 64, 1}}) {
    const StreamSpec spec = make_spec(DType::kUInt8, shape, Codec::kJpeg);
    const int64_t steps = 2;
    const size_t channels = shape.size() == 3 ? static_cast<size_t>(shape[2]) : 1;
    Bytes raw(static_cast<size_t>(steps) * step_size(spec));
    for (size_t i = 0; i < raw.size(); ++i) {
      const size_t px = i / channels, c = i % channels;
      const size_t x = px % 64, y = (px / 64) % 48;
      raw[i] = static_cast<uint8_t>(40 + 2 * x + y + 30 * c);
    }
    auto stored = encode_block(spec, raw, steps);
    ASSERT_TRUE(stored.ok()) << stored.status().message;
    EXPECT_LT(stored->size(), raw.size());
    const Bytes out = decode_or_die(spec, *stored, steps);
    double err = 0;
    for (size_t i = 0; i < raw.size(); ++i) err += std::abs(int(out[i]) - int(raw[i]));
    EXPECT_LT(err / static_cast<double>(raw.size()), 3.0) << shape.size();
  }
}

TEST(CodecTest, JpegQualityFollowsTheLevel) {
  std::mt19937_64 rng(9);
  const StreamSpec low = make_spec(DType::kUInt8, {32, 32, 3}, Codec::kJpeg, Filter::kNone, 10);
  StreamSpec high = low;
  high.level = 100;
  const Bytes raw = random_bytes(rng, step_size(low));
  auto small = encode_block(low, raw, 1);
  auto large = encode_block(high, raw, 1);
  ASSERT_TRUE(small.ok() && large.ok());
  EXPECT_LT(small->size(), large->size());
}

TEST(CodecTest, ImageCodecsRejectUnsupportedDtypesShapesAndFilters) {
  const std::vector<StreamSpec> bad = {
      make_spec(DType::kFloat32, {8, 8}, Codec::kPng),
      make_spec(DType::kUInt16, {8, 8, 3}, Codec::kPng),
      make_spec(DType::kUInt8, {8, 8, 2}, Codec::kPng),
      make_spec(DType::kUInt8, {8}, Codec::kPng),
      make_spec(DType::kUInt8, {}, Codec::kPng),
      make_spec(DType::kUInt8, {0, 8}, Codec::kPng),
      make_spec(DType::kUInt8, {8, 8, 3, 1}, Codec::kPng),
      make_spec(DType::kUInt8, {8, 8, 3}, Codec::kPng, Filter::kShuffle),
      make_spec(DType::kUInt8, {8, 8, 4}, Codec::kJpeg),
      make_spec(DType::kUInt16, {8, 8}, Codec::kJpeg),
      make_spec(DType::kUInt8, {8, 8}, Codec::kJpeg, Filter::kDelta),
  };
  for (const auto& spec : bad) {
    const Bytes raw(step_size(spec));
    auto stored = encode_block(spec, raw, 1);
    ASSERT_FALSE(stored.ok());
    EXPECT_EQ(stored.status().code, StatusCode::kInvalidArgument);
    Bytes out(raw.size());
    EXPECT_EQ(decode_block(spec, Bytes(16, 0), 1, out).code, StatusCode::kInvalidArgument);
  }
}

TEST(CodecTest, EncodeRejectsInconsistentArguments) {
  const StreamSpec spec = make_spec(DType::kFloat32, {3}, Codec::kZstd);
  const Bytes raw(24);
  EXPECT_TRUE(encode_block(spec, raw, 2).ok());
  EXPECT_EQ(encode_block(spec, raw, 3).status().code, StatusCode::kInvalidArgument);
  EXPECT_EQ(encode_block(spec, raw, -1).status().code, StatusCode::kInvalidArgument);
  EXPECT_EQ(encode_block(make_spec(DType::kFloat32, {-3}, Codec::kZstd), raw, 2).status().code,
            StatusCode::kInvalidArgument);
  EXPECT_EQ(
      encode_block(make_spec(DType::kUInt8, {1 << 30, 1 << 30, 1 << 30}, Codec::kZstd), raw, 2)
          .status()
          .code,
      StatusCode::kInvalidArgument);
  EXPECT_EQ(
      encode_block(make_spec(DType::kUInt8, {24}, static_cast<Codec>(42)), raw, 1).status().code,
      StatusCode::kInvalidArgument);
  EXPECT_EQ(
      encode_block(make_spec(static_cast<DType>(42), {24}, Codec::kZstd), raw, 1).status().code,
      StatusCode::kInvalidArgument);
  EXPECT_EQ(
      encode_block(make_spec(DType::kUInt8, {24}, Codec::kZstd, static_cast<Filter>(9)), raw, 1)
          .status()
          .code,
      StatusCode::kInvalidArgument);
}

TEST(CodecTest, DecodeWithWrongStepsOrOutputSizeFails) {
  std::mt19937_64 rng(10);
  const std::vector<StreamSpec> specs = {
      make_spec(DType::kFloat32, {5}, Codec::kNone),
      make_spec(DType::kFloat32, {5}, Codec::kZstd),
      make_spec(DType::kFloat32, {5}, Codec::kZstd, Filter::kShuffle),
      make_spec(DType::kFloat32, {5}, Codec::kLz4),
      make_spec(DType::kFloat32, {5}, Codec::kLz4, Filter::kDelta),
      make_spec(DType::kUInt8, {6, 5, 3}, Codec::kPng),
      make_spec(DType::kUInt8, {6, 5}, Codec::kJpeg),
  };
  for (const auto& spec : specs) {
    const size_t step = step_size(spec);
    const Bytes raw = mixed_bytes(rng, 4 * step);
    auto stored = encode_block(spec, raw, 4);
    ASSERT_TRUE(stored.ok()) << stored.status().message;
    Bytes out(4 * step);
    EXPECT_TRUE(decode_block(spec, *stored, 4, out).ok());
    // Output buffer that does not match the steps: the caller's mistake.
    EXPECT_EQ(decode_block(spec, *stored, 3, out).code, StatusCode::kInvalidArgument);
    Bytes short_out(4 * step - 1);
    EXPECT_EQ(decode_block(spec, *stored, 4, short_out).code, StatusCode::kInvalidArgument);
    EXPECT_EQ(decode_block(spec, *stored, -4, out).code, StatusCode::kInvalidArgument);
    // Consistent buffer but the wrong number of steps for these bytes: they do not fit.
    for (int64_t steps : {0, 3, 5}) {
      Bytes other(static_cast<size_t>(steps) * step);
      EXPECT_EQ(decode_block(spec, *stored, steps, other).code, StatusCode::kCorrupt)
          << int(spec.codec) << " steps " << steps;
    }
  }
}

TEST(CodecTest, DecodeErrorsSayWhatIsWrong) {
  const StreamSpec zstd = make_spec(DType::kUInt8, {1000}, Codec::kZstd);
  auto stored = encode_block(zstd, Bytes(1000, 7), 1);
  ASSERT_TRUE(stored.ok());
  Bytes out(4096);
  const StreamSpec bigger = make_spec(DType::kUInt8, {4096}, Codec::kZstd);
  Status s = decode_block(bigger, *stored, 1, out);
  EXPECT_EQ(s.code, StatusCode::kCorrupt);
  EXPECT_EQ(s.message, "zstd frame declares 1000 bytes, expected 4096");

  const StreamSpec png = make_spec(DType::kUInt8, {4, 4}, Codec::kPng);
  auto image = encode_block(png, Bytes(16 * 4, 9), 4);
  ASSERT_TRUE(image.ok());
  // Step 3's length field: after three (length, image) records.
  size_t pos = 0;
  for (int i = 0; i < 3; ++i) {
    pos += 4 + (size_t{(*image)[pos]} | size_t{(*image)[pos + 1]} << 8);
  }
  const uint32_t huge = 99999;
  std::memcpy(image->data() + pos, &huge, 4);
  Bytes pixels(16 * 4);
  s = decode_block(png, *image, 4, pixels);
  EXPECT_EQ(s.code, StatusCode::kCorrupt);
  EXPECT_NE(s.message.find("png step 3: length 99999 past end of block"), std::string::npos)
      << s.message;

  const StreamSpec lz4 = make_spec(DType::kUInt8, {10}, Codec::kLz4);
  Bytes ten(10);
  s = decode_block(lz4, Bytes{}, 1, ten);
  EXPECT_EQ(s.code, StatusCode::kCorrupt);
  EXPECT_NE(s.message.find("lz4"), std::string::npos) << s.message;

  const StreamSpec none = make_spec(DType::kUInt8, {10}, Codec::kNone);
  s = decode_block(none, Bytes(9), 1, ten);
  EXPECT_EQ(s.code, StatusCode::kCorrupt);
  EXPECT_EQ(s.message, "uncompressed block has 9 bytes, expected 10");
}

// Every damaged block either decodes (damage the codec cannot see; the stored CRC32C catches
// it) or fails as corrupt. Under ASan this also shows nothing is read or written out of bounds.
TEST(CodecTest, DamagedBlocksNeverCrashAndFailAsCorrupt) {
  std::mt19937_64 rng(11);
  struct Case {
    StreamSpec spec;
    int64_t steps;
    int trials;
  };
  const std::vector<Case> cases = {
      {make_spec(DType::kFloat32, {7}, Codec::kNone), 9, 300},
      {make_spec(DType::kFloat32, {7}, Codec::kNone, Filter::kDeltaShuffle), 9, 300},
      {make_spec(DType::kFloat32, {4, 5, 3}, Codec::kZstd), 6, 1500},
      {make_spec(DType::kInt16, {4, 5, 3}, Codec::kZstd, Filter::kShuffle), 6, 1500},
      {make_spec(DType::kFloat64, {4, 5, 3}, Codec::kLz4), 6, 1500},
      {make_spec(DType::kInt32, {4, 5, 3}, Codec::kLz4, Filter::kDelta), 6, 1500},
      {make_spec(DType::kUInt8, {12, 10, 3}, Codec::kPng), 3, 200},
      {make_spec(DType::kUInt16, {12, 10}, Codec::kPng), 3, 200},
      {make_spec(DType::kUInt8, {16, 16, 3}, Codec::kJpeg), 2, 120},
  };
  for (const auto& c : cases) {
    const size_t raw_size = static_cast<size_t>(c.steps) * step_size(c.spec);
    const Bytes raw = mixed_bytes(rng, raw_size);
    auto encoded = encode_block(c.spec, raw, c.steps);
    ASSERT_TRUE(encoded.ok()) << encoded.status().message;
    const Bytes& good = *encoded;
    int failures = 0;
    for (int t = 0; t < c.trials; ++t) {
      Bytes bad;
      const int kind = t % 3;
      if (kind == 0) {  // flip a few bits
        bad = good;
        const int flips = 1 + static_cast<int>(rng() % 4);
        for (int f = 0; f < flips && !bad.empty(); ++f) {
          bad[rng() % bad.size()] ^= static_cast<uint8_t>(1u << (rng() % 8));
        }
      } else if (kind == 1) {  // truncate
        bad.assign(good.begin(), good.begin() + static_cast<ptrdiff_t>(rng() % good.size()));
      } else {  // garbage, sometimes behind the block's real first bytes
        bad = random_bytes(rng, rng() % (2 * good.size() + 16));
        const size_t keep = std::min<size_t>(bad.size(), rng() % 2 ? 16 : 0);
        std::copy(good.begin(), good.begin() + static_cast<ptrdiff_t>(keep), bad.begin());
      }
      // Exactly sized heap buffers, so ASan sees any overrun.
      Bytes out(raw_size);
      const Status s = decode_block(c.spec, bad, c.steps, out);
      if (!s.ok()) {
        ++failures;
        ASSERT_EQ(s.code, StatusCode::kCorrupt) << s.message;
        ASSERT_FALSE(s.message.empty());
      } else {
        ASSERT_NE(kind, 1) << "a truncated block decoded (codec " << int(c.spec.codec) << ")";
      }
    }
    EXPECT_GT(failures, c.trials / 3) << int(c.spec.codec);
  }
}

// ---------------------------------------------------------------------------------------
// Half precision

bool is_half_nan(uint16_t h) { return (h & 0x7C00) == 0x7C00 && (h & 0x3FF) != 0; }

TEST(HalfTest, EveryHalfRoundTripsThroughFloat) {
  for (uint32_t i = 0; i < 65536; ++i) {
    const auto h = static_cast<uint16_t>(i);
    const float f = half_to_float(h);
    if (is_half_nan(h)) {
      ASSERT_TRUE(std::isnan(f)) << i;
      ASSERT_TRUE(is_half_nan(float_to_half(f))) << i;
    } else {
      ASSERT_EQ(float_to_half(f), h) << i;
    }
  }
}

TEST(HalfTest, ConvertsKnownValues) {
  EXPECT_EQ(half_to_float(0x3C00), 1.0f);
  EXPECT_EQ(half_to_float(0xC000), -2.0f);
  EXPECT_EQ(half_to_float(0x7BFF), 65504.0f);
  EXPECT_EQ(half_to_float(0x0001), std::ldexp(1.0f, -24));
  EXPECT_EQ(half_to_float(0x0400), std::ldexp(1.0f, -14));
  EXPECT_EQ(half_to_float(0x7C00), INFINITY);
  EXPECT_EQ(std::bit_cast<uint32_t>(half_to_float(0x8000)), 0x80000000u);
  EXPECT_EQ(float_to_half(0.0f), 0x0000);
  EXPECT_EQ(float_to_half(-0.0f), 0x8000);
  EXPECT_EQ(float_to_half(1.0f), 0x3C00);
  EXPECT_EQ(float_to_half(65504.0f), 0x7BFF);
  EXPECT_EQ(float_to_half(65519.99f), 0x7BFF);
  EXPECT_EQ(float_to_half(65520.0f), 0x7C00);  // tie, rounds to even (infinity)
  EXPECT_EQ(float_to_half(-1e10f), 0xFC00);
  EXPECT_EQ(float_to_half(INFINITY), 0x7C00);
  EXPECT_TRUE(is_half_nan(float_to_half(NAN)));
  EXPECT_TRUE(is_half_nan(float_to_half(std::bit_cast<float>(0x7F800001u))));  // low payload
  EXPECT_EQ(float_to_half(1.0f + std::ldexp(1.0f, -11)), 0x3C00);              // tie to even (down)
  EXPECT_EQ(float_to_half(1.0f + 3 * std::ldexp(1.0f, -11)), 0x3C02);          // tie to even (up)
  EXPECT_EQ(float_to_half(std::ldexp(1.0f, -25)), 0x0000);                     // tie to even (zero)
  EXPECT_EQ(float_to_half(std::ldexp(1.5f, -25)), 0x0001);
  EXPECT_EQ(float_to_half(std::ldexp(3.0f, -25)), 0x0002);  // 1.5 units: tie up to even
  EXPECT_EQ(float_to_half(std::ldexp(1.0f, -14) - std::ldexp(1.0f, -25)), 0x0400);
  EXPECT_EQ(float_to_half(1e-30f), 0x0000);
  EXPECT_EQ(float_to_half(-1e-30f), 0x8000);
}

#if defined(__x86_64__)
bool cpu_has_f16c() {
  unsigned eax = 0, ebx = 0, ecx = 0, edx = 0;
  return __get_cpuid(1, &eax, &ebx, &ecx, &edx) && (ecx & bit_F16C) != 0;
}
__attribute__((target("f16c"))) uint16_t f16c_float_to_half(float f) {
  const __m128i h = _mm_cvtps_ph(_mm_set_ss(f), _MM_FROUND_TO_NEAREST_INT);
  return static_cast<uint16_t>(_mm_extract_epi16(h, 0));
}
__attribute__((target("f16c"))) float f16c_half_to_float(uint16_t h) {
  return _mm_cvtss_f32(_mm_cvtph_ps(_mm_cvtsi32_si128(h)));
}
#endif

TEST(HalfTest, MatchesTheF16cInstructions) {
#if defined(__x86_64__)
  if (!cpu_has_f16c()) GTEST_SKIP() << "no F16C on this CPU";
  for (uint32_t i = 0; i < 65536; ++i) {
    const auto h = static_cast<uint16_t>(i);
    ASSERT_EQ(std::bit_cast<uint32_t>(half_to_float(h)),
              std::bit_cast<uint32_t>(f16c_half_to_float(h)))
        << i;
  }
  std::mt19937_64 rng(12);
  std::uniform_real_distribution<float> near_range(-70000.0f, 70000.0f);
  std::uniform_real_distribution<float> tiny(-1e-4f, 1e-4f);
  for (int t = 0; t < 300000; ++t) {
    float f;
    switch (t % 3) {
      case 0:
        f = std::bit_cast<float>(static_cast<uint32_t>(rng()));
        break;  // any pattern
      case 1:
        f = near_range(rng);
        break;
      default:
        f = tiny(rng);
        break;  // subnormal halves
    }
    ASSERT_EQ(float_to_half(f), f16c_float_to_half(f)) << std::bit_cast<uint32_t>(f);
  }
#else
  GTEST_SKIP() << "not x86-64";
#endif
}

}  // namespace
}  // namespace pmp::formats
