// Tests of the mergeable stream statistics: sketch, Chan merge, accumulator, JSON.
#include "pmp/formats/stats.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <random>
#include <string>
#include <vector>

namespace pmp::formats {
namespace {

using nlohmann::json;

constexpr double kAlpha = QuantileSketch::kRelativeAccuracy;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

StreamSpec make_spec(DType dtype, std::vector<int64_t> shape) {
  StreamSpec spec;
  spec.name = "test";
  spec.dtype = dtype;
  spec.shape = std::move(shape);
  return spec;
}

// Reference binary16 decoding, written independently of the library's.
double half_value(uint16_t h) {
  const int e = (h >> 10) & 31, m = h & 1023;
  double v = e == 0    ? std::ldexp(m, -24)
             : e == 31 ? (m ? kNaN : kInf)
                       : std::ldexp(1024 + m, e - 25);
  return (h & 0x8000) ? -v : v;
}

// Exact-ish reference: two-pass in long double over the finite values of one channel.
struct Reference {
  uint64_t count = 0, nonfinite = 0;
  long double mean = 0, m2 = 0;
  double min = kInf, max = -kInf;
};

Reference reference(const std::vector<double>& values) {
  Reference r;
  long double sum = 0;
  for (double v : values) {
    if (!std::isfinite(v)) {
      ++r.nonfinite;
      continue;
    }
    ++r.count;
    sum += v;
    r.min = std::min(r.min, v);
    r.max = std::max(r.max, v);
  }
  if (r.count == 0) return r;
  r.mean = sum / r.count;
  for (double v : values) {
    if (std::isfinite(v)) r.m2 += (v - r.mean) * (v - r.mean);
  }
  return r;
}

void expect_matches(const ChannelStats& s, const Reference& r, const std::string& what) {
  SCOPED_TRACE(what);
  EXPECT_EQ(s.count, r.count);
  EXPECT_EQ(s.nonfinite, r.nonfinite);
  if (r.count == 0) return;
  const double ref_std = std::sqrt(static_cast<double>(r.m2 / r.count));
  const double scale = std::max({std::abs(static_cast<double>(r.mean)), ref_std, 1e-300});
  EXPECT_NEAR(s.mean, static_cast<double>(r.mean), 1e-9 * scale);
  EXPECT_NEAR(s.std(), ref_std, 1e-9 * ref_std);
  EXPECT_EQ(s.min, r.min);
  EXPECT_EQ(s.max, r.max);
}

// Values of one dtype, kept both as raw bytes and as the doubles they stand for.
struct Data {
  std::vector<uint8_t> raw;
  std::vector<double> values;
};

template <class T>
void append(Data& d, T raw, double value) {
  const size_t at = d.raw.size();
  d.raw.resize(at + sizeof(T));
  std::memcpy(d.raw.data() + at, &raw, sizeof(T));
  d.values.push_back(value);
}

// `n` random values of `dtype`, with negatives and zeros where the type has them.
Data random_data(DType dtype, size_t n, std::mt19937_64& rng) {
  Data d;
  std::normal_distribution<double> normal(0.0, 1.0);
  std::uniform_int_distribution<int> pick(0, 9);
  for (size_t i = 0; i < n; ++i) {
    const bool zero = pick(rng) == 0;
    switch (dtype) {
      case DType::kUInt8: {
        const auto v = static_cast<uint8_t>(zero ? 0 : rng() % 256);
        append(d, v, v);
        break;
      }
      case DType::kUInt16: {
        const auto v = static_cast<uint16_t>(zero ? 0 : rng() % 65536);
        append(d, v, v);
        break;
      }
      case DType::kInt16: {
        const auto v = static_cast<int16_t>(zero ? 0 : static_cast<int>(rng() % 65536) - 32768);
        append(d, v, v);
        break;
      }
      case DType::kInt32: {
        const auto v = static_cast<int32_t>(zero ? 0 : static_cast<uint32_t>(rng()));
        append(d, v, v);
        break;
      }
      case DType::kInt64: {
        const auto v =
            static_cast<int64_t>(zero ? 0 : static_cast<int64_t>(rng() >> 12) - (1LL << 51));
        append(d, v, static_cast<double>(v));
        break;
      }
      case DType::kFloat16: {
        uint16_t h = 0;
        do {
          h = static_cast<uint16_t>(zero ? 0 : rng() & 0xffff);
        } while (!std::isfinite(half_value(h)));
        append(d, h, half_value(h));
        break;
      }
      case DType::kFloat32: {
        const auto v = static_cast<float>(zero ? 0.0 : 100.0 * normal(rng) + 20.0);
        append(d, v, v);
        break;
      }
      case DType::kFloat64: {
        const double v = zero ? 0.0 : 1e3 * normal(rng) - 5.0;
        append(d, v, v);
        break;
      }
    }
  }
  return d;
}

// Values of channel c when element e of each step belongs to channel e % channels.
std::vector<double> channel_values(const std::vector<double>& values, size_t channels, size_t c) {
  std::vector<double> out;
  for (size_t i = c; i < values.size(); i += channels) out.push_back(values[i]);
  return out;
}

// Sorted-order value at the rank QuantileSketch::quantile uses.
double exact_quantile(std::vector<double> sorted, double q) {
  std::sort(sorted.begin(), sorted.end());
  const auto rank = static_cast<size_t>(std::floor(q * static_cast<double>(sorted.size() - 1)));
  return sorted[rank];
}

void expect_quantiles_accurate(const std::vector<double>& values, const std::string& what) {
  SCOPED_TRACE(what);
  QuantileSketch sketch;
  for (double v : values) sketch.add(v);
  ASSERT_EQ(sketch.count(), values.size());
  for (double q : {0.0, 0.001, 0.01, 0.1, 0.25, 0.333, 0.5, 0.75, 0.9, 0.99, 0.999, 1.0}) {
    const double exact = exact_quantile(values, q);
    // Values below 1e-9 in magnitude are reported as 0.
    const double tolerance = kAlpha * (1 + 1e-9) * std::abs(exact) + 1e-9;
    EXPECT_NEAR(sketch.quantile(q), exact, tolerance) << "q = " << q;
  }
}

// ---- stats_channel_count ---------------------------------------------------------------------

TEST(StatsChannelCount, FollowsTheLayoutRules) {
  EXPECT_EQ(stats_channel_count(make_spec(DType::kFloat32, {})), 1);   // scalar per step
  EXPECT_EQ(stats_channel_count(make_spec(DType::kFloat32, {7})), 7);  // actions
  EXPECT_EQ(stats_channel_count(make_spec(DType::kFloat32, {64})), 64);
  EXPECT_EQ(stats_channel_count(make_spec(DType::kFloat32, {65})), 1);       // long vector
  EXPECT_EQ(stats_channel_count(make_spec(DType::kUInt8, {96, 96, 3})), 3);  // image
  EXPECT_EQ(stats_channel_count(make_spec(DType::kUInt8, {96, 96, 4})), 4);
  EXPECT_EQ(stats_channel_count(make_spec(DType::kFloat32, {128, 128})), 1);  // depth
  EXPECT_EQ(stats_channel_count(make_spec(DType::kFloat32, {2, 3})), 3);
  EXPECT_EQ(stats_channel_count(make_spec(DType::kFloat32, {4, 7})), 1);
}

TEST(StatsChannelCount, RejectsNegativeDimensions) {
  EXPECT_THROW(stats_channel_count(make_spec(DType::kFloat32, {-1, 3})), std::invalid_argument);
}

// ---- QuantileSketch ---------------------------------------------------------------------------

TEST(QuantileSketch, QuantilesOfUniformDataAreWithinRelativeAccuracy) {
  std::mt19937_64 rng(1);
  std::uniform_real_distribution<double> uniform(0.0, 1000.0);
  std::vector<double> v(20000);
  for (double& x : v) x = uniform(rng);
  expect_quantiles_accurate(v, "uniform");
}

TEST(QuantileSketch, QuantilesOfNormalDataAreWithinRelativeAccuracy) {
  std::mt19937_64 rng(2);
  std::normal_distribution<double> normal(5.0, 3.0);
  std::vector<double> v(20000);
  for (double& x : v) x = normal(rng);
  expect_quantiles_accurate(v, "normal");
}

TEST(QuantileSketch, QuantilesWithNegativesAndZerosAreWithinRelativeAccuracy) {
  std::mt19937_64 rng(3);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::vector<double> v;
  for (int i = 0; i < 20000; ++i) {
    const int kind = i % 10;
    v.push_back(kind < 2    ? 0.0
                : kind == 2 ? 1e-12 * normal(rng)
                            : std::exp(4 * normal(rng)) * (kind < 6 ? -1 : 1));
  }
  expect_quantiles_accurate(v, "mixed");
}

TEST(QuantileSketch, EmptySketchReportsZero) {
  QuantileSketch s;
  EXPECT_EQ(s.count(), 0u);
  EXPECT_EQ(s.quantile(0.5), 0.0);
}

TEST(QuantileSketch, IgnoresNonFiniteValuesAndHonoursCounts) {
  QuantileSketch s;
  s.add(kNaN);
  s.add(kInf);
  s.add(-kInf, 3);
  s.add(2.0, 5);
  s.add(-0.0);
  EXPECT_EQ(s.count(), 6u);
  EXPECT_EQ(s.quantile(0.0), 0.0);
  EXPECT_NEAR(s.quantile(1.0), 2.0, 2.0 * kAlpha);
  EXPECT_NEAR(s.quantile(0.5), 2.0, 2.0 * kAlpha);
}

TEST(QuantileSketch, MergedSketchEqualsSketchOfConcatenation) {
  std::mt19937_64 rng(4);
  std::normal_distribution<double> normal(0.0, 50.0);
  QuantileSketch a, b, whole;
  for (int i = 0; i < 5000; ++i) {
    const double x = i % 7 == 0 ? 0.0 : normal(rng);
    (i % 3 == 0 ? a : b).add(x);
    whole.add(x);
  }
  QuantileSketch merged = a;
  merged.merge(b);
  EXPECT_EQ(merged, whole);
  QuantileSketch other_order = b;
  other_order.merge(a);
  EXPECT_EQ(other_order, whole);
  merged.merge(QuantileSketch{});
  EXPECT_EQ(merged, whole);
}

TEST(QuantileSketch, JsonRoundTripIsExactAndRunLengthCompact) {
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> uniform(1.0, 2.0);
  QuantileSketch s;
  for (int i = 0; i < 10000; ++i) s.add(uniform(rng));
  const json j = s.to_json();
  ASSERT_EQ(j.at("p").size(), 1u) << j.dump();  // ~70 adjacent buckets: a single run
  EXPECT_FALSE(j.contains("m"));
  EXPECT_EQ(QuantileSketch::from_json(json::parse(j.dump())), s);

  s.add(0.0, 4);
  s.add(-3e-5);
  s.add(-1e200, 2);
  s.add(1e-9);
  EXPECT_EQ(QuantileSketch::from_json(json::parse(s.to_json().dump())), s);
  EXPECT_EQ(QuantileSketch::from_json(QuantileSketch{}.to_json()), QuantileSketch{});
}

TEST(QuantileSketch, MalformedJsonIsRejected) {
  const char* bad[] = {
      R"([])",
      R"({"z": 1})",
      R"({"n": -1})",
      R"({"n": 1.5})",
      R"({"n": "1"})",
      R"({"n": 2, "z": 1})",
      R"({"n": 1, "z": -1})",
      R"({"n": 1, "p": {}})",
      R"({"n": 1, "p": [[5]]})",
      R"({"n": 1, "p": [5, 1]})",
      R"({"n": 1, "p": [["a", 1]]})",
      R"({"n": 1, "p": [[1.5, 1]]})",
      R"({"n": 1, "p": [[5, -1]]})",
      R"({"n": 1, "p": [[5, 0.5]]})",
      R"({"n": 2, "p": [[5, 1], [5, 1]]})",
      R"({"n": 3, "p": [[5, 1, 1], [6, 1]]})",
      R"({"n": 2, "p": [[7, 1], [5, 1]]})",
      R"({"n": 1, "p": [[100000000, 1]]})",
      R"({"n": 1, "m": [[-100000000, 1]]})",
      R"({"n": 1, "p": [[18446744073709551615, 1]]})",
      R"({"n": 0, "p": [[0, 18446744073709551615, 1]]})",
      R"({"n": 2, "p": [[0, 1]]})",
  };
  for (const char* text : bad) {
    EXPECT_THROW(QuantileSketch::from_json(json::parse(text)), std::invalid_argument) << text;
  }
  // Well-formed, for contrast: gap fillers and both signs.
  const QuantileSketch ok = QuantileSketch::from_json(
      json::parse(R"({"n": 6, "z": 1, "p": [[3, 1, 0, 2]], "m": [[-4, 2]]})"));
  EXPECT_EQ(ok.count(), 6u);
}

// ---- ChannelStats / StreamStats ---------------------------------------------------------------

TEST(ChannelStats, MergingWithEmptyIsIdentity) {
  StatsAccumulator acc(make_spec(DType::kFloat64, {}));
  const double v[] = {1.5, -2.0, 7.25, 0.0};
  acc.add(v, 4);
  const ChannelStats s = acc.finish().channels[0];

  ChannelStats left = s;
  left.merge(ChannelStats{});
  ChannelStats right;
  right.merge(s);
  for (const ChannelStats* m : {&left, &right}) {
    EXPECT_EQ(m->count, s.count);
    EXPECT_EQ(m->mean, s.mean);
    EXPECT_EQ(m->m2, s.m2);
    EXPECT_EQ(m->min, s.min);
    EXPECT_EQ(m->max, s.max);
    EXPECT_EQ(m->sketch, s.sketch);
  }
  EXPECT_DOUBLE_EQ(s.mean, 1.6875);
  EXPECT_DOUBLE_EQ(s.variance(),
                   (0.1875 * 0.1875 + 3.6875 * 3.6875 + 5.5625 * 5.5625 + 1.6875 * 1.6875) / 4);
}

TEST(StreamStats, MergeTakesTheNonEmptySideAndRejectsDifferentChannelCounts) {
  StatsAccumulator acc(make_spec(DType::kFloat32, {3}));
  const float v[] = {1, 2, 3, 4, 5, 6};
  acc.add(v, 2);
  const StreamStats s = acc.finish();
  StreamStats empty;
  empty.merge(s);
  ASSERT_EQ(empty.channels.size(), 3u);
  EXPECT_EQ(empty.channels[2].mean, 4.5);
  StreamStats copy = s;
  copy.merge(StreamStats{});
  EXPECT_EQ(copy.channels.size(), 3u);

  StatsAccumulator other(make_spec(DType::kFloat32, {2}));
  other.add(v, 1);
  EXPECT_THROW(copy.merge(other.finish()), std::invalid_argument);
}

TEST(StreamStats, DoublesRoundTripExactlyThroughNlohmannJson) {
  std::mt19937_64 rng(6);
  std::vector<double> values = {0.1,
                                1.0 / 3,
                                -0.0,
                                5e-324,
                                2.2250738585072014e-308,
                                1.7976931348623157e308,
                                1e6 + 1e-3,
                                123456789.123456789};
  while (values.size() < 20000) {
    const double d = std::bit_cast<double>(rng());
    if (std::isfinite(d)) values.push_back(d);
  }
  for (double d : values) {
    const double back = json::parse(json(d).dump()).get<double>();
    ASSERT_EQ(std::bit_cast<uint64_t>(back), std::bit_cast<uint64_t>(d)) << json(d).dump();
  }
}

TEST(StreamStats, JsonRoundTripIsExact) {
  std::mt19937_64 rng(7);
  StatsAccumulator acc(make_spec(DType::kFloat64, {4}));
  Data d = random_data(DType::kFloat64, 4 * 300, rng);
  acc.add(d.raw.data(), 300);
  const StreamStats s = acc.finish();
  const json j = s.to_json();
  EXPECT_TRUE(j["channels"][0].contains("std"));
  EXPECT_TRUE(j["channels"][0]["q"].contains("p50"));
  const StreamStats back = StreamStats::from_json(json::parse(j.dump()));
  ASSERT_EQ(back.channels.size(), s.channels.size());
  for (size_t c = 0; c < s.channels.size(); ++c) {
    const ChannelStats &a = s.channels[c], &b = back.channels[c];
    EXPECT_EQ(b.count, a.count);
    EXPECT_EQ(b.nonfinite, a.nonfinite);
    EXPECT_EQ(std::bit_cast<uint64_t>(b.mean), std::bit_cast<uint64_t>(a.mean));
    EXPECT_EQ(std::bit_cast<uint64_t>(b.m2), std::bit_cast<uint64_t>(a.m2));
    EXPECT_EQ(std::bit_cast<uint64_t>(b.min), std::bit_cast<uint64_t>(a.min));
    EXPECT_EQ(std::bit_cast<uint64_t>(b.max), std::bit_cast<uint64_t>(a.max));
    EXPECT_EQ(b.sketch, a.sketch);
  }
  EXPECT_EQ(back.to_json().dump(), j.dump());
  EXPECT_TRUE(StreamStats::from_json(StreamStats{}.to_json()).channels.empty());
}

TEST(StreamStats, MalformedJsonIsRejected) {
  const json good = json::parse(R"({"channels": [{"count": 1, "nonfinite": 0, "mean": 1.0,
      "m2": 0.0, "min": 1.0, "max": 1.0, "sketch": {"n": 1, "p": [[0, 1]]}}]})");
  ASSERT_NO_THROW(StreamStats::from_json(good));
  // The good document with one field of its channel replaced (or removed, for null).
  auto with = [&](const char* key, const json& value) {
    json j = good;
    if (value.is_null()) {
      j["channels"][0].erase(key);
    } else {
      j["channels"][0][key] = value;
    }
    return j;
  };
  const json bad[] = {
      json::array(),
      json::object(),
      json::parse(R"({"channels": {}})"),
      json::parse(R"({"channels": [1]})"),
      with("count", nullptr),
      with("count", -1),
      with("count", 1.5),
      with("nonfinite", "0"),
      with("mean", "1"),
      with("m2", -1.0),
      with("min", 2.0),  // above max
      with("max", json::array()),
      with("sketch", nullptr),
      with("sketch", json::parse(R"({"n": 2})")),
      with("count", 0),  // fewer values than the sketch holds
  };
  for (const json& j : bad) {
    EXPECT_THROW(StreamStats::from_json(j), std::invalid_argument) << j.dump();
  }
  json null_min = good;  // min is a data value: never null
  null_min["channels"][0]["min"] = nullptr;
  EXPECT_THROW(StreamStats::from_json(null_min), std::invalid_argument);
}

