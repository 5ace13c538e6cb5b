// The policy benchmark behind `pmp bench policy`: per preset, the inference latency of one
// prediction (encoders once + the DDIM steps) with a per-component breakdown (encoders, each
// denoising step, one backbone pass) and the training step (forward + backward, with the
// backbone's share) at several batch sizes, on this machine's CPU. The same model in PyTorch
// eager (benchmarks/train/policy_reference.py, an independent Python implementation run by
// Debian's /usr/bin/python3) is measured in the same run with the same thread count, and the
// C++ / PyTorch ratios are reported; both parameter counts are printed and must be equal.
// Torch-free header; the implementation (policy_bench.cpp) is built only with PMP_WITH_TORCH.
#pragma once

#include <cstdint>
#include <functional>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

namespace pmp::bench {

/// benchmarks/train/policy_reference.py in the source tree this was built from.
std::string default_policy_reference_script();

/// The presets of the standard policy benchmark: PMP-xyz and PMP, the small preset and RoboCasa's.
std::vector<std::string> policy_bench_suite();

struct PolicyBenchOptions {
  std::vector<std::string> presets = {"tiny-pmp"};  ///< pmp::train preset names
  int batch = 1;                                    ///< inference batch
  int runs = 20;                                    ///< timed predictions (after 2 warm-up runs)
  std::vector<int> train_batches = {32, 128};       ///< training-step batches; empty skips training
  int train_runs = 3;  ///< timed training steps per batch (after 1 warm-up step)
  /// Paper-sized presets (over 50M parameters) run only their smallest training batch unless
  /// set: batch 128 of RoboCasa's PMP needs more memory and minutes per step on a 2-core CPU.
  bool full = false;
  int steps = 0;    ///< DDIM steps; 0 = the preset's (4)
  int threads = 0;  ///< LibTorch intra-op threads; 0 = every hardware thread
  /// The PyTorch reference script; empty = none (C++ only).
  std::string reference_script;
  std::string python = "/usr/bin/python3";  ///< interpreter with torch for the reference
  std::function<void(const std::string&)> progress;
};

/// Statistics of repeated runs, milliseconds: wall clock, and the process's CPU time (user +
/// system, all threads), which a loaded shared machine inflates far less than wall time.
struct TimingStats {
  double min_ms = 0, median_ms = 0, p99_ms = 0;  ///< wall clock
  double cpu_min_ms = 0, cpu_median_ms = 0;      ///< process CPU time
  int runs = 0;
  static TimingStats of(std::vector<double> wall_ms, std::vector<double> cpu_ms = {});
  static TimingStats from_json(const nlohmann::json& j);
  nlohmann::ordered_json to_json() const;
};

/// One training batch size: the step (loss forward + backward) and its parts.
struct TrainTiming {
  int batch = 0;
  TimingStats step;      ///< forward + backward
  TimingStats forward;   ///< encoders + score network + loss
  TimingStats backward;  ///< backward through everything
  TimingStats backbone;  ///< score network forward + backward alone (observation tokens fixed)
  double samples_per_s() const;
  nlohmann::ordered_json to_json() const;
};

/// What one implementation measured for one preset.
struct ImplementationTiming {
  int64_t parameters = 0;                  ///< trainable parameters
  TimingStats predict;                     ///< one prediction: encoders + steps x backbone
  TimingStats encode;                      ///< encoders + language (once per prediction)
  TimingStats backbone_pass;               ///< one score-network evaluation
  std::vector<TimingStats> denoise_steps;  ///< each denoising step inside a prediction
  std::vector<TrainTiming> train;
  nlohmann::ordered_json to_json() const;
  static ImplementationTiming from_json(const nlohmann::json& j);
};

struct PresetBench {
  std::string preset;
  /// The prediction with OpenBLAS left at its own default thread count (one per core), as
  /// before pmp::train::set_num_threads aligned it with LibTorch's; measured only when the two
  /// counts differ.
  std::optional<TimingStats> predict_blas_default;
  int blas_default_threads = 0;
  std::vector<int> skipped_train_batches;  ///< batches left out (paper-sized preset, no --full)
  ImplementationTiming cpp;
  std::optional<ImplementationTiming> reference;  ///< PyTorch eager, when it ran
  std::string reference_error;                    ///< why it did not run, if it did not
  bool parameters_equal() const;
  nlohmann::ordered_json to_json() const;
};

struct PolicyBenchReport {
  PolicyBenchOptions options;
  int threads = 0;  ///< intra-op threads used by both implementations
  int steps = 0;    ///< DDIM steps per prediction (0 in options = each preset's own)
  std::vector<PresetBench> presets;
  /// False when the reference ran and a parameter count differs from the C++ one.
  bool parameters_equal() const;
  nlohmann::ordered_json to_json() const;
  std::string table() const;
};

/// Builds each preset with random weights and times it on random inputs of its sizes, then
/// runs the reference (if any) on the same configuration. Throws std::invalid_argument for an
/// unknown preset. A reference that cannot run is reported in reference_error, not thrown.
PolicyBenchReport run_policy_bench(const PolicyBenchOptions& options);

}  // namespace pmp::bench
