// The LibTorch side of `pmp eval` behind a torch-free header: policy replicas for parallel
// closed-loop rollouts, and offline metrics of a checkpoint on any dataset.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "pmp/datasets/config.hpp"
#include "pmp/evaluate/inference.hpp"
#include "pmp/evaluate/offline_metrics.hpp"

namespace pmp::evaluate {

/// Independent copies of one checkpoint's EMA policy, one per rollout thread.
struct PolicyReplicas {
  std::vector<std::unique_ptr<PolicyRunner>> runners;
  CheckpointRef checkpoint;  ///< run directory, file, step, variant, training dataset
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
/// chunking and normalisation, without augmentation): the held-out loss and chunk errors of
/// the EMA weights (the trainer's validation computation, train/held_out.hpp), the errors in
/// dataset units, the object-state probe's errors per task (a policy with policy.probe) and
/// with options.ablate the same metrics with that input permuted. Splits: "train" reads the
/// run's training episodes. Throws std::runtime_error naming the dataset and key when it lacks
/// what the policy reads, std::invalid_argument for a bad split or ablation. `evaluated`, when
/// given, receives the checkpoint that was read (as load_policy_replicas records it).
OfflineMetrics evaluate_offline(const std::filesystem::path& run_dir,
                                const std::filesystem::path& dataset,
                                const OfflineOptions& options = {},
                                CheckpointRef* evaluated = nullptr);

}  // namespace pmp::evaluate
