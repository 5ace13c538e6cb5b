// The results of one `pmp eval` run, as EVAL_DIR/results.json (what `pmp report` reads).
// Torch-free.
//
//   {"format": "pmp-eval-results", "version": 1,
//    "variant": "pmp", "policy": "checkpoint" | "expert" | "random",
//    "checkpoint": {"run_dir", "file", "step", "variant", "server", "dataset"} | null,
//    "settings": {"tasks", "episodes", "seed", "threads", "image_size", ...}  // EvalSettings
//    "tasks": [{"task", "category", "max_steps", "episodes", "successes", "success_rate",
//               "ci_low", "ci_high", "mean_steps", "mean_steps_success"}],
//    "average": {... the same fields, over tasks ...},
//    "episodes": [{"task", "seed", "success", "steps", "seconds"}],
//    "latency_ms": {"act": {count, min, median, mean, p90, p99, max}, "model": {...}},
//    "chain": {"length", "chains", "average_length", "success_at": [...],
//              "sequences": [{"seed", "tasks": [...], "outcomes": [...], "completed"}]} | null,
//    "rollouts": [{"task", "seed", "success", "files": ["rollouts/....png", ...]}],
//    "offline": {...} | null,                // `pmp eval --data`: OfflineMetrics
//    "elapsed_s"}
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <nlohmann/json_fwd.hpp>
#include <optional>
#include <string>
#include <vector>

#include "pmp/evaluate/metrics.hpp"
#include "pmp/evaluate/observation.hpp"
#include "pmp/evaluate/offline_metrics.hpp"

namespace pmp::evaluate {

/// The statistics of one task with what the report shows beside them.
struct TaskResult {
  std::string task;
  std::string category;  ///< "colour", "geometry", "articulated" (sim::category_name), or ""
  int max_steps = 0;
  SuccessStats stats;
};

/// One chain of instructions given in a row (chain mode).
struct ChainRecord {
  uint64_t seed = 0;
  std::vector<std::string> tasks;  ///< the instructions' tasks, in order
  std::vector<bool> outcomes;      ///< per attempted instruction (stops after the first failure)
};

/// Pictures saved from one rollout (paths relative to the eval directory).
struct RolloutMedia {
  std::string task;
  uint64_t seed = 0;
  bool success = false;
  std::vector<std::string> files;
};

/// How an evaluation ran (results.json "settings"; the report prints it). evaluate_suite fills
/// the suite's part, the caller (`pmp eval`) how chunks were sampled and executed.
struct EvalSettings {
  std::vector<std::string> tasks;
  int episodes = 0;                       ///< per task
  uint64_t seed = 0;                      ///< episode 0's seed
  int threads = 0;                        ///< parallel rollouts
  int image_width = 0, image_height = 0;  ///< cameras, pixels
  bool stop_on_success = true;
  int chains = 0, chain_length = 0;  ///< chain mode (0 chains: none)
  std::optional<int> execute;        ///< actions of each chunk executed open loop (0: all)
  std::optional<double> ensemble;    ///< temporal ensembling's weight exponent M; unset: off
  int ensemble_window = 0;           ///< with ensemble
  double ensemble_tolerance = 0;     ///< with ensemble, action units
  bool binary_gripper = false;
  std::optional<int> sampling_steps;      ///< DDIM steps per chunk (0: the policy's)
  double temperature = 1;                 ///< initial-noise scale of the sampler
  int samples = 1;                        ///< chunks sampled per request, reduced to one
  std::string sample_reduce;              ///< "medoid" or "mean" (samples > 1)
  int medoid_neighbours = 0;              ///< sample_reduce "medoid"
  double object_state_error_m = 0;        ///< std of the offset added to the object state, metres
  std::optional<double> expert_noise;     ///< --expert: the expert's noise scale ("noise")
  std::optional<double> joint_error_rad;  ///< --expert: std of the joint-target offset
};
/// Only the parts that were set, with the keys results.json has always used ("image_size":
/// [width, height], "noise" for expert_noise).
nlohmann::json to_json(const EvalSettings& settings);
/// The inverse of to_json; absent keys keep their defaults, unknown keys (a newer pmp's) are
/// ignored. Throws std::invalid_argument naming `where` and the field on a wrong type.
EvalSettings eval_settings_from_json(const nlohmann::json& json, const std::string& where);

struct EvalResults {
  std::string variant;                      ///< label in reports ("pmp", "rgb", "expert", ...)
  std::string policy = "checkpoint";        ///< "checkpoint", "expert" or "random"
  std::optional<CheckpointRef> checkpoint;  ///< the policy evaluated; unset for expert/random
  EvalSettings settings;
  std::vector<EpisodeOutcome> episodes;
  /// Filled by finalize() from episodes (category and max_steps from `task_meta`).
  std::vector<TaskResult> tasks;
  SuccessStats average;
  std::vector<ChainRecord> chains;
  std::optional<ChainStats> chain;  ///< filled by finalize() when chains is not empty
  Distribution act_ms;              ///< wall time per chunk request, milliseconds
  Distribution model_ms;            ///< the policy's own time per chunk, milliseconds
  std::vector<RolloutMedia> rollouts;
  std::optional<OfflineMetrics> offline;  ///< `pmp eval --data`; unset for closed loop
  double elapsed_s = 0;
};

/// Task -> (category, max_steps), for finalize().
struct TaskMeta {
  std::string category;
  int max_steps = 0;
};

/// Recomputes `tasks`, `average` and `chain` from `episodes` and `chains`. Tasks keep the
/// order of `task_order` (tasks without episodes are left out), then first appearance.
void finalize(EvalResults& results, const std::vector<std::string>& task_order = {},
              const std::map<std::string, TaskMeta>& task_meta = {});

nlohmann::json to_json(const EvalResults& results);
/// Parses results.json content; throws std::invalid_argument naming `where` and the field.
EvalResults results_from_json(const nlohmann::json& json, const std::string& where);

/// Writes results.json atomically. Throws std::runtime_error naming the path.
void write_results(const EvalResults& results, const std::filesystem::path& file);
/// Reads results.json; throws std::runtime_error naming the file (and the field) when it is
/// missing, not JSON, or not pmp eval results.
EvalResults read_results(const std::filesystem::path& file);

nlohmann::json to_json(const SuccessStats& stats);
nlohmann::json to_json(const Distribution& d);

}  // namespace pmp::evaluate
