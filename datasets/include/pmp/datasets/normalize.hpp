// Normalisation of float keys (actions, state, point maps) with a dataset's stored
// statistics, and its inverse for the policy at inference. A Normalization serialises to
// JSON so a checkpoint can carry it and a policy can un-normalise without the dataset.
#pragma once

#include <map>
#include <nlohmann/json_fwd.hpp>
#include <span>
#include <string>
#include <string_view>

#include "pmp/datasets/config.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/preprocess/normalizers.hpp"

namespace pmp::datasets {

class Normalization {
 public:
  Normalization() = default;
  /// The normalisers of the keys in `modes` (kNone entries skipped) from the dataset's
  /// attrs.normalizers. Errors name the dataset and key (no stored statistics for it).
  static pmp::Result<Normalization> from_dataset(const formats::Dataset& dataset,
                                                 const std::map<std::string, NormMode>& modes);
  /// The normalisers a reader with `config` applies: from_dataset(config.normalize), with the
  /// action's replaced by the statistics of the relative actions when
  /// config.relative_actions > 0 (over every episode holding the action and "state" streams,
  /// so a training and a validation reader agree), and with a kBox normaliser for every
  /// pointmap/<cam> key when config.workspace is set. The trainer stores this in checkpoints.
  static pmp::Result<Normalization> for_reader(const formats::Dataset& dataset,
                                               const LoaderConfig& config);
  /// {key: {"mode": "min_max"|"mean_std"|"box", "normalizer": <preprocess normaliser JSON>}}.
  nlohmann::json to_json() const;
  static pmp::Result<Normalization> from_json(const nlohmann::json& json);

  bool empty() const { return entries_.empty(); }
  bool has(std::string_view key) const { return entries_.find(key) != entries_.end(); }
  /// D, the values per row of `key` (e.g. 8 for actions [8], 3 for a point map); 0 if absent.
  size_t dims(std::string_view key) const;
  NormMode mode(std::string_view key) const;

  /// Sets (or replaces) the normaliser of `key`.
  void set(const std::string& key, preprocess::StreamNormalizer normalizer, NormMode mode) {
    entries_[key] = {std::move(normalizer), mode};
  }

  /// In place on rows of D values ([N, D] row-major; data.size() a multiple of D): min-max
  /// maps [min, max] to [-1, 1], mean-std gives zero mean and unit std, box is min-max
  /// clamped to [-1, 1]. No-op for keys without a normaliser.
  void apply(std::string_view key, std::span<float> data) const;
  /// The inverse of apply (e.g. the policy's predicted actions [H, A] back to dataset units;
  /// for box, of the min-max part: clamped values come back on the box's faces).
  void invert(std::string_view key, std::span<float> data) const;

 private:
  struct Entry {
    preprocess::StreamNormalizer normalizer;
    NormMode mode = NormMode::kNone;
  };
  std::map<std::string, Entry, std::less<>> entries_;
};

}  // namespace pmp::datasets
