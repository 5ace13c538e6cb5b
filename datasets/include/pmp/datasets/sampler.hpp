// The sample index and the order of an epoch: which (episode, step) pairs are samples, in
// which order an epoch visits them, which slice a data-parallel rank reads, and the small
// position that resumes the sequence.
//
// Order of an epoch is a pure function of (samples, mode, seed, epoch); a rank's slice is a
// pure function of (that order, world size, rank). Nothing depends on worker threads.
#pragma once

#include <cstdint>
#include <memory>
#include <nlohmann/json_fwd.hpp>
#include <span>
#include <string>
#include <vector>

#include "pmp/datasets/config.hpp"
#include "pmp/formats/dataset.hpp"

namespace pmp::datasets {

/// Where a reader is in its sequence. At a batch boundary every rank has the same position
/// (each delivered the same number of batches of the same size), so one saved position
/// restores every rank.
struct Position {
  uint64_t seed = 0;
  int64_t epoch = 0;
  int64_t sample_in_epoch = 0;  ///< samples of this rank's slice already delivered

  bool operator==(const Position&) const = default;
  nlohmann::json to_json() const;
  /// Errors name the field: "position: 'epoch' must be an integer >= 0".
  static pmp::Result<Position> from_json(const nlohmann::json& json);
};

/// One contiguous run of samples: steps [begin, end) of one episode that lie in one stored
/// chunk of the unit stream. Units are the granule of the I/O-friendly shuffle.
struct SampleUnit {
  int64_t episode = 0;
  int64_t begin = 0, end = 0;  ///< steps; end exclusive
};

/// A sample: the step its windows are anchored at.
struct SampleRef {
  int64_t episode = 0;
  int64_t step = 0;
};

struct IndexOptions {
  std::vector<int64_t> episodes;           ///< episode indices to read, ascending
  std::string unit_stream;                 ///< its blocks cut episodes into units
  bool language_only = false;              ///< only steps inside a language segment
  bool pad_windows = true;                 ///< false: only steps with t + min_offset >= 0 and
                                           ///< t + max_offset < num_steps
  int64_t min_offset = 0, max_offset = 0;  ///< over every key's offsets
};

/// Every sample of the selected episodes, as units in storage order. Memory is one record
/// per unit (about one per stored chunk), not per sample.
class SampleIndex {
 public:
  /// Errors name the dataset and episode (e.g. an episode without the unit stream).
  static pmp::Result<SampleIndex> build(const formats::Dataset& dataset,
                                        const IndexOptions& options);
  /// From explicit units (tests); `units` are taken as the storage order.
  explicit SampleIndex(std::vector<SampleUnit> units);
  SampleIndex() = default;

  int64_t size() const { return prefix_.empty() ? 0 : prefix_.back(); }
  const std::vector<SampleUnit>& units() const { return units_; }
  /// Flat index of the first sample of unit u (size() for u = units().size()).
  int64_t unit_start(size_t u) const { return prefix_[u]; }
  /// Sample `flat` in [0, size()), counted in storage order.
  SampleRef at(int64_t flat) const;

 private:
  std::vector<SampleUnit> units_;
  std::vector<int64_t> prefix_;  ///< units_.size() + 1 entries
};

/// The visiting order of one epoch over a SampleIndex: global position g in [0, size()) ->
/// flat sample index. Cheap to build (O(units)); kFullRandom uses a keyed bijection (a
/// Feistel network with cycle walking) instead of a stored permutation.
class EpochOrder {
 public:
  EpochOrder(std::shared_ptr<const SampleIndex> index, ShuffleMode mode, int shuffle_chunks,
             uint64_t seed, int64_t epoch);

  int64_t size() const { return index_->size(); }
  int64_t epoch() const { return epoch_; }
  /// Flat sample indices of global positions [begin, begin + out.size()).
  void fill(int64_t begin, std::span<int64_t> out) const;
  int64_t at(int64_t position) const;

 private:
  /// The flat indices of shuffle window w, shuffled.
  std::vector<int64_t> window(size_t w) const;

  std::shared_ptr<const SampleIndex> index_;
  ShuffleMode mode_;
  int shuffle_chunks_;
  uint64_t key_;
  int64_t epoch_;
  std::vector<uint32_t> unit_order_;   ///< kChunkBuffer: units in visiting order
  std::vector<int64_t> window_start_;  ///< kChunkBuffer: first position of each window, + end
  std::vector<size_t> window_unit_;    ///< kChunkBuffer: its first index into unit_order_, + end
};

/// Global positions [begin, end) of rank `rank` of `world`: contiguous slices with
/// floor(n * r / W) boundaries, so counts differ by at most one, no sample is duplicated or
/// dropped, and their union is [0, n). Contiguous (not strided) slices let each rank read
/// its own chunks.
struct ShardRange {
  int64_t begin = 0, end = 0;
  int64_t size() const { return end - begin; }
};
ShardRange shard_range(int64_t n, int world, int rank);

/// The episodes a configuration selects, ascending: `episode_indices` and `episode_keys`
/// (all if both are empty), then `metadata_filter`, then the train/validation split. Unknown
/// indices or keys are errors naming them.
pmp::Result<std::vector<int64_t>> select_episodes(const formats::Dataset& dataset,
                                                  const LoaderConfig& config);

/// The language segment covering `step` of `episode`: the one with the latest start among
/// those that cover it (the most recent instruction), or nullptr.
const formats::LanguageSegment* covering_segment(const formats::EpisodeInfo& episode, int64_t step);

}  // namespace pmp::datasets
