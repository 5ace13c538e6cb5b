// Offline metrics of a checkpoint on a dataset (`pmp eval --data`) as typed records.
// Torch-free: evaluate_offline (policy_eval.hpp, LibTorch) computes them; results.json, the
// report and scripts read them.
//
//   const OfflineMetrics m = evaluate_offline(run_dir, dataset);
//   std::printf("held-out loss %g, action rms %g rad\n", m.held_out.denoising_loss,
//               m.held_out.chunks.action_rms);
#pragma once

#include <cstdint>
#include <limits>
#include <map>
#include <nlohmann/json_fwd.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "pmp/evaluate/metrics.hpp"

namespace pmp::evaluate {

/// The held-out figures of one set of samples (one input variant). NaN: not measured.
struct HeldOutMetrics {
  int64_t samples = 0;
  /// EDM denoising loss with the EMA weights, normalised units (the trainer's val_loss).
  double denoising_loss = std::numeric_limits<double>::quiet_NaN();
  /// MSE of sampled chunks against the demonstrations, normalised units (val_action_mse).
  double action_mse = std::numeric_limits<double>::quiet_NaN();
  /// The same after inverting the action normaliser (dataset units, e.g. rad^2).
  double action_mse_dataset_units = std::numeric_limits<double>::quiet_NaN();
  ChunkErrorSummary chunks;  ///< per index, along/across the path, per dimension; dataset units
};

/// An object-state probe's errors in the object_state stream's units (m, rad), [D] each.
struct ProbeErrors {
  std::vector<double> rms;
  std::vector<double> median_abs;
  int64_t samples = 0;
};

struct ProbeMetrics {
  ProbeErrors all;
  std::map<std::string, ProbeErrors> per_task;  ///< "(none)" for samples without a task
  /// Over the episodes' first steps only: the initial scene, the arm not near anything yet.
  std::map<std::string, ProbeErrors> first_step_per_task;
};

/// The same samples with one input permuted across each batch (`pmp eval --ablate`).
struct AblationMetrics {
  std::string input;  ///< "rgb", "pointmap", "state", "object_state" or "language"
  HeldOutMetrics metrics;
  double loss_ratio = std::numeric_limits<double>::quiet_NaN();  ///< ablated / clean loss
  double rms_ratio = std::numeric_limits<double>::quiet_NaN();   ///< ablated / clean action rms
};

struct OfflineMetrics {
  std::string dataset;  ///< absolute path of the dataset read
  std::string split;    ///< "val", "train" or "all"
  int64_t batches = 0;
  std::optional<int64_t> checkpoint_step;
  /// Whether the dataset's normalisers equal the checkpoint's (unset: not recorded).
  std::optional<bool> normalization_matches;
  HeldOutMetrics held_out;                  ///< the clean inputs
  std::optional<ProbeMetrics> probe;        ///< a policy with an object-state probe
  std::optional<AblationMetrics> ablation;  ///< with OfflineOptions::ablate
};

/// {"dataset", "split", "samples", "batches", "checkpoint_step", "normalization_matches",
///  "denoising_loss", "action_mse", "action_mse_dataset_units", ChunkErrorSummary's keys,
///  "probe": {"rms", "median_abs", "samples", "per_task": {task: {...}},
///            "first_step_per_task": {...}},
///  "ablation": {"input", the held-out keys, "loss_ratio", "rms_ratio"}}; NaN as null.
nlohmann::json to_json(const OfflineMetrics& metrics);
/// The inverse of to_json; absent keys keep their defaults. Throws std::invalid_argument naming
/// `where` and the field when one has the wrong type.
OfflineMetrics offline_metrics_from_json(const nlohmann::json& json, const std::string& where);

/// The scalar figures that were measured, in a fixed order, as (key, value) with the keys of
/// to_json: what a table of several checkpoints shows.
std::vector<std::pair<std::string, double>> scalar_metrics(const OfflineMetrics& metrics);

}  // namespace pmp::evaluate
