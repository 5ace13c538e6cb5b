// The torch side of inference.hpp: a raw observation as the policy's input tensors, exactly as
// the training reader and the trainer's batch adapter produced them. Includes LibTorch.
#pragma once

#include "pmp/evaluate/inference.hpp"
#include "pmp/train/checkpoint.hpp"

namespace pmp::evaluate {

/// The policy input for one observation, batch 1, on the CPU:
///   rgb[cam]      {1, H, W, 3} uint8
///   pointmap[cam] {1, H, W, 3} float32: the ready point map, or
///                 preprocess::unproject_depth(depth, K, camera_to_world, {loader.min_depth,
///                 loader.max_depth, depth_scale}) as the reader's on-the-fly point maps;
///                 then normalization "pointmap/<cam>" if training normalised it
///   depth[cam]    {1, H, W} float32 metres (uint16 * depth_scale, as the reader converts)
///   state         {1, state_dim} float32, normalised with "state"-key statistics
///   lang_emb      {1, dim} (stored) or instructions {text} (vocabulary, TorchScript)
///   point_cloud / patches / patch_centers {1, ...} from the extra keys
/// `metadata` is describe_policy(policy). Throws ObservationError naming the camera and field.
train::Observation prepare_observation(const train::LoadedPolicy& policy,
                                       const PolicyMetadata& metadata, const RawObservation& obs,
                                       const RunnerOptions& options = {});

}  // namespace pmp::evaluate
