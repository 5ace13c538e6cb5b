// Mergeable per-channel statistics of numeric streams, kept in the manifest.
#pragma once

#include <cstdint>
#include <map>
#include <nlohmann/json_fwd.hpp>
#include <vector>

#include "pmp/formats/types.hpp"

namespace pmp::formats {

/// Relative-error quantile sketch (log-spaced buckets, as in DDSketch). Two sketches merge
/// exactly by adding bucket counts, so quantiles of an appended dataset are those of the
/// whole, unlike averaging per-file quantiles. Any quantile is within `kRelativeAccuracy` of
/// a true sample value of that rank (relative to its magnitude), values below 1e-9 in
/// magnitude count as 0.
class QuantileSketch {
 public:
  static constexpr double kRelativeAccuracy = 0.005;

  void add(double x, uint64_t count = 1);
  void merge(const QuantileSketch& other);
  /// q in [0, 1]; 0 if empty.
  double quantile(double q) const;
  uint64_t count() const { return count_; }

  nlohmann::json to_json() const;
  static QuantileSketch from_json(const nlohmann::json& j);
  bool operator==(const QuantileSketch&) const = default;

 private:
  friend class StatsAccumulator;  // folds its staged bucket counts in directly

  std::map<int32_t, uint64_t> positive_, negative_;  ///< bucket index of |x| -> count
  uint64_t zeros_ = 0;
  uint64_t count_ = 0;
};

/// Statistics of one channel. Mean and M2 (sum of squared deviations) merge with Chan's
/// parallel formula, so merged std equals the direct computation up to rounding.
struct ChannelStats {
  uint64_t count = 0;      ///< finite values seen
  uint64_t nonfinite = 0;  ///< NaN and inf values, excluded from everything else
  double mean = 0, m2 = 0;
  double min = 0, max = 0;
  QuantileSketch sketch;  ///< fed from a deterministic subsample for large per-step arrays

  double variance() const { return count > 1 ? m2 / double(count) : 0.0; }  ///< population
  double std() const;
  void merge(const ChannelStats& other);
};

/// Statistics of a stream: one ChannelStats per channel. Channels are the per-step elements
/// for small vectors (actions [A] -> A channels), the last axis for images and point maps
/// ([H,W,3] -> 3), else a single channel.
struct StreamStats {
  std::vector<ChannelStats> channels;

  void merge(const StreamStats& other);
  nlohmann::json to_json() const;
  static StreamStats from_json(const nlohmann::json& j);
};

/// Number of statistics channels for a stream declaration (see StreamStats).
int64_t stats_channel_count(const StreamSpec& spec);

namespace detail {
/// Sketch bucket counts over a contiguous index range, plus the rare indices outside it.
/// StatsAccumulator stages counts here because a map insert per value would dominate add().
struct DenseBuckets {
  int32_t first = 0;             ///< bucket index of counts[0]
  std::vector<uint64_t> counts;  ///< at most a few thousand entries
  std::map<int32_t, uint64_t> sparse;
};
struct StagedSketch {
  uint64_t zeros = 0;
  DenseBuckets positive, negative;
};
}  // namespace detail

/// Accumulates statistics of raw step data of one stream.
///
/// count, nonfinite, mean, m2, min and max are exact over every element (integers up to 16
/// bits are summed exactly, other types two-pass in double per block). The quantile sketch is
/// fed a deterministic subsample: a step with more than 4096 elements per channel contributes
/// every k-th element of each channel, k = ceil(elements per channel / 4096), starting at an
/// offset that rotates with the number of steps seen so that the same pixels are not always
/// picked; smaller steps contribute all their elements.
class StatsAccumulator {
 public:
  explicit StatsAccumulator(const StreamSpec& spec);
  /// `data` holds `steps` steps of the stream, raw (uncompressed) bytes in its dtype.
  void add(const void* data, int64_t steps);
  StreamStats finish() const;

 private:
  StreamSpec spec_;
  int64_t channels_;
  std::vector<ChannelStats> stats_;           ///< sketches stay empty; see staged_
  std::vector<double> mean_residual_;         ///< true mean = stats_[c].mean + this (double-double)
  std::vector<detail::StagedSketch> staged_;  ///< per channel, folded into sketches by finish()
  uint64_t sample_counter_ = 0;               ///< steps seen; rotates the subsample offset
};

}  // namespace pmp::formats
