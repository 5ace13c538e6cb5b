// The shared driver of `pmp preprocess` operations: read source streams of every episode,
// compute new streams, and add them to the dataset as a new committed version.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "pmp/formats/dataset.hpp"

namespace pmp::preprocess {

/// What an operation adds to one episode: arrays for the declared output streams (shape
/// {T, per-step shape...}) and intrinsics of any new camera names it introduces.
struct EpisodeOutputs {
  std::map<std::string, formats::Array> streams;
  std::map<std::string, formats::Intrinsics> cameras;
};

/// Computes an episode's outputs from the dataset (read-only). Returns a Status error naming
/// the episode and stream on bad input.
using EpisodeFunction = std::function<pmp::Result<EpisodeOutputs>(
    const formats::Dataset& dataset, const formats::EpisodeInfo& episode)>;

struct PipelineOptions {
  std::string writer = "pmp preprocess";  ///< recorded in the manifest
  /// Called after each episode: (episodes done, episodes total).
  std::function<void(size_t, size_t)> progress;
  /// If set, every episode is computed (and checked) before anything is written, so bad input
  /// anywhere writes nothing. Otherwise episodes are written (and committed) as they are
  /// computed, which bounds memory and makes an interrupted run resume where it stopped.
  bool validate_all_first = false;
};

/// Adds `outputs` (declared here; they must not exist yet in the episodes that get them) to
/// every episode that lacks them, by calling `compute`. Episodes that already hold every
/// output are skipped, so a re-run after an interruption resumes. Returns the number of
/// episodes written.
pmp::Result<int64_t> add_streams(const std::filesystem::path& dataset_path,
                                 const std::vector<formats::StreamSpec>& outputs,
                                 const EpisodeFunction& compute,
                                 const PipelineOptions& options = {});

}  // namespace pmp::preprocess
