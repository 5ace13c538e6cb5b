// The LibTorch side of `pmp eval` behind a torch-free header: policy replicas for parallel
// closed-loop rollouts, and offline metrics of a checkpoint on any dataset.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "pmp/datasets/config.hpp"
#include "pmp/evaluate/inference.hpp"

namespace pmp::evaluate {

/// Independent copies of one checkpoint's EMA policy, one per rollout thread.
struct PolicyReplicas {
  std::vector<std::unique_ptr<PolicyRunner>> runners;
  nlohmann::json checkpoint;  ///< {"run_dir", "file", "step", "variant"}
};

/// Loads the newest checkpoint of `run_dir` (or the checkpoint file) `count` times. With
/// count > 1, LibTorch's intra-op pool is set to one thread: each replica then runs in its
/// own rollout thread and the cores are used by the rollouts, not by oversubscribed ops.
/// Throws std::runtime_error naming the path (train::load_policy's errors).
PolicyReplicas load_policy_replicas(const std::filesystem::path& run_dir, int count,
                                    const RunnerOptions& options = {});

/// A checkpoint's reader configuration for measuring, not training: storage order, one epoch,
/// no augmentation, one worker, one rank (split and batch size as trained).
datasets::LoaderConfig offline_reader(datasets::LoaderConfig trained);

struct OfflineOptions {
  /// "val": the run's held-out episodes (needs val_fraction > 0 in the run), "all": every
  /// episode, "auto": "val" if the run held episodes out and `dataset` is its training
  /// dataset, else "all".
  std::string split = "auto";
  int64_t max_batches = 0;  ///< 0: the whole split
  int batch_size = 0;       ///< 0: the training batch size
  int sampling_steps = 0;   ///< DDIM steps of the sampled chunks; 0: the run's val_sampling_steps
  /// Keys the noise of the denoising loss and of the samples (train/held_out.hpp); unset: the
  /// run's seed, so that "val" reports the run's own validation numbers (metrics.jsonl
  /// val_loss, val_action_mse) for the same checkpoint.
  std::optional<uint64_t> seed;
  /// Input ablation: "rgb", "pointmap" (also depth and point clouds), "state",
  /// "object_state" or "language" is permuted across each (randomly ordered) batch, and the
  /// metrics are reported for the clean and the permuted input with the same noise. A policy
  /// that ignores an input shows ratios near 1. "": none.
  std::string ablate;
};

/// Offline metrics of the checkpoint on `dataset` (read with the training reader's keys,
/// chunking and normalisation, without augmentation):
///   {"dataset", "split", "samples", "batches",
///    "denoising_loss":  EDM loss with the EMA weights (normalised units),
///    "action_mse":      MSE of sampled chunks vs the demonstrations (normalised units),
///    "action_mse_dataset_units": the same after inverting the action normaliser,
///    "action_rms", "rms_per_index" [H], "along_path_rms", "across_path_rms" (+_per_index),
///    "rms_per_dimension" [A]: ChunkErrors (metrics.hpp) in dataset units,
///    "normalization_matches": whether the dataset's normalisers equal the checkpoint's,
///    "probe" (a policy with an object-state probe, policy.probe): {"rms" [D] and
///       "median_abs" [D] errors in the object_state stream's units, "samples", "per_task":
///       {task: {"rms", "median_abs", "samples"}}, "first_step_per_task": the same over the
///       episodes' first steps only (the initial scene)},
///    "ablation": the same metrics with options.ablate permuted, plus "loss_ratio" and
///       "rms_ratio" (ablated / clean)}
/// Splits: "train" reads the run's training episodes.
/// Throws std::runtime_error naming the dataset and key when it lacks what the policy reads.
nlohmann::json evaluate_offline(const std::filesystem::path& run_dir,
                                const std::filesystem::path& dataset,
                                const OfflineOptions& options = {});

}  // namespace pmp::evaluate
