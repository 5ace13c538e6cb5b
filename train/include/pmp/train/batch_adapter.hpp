// The streaming reader's batches as policy inputs: datasets::Batch -> train::Batch without
// copying on the CPU (torch::from_blob over the reader's buffers; the deleter holds the
// batch's storage alive). Training, evaluation and the policy server share this key mapping:
//
//   "rgb/<cam>"       -> observation.rgb[cam]       uint8 {B, 1, H, W, 3}
//   "pointmap/<cam>"  -> observation.pointmap[cam]  float {B, 1, H, W, 3} metres
//   "depth/<cam>"     -> observation.depth[cam]     float {B, 1, H, W} metres
//   "state"           -> observation.state          float {B, 1, D}
//   "pointcloud"      -> observation.point_cloud    float {B, 1, N, 3 or 6}
//   "patches"         -> observation.patches        float {B, 1, P, K, 3}
//   "patch_centers"   -> observation.patch_centers  float {B, 1, P, 3}
//   "language_embedding" -> observation.lang_emb    float {B, E}
//   Batch::text       -> observation.instructions   B strings
//   "<action>"        -> actions                    float {B, H, A} (normalised)
//   "<action>_is_pad" -> actions_is_pad             bool {B, H}
// (the policies drop the history axis of length 1).
#pragma once

#include <torch/torch.h>

#include <memory>
#include <string>

#include "pmp/datasets/batch.hpp"
#include "pmp/train/policy.hpp"

namespace pmp::train {

/// The torch dtype of a reader dtype (uint16 -> int32 is not needed: the reader delivers
/// uint16 depth as float32). Throws std::invalid_argument for kUInt16.
torch::ScalarType torch_dtype(formats::DType dtype);

/// A tensor over `t`'s buffer, keeping `storage` (the batch's) alive until the tensor and all
/// its views are gone. No copy.
torch::Tensor wrap_tensor(const datasets::Tensor& t, std::shared_ptr<void> storage);

/// The observation keys of `batch` mapped as above, moved to `device` (a copy only when the
/// device is not the CPU). Keys the mapping does not know are ignored.
Observation to_observation(const datasets::Batch& batch, torch::Device device = torch::kCPU);

/// to_observation plus the action chunk `action_key` and its padding mask (undefined if the
/// batch has none).
Batch to_train_batch(const datasets::Batch& batch, torch::Device device = torch::kCPU,
                     const std::string& action_key = "actions");

}  // namespace pmp::train
