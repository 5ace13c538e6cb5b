// The configuration of a training run (`pmp train --config FILE`): the policy, the reader, the
// optimiser, the schedule, the EMA and the run's bookkeeping. Torch-free, so the CLI and tests
// can parse and validate it cheaply.
//
// Files are JSON (.json) or YAML (.yaml / .yml, read with yaml-cpp into the same JSON tree).
// Every key is optional:
//
//   policy: tiny-pmp                  # a preset name, or a policy object (policy_config.hpp),
//                                     # or {preset: tiny-pmp, backbone: {blocks: 2}} (overrides)
//   loader: {batch_size: 32}          # LoaderConfig fields over the ones derived from the policy
//   optim: {lr: 1.0e-4, beta1: 0.9, beta2: 0.95, weight_decay: 0.05, eps: 1.0e-8, grad_clip: 1}
//   schedule: {kind: cosine, warmup_steps: 100, min_lr_ratio: 0}   # or kind: constant
//   ema: {enabled: true, decay: 0.999, warmup: true}
//   steps: 1000                       # optimiser steps of the run
//   val_every: 200                    # validation every K steps (0: none)
//   val_batches: 0                    # batches per validation (0: the whole held-out split)
//   val_sampling_steps: 4             # DDIM steps of the sampled-chunk MSE
//   checkpoint_every: 500             # steps between checkpoints (the last step always saves)
//   keep_checkpoints: 3               # newest K kept
//   seed: 0                           # weights, noise and (unless loader.seed is set) order
//   fit_to_dataset: true              # take action/state sizes, image sizes and the
//                                     # instruction vocabulary from the dataset
//   threads: 0                        # LibTorch intra-op threads per rank (0: cores / ranks)
//   dist_timeout_s: 120               # a collective waiting longer than this fails the run
//
// `--set key=value` overrides one key (dotted: optim.lr=3e-4, policy.backbone.blocks=2,
// loader.batch_size=16); the value is read as YAML (numbers, booleans, [lists], {maps}).
#pragma once

#include <cstdint>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pmp/datasets/config.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/train/policy_config.hpp"

namespace pmp::train {

/// AdamW. Norm weights, biases and embeddings get no weight decay.
struct OptimConfig {
  double lr = 1e-4;  ///< peak learning rate
  double beta1 = 0.9, beta2 = 0.95;
  double weight_decay = 0.05;
  double eps = 1e-8;
  double grad_clip = 1.0;  ///< bound on the global L2 norm of the gradients; 0: no clipping
};

enum class ScheduleKind { kCosine, kConstant };

/// Linear warm-up from 0 to optim.lr over warmup_steps, then cosine decay to
/// min_lr_ratio * lr at the last step (or constant).
struct ScheduleConfig {
  ScheduleKind kind = ScheduleKind::kCosine;
  int64_t warmup_steps = -1;  ///< -1: min(1000, steps / 20), resolved when parsing
  double min_lr_ratio = 0.0;  ///< final learning rate / optim.lr
};

/// Exponential moving average of the weights, updated after every optimiser step with
/// decay_t = min(decay, (1 + t) / (10 + t)) when warmup is on (t = updates so far).
struct EmaConfig {
  bool enabled = true;
  double decay = 0.999;
  bool warmup = true;
};

struct RunConfig {
  PolicyConfig policy;
  /// The user's "loader" section, applied over the fields derived from the policy.
  nlohmann::json loader_overrides = nlohmann::json::object();
  OptimConfig optim;
  ScheduleConfig schedule;
  EmaConfig ema;
  int64_t steps = 1000;
  int64_t val_every = 0;
  int64_t val_batches = 0;
  int val_sampling_steps = 4;
  int64_t checkpoint_every = 500;
  int keep_checkpoints = 3;
  uint64_t seed = 0;
  bool fit_to_dataset = true;
  int threads = 0;
  double dist_timeout_s = 120;

  /// Every field under the names parse_run_config reads ("policy" as a full object,
  /// "loader" as the overrides). parse_run_config(to_json()) gives the same configuration.
  nlohmann::json to_json() const;
};

/// Reads a configuration file: JSON for .json, YAML for .yaml / .yml (others: JSON if it
/// parses, else YAML). Throws std::invalid_argument naming the file (and line for YAML).
nlohmann::json read_config_file(const std::filesystem::path& path);

/// Parses one YAML document into JSON: maps, sequences, and scalars as null / booleans /
/// integers / floats where they read as such unless quoted, else strings.
nlohmann::json yaml_to_json(const std::string& text);

/// Applies `key=value` (dotted key, value read as YAML) to a configuration tree, creating
/// intermediate objects. A preset-name "policy" is first expanded to its object. Throws
/// std::invalid_argument naming the key.
void apply_override(nlohmann::json& config, const std::string& assignment);

/// Parses and validates a configuration tree. Unknown keys and bad values throw
/// std::invalid_argument naming the key, e.g. "config: optim.lr: must be a number > 0".
/// (The loader section is only checked against a dataset, by resolve_loader.)
RunConfig parse_run_config(const nlohmann::json& json);

/// The observation streams a policy reads: per camera rgb/<cam>, pointmap/<cam> or
/// depth/<cam> as its variant needs, "pointcloud" or "patches" (+ "patch_centers") for the
/// point-cloud variants, and "state" when state_dim > 0.
std::vector<std::string> policy_observation_streams(const PolicyConfig& policy);

/// With fit_to_dataset: the policy's action_dim and state_dim from the dataset's "actions"
/// and "state" declarations, image sizes from its rgb/pointmap/depth streams, and for a
/// vocabulary language the sorted set of the instructions of the dataset's episodes. Throws
/// std::invalid_argument naming the stream when the dataset lacks one the policy reads.
void fit_policy_to_dataset(RunConfig& config, const formats::Dataset& dataset);

/// The reader configuration of a run on this rank: observation keys from the policy, action
/// chunk = horizon, actions min-max and state mean-std normalised, seed = config.seed, no epoch
/// bound, val_fraction 0.1 when val_every > 0; then the "loader" overrides; then the split
/// (train or val) and shard. Checked against the dataset: a missing stream or normaliser
/// throws std::invalid_argument naming it.
datasets::LoaderConfig resolve_loader(const RunConfig& config, const formats::Dataset& dataset,
                                      datasets::SplitPart split, int world_size = 1, int rank = 0);

/// Learning rate of optimiser step `step` (0-based) of a run of `config.steps` steps.
double learning_rate(const RunConfig& config, int64_t step);

}  // namespace pmp::train
