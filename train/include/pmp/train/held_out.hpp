// Held-out metrics of a policy: the denoising loss and the sampled-chunk MSE over a reader's
// batches, computed in one place for the trainer's validation (metrics.jsonl `val_loss`,
// `val_action_mse`) and `pmp eval --data`, so that the two report the same numbers for the
// same checkpoint, split, batch size and seed.
//
// Noise: σ and ε of each sample's denoising loss come from a generator keyed by
// (seed, sample index), and a batch's sampling noise from one keyed by (seed, first sample),
// so the numbers do not depend on which program asks, on ranks, or on resumption.
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <functional>
#include <limits>
#include <string>
#include <vector>

#include "pmp/datasets/batch.hpp"
#include "pmp/train/policy.hpp"

namespace pmp::datasets {
class Loader;
}

namespace pmp::train {

struct HeldOutOptions {
  uint64_t seed = 0;        ///< the run's seed (RunConfig::seed); keys every draw
  int64_t max_batches = 0;  ///< 0: every batch the reader gives
  int sampling_steps = 4;   ///< DDIM steps of the sampled chunks (RunConfig::val_sampling_steps)
  std::string action_key = "actions";
  torch::Device device = torch::kCPU;
};

/// Running sums of the two metrics; metrics are their ratios.
struct HeldOutSums {
  double loss = 0;           ///< Σ per-sample denoising loss (normalised units)
  double squared_error = 0;  ///< Σ over real (unpadded) steps of the per-step mean squared error
  double steps = 0;          ///< real steps counted in squared_error
  double samples = 0;
  /// Mean denoising loss per sample; NaN without samples.
  double denoising_loss() const {
    return samples > 0 ? loss / samples : std::numeric_limits<double>::quiet_NaN();
  }
  /// Mean squared error per real action step and dimension; NaN without steps.
  double action_mse() const {
    return steps > 0 ? squared_error / steps : std::numeric_limits<double>::quiet_NaN();
  }
};

/// What one batch measured, for callers that compute more from it (probes, dataset units).
struct HeldOutChunk {
  torch::Tensor chunk;  ///< sampled actions {B, H, A}, normalised, float32 contiguous CPU
  torch::Tensor keep;   ///< {B, H} float 1 for real steps, 0 for padding
};

/// Adds one batch (`raw` as the reader delivered it, `batch` its tensors, possibly with an
/// altered observation: the noise depends only on the samples) to `into`, in no-grad mode
/// with `policy` as it is (call eval() first).
HeldOutChunk add_held_out_batch(Policy& policy, const datasets::Batch& raw, const Batch& batch,
                                const HeldOutOptions& options, HeldOutSums& into);

/// Reads `loader` to its end (or options.max_batches) and adds every batch; `each` is called
/// after each batch with the raw batch, its tensors and what was measured.
HeldOutSums evaluate_held_out(Policy& policy, datasets::Loader& loader,
                              const HeldOutOptions& options,
                              const std::function<void(const datasets::Batch&, const Batch&,
                                                       const HeldOutChunk&)>& each = {});

}  // namespace pmp::train