// ---- StatsAccumulator -------------------------------------------------------------------------

TEST(StatsAccumulator, MergeOfRandomSplitsEqualsDirectComputation) {
  std::mt19937_64 rng(8);
  const std::pair<DType, std::vector<int64_t>> cases[] = {
      {DType::kFloat64, {7}},     {DType::kFloat32, {16, 16, 3}}, {DType::kUInt8, {12, 12, 3}},
      {DType::kUInt16, {20, 20}}, {DType::kInt16, {9}},           {DType::kInt32, {3}},
      {DType::kInt64, {2}},       {DType::kFloat16, {4, 4}},      {DType::kFloat32, {}},
      {DType::kUInt8, {5, 5, 2}},
  };
  for (const auto& [dtype, shape] : cases) {
    const StreamSpec spec = make_spec(dtype, shape);
    const auto channels = static_cast<size_t>(stats_channel_count(spec));
    int64_t elems = 1;
    for (int64_t d : shape) elems *= d;
    const int64_t steps = 97;
    const Data d = random_data(dtype, static_cast<size_t>(steps * elems), rng);
    const size_t step_bytes = static_cast<size_t>(elems) * dtype_size(dtype);

    StatsAccumulator direct(spec);
    direct.add(d.raw.data(), steps);
    const StreamStats whole = direct.finish();

    // Random split points; each piece in its own accumulator, fed in random-sized calls.
    StreamStats merged;
    for (int64_t begin = 0; begin < steps;) {
      const int64_t end = std::min<int64_t>(steps, begin + 1 + static_cast<int64_t>(rng() % 30));
      StatsAccumulator part(spec);
      for (int64_t s = begin; s < end;) {
        const int64_t n = std::min<int64_t>(end - s, 1 + static_cast<int64_t>(rng() % 5));
        part.add(d.raw.data() + static_cast<size_t>(s) * step_bytes, n);
        s += n;
      }
      merged.merge(part.finish());
      begin = end;
    }

    ASSERT_EQ(whole.channels.size(), channels);
    ASSERT_EQ(merged.channels.size(), channels);
    for (size_t c = 0; c < channels; ++c) {
      const Reference ref = reference(channel_values(d.values, channels, c));
      const std::string what =
          std::string("dtype ") + std::to_string(int(dtype)) + " channel " + std::to_string(c);
      expect_matches(whole.channels[c], ref, what + " direct");
      expect_matches(merged.channels[c], ref, what + " merged");
      // Steps this small are not subsampled, so the sketches agree exactly.
      EXPECT_EQ(merged.channels[c].sketch, whole.channels[c].sketch) << what;
      EXPECT_EQ(whole.channels[c].sketch.count(), ref.count) << what;
    }
  }
}

