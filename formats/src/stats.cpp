// Mergeable per-channel statistics: quantile sketch, Chan merge, raw-step accumulator.
#include "pmp/formats/stats.hpp"

#include <algorithm>
#include <array>
#include <bit>
#include <cfloat>
#include <cmath>
#include <cstddef>
#include <cstring>
#include <limits>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>

namespace pmp::formats {
namespace {

using nlohmann::json;

__extension__ typedef __int128 Int128;  // exact n*Q - S^2 for integer channels

constexpr double kAlpha = QuantileSketch::kRelativeAccuracy;
constexpr double kGamma = (1.0 + kAlpha) / (1.0 - kAlpha);
constexpr double kMinMagnitude = 1e-9;  // below this a value counts as zero
constexpr double kInf = std::numeric_limits<double>::infinity();
const double kLogGamma = std::log(kGamma);
const double kInvLogGamma = 1.0 / kLogGamma;

// Bucket i holds magnitudes in (gamma^(i-1), gamma^i]. The one function every path uses, so
// the sketch and the accumulator always agree on bucket boundaries.
inline int32_t bucket_of(double magnitude) {
  return static_cast<int32_t>(std::ceil(std::log(magnitude) * kInvLogGamma));
}

const int32_t kMinIndex = bucket_of(kMinMagnitude);
const int32_t kMaxIndex = bucket_of(DBL_MAX);

// Midpoint (in relative terms) of bucket i: within alpha of every magnitude in it.
inline double bucket_value(int32_t index) {
  return 2.0 * std::exp(static_cast<double>(index) * kLogGamma) / (kGamma + 1.0);
}

// Codes of the lookup tables for 8/16-bit types: a bucket index or one of these.
constexpr int32_t kCodeZero = std::numeric_limits<int32_t>::min();
constexpr int32_t kCodeSkip = kCodeZero + 1;

// IEEE binary16 bit pattern -> float. Placing the 15 magnitude bits at the top of a float's
// exponent/mantissa and scaling by 2^112 rebias the exponent, and is exact for subnormals too.
inline float half_bits_to_float(uint16_t h) {
  const uint32_t sign = static_cast<uint32_t>(h & 0x8000u) << 16;
  const uint32_t em = h & 0x7fffu;
  float magnitude = std::bit_cast<float>(em << 13) * 0x1p112f;
  if (em >= 0x7c00u) magnitude = std::bit_cast<float>(0x7f800000u | ((em & 0x3ffu) << 13));
  return std::bit_cast<float>(std::bit_cast<uint32_t>(magnitude) | sign);
}

// Bucket codes of integer magnitudes 0..65535 (covers uint8, uint16 and |int16|).
const int32_t* int_codes() {
  static const std::vector<int32_t> table = [] {
    std::vector<int32_t> t(65536);
    t[0] = kCodeZero;
    for (size_t m = 1; m < t.size(); ++m) t[m] = bucket_of(static_cast<double>(m));
    return t;
  }();
  return table.data();
}

// Bucket codes of the 15 magnitude bits of a binary16 value.
const int32_t* half_codes() {
  static const std::vector<int32_t> table = [] {
    std::vector<int32_t> t(32768);
    for (size_t em = 0; em < t.size(); ++em) {
      const double v = half_bits_to_float(static_cast<uint16_t>(em));
      t[em] = !std::isfinite(v) ? kCodeSkip : v < kMinMagnitude ? kCodeZero : bucket_of(v);
    }
    return t;
  }();
  return table.data();
}

// ---- JSON helpers -----------------------------------------------------------------------------

[[noreturn]] void bad_json(const std::string& what) { throw std::invalid_argument(what); }

uint64_t json_u64(const json& j, const char* what) {
  if (j.is_number_unsigned()) return j.get<uint64_t>();
  if (j.is_number_integer() && j.get<int64_t>() >= 0) {
    return static_cast<uint64_t>(j.get<int64_t>());
  }
  bad_json(std::string(what) + ": expected a non-negative integer, got " + j.dump());
}

int64_t json_int_in(const json& j, int64_t lo, int64_t hi, const char* what) {
  if (j.is_number_unsigned()) {
    const uint64_t u = j.get<uint64_t>();
    if (hi >= 0 && u <= static_cast<uint64_t>(hi) && static_cast<int64_t>(u) >= lo) {
      return static_cast<int64_t>(u);
    }
  } else if (j.is_number_integer()) {
    const int64_t v = j.get<int64_t>();
    if (v >= lo && v <= hi) return v;
  }
  bad_json(std::string(what) + ": expected an integer in [" + std::to_string(lo) + ", " +
           std::to_string(hi) + "], got " + j.dump());
}

const json& json_field(const json& obj, const char* key, const char* where) {
  auto it = obj.find(key);
  if (it == obj.end()) bad_json(std::string(where) + ": missing \"" + key + "\"");
  return *it;
}

// nlohmann writes a non-finite double as null; `nullable` accepts that back as NaN.
double json_double(const json& j, const char* what, bool nullable) {
  if (j.is_number()) return j.get<double>();
  if (nullable && j.is_null()) return std::numeric_limits<double>::quiet_NaN();
  bad_json(std::string(what) + ": expected a number, got " + j.dump());
}

// Buckets as runs [first_index, count, count, ...] of consecutive indices; gaps of up to
// kMaxGapFill empty buckets are written as zeros, which is shorter than starting a new run.
constexpr int64_t kMaxGapFill = 3;

json buckets_to_json(const std::map<int32_t, uint64_t>& buckets) {
  json runs = json::array();
  json run;
  int64_t next = 0;  // index after the last one in `run`
  for (const auto& [index, count] : buckets) {
    if (!run.is_null() && index - next <= kMaxGapFill) {
      for (; next < index; ++next) run.push_back(0);
    } else {
      if (!run.is_null()) runs.push_back(std::move(run));
      run = json::array({index});
    }
    run.push_back(count);
    next = int64_t{index} + 1;
  }
  if (!run.is_null()) runs.push_back(std::move(run));
  return runs;
}

// Returns the sum of counts read.
uint64_t buckets_from_json(const json& runs, std::map<int32_t, uint64_t>& out, const char* what) {
  if (!runs.is_array()) bad_json(std::string(what) + ": expected an array of runs");
  uint64_t total = 0;
  int64_t next = std::numeric_limits<int64_t>::min();  // runs must ascend without overlap
  for (const json& run : runs) {
    if (!run.is_array() || run.size() < 2) {
      bad_json(std::string(what) + ": a run is [first_index, count, ...], got " + run.dump());
    }
    const int64_t first = json_int_in(run[0], kMinIndex, kMaxIndex, what);
    const int64_t last = first + static_cast<int64_t>(run.size()) - 2;
    if (last > kMaxIndex) bad_json(std::string(what) + ": bucket index out of range");
    if (first < next) bad_json(std::string(what) + ": runs overlap or are out of order");
    for (size_t k = 1; k < run.size(); ++k) {
      const uint64_t count = json_u64(run[k], what);
      if (count == 0) continue;  // gap filler; the map holds non-empty buckets only
      if (total + count < total) bad_json(std::string(what) + ": counts overflow");
      total += count;
      out.emplace_hint(out.end(), static_cast<int32_t>(first + int64_t(k) - 1), count);
    }
    next = last + 1;
  }
  return total;
}

// ---- Moments ----------------------------------------------------------------------------------

// Chan et al.: combine (count, mean, m2, min, max) of two disjoint sets.
void merge_moments(ChannelStats& s, uint64_t n, double mean, double m2, double lo, double hi) {
  if (n == 0) return;
  if (s.count == 0) {
    s.count = n;
    s.mean = mean;
    s.m2 = m2;
    s.min = lo;
    s.max = hi;
    return;
  }
  const uint64_t total = s.count + n;
  const double na = static_cast<double>(s.count), nb = static_cast<double>(n);
  const double nt = static_cast<double>(total);
  const double delta = mean - s.mean;
  s.mean += delta * (nb / nt);
  s.m2 += m2 + delta * delta * (na * (nb / nt));
  s.min = std::min(s.min, lo);
  s.max = std::max(s.max, hi);
  s.count = total;
}

// The accumulator keeps each running mean as a double-double s.mean + residual, and measures
// every block relative to s.mean: a stream of tiny blocks (one action per call) then merges
// without losing the digits below the last bit of a large mean (1e6 +- 1e-3).
// `rel` is the block mean minus s.mean; for the first block s.mean holds the shift used.
void add_block(ChannelStats& s, double& residual, uint64_t n, double rel, double m2, double lo,
               double hi) {
  if (n == 0) return;
  if (s.count == 0) {
    s.count = n;
    residual = rel;
    s.m2 = m2;
    s.min = lo;
    s.max = hi;
  } else {
    const uint64_t total = s.count + n;
    const double na = static_cast<double>(s.count), nb = static_cast<double>(n);
    const double nt = static_cast<double>(total);
    const double delta = rel - residual;
    residual += delta * (nb / nt);
    s.m2 += m2 + delta * delta * (na * (nb / nt));
    s.min = std::min(s.min, lo);
    s.max = std::max(s.max, hi);
    s.count = total;
  }
  // Renormalise with Knuth's TwoSum, which is exact: the residual stays below half an ulp.
  const double sum = s.mean + residual;
  const double b = sum - s.mean;
  residual = (s.mean - (sum - b)) + (residual - b);
  s.mean = sum;
}

// ---- Element sources --------------------------------------------------------------------------

enum class Kind { kSmallInt, kHalf, kOther };

template <class T, Kind K>
struct Source {
  using Raw = T;
  static constexpr Kind kKind = K;
  static double value(Raw r) {
    if constexpr (K == Kind::kHalf) {
      return static_cast<double>(half_bits_to_float(r));
    } else {
      return static_cast<double>(r);
    }
  }
};

template <class Src>
inline typename Src::Raw load_raw(const std::byte* p, size_t i) {
  typename Src::Raw r;
  std::memcpy(&r, p + i * sizeof(r), sizeof(r));  // step data need not be aligned
  return r;
}

// Lane accumulators: element i of a block of W goes to lane i, and W is a multiple of the
// channel count, so lane j always holds channel j % channels. A constant W lets the compiler
// vectorise the lane loops.
constexpr size_t kMaxLanes = 64;

// Exact moments of uint8/uint16/int16 data with integer sums: no rounding at all until the
// final (mean, m2) of each chunk.
template <class Src, size_t kW>
void exact_small_int(const std::byte* p, size_t n, size_t lanes, size_t channels, ChannelStats* out,
                     double* residual) {
  using T = typename Src::Raw;
  using Sum = std::conditional_t<sizeof(T) == 1, uint32_t, int64_t>;
  using Sq = std::conditional_t<sizeof(T) == 1, uint32_t, uint64_t>;
  const size_t w = kW ? kW : lanes;
  // 65536 blocks keep uint8 lane sums of squares below 2^32 and chunk totals small enough
  // for n*Q - S^2 in 128 bits.
  const size_t chunk = w * 65536;
  for (size_t begin = 0; begin < n; begin += chunk) {
    const size_t len = std::min(chunk, n - begin);
    const std::byte* c = p + begin * sizeof(T);
    std::array<Sum, kMaxLanes> sum{};
    std::array<Sq, kMaxLanes> sq{};
    std::array<T, kMaxLanes> lo, hi;
    lo.fill(std::numeric_limits<T>::max());
    hi.fill(std::numeric_limits<T>::lowest());
    auto lane = [&](size_t i, size_t j) {
      const T v = load_raw<Src>(c, i + j);
      const int32_t x = v;
      const auto ux = static_cast<uint32_t>(x);  // x * x < 2^32 also when this wraps
      sum[j] += static_cast<Sum>(x);
      sq[j] += static_cast<Sq>(ux * ux);
      lo[j] = std::min(lo[j], v);
      hi[j] = std::max(hi[j], v);
    };
    const size_t full = len - len % w;
    for (size_t i = 0; i < full; i += w) {
      for (size_t j = 0; j < w; ++j) lane(i, j);
    }
    for (size_t j = 0; j < len - full; ++j) lane(full, j);

    const uint64_t per_channel = len / channels;
    for (size_t ch = 0; ch < channels; ++ch) {
      int64_t s = 0;
      uint64_t q = 0;
      T mn = std::numeric_limits<T>::max(), mx = std::numeric_limits<T>::lowest();
      for (size_t j = ch; j < std::min(w, len); j += channels) {
        s += static_cast<int64_t>(sum[j]);
        q += static_cast<uint64_t>(sq[j]);
        mn = std::min(mn, lo[j]);
        mx = std::max(mx, hi[j]);
      }
      const double nd = static_cast<double>(per_channel);
      const Int128 num = Int128(per_channel) * Int128(q) - Int128(s) * Int128(s);
      const double mean = static_cast<double>(s) / nd;
      if (out[ch].count == 0) out[ch].mean = mean;
      add_block(out[ch], residual[ch], per_channel, mean - out[ch].mean,
                static_cast<double>(num) / nd, mn, mx);
    }
  }
}

// Moments of other types in double, two passes per cache-sized chunk (mean, then squared
// deviations from it), both relative to the running mean, so values like 1e6 +- 1e-3 keep
// their variance.
template <class Src, size_t kW>
void exact_double(const std::byte* p, size_t n, size_t lanes, size_t channels, ChannelStats* out,
                  double* residual) {
  using T = typename Src::Raw;
  const size_t w = kW ? kW : lanes;
  const size_t chunk = w * std::max<size_t>(1, 4096 / w);
  for (size_t begin = 0; begin < n; begin += chunk) {
    const size_t len = std::min(chunk, n - begin);
    const std::byte* c = p + begin * sizeof(T);
    std::array<double, kMaxLanes> cnt{}, sum{}, m2{}, mean{}, shift{}, lo, hi;
    lo.fill(kInf);
    hi.fill(-kInf);
    for (size_t ch = 0; ch < channels; ++ch) {
      if (out[ch].count == 0) {  // first values of the channel: shift by the first finite one
        for (size_t i = ch; i < len; i += channels) {
          const double v = Src::value(load_raw<Src>(c, i));
          if (std::abs(v) <= DBL_MAX) {
            out[ch].mean = v;
            break;
          }
        }
      }
      for (size_t j = ch; j < w; j += channels) shift[j] = out[ch].mean;
    }
    const size_t full = len - len % w;
    auto pass1 = [&](size_t i, size_t j) {
      const double v = Src::value(load_raw<Src>(c, i + j));
      const bool finite = std::abs(v) <= DBL_MAX;  // false for NaN and +-inf
      cnt[j] += finite ? 1.0 : 0.0;
      sum[j] += finite ? v - shift[j] : 0.0;
      const double vlo = finite ? v : kInf, vhi = finite ? v : -kInf;
      lo[j] = vlo < lo[j] ? vlo : lo[j];
      hi[j] = vhi > hi[j] ? vhi : hi[j];
    };
    for (size_t i = 0; i < full; i += w) {
      for (size_t j = 0; j < w; ++j) pass1(i, j);
    }
    for (size_t j = 0; j < len - full; ++j) pass1(full, j);

    const size_t used = std::min(w, len);
    std::array<double, kMaxLanes> ch_cnt{}, ch_mean{};
    for (size_t ch = 0; ch < channels; ++ch) {
      double s = 0;
      for (size_t j = ch; j < used; j += channels) {
        ch_cnt[ch] += cnt[j];
        s += sum[j];
      }
      ch_mean[ch] = ch_cnt[ch] > 0 ? s / ch_cnt[ch] : 0.0;
      for (size_t j = ch; j < w; j += channels) mean[j] = ch_mean[ch];
    }

    auto pass2 = [&](size_t i, size_t j) {
      const double v = Src::value(load_raw<Src>(c, i + j));
      const double d = std::abs(v) <= DBL_MAX ? (v - shift[j]) - mean[j] : 0.0;
      m2[j] += d * d;
    };
    for (size_t i = 0; i < full; i += w) {
      for (size_t j = 0; j < w; ++j) pass2(i, j);
    }
    for (size_t j = 0; j < len - full; ++j) pass2(full, j);

    const uint64_t per_channel = len / channels;
    for (size_t ch = 0; ch < channels; ++ch) {
      double s2 = 0, mn = kInf, mx = -kInf;
      for (size_t j = ch; j < used; j += channels) {
        s2 += m2[j];
        mn = std::min(mn, lo[j]);
        mx = std::max(mx, hi[j]);
      }
      const auto finite = static_cast<uint64_t>(ch_cnt[ch]);
      out[ch].nonfinite += per_channel - finite;
      add_block(out[ch], residual[ch], finite, ch_mean[ch], s2, mn, mx);
    }
  }
}

template <class Src, size_t kW>
void exact_moments(const std::byte* p, size_t n, size_t lanes, size_t channels, ChannelStats* out,
                   double* residual) {
  if constexpr (Src::kKind == Kind::kSmallInt) {
    exact_small_int<Src, kW>(p, n, lanes, channels, out, residual);
  } else {
    exact_double<Src, kW>(p, n, lanes, channels, out, residual);
  }
}

template <class Src>
void exact_dispatch(const std::byte* p, size_t n, size_t channels, ChannelStats* out,
                    double* residual) {
  switch (channels) {
    case 1:
      return exact_moments<Src, 16>(p, n, 16, channels, out, residual);
    case 2:
      return exact_moments<Src, 16>(p, n, 16, channels, out, residual);
    case 3:
      return exact_moments<Src, 48>(p, n, 48, channels, out, residual);
    case 4:
      return exact_moments<Src, 16>(p, n, 16, channels, out, residual);
    default:  // small vectors (actions, ...): little data, one lane per channel is enough
      return exact_moments<Src, 0>(p, n, channels, channels, out, residual);
  }
}

// ---- Sketch staging ---------------------------------------------------------------------------

constexpr int64_t kMaxDenseSpan = 16384;  // 128 KiB per sign and channel at most

void dense_add_slow(detail::DenseBuckets& d, int32_t index) {
  const int64_t size = static_cast<int64_t>(d.counts.size());
  const int64_t slack = std::max<int64_t>(64, size / 2);  // amortise regrowth
  int64_t lo = d.first, hi = d.first + size - 1;
  if (size == 0) {
    lo = index - slack;
    hi = index + slack;
  } else if (index < lo) {
    if (hi - index + 1 > kMaxDenseSpan) {
      ++d.sparse[index];
      return;
    }
    lo = std::max(index - slack, hi - kMaxDenseSpan + 1);
  } else {
    if (index - lo + 1 > kMaxDenseSpan) {
      ++d.sparse[index];
      return;
    }
    hi = std::min(index + slack, lo + kMaxDenseSpan - 1);
  }
  std::vector<uint64_t> grown(static_cast<size_t>(hi - lo + 1), 0);
  if (size > 0) std::copy(d.counts.begin(), d.counts.end(), grown.begin() + (d.first - lo));
  d.counts = std::move(grown);
  d.first = static_cast<int32_t>(lo);
  ++d.counts[static_cast<size_t>(index - lo)];
}

inline void dense_add(detail::DenseBuckets& d, int32_t index) {
  const auto offset = static_cast<uint64_t>(int64_t{index} - d.first);  // wraps if below
  if (offset < d.counts.size()) {
    ++d.counts[offset];
  } else {
    dense_add_slow(d, index);
  }
}

inline void stage_code(detail::StagedSketch& s, bool negative, int32_t code) {
  if (code == kCodeZero) {
    ++s.zeros;
  } else if (code != kCodeSkip) {
    dense_add(negative ? s.negative : s.positive, code);
  }
}

template <class Src>
inline void stage(detail::StagedSketch& s, typename Src::Raw r, const int32_t* table) {
  if constexpr (Src::kKind == Kind::kSmallInt) {
    const int32_t x = r;
    stage_code(s, x < 0, table[x < 0 ? -x : x]);
  } else if constexpr (Src::kKind == Kind::kHalf) {
    stage_code(s, (r & 0x8000u) != 0, table[r & 0x7fffu]);
  } else {
    const double v = Src::value(r);
    const double m = std::abs(v);
    if (!(m <= DBL_MAX)) return;
    stage_code(s, v < 0, m < kMinMagnitude ? kCodeZero : bucket_of(m));
  }
}

// Feeds the subsample described in stats.hpp to the staged sketches.
template <class Src>
void sample_steps(const std::byte* p, int64_t steps, int64_t elems, int64_t channels,
                  uint64_t& step_counter, detail::StagedSketch* staged) {
  constexpr int64_t kMaxPerChannel = 4096;
  const int32_t* table = Src::kKind == Kind::kSmallInt ? int_codes()
                         : Src::kKind == Kind::kHalf   ? half_codes()
                                                       : nullptr;
  const int64_t per_channel = elems / channels;
  const int64_t k =
      per_channel > kMaxPerChannel ? (per_channel + kMaxPerChannel - 1) / kMaxPerChannel : 1;
  for (int64_t s = 0; s < steps; ++s, ++step_counter) {
    const std::byte* step = p + static_cast<size_t>(s * elems) * sizeof(typename Src::Raw);
    const int64_t start = (k - static_cast<int64_t>(step_counter % static_cast<uint64_t>(k))) % k;
    for (int64_t t = start; t < per_channel; t += k) {
      for (int64_t c = 0; c < channels; ++c) {
        stage<Src>(staged[c], load_raw<Src>(step, static_cast<size_t>(t * channels + c)), table);
      }
    }
  }
}

template <class Src>
void accumulate(const std::byte* p, int64_t steps, int64_t elems, int64_t channels,
                ChannelStats* stats, double* residual, detail::StagedSketch* staged,
                uint64_t& step_counter) {
  exact_dispatch<Src>(p, static_cast<size_t>(steps * elems), static_cast<size_t>(channels), stats,
                      residual);
  sample_steps<Src>(p, steps, elems, channels, step_counter, staged);
}

int64_t step_elements_of(const StreamSpec& spec) {
  int64_t n = 1;
  for (int64_t d : spec.shape) {
    if (d < 0 || __builtin_mul_overflow(n, d, &n)) {
      throw std::invalid_argument("stream " + spec.name + ": invalid shape for statistics");
    }
  }
  return n;
}

}  // namespace

// ---- QuantileSketch ---------------------------------------------------------------------------

void QuantileSketch::add(double x, uint64_t count) {
  const double m = std::abs(x);
  if (count == 0 || !(m <= DBL_MAX)) return;
  if (m < kMinMagnitude) {
    zeros_ += count;
  } else {
    (x < 0 ? negative_ : positive_)[bucket_of(m)] += count;
  }
  count_ += count;
}

void QuantileSketch::merge(const QuantileSketch& other) {
  auto add_all = [](std::map<int32_t, uint64_t>& into, const std::map<int32_t, uint64_t>& from) {
    auto hint = into.begin();
    for (const auto& [index, count] : from) {
      // Ascending keys: the hint makes each insert amortised O(1) in the common case.
      hint = into.try_emplace(hint, index, 0);
      hint->second += count;
      ++hint;
    }
  };
  add_all(positive_, other.positive_);
  add_all(negative_, other.negative_);
  zeros_ += other.zeros_;
  count_ += other.count_;
}

double QuantileSketch::quantile(double q) const {
  if (count_ == 0) return 0.0;
  if (!(q > 0)) q = 0;  // also NaN
  if (q > 1) q = 1;
  // Lower rank: the value at sorted position floor(q * (count - 1)).
  const auto rank = std::min<uint64_t>(
      static_cast<uint64_t>(std::floor(q * static_cast<double>(count_ - 1))), count_ - 1);
  uint64_t seen = 0;
  for (auto it = negative_.rbegin(); it != negative_.rend(); ++it) {  // most negative first
    seen += it->second;
    if (seen > rank) return -bucket_value(it->first);
  }
  seen += zeros_;
  if (seen > rank) return 0.0;
  for (const auto& [index, count] : positive_) {
    seen += count;
    if (seen > rank) return bucket_value(index);
  }
  return positive_.empty() ? 0.0 : bucket_value(positive_.rbegin()->first);  // unreachable
}

json QuantileSketch::to_json() const {
  json j = {{"n", count_}};
  if (zeros_ > 0) j["z"] = zeros_;
  if (!positive_.empty()) j["p"] = buckets_to_json(positive_);
  if (!negative_.empty()) j["m"] = buckets_to_json(negative_);
  return j;
}

QuantileSketch QuantileSketch::from_json(const json& j) {
  if (!j.is_object()) bad_json("QuantileSketch: expected an object, got " + j.dump());
  QuantileSketch s;
  s.count_ = json_u64(json_field(j, "n", "QuantileSketch"), "QuantileSketch n");
  uint64_t total = 0;
  if (auto it = j.find("z"); it != j.end()) total = s.zeros_ = json_u64(*it, "QuantileSketch z");
  for (auto [key, map] : {std::pair{"p", &s.positive_}, std::pair{"m", &s.negative_}}) {
    auto it = j.find(key);
    if (it == j.end()) continue;
    const uint64_t sum = buckets_from_json(*it, *map, "QuantileSketch buckets");
    if (total + sum < total) bad_json("QuantileSketch: counts overflow");
    total += sum;
  }
  if (total != s.count_) {
    bad_json("QuantileSketch: n = " + std::to_string(s.count_) + " but buckets hold " +
             std::to_string(total));
  }
  return s;
}

// ---- ChannelStats / StreamStats ---------------------------------------------------------------

double ChannelStats::std() const { return std::sqrt(variance()); }

void ChannelStats::merge(const ChannelStats& other) {
  nonfinite += other.nonfinite;
  sketch.merge(other.sketch);
  merge_moments(*this, other.count, other.mean, other.m2, other.min, other.max);
}

void StreamStats::merge(const StreamStats& other) {
  if (other.channels.empty()) return;
  if (channels.empty()) {
    channels = other.channels;
    return;
  }
  if (channels.size() != other.channels.size()) {
    throw std::invalid_argument("StreamStats::merge: " + std::to_string(channels.size()) +
                                " channels vs " + std::to_string(other.channels.size()));
  }
  for (size_t c = 0; c < channels.size(); ++c) channels[c].merge(other.channels[c]);
}

json StreamStats::to_json() const {
  json list = json::array();
  for (const ChannelStats& c : channels) {
    json j = {{"count", c.count}, {"nonfinite", c.nonfinite},
              {"mean", c.mean},   {"m2", c.m2},
              {"min", c.min},     {"max", c.max},
              {"std", c.std()}};
    if (c.sketch.count() > 0) {  // informational, derived from the sketch
      j["q"] = {{"p01", c.sketch.quantile(0.01)},
                {"p50", c.sketch.quantile(0.5)},
                {"p99", c.sketch.quantile(0.99)}};
    }
    j["sketch"] = c.sketch.to_json();
    list.push_back(std::move(j));
  }
  return {{"channels", std::move(list)}};
}

StreamStats StreamStats::from_json(const json& j) {
  if (!j.is_object()) bad_json("StreamStats: expected an object, got " + j.dump());
  const json& list = json_field(j, "channels", "StreamStats");
  if (!list.is_array()) bad_json("StreamStats: \"channels\" must be an array");
  StreamStats out;
  for (const json& cj : list) {
    constexpr const char* kWhere = "StreamStats channel";
    if (!cj.is_object()) bad_json("StreamStats: a channel must be an object, got " + cj.dump());
    ChannelStats c;
    c.count = json_u64(json_field(cj, "count", kWhere), "StreamStats count");
    c.nonfinite = json_u64(json_field(cj, "nonfinite", kWhere), "StreamStats nonfinite");
    c.mean = json_double(json_field(cj, "mean", kWhere), "StreamStats mean", true);
    c.m2 = json_double(json_field(cj, "m2", kWhere), "StreamStats m2", true);
    c.min = json_double(json_field(cj, "min", kWhere), "StreamStats min", false);
    c.max = json_double(json_field(cj, "max", kWhere), "StreamStats max", false);
    c.sketch = QuantileSketch::from_json(json_field(cj, "sketch", kWhere));
    if (c.m2 < 0) bad_json("StreamStats: negative m2");
    if (c.count > 0 && c.min > c.max) bad_json("StreamStats: min > max");
    if (c.sketch.count() > c.count) bad_json("StreamStats: sketch holds more values than count");
    out.channels.push_back(std::move(c));
  }
  return out;
}

// ---- Channels and the accumulator -------------------------------------------------------------

int64_t stats_channel_count(const StreamSpec& spec) {
  const int64_t elems = step_elements_of(spec);
  const size_t rank = spec.shape.size();
  if (elems == 0) return 1;  // nothing per step; one (empty) channel
  if (elems <= 64 && rank <= 1) return elems;
  if (rank >= 2 && spec.shape.back() <= 4) return spec.shape.back();
  return 1;
}

StatsAccumulator::StatsAccumulator(const StreamSpec& spec)
    : spec_(spec), channels_(stats_channel_count(spec)) {
  stats_.resize(static_cast<size_t>(channels_));
  mean_residual_.resize(static_cast<size_t>(channels_), 0.0);
  staged_.resize(static_cast<size_t>(channels_));
}

void StatsAccumulator::add(const void* data, int64_t steps) {
  if (steps < 0) throw std::invalid_argument("StatsAccumulator::add: negative step count");
  const int64_t elems = step_elements_of(spec_);
  if (steps == 0 || elems == 0) return;
  if (data == nullptr) throw std::invalid_argument("StatsAccumulator::add: null data");
  const auto* p = static_cast<const std::byte*>(data);
  auto run = [&]<class Src>(Src) {
    accumulate<Src>(p, steps, elems, channels_, stats_.data(), mean_residual_.data(),
                    staged_.data(), sample_counter_);
  };
  switch (spec_.dtype) {
    case DType::kUInt8:
      return run(Source<uint8_t, Kind::kSmallInt>{});
    case DType::kUInt16:
      return run(Source<uint16_t, Kind::kSmallInt>{});
    case DType::kInt16:
      return run(Source<int16_t, Kind::kSmallInt>{});
    case DType::kInt32:
      return run(Source<int32_t, Kind::kOther>{});
    case DType::kInt64:
      return run(Source<int64_t, Kind::kOther>{});
    case DType::kFloat16:
      return run(Source<uint16_t, Kind::kHalf>{});
    case DType::kFloat32:
      return run(Source<float, Kind::kOther>{});
    case DType::kFloat64:
      return run(Source<double, Kind::kOther>{});
  }
  throw std::invalid_argument("StatsAccumulator::add: unknown dtype");
}

StreamStats StatsAccumulator::finish() const {
  StreamStats out;
  out.channels = stats_;
  auto fold = [](const detail::DenseBuckets& d, std::map<int32_t, uint64_t>& into) {
    uint64_t total = 0;
    for (size_t i = 0; i < d.counts.size(); ++i) {
      if (d.counts[i] == 0) continue;
      into[static_cast<int32_t>(d.first + static_cast<int64_t>(i))] += d.counts[i];
      total += d.counts[i];
    }
    for (const auto& [index, count] : d.sparse) {
      into[index] += count;
      total += count;
    }
    return total;
  };
  for (size_t c = 0; c < staged_.size(); ++c) {
    ChannelStats& ch = out.channels[c];
    if (ch.count == 0) ch.mean = 0;  // may hold a shift for a channel of only NaN so far
    ch.mean += mean_residual_[c];
    QuantileSketch& sk = out.channels[c].sketch;
    sk.zeros_ += staged_[c].zeros;
    sk.count_ += staged_[c].zeros + fold(staged_[c].positive, sk.positive_) +
                 fold(staged_[c].negative, sk.negative_);
  }
  return out;
}

}  // namespace pmp::formats
