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
#include "pmp/formats/dataset.hpp"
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
  int64_t step = 0;            ///< optimiser steps taken when the checkpoint was written
  std::filesystem::path file;  ///< the checkpoint file that was read
};

/// Everything a checkpoint file holds besides the tensors (the "meta" record, JSON):
///   {"format": "pmp-checkpoint", "format_version": 1, "step", "epoch", "config" (resolved run
///    configuration), "dataset" (identity), "normalization" (datasets::Normalization JSON),
///    "loader" (the resolved datasets::LoaderConfig JSON of rank 0's training reader),
///    "loader_position" (datasets::Position JSON), "ema_updates", "world_size", "metrics"
///    (the last logged row)}
/// and the tensor records "model" (training weights), "ema" (EMA weights), "optimizer"
/// (torch::optim state) and "rng/cpu" (the default CPU generator's state).
inline constexpr int kCheckpointFormatVersion = 1;

/// The modules and state saved with a checkpoint. `optimizer` may be null (weights only).
struct CheckpointState {
  Policy model{nullptr};
  Policy ema{nullptr};  ///< null: `model` doubles as the EMA weights
  torch::optim::Optimizer* optimizer = nullptr;
  nlohmann::json meta;  ///< see above; "format" and "format_version" are filled in by save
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
nlohmann::json load_checkpoint(const std::filesystem::path& path, const CheckpointState& state);

/// Only the meta record of a checkpoint (cheap: no module is built).
nlohmann::json read_checkpoint_meta(const std::filesystem::path& path);

/// The identity of a dataset, as stored in checkpoints: {"path", "uuid" (attrs.uuid or null),
/// "version", "fingerprint" (hex FNV-1a over episode keys and lengths, stream declarations
/// and data files of the version), "episodes", "steps", "source", "attrs_ingest" (or null)}.
nlohmann::json dataset_identity(const formats::Dataset& dataset);

/// Empty if `current` is the dataset `saved` describes (same fingerprint, and uuid where
/// both have one), else a message saying what differs.
std::string dataset_mismatch(const nlohmann::json& saved, const nlohmann::json& current);

/// Loads the newest complete checkpoint of a run directory, or the given checkpoint file.
/// Throws std::runtime_error naming the path on a missing, truncated or foreign file.
LoadedPolicy load_policy(const std::filesystem::path& run_dir_or_file,
                         torch::Device device = torch::kCPU);

/// The checkpoint file load_policy would read for `run_dir_or_file` (the `latest` entry of
/// RUN_DIR/checkpoints, or the file itself). Throws std::runtime_error if there is none.
std::filesystem::path resolve_checkpoint(const std::filesystem::path& run_dir_or_file);

}  // namespace pmp::train
