// The results of one `pmp eval` run, as EVAL_DIR/results.json (what `pmp report` reads).
// Torch-free.
//
//   {"format": "pmp-eval-results", "version": 1,
//    "variant": "pmp", "policy": "checkpoint" | "expert" | "random",
//    "checkpoint": {"run_dir", "file", "step", "variant"} | null,
//    "settings": {...},                      // episodes, seed, threads, execute steps, ...
//    "tasks": [{"task", "category", "max_steps", "episodes", "successes", "success_rate",
//               "ci_low", "ci_high", "mean_steps", "mean_steps_success"}],
//    "average": {... the same fields, over tasks ...},
//    "episodes": [{"task", "seed", "success", "steps", "seconds"}],
//    "latency_ms": {"act": {count, min, median, mean, p90, p99, max}, "model": {...}},
//    "chain": {"length", "chains", "average_length", "success_at": [...],
//              "sequences": [{"seed", "tasks": [...], "outcomes": [...], "completed"}]} | null,
//    "rollouts": [{"task", "seed", "success", "files": ["rollouts/....png", ...]}],
//    "offline": {...} | null,                // `pmp eval --data`: offline metrics
//    "elapsed_s"}
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "pmp/evaluate/metrics.hpp"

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

struct EvalResults {
  std::string variant;                ///< label in reports ("pmp", "rgb", "expert", ...)
  std::string policy = "checkpoint";  ///< "checkpoint", "expert" or "random"
  nlohmann::json checkpoint;          ///< {"run_dir", "file", "step", "variant"}, null if none
  nlohmann::json settings = nlohmann::json::object();
  std::vector<EpisodeOutcome> episodes;
  /// Filled by finalize() from episodes (category and max_steps from `task_meta`).
  std::vector<TaskResult> tasks;
  SuccessStats average;
  std::vector<ChainRecord> chains;
  std::optional<ChainStats> chain;  ///< filled by finalize() when chains is not empty
  Distribution act_ms;              ///< wall time per chunk request, milliseconds
  Distribution model_ms;            ///< the policy's own time per chunk, milliseconds
  std::vector<RolloutMedia> rollouts;
  nlohmann::json offline;  ///< offline metrics (`pmp eval --data`), null if none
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
