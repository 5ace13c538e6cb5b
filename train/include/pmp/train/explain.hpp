// Where a policy looks: Grad-CAM++ saliency (Chattopadhyay et al., WACV 2018) over each view
// encoder's input, the analysis the PointMapPolicy paper shows for its RGB and point-map
// encoders. `pmp explain` writes the maps as PNG overlays.
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <string>
#include <vector>

#include "pmp/train/policy.hpp"

namespace pmp::train {

/// Grad-CAM++ of one feature map A {B, C, h, w} for a score Y with gradient g = dY/dA (same
/// shape), with the usual exponential-score closed form of the higher derivatives:
///   alpha_cij = g_cij^2 / (2 g_cij^2 + sum_ab A_cab g_cij^3)   (0 where the denominator is 0)
///   w_c = sum_ij alpha_cij ReLU(g_cij),   L_ij = ReLU(sum_c w_c A_cij)
/// Returns L {B, h, w} (>= 0, not normalised).
torch::Tensor grad_cam_plus_plus(const torch::Tensor& features, const torch::Tensor& grad);

/// One input's saliency.
struct SaliencyMap {
  /// "rgb/<cam>", "pointmap/<cam>", "depth/<cam>", "rgbxyz/<cam>", or "objects<k>/<cam>":
  /// object point k's attention on that camera (config.object_points; not Grad-CAM++)
  std::string input;
  int stage = 0;      ///< encoder stage whose feature map was used (0-based; -1: attention)
  torch::Tensor map;  ///< {H, W} float in [0, 1] at the input's size (bilinear upsampling)
  double peak = 0;    ///< the largest raw value before normalisation (0: no evidence)
};

/// Grad-CAM++ of every view encoder of `policy` for one observation (batch 1). The score is
/// how well the denoiser reproduces the policy's own prediction: the chunk a* is sampled (DDIM,
/// `seed`), then Y = -|D(a* + sigma_data eps; sigma_data) - a*|^2 with eps from the same seed,
/// so the map shows the pixels whose features the prediction rests on. `stage` < 0 picks the
/// deepest stage whose feature map is at least 4 x 4 (the last one of a small image is 2 x 2 or
/// 1 x 1). With object points, the first (up to 4) maps' attention follows, per camera.
/// Throws std::invalid_argument for a variant without image encoders.
std::vector<SaliencyMap> explain_policy(Policy& policy, const Observation& obs, uint64_t seed,
                                        int stage = -1);

}  // namespace pmp::train
