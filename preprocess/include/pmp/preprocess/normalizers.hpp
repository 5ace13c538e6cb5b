// Per-dimension statistics of training inputs (actions, state, valid point-map coordinates)
// and the affine normalisers derived from them, kept in the dataset attrs under
// "normalizers" for the trainer.
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <nlohmann/json_fwd.hpp>
#include <span>
#include <string>
#include <vector>

#include "pmp/formats/dataset.hpp"

namespace pmp::preprocess {

/// Statistics of one dimension (channel) of a stream.
struct DimStats {
  uint64_t count = 0;        ///< finite values used (for point maps: valid pixels only)
  double mean = 0, std = 0;  ///< exact two-pass mean and population std
  double min = 0, max = 0;   ///< exact
  double q01 = 0, q99 = 0;   ///< from formats::QuantileSketch, relative error 0.5 %
};

/// Statistics and normalisers of one stream with D dimensions: actions [A] -> D = A, state
/// [S] -> D = S, pointmap/<cam> [H,W,3] -> D = 3 (x, y, z over pixels where
/// pointmap_valid/<cam> is 1).
struct StreamNormalizer {
  std::vector<DimStats> dims;
  /// Min-max to [-1, 1]: y = x * scale + offset, scale = 2 / (max - min),
  /// offset = -1 - min * scale. A constant dimension (max == min) gets scale 1, offset -min.
  std::vector<double> scale, offset;
  /// Mean-std: y = (x - mean) / std; a dimension with std 0 uses std 1.
  std::vector<double> mean, std;
};

/// Normalisers of several streams, by stream name.
struct Normalizers {
  std::map<std::string, StreamNormalizer> streams;
};

/// Episode `episode`'s stream `name` (float16, float32 or float64) as float32 values.
pmp::Result<std::vector<float>> read_floats(const formats::Dataset& dataset, int64_t episode,
                                            const std::string& name);

/// The streams `pmp preprocess stats` uses by default: actions and state if present, every
/// other float vector stream of at most 64 values (object_state, ee_command, ...), and every
/// pointmap/<cam> that has a pointmap_valid/<cam>.
std::vector<std::string> default_stat_streams(const formats::Dataset& dataset);

/// Computes statistics over every episode holding each stream: a first pass for count, mean,
/// min, max and the quantile sketch, a second for the variance. Streams must be float32 or
/// float16 (point maps) with at most 64 dimensions. The sketch takes every element of small
/// streams and at most 4096 valid pixels per step of a point map (a deterministic stride).
pmp::Result<Normalizers> compute_normalizers(const formats::Dataset& dataset,
                                             const std::vector<std::string>& streams);

/// The same statistics and normalisers for values held in memory: `rows` is [N, dims]
/// row-major (e.g. action deltas the reader derives from two streams).
StreamNormalizer normalizer_of_rows(std::span<const float> rows, size_t dims);

nlohmann::json to_json(const Normalizers& normalizers);
pmp::Result<Normalizers> normalizers_from_json(const nlohmann::json& json);

enum class NormKind { kMinMax, kMeanStd };

/// Normalises `data` in place: rows of D = normalizer.dims.size() values, [N, D] row-major
/// (any N; data.size() must be a multiple of D).
void apply_normalizer(const StreamNormalizer& normalizer, NormKind kind, std::span<float> data);
/// The inverse of apply_normalizer, in place, same shape.
void invert_normalizer(const StreamNormalizer& normalizer, NormKind kind, std::span<float> data);

/// Writes `normalizers` into the dataset attrs under "normalizers" (other attrs kept) and
/// commits a new version. Returns that version.
pmp::Result<int64_t> store_normalizers(const std::filesystem::path& dataset,
                                       const Normalizers& normalizers,
                                       const std::string& writer = "pmp preprocess stats");

}  // namespace pmp::preprocess
