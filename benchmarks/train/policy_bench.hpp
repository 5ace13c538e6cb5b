// The policy benchmark behind `pmp bench policy`: inference latency of one prediction
// (encoders once + the DDIM steps) with a per-component breakdown, and the training step
// (forward + backward) time, on this machine's CPU. Torch-free header; the implementation
// (policy_bench.cpp) is built only with PMP_WITH_TORCH.
#pragma once

#include <cstdint>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace pmp::bench {

struct PolicyBenchOptions {
  std::string preset = "tiny-pmp";  ///< a pmp::train preset name
  int batch = 1;                    ///< inference batch
  int runs = 20;                    ///< timed predictions (after 2 warm-up runs)
  int train_batch = 32;             ///< training-step batch; 0 skips the training measurement
  int train_runs = 3;               ///< timed training steps (after 1 warm-up step)
  int steps = 0;                    ///< DDIM steps; 0 = the preset's (4)
  int threads = 0;                  ///< LibTorch intra-op threads; 0 = every hardware thread
  std::function<void(const std::string&)> progress;
};

/// Wall-clock statistics of repeated runs, milliseconds.
struct TimingStats {
  double min_ms = 0, median_ms = 0, p99_ms = 0;
  int runs = 0;
  static TimingStats of(std::vector<double> ms);
  nlohmann::ordered_json to_json() const;
};

struct PolicyBenchReport {
  PolicyBenchOptions options;
  int threads = 0;            ///< intra-op threads used
  int64_t parameters = 0;     ///< trainable parameters
  int steps = 0;              ///< DDIM steps per prediction
  TimingStats predict;        ///< one prediction: encoders + steps x backbone
  TimingStats encode;         ///< encoders + language (once per prediction)
  TimingStats backbone_pass;  ///< one score-network evaluation
  TimingStats train_step;     ///< loss forward + backward at train_batch
  double train_samples_per_s() const;
  nlohmann::ordered_json to_json() const;
  std::string table() const;
};

/// Builds the preset with random weights and times it on random inputs of its sizes. Throws
/// std::invalid_argument for an unknown preset.
PolicyBenchReport run_policy_bench(const PolicyBenchOptions& options);

}  // namespace pmp::bench