TEST(StatsAccumulator, IsStableForLargeMeanAndSmallSpread) {
  std::mt19937_64 rng(9);
  std::normal_distribution<double> noise(0.0, 1e-3);
  for (std::vector<int64_t> shape : {std::vector<int64_t>{2}, std::vector<int64_t>{64, 64}}) {
    const StreamSpec spec = make_spec(DType::kFloat64, shape);
    const size_t elems = shape.size() == 1 ? 2 : 4096;
    const int64_t steps = shape.size() == 1 ? 20000 : 10;
    std::vector<double> v(elems * static_cast<size_t>(steps));
    for (double& x : v) x = 1e6 + noise(rng);
    StatsAccumulator acc(spec);
    for (int64_t s = 0; s < steps; s += 3) {
      acc.add(v.data() + static_cast<size_t>(s) * elems, std::min<int64_t>(3, steps - s));
    }
    const StreamStats st = acc.finish();
    for (size_t c = 0; c < st.channels.size(); ++c) {
      expect_matches(st.channels[c], reference(channel_values(v, st.channels.size(), c)),
                     "shape rank " + std::to_string(shape.size()));
    }
  }
}

TEST(StatsAccumulator, CountsNanAndInfAsNonfiniteAndExcludesThem) {
  const float f[] = {1.0f, NAN, 3.0f, INFINITY, -INFINITY, -2.0f};
  StatsAccumulator a32(make_spec(DType::kFloat32, {}));
  a32.add(f, 6);
  const uint16_t h[] = {0x3C00, 0x7E00, 0x4200, 0x7C00, 0xFC00, 0xC000};  // same values
  StatsAccumulator a16(make_spec(DType::kFloat16, {}));
  a16.add(h, 6);
  const double d[] = {1.0, kNaN, 3.0, kInf, -kInf, -2.0};
  StatsAccumulator a64(make_spec(DType::kFloat64, {}));
  a64.add(d, 6);
  for (const StatsAccumulator* acc : {&a32, &a16, &a64}) {
    const ChannelStats s = acc->finish().channels.at(0);
    EXPECT_EQ(s.count, 3u);
    EXPECT_EQ(s.nonfinite, 3u);
    EXPECT_DOUBLE_EQ(s.mean, 2.0 / 3);
    EXPECT_EQ(s.min, -2.0);
    EXPECT_EQ(s.max, 3.0);
    EXPECT_EQ(s.sketch.count(), 3u);
    EXPECT_NEAR(s.sketch.quantile(1.0), 3.0, 3.0 * kAlpha);
    EXPECT_NEAR(s.sketch.quantile(0.0), -2.0, 2.0 * kAlpha);
  }
}

