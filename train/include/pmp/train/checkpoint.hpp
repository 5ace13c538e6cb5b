// Checkpoints of training runs, and loading a trained policy for inference.
//
// CONTRACT (written before the implementation, so that the trainer, evaluation and the
// policy server agree; the trainer issue implements it in src/checkpoint.cpp):
//
//   RUN_DIR/config.json                the resolved training configuration
//   RUN_DIR/checkpoints/step_<N>.pt    one checkpoint per save, last K kept, written atomically
//   RUN_DIR/checkpoints/latest         text file: the newest complete checkpoint's file name
//   RUN_DIR/metrics.jsonl, metrics.csv, loss.png
//
// A checkpoint alone is enough to run the policy (load_policy) or to continue training.
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

#include "pmp/datasets/config.hpp"
#include "pmp/datasets/normalize.hpp"
#include "pmp/train/policy.hpp"

namespace pmp::train {

/// A trained policy ready for inference, with everything needed to feed it the way training
/// did.
struct LoadedPolicy {
  Policy policy{nullptr};  ///< the EMA weights, in eval() mode, on the requested device
  /// Observation keys, history, action chunk, point-map depth range (min_depth / max_depth)
  /// and normalisation modes exactly as training read them. Ordering, sharding and
  /// augmentation fields are as in training and are ignored at inference.
  datasets::LoaderConfig loader;
  /// The normalisers training applied (keys such as "actions", "state", "pointmap/<cam>").
  /// Inference applies them to inputs and inverts "actions" on the output chunk.
  datasets::Normalization normalization;
  nlohmann::json run_config;  ///< the resolved training configuration (config.json)
  /// The training dataset's identity: {"path", "uuid", "version", "attrs_ingest"...}.
  nlohmann::json dataset;
  int64_t step = 0;  ///< optimiser steps taken when the checkpoint was written
  std::filesystem::path file;  ///< the checkpoint file that was read
};

/// Loads the newest complete checkpoint of a run directory, or the given checkpoint file.
/// Throws std::runtime_error naming the path on a missing, truncated or foreign file.
LoadedPolicy load_policy(const std::filesystem::path& run_dir_or_file,
                         torch::Device device = torch::kCPU);

/// The checkpoint file load_policy would read for `run_dir_or_file` (the `latest` entry of
/// RUN_DIR/checkpoints, or the file itself). Throws std::runtime_error if there is none.
std::filesystem::path resolve_checkpoint(const std::filesystem::path& run_dir_or_file);

}  // namespace pmp::train
