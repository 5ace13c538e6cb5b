// The training job behind `pmp train`: AdamW with warm-up + cosine schedule, gradient
// clipping, EMA weights, held-out validation, metrics, checkpoints and resume, data-parallel
// over c10d (distributed.hpp). Torch-free header.
//
//   RUN_DIR/config.json          resolved configuration (run_config.hpp), written first
//   RUN_DIR/metrics.jsonl, .csv  one row per optimiser step (and the validation metrics)
//   RUN_DIR/loss.png             loss curves, redrawn at each checkpoint and at the end
//   RUN_DIR/checkpoints/         step_<N>.pt + latest (checkpoint.hpp)
//
// Determinism: the initial weights derive from config.seed; the diffusion noise and σ of a
// sample derive from (seed, epoch, the sample's index in the dataset), so they do not depend
// on the batch size, the number of ranks or where a run was resumed. On the CPU with one
// intra-op thread a resumed run ends bit-identical to an uninterrupted one.
#pragma once

#include <atomic>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <limits>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace pmp::train {

/// One optimiser step as logged (global over the ranks).
struct StepMetrics {
  int64_t step = 0;   ///< steps done (1-based after the first)
  int64_t steps = 0;  ///< the run's total
  int64_t epoch = 0;  ///< epoch of the step's batch
  double loss = 0;    ///< mean denoising loss of the step's batch (all ranks), plus
                      ///< policy.probe.weight x probe_mse with an object-state probe
  double probe_mse = std::numeric_limits<double>::quiet_NaN();  ///< the probe's MSE on the step's
                                                                ///< batch (normalised; rank 0)
  double lr = 0;                                                ///< learning rate used by the step
  double grad_norm = 0;       ///< global L2 norm of the averaged gradients before clipping
  double samples_per_s = 0;   ///< all ranks' samples / wall time of the step
  double data_wait = 0;       ///< fraction of the step's wall time spent waiting for the batch
  double step_s = 0;          ///< wall time of the step, seconds
  bool validated = false;     ///< val_loss / val_action_mse were computed after this step
  double val_loss = 0;        ///< denoising loss: EMA weights, held-out episodes, fixed noise
  double val_action_mse = 0;  ///< MSE of sampled chunks vs the demonstrations (normalised)
  /// With a probe: its held-out MSE (normalised) and RMS error per object-state value in the
  /// dataset's units (metres for positions).
  double val_probe_mse = 0;
  std::vector<double> val_probe_rms;

  nlohmann::json to_json() const;
};

struct TrainOptions {
  std::filesystem::path data;  ///< dataset; empty on resume: the checkpoint's dataset path
  std::filesystem::path out;   ///< run directory
  /// Configuration tree (after --set). On resume: overrides of the saved configuration,
  /// limited to steps, val_every, val_batches, checkpoint_every and keep_checkpoints.
  nlohmann::json config = nlohmann::json::object();
  bool resume = false;
  std::string device = "cpu";  ///< "cpu", "cuda" or "cuda:<index>" (LOCAL_RANK picks by default)
  /// Set (e.g. by a signal handler) to stop after the current step with a checkpoint.
  const std::atomic<bool>* stop = nullptr;
  /// Called on rank 0 after every step, and with messages (checkpoint written, ...).
  std::function<void(const StepMetrics&)> on_step;
  std::function<void(const std::string&)> on_message;
};

struct TrainResult {
  int64_t step = 0;                  ///< steps done
  bool interrupted = false;          ///< stopped by options.stop before config.steps
  std::filesystem::path checkpoint;  ///< the last checkpoint written
  double loss = 0;                   ///< last step's loss
  double samples_per_s = 0;          ///< over the whole run (this session)
  double steps_per_s = 0;
  double data_wait = 0;  ///< fraction of wall time spent waiting for data
  int world_size = 1;
  nlohmann::json to_json() const;
};

/// One training job as steps, for callers that drive the loop themselves (run_training is
/// create, step until done, finish). Rank 0 writes RUN_DIR exactly as run_training does.
class Trainer {
 public:
  /// Everything before the first step: configuration, dataset, resume state, thread and
  /// allocator set-up (train/runtime.hpp), model, EMA, optimiser, metrics log. Throws as
  /// run_training does.
  static std::unique_ptr<Trainer> create(const TrainOptions& options);
  ~Trainer();
  Trainer(const Trainer&) = delete;
  Trainer& operator=(const Trainer&) = delete;

  /// True once config.steps are done or options.stop was seen.
  bool done() const;
  /// Optimiser steps taken, resumed ones included.
  int64_t step_count() const;
  /// One optimiser step on every rank, then on rank 0 the validation when due (val_every),
  /// the metrics log, and on every rank the checkpoint when due (checkpoint_every, the last
  /// step, a stop). Returns the step's metrics (global over the ranks).
  const StepMetrics& step();
  /// Held-out metrics with the EMA weights (train/held_out.hpp) into `metrics`; rank 0.
  void validate(StepMetrics& metrics);
  /// Writes RUN_DIR/checkpoints/step_<N>.pt for the current step now (rank 0).
  void checkpoint();
  /// Waits for every rank and returns this session's totals.
  TrainResult finish();

 private:
  struct Impl;
  explicit Trainer(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

/// Runs (or resumes) a job; blocks until done. The rank and world come from the environment
/// (DistEnv); rank 0 writes RUN_DIR. Throws std::invalid_argument for a bad configuration or
/// a dataset lacking what the policy reads (before any step), std::runtime_error for failures
/// while training (a NaN or infinite loss, a reader error, a failed rank).
TrainResult run_training(const TrainOptions& options);

/// The resolved configuration a job would run with (policy fitted to the dataset, loader
/// derived), without training: what `pmp train --dry-run` prints. Same errors as
/// run_training's checks.
nlohmann::json resolve_training_config(const std::filesystem::path& data,
                                       const nlohmann::json& config);

}  // namespace pmp::train