template <class T>
ChannelStats scalar_stats(DType dtype, const std::vector<T>& values) {
  StatsAccumulator acc(make_spec(dtype, {}));
  acc.add(values.data(), static_cast<int64_t>(values.size()));
  return acc.finish().channels.at(0);
}

void expect_values(const ChannelStats& s, const std::vector<double>& values, const char* what) {
  SCOPED_TRACE(what);
  expect_matches(s, reference(values), what);
  EXPECT_EQ(s.sketch.count(), s.count);
  const Reference r = reference(values);
  EXPECT_NEAR(s.sketch.quantile(0.0), r.min, kAlpha * std::abs(r.min) * (1 + 1e-9));
  EXPECT_NEAR(s.sketch.quantile(1.0), r.max, kAlpha * std::abs(r.max) * (1 + 1e-9));
}

TEST(StatsAccumulator, ReadsEveryDtypeWithItsValues) {
  expect_values(scalar_stats<uint8_t>(DType::kUInt8, {0, 1, 255, 128, 7}), {0, 1, 255, 128, 7},
                "uint8");
  expect_values(scalar_stats<uint16_t>(DType::kUInt16, {0, 65535, 1000, 7}), {0, 65535, 1000, 7},
                "uint16");
  expect_values(scalar_stats<int16_t>(DType::kInt16, {-32768, 32767, -1, 0}),
                {-32768, 32767, -1, 0}, "int16");
  expect_values(scalar_stats<int32_t>(DType::kInt32, {INT32_MIN, INT32_MAX, -5, 3}),
                {INT32_MIN, INT32_MAX, -5, 3}, "int32");
  expect_values(scalar_stats<int64_t>(DType::kInt64, {-(1LL << 40), 1LL << 40, -7, 9}),
                {-1099511627776.0, 1099511627776.0, -7, 9}, "int64");
  expect_values(scalar_stats<float>(DType::kFloat32, {-1.5f, 3.25f, 1e-3f, 1e20f}),
                {-1.5, 3.25, double(1e-3f), double(1e20f)}, "float32");
  expect_values(scalar_stats<double>(DType::kFloat64, {-2.5, 1e10, 3.0, 1e-12}),
                {-2.5, 1e10, 3.0, 1e-12}, "float64");
  // float16 bit patterns: 0, 1, -2, 0.5, 65504 (max), 2^-24 (smallest subnormal), -2^-14
  // (smallest normal), 0.333251953125.
  const std::vector<uint16_t> h = {0x0000, 0x3C00, 0xC000, 0x3800, 0x7BFF, 0x0001, 0x8400, 0x3555};
  const std::vector<double> hv = {
      0, 1, -2, 0.5, 65504, std::ldexp(1.0, -24), -std::ldexp(1.0, -14), 0.333251953125};
  for (size_t i = 0; i < h.size(); ++i) ASSERT_EQ(half_value(h[i]), hv[i]);
  expect_values(scalar_stats<uint16_t>(DType::kFloat16, h), hv, "float16");
}

