// The data-parallel training benchmark behind `pmp bench train`: `pmp train --nproc N` on the
// CPU for each rank count, measured from the run's metrics.jsonl. Torch-free: training happens
// in the pmp processes it starts (so the pmp binary must be built with LibTorch).
#pragma once

#include <filesystem>
#include <functional>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

namespace pmp::bench {

struct TrainBenchOptions {
  std::filesystem::path pmp;  ///< the pmp executable that generates the data and trains
  /// Dataset directory; empty: a synthetic one (64x64, `episodes` episodes of 40 steps, with
  /// normaliser statistics) generated under `work`.
  std::filesystem::path data;
  std::string preset = "tiny-pmp";
  std::vector<int> ranks = {1, 2};  ///< rank counts (`pmp train --nproc`), each >= 1
  int steps = 30;                   ///< steps per run (the first is not measured)
  int batch = 32;                   ///< samples per step per rank
  int workers = 2;                  ///< reader threads per rank
  int episodes = 8;                 ///< of the synthetic dataset
  std::vector<std::string> sets;    ///< extra `pmp train --set` overrides
  /// Scratch directory (runs, the synthetic dataset); empty: a new one under the system temp
  /// directory, removed after a successful run.
  std::filesystem::path work;
  /// What it is doing ("3 rank(s), 30 steps of batch 32 per rank"); may be empty.
  std::function<void(const std::string&)> progress;
};

/// One rank count. Steady state: steps 2..N of the run's metrics, all ranks together.
struct TrainBenchRun {
  int ranks = 0;
  double samples_per_s = 0;
  double steps_per_s = 0;
  double data_wait = 0;  ///< fraction of the time the ranks waited for the reader, 0..1
  /// The whole run as `pmp train --json` reports it (model construction and first step
  /// included).
  double run_samples_per_s = 0, run_data_wait = 0;
  double ratio = 0;  ///< samples_per_s over the first run's
};

struct TrainBenchReport {
  std::string preset;
  int batch_per_rank = 0, steps = 0;
  unsigned hardware_threads = 0;  ///< std::thread::hardware_concurrency()
  std::vector<TrainBenchRun> runs;

  /// {"preset", "batch_per_rank", "steps", "hardware_threads", "runs": [{"ranks",
  /// "samples_per_s", "steps_per_s", "data_wait", "run_samples_per_s", "run_data_wait",
  /// "ratio"}]}
  nlohmann::json to_json() const;
  /// The table `pmp bench train` prints: a settings line, then one row per rank count.
  std::string table() const;
};

/// Runs the benchmark (the child processes' stderr, their progress, passes through). Throws
/// std::invalid_argument for no executable or a rank count < 1; std::runtime_error naming the
/// command when a pmp run fails or its output cannot be read.
TrainBenchReport run_train_bench(const TrainBenchOptions& options);

}  // namespace pmp::bench
