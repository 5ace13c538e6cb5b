// In-process inference from raw sensor data: RawObservation -> the policy's inputs exactly as
// training fed them (point maps unprojected from depth with the training reader's function
// and depth range, the stored normalisers applied) -> DDIM -> the denormalised chunk {H, A}.
// The policy server (server.hpp) runs the same PolicyRunner behind its socket, so in-process
// and served inference give the same chunk for the same observation and seed.
//
// DDIM noise seeding: a chunk's only randomness is the initial noise x_T ~ N(0, σ_max² I)
// {1, H, A}, drawn by PolicyImpl::sample from a fresh CPU generator seeded with the request's
// seed (at::detail::createCPUGenerator(seed)). The same seed, observation, checkpoint, build
// and intra-op thread count give bit-identical chunks. Without a seed the runner uses
// RunnerOptions::seed + the number of unseeded calls so far, and reports the seed it used.
//
// Torch-free header: LoadedPolicy (train/checkpoint.hpp) is only named here.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>

#include "pmp/evaluate/observation.hpp"

namespace pmp::train {
struct LoadedPolicy;
}

namespace pmp::evaluate {

struct RunnerOptions {
  uint64_t seed = 0;       ///< first seed of unseeded calls
  int sampling_steps = 0;  ///< DDIM steps; 0 = the policy's configured number
  /// Chunks sampled per call from the same observation (one batched DDIM run, different
  /// noise), reduced to one by `sample_reduce`: less sampling variance at the cost of a wider
  /// batch. 1: one chunk.
  int samples = 1;
  /// kMean averages the chunks; kMedoid returns the one closest to all others (sum of squared
  /// distances in normalised units), a real sample: where the policy is unsure *when* to do
  /// something (press a button), the mean blurs the motion while the medoid commits to one.
  enum class SampleReduce { kMean, kMedoid } sample_reduce = SampleReduce::kMedoid;
  /// kMedoid: average the medoid with its nearest samples, this many in all (1: the medoid
  /// alone; `samples`: the mean): less variance inside the medoid's mode, no blur across modes.
  int medoid_neighbours = 1;
  /// Initial-noise scale of the sampler (train::Policy::sample_from_tokens): 1 the EDM
  /// sampler; below 1 less spread between samples, without averaging them.
  double temperature = 1.0;
  /// Images must have the height and width the policy configuration names (what training
  /// read); false accepts any size (the encoders pool globally).
  bool check_image_size = true;
  /// A vocabulary-language policy knows only the instructions of its training data. With
  /// this set, an instruction outside the vocabulary is given as "" (the "no instruction"
  /// entry the trainer adds) instead of failing; closed-loop evaluation sets it, since a task
  /// can draw an instruction (e.g. a colour) its few demonstrations never showed. The
  /// server keeps the default: a client's unknown instruction is an error.
  bool unknown_instruction_as_none = false;
};

/// What `policy` expects: cameras and their inputs, sizes, state, language, chunk shape,
/// normalisers, checkpoint. Throws std::invalid_argument if the training configuration cannot
/// be served (observation history > 1).
PolicyMetadata describe_policy(const train::LoadedPolicy& policy,
                               const RunnerOptions& options = {});

/// Runs a loaded policy on raw observations. Thread-safe: observations are prepared in the
/// calling thread, the model runs one call at a time.
class PolicyRunner : public ActionSource {
 public:
  /// Takes the policy (its module is shared, not copied). Throws std::invalid_argument as
  /// describe_policy.
  explicit PolicyRunner(train::LoadedPolicy policy, RunnerOptions options = {});
  ~PolicyRunner() override;
  PolicyRunner(const PolicyRunner&) = delete;
  PolicyRunner& operator=(const PolicyRunner&) = delete;

  const PolicyMetadata& metadata() const override;
  /// The denormalised chunk {H, A} for `obs` with timing (prepare_ms, queue_ms, model_ms).
  /// Throws ObservationError naming the camera and field on an observation the policy cannot
  /// read.
  ActionChunk act(const RawObservation& obs, std::optional<uint64_t> seed) override;

  const train::LoadedPolicy& policy() const;

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

}  // namespace pmp::evaluate