TEST(StatsAccumulator, ReadsUnalignedStepData) {
  std::vector<uint8_t> buf(1 + 3 * sizeof(double));
  const double v[] = {1.0, 2.0, 6.0};
  std::memcpy(buf.data() + 1, v, sizeof(v));
  StatsAccumulator acc(make_spec(DType::kFloat64, {}));
  acc.add(buf.data() + 1, 3);
  EXPECT_EQ(acc.finish().channels[0].mean, 3.0);
}

TEST(StatsAccumulator, AssignsElementsToChannelsByLayout) {
  {  // [7]: one channel per element
    std::vector<float> v;
    for (int s = 0; s < 5; ++s) {
      for (int c = 0; c < 7; ++c) v.push_back(static_cast<float>(10 * c + s));
    }
    StatsAccumulator acc(make_spec(DType::kFloat32, {7}));
    acc.add(v.data(), 5);
    const StreamStats st = acc.finish();
    ASSERT_EQ(st.channels.size(), 7u);
    for (int c = 0; c < 7; ++c) {
      EXPECT_EQ(st.channels[c].mean, 10.0 * c + 2) << c;
      EXPECT_EQ(st.channels[c].min, 10.0 * c) << c;
      EXPECT_EQ(st.channels[c].count, 5u);
    }
  }
  {  // [96, 96, 3]: one channel per colour
    std::vector<uint8_t> img(96 * 96 * 3);
    for (size_t i = 0; i < img.size(); ++i)
      img[i] = static_cast<uint8_t>(50 * (i % 3) + (i / 3) % 2);
    StatsAccumulator acc(make_spec(DType::kUInt8, {96, 96, 3}));
    acc.add(img.data(), 1);
    acc.add(img.data(), 1);
    const StreamStats st = acc.finish();
    ASSERT_EQ(st.channels.size(), 3u);
    for (int c = 0; c < 3; ++c) {
      EXPECT_EQ(st.channels[c].count, 2u * 96 * 96);
      EXPECT_EQ(st.channels[c].mean, 50.0 * c + 0.5);
      EXPECT_EQ(st.channels[c].std(), 0.5);
      EXPECT_EQ(st.channels[c].min, 50.0 * c);
      EXPECT_EQ(st.channels[c].max, 50.0 * c + 1);
      EXPECT_EQ(st.channels[c].sketch.count(), 2u * 96 * 96 / 3);  // 9216 per channel: k = 3
    }
  }
  {  // [128, 128]: a single channel
    std::vector<float> depth(128 * 128);
    for (size_t i = 0; i < depth.size(); ++i) depth[i] = static_cast<float>(i % 4);
    StatsAccumulator acc(make_spec(DType::kFloat32, {128, 128}));
    acc.add(depth.data(), 1);
    const StreamStats st = acc.finish();
    ASSERT_EQ(st.channels.size(), 1u);
    EXPECT_EQ(st.channels[0].mean, 1.5);
    EXPECT_EQ(st.channels[0].count, 128u * 128);
    EXPECT_EQ(st.channels[0].sketch.count(), 4096u);
  }
}

