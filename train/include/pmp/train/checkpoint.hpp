// Checkpoints of training runs, and loading a trained policy for inference. The trainer,
// evaluation and the policy server share this layout:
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
#include <optional>
#include <string>

#include "pmp/datasets/config.hpp"
#include "pmp/datasets/normalize.hpp"
#include "pmp/datasets/sampler.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/formats/identity.hpp"
#include "pmp/train/policy.hpp"

namespace pmp::train {

/// Everything a checkpoint file holds besides the tensors: its "meta" record.
struct CheckpointMeta {
  int64_t step = 0;               ///< optimiser steps taken
  int64_t epoch = 0;              ///< the training reader's epoch
  nlohmann::json config;          ///< the resolved run configuration tree (as config.json)
  datasets::LoaderConfig loader;  ///< rank 0's training reader, unsharded: what inference reads
  formats::DatasetIdentity dataset;
  datasets::Normalization normalization;              ///< the normalisers training applied
  std::optional<datasets::Position> loader_position;  ///< where training resumes reading
  int64_t ema_updates = 0;
  int world_size = 1;
  std::string device;      ///< e.g. "cpu", "cuda:0"
  nlohmann::json metrics;  ///< the last logged metrics row (free-form), null if none
};
/// The meta record as stored: {"format": "pmp-checkpoint", "format_version", "step", "epoch",
/// "config", "loader", "dataset", "normalization", "loader_position", "ema_updates",
/// "world_size", "device", "metrics"} (absent optional parts left out).
nlohmann::json to_json(const CheckpointMeta& meta);
/// The inverse of to_json. Throws std::runtime_error naming `file` and the key when the
/// record lacks "step", "config" or "loader" or a part does not parse.
CheckpointMeta checkpoint_meta_from_json(const nlohmann::json& j,
                                         const std::filesystem::path& file);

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
  nlohmann::json run_config;         ///< the resolved training configuration (config.json)
  formats::DatasetIdentity dataset;  ///< the training dataset's identity
  int64_t step = 0;                  ///< optimiser steps taken when the checkpoint was written
  std::filesystem::path file;        ///< the checkpoint file that was read
};

/// A checkpoint file holds the meta record (CheckpointMeta, as JSON) and the tensor records
/// "model" (training weights), "ema" (EMA weights), "optimizer" (torch::optim state) and
/// "rng/cpu" (the default CPU generator's state).
inline constexpr int kCheckpointFormatVersion = 1;

/// The modules and state saved with a checkpoint. `optimizer` may be null (weights only).
struct CheckpointState {
  Policy model{nullptr};
  Policy ema{nullptr};  ///< null: `model` doubles as the EMA weights
  torch::optim::Optimizer* optimizer = nullptr;
  CheckpointMeta meta;
};

/// Writes `state` to `path` atomically: a temporary file in the same directory, fsync,
/// rename, fsync of the directory. Throws std::runtime_error naming the path on failure.
void save_checkpoint(const std::filesystem::path& path, const CheckpointState& state);

/// Saves RUN_DIR/checkpoints/step_<step>.pt, points `latest` at it (atomically), then removes
/// all but the newest `keep` checkpoints (keep >= 1). Returns the file written.
std::filesystem::path save_run_checkpoint(const std::filesystem::path& run_dir, int64_t step,
                                          const CheckpointState& state, int keep);

/// Reads a checkpoint into existing modules (same configuration) and optimiser; returns its
/// meta record. `state.ema` / `state.optimizer` may be null to skip them. Throws
/// std::runtime_error naming the path on a missing, truncated or foreign file.
CheckpointMeta load_checkpoint(const std::filesystem::path& path, const CheckpointState& state);

/// Only the meta record of a checkpoint (cheap: no module is built).
CheckpointMeta read_checkpoint_meta(const std::filesystem::path& path);

/// Loads the newest complete checkpoint of a run directory, or the given checkpoint file.
/// Throws std::runtime_error naming the path on a missing, truncated or foreign file.
LoadedPolicy load_policy(const std::filesystem::path& run_dir_or_file,
                         torch::Device device = torch::kCPU);

/// The checkpoint file load_policy would read for `run_dir_or_file` (the `latest` entry of
/// RUN_DIR/checkpoints, or the file itself). Throws std::runtime_error if there is none.
std::filesystem::path resolve_checkpoint(const std::filesystem::path& run_dir_or_file);

}  // namespace pmp::train