TEST(StatsAccumulator, SubsamplingOfBigStepsKeepsExactMeanMinMax) {
  std::mt19937_64 rng(10);
  std::uniform_real_distribution<double> uniform(0.0, 1.0);
  const size_t elems = 200 * 200;  // 40000 per channel: every 10th value goes to the sketch
  std::vector<float> v(3 * elems);
  for (float& x : v) x = static_cast<float>(uniform(rng));
  v[1] = -5.0f;  // outliers at positions the sketch does not sample
  v[elems + 5] = 7.0f;
  v[2 * elems + 3] = NAN;
  StatsAccumulator acc(make_spec(DType::kFloat32, {200, 200}));
  acc.add(v.data(), 3);
  const ChannelStats s = acc.finish().channels.at(0);
  expect_matches(s, reference(std::vector<double>(v.begin(), v.end())), "subsampled");
  EXPECT_EQ(s.min, -5.0);
  EXPECT_EQ(s.max, 7.0);
  EXPECT_EQ(s.nonfinite, 1u);
  EXPECT_EQ(s.sketch.count(), 3u * 4000);
  EXPECT_GT(s.sketch.quantile(0.0), -5.0 * (1 - kAlpha));  // the outliers were not sampled
  EXPECT_LT(s.sketch.quantile(1.0), 7.0 * (1 - kAlpha));
  EXPECT_NEAR(s.sketch.quantile(0.5), 0.5, 0.02);
}

TEST(StatsAccumulator, RejectsNegativeStepCounts) {
  StatsAccumulator acc(make_spec(DType::kFloat32, {}));
  const float v = 1;
  EXPECT_THROW(acc.add(&v, -1), std::invalid_argument);
  acc.add(nullptr, 0);
  EXPECT_EQ(acc.finish().channels.at(0).count, 0u);
}

}  // namespace
}  // namespace pmp::formats
