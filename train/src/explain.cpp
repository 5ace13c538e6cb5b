// Grad-CAM++ saliency of the view encoders (explain.hpp).
#include "pmp/train/explain.hpp"

#include <algorithm>
#include <stdexcept>

#include "pmp/train/edm.hpp"
#include "pmp/train/encoders.hpp"

namespace pmp::train {

torch::Tensor grad_cam_plus_plus(const torch::Tensor& features, const torch::Tensor& grad) {
  TORCH_CHECK(features.dim() == 4 && features.sizes() == grad.sizes(),
              "Expected features and grad {B, C, h, w} of one shape, got ", features.sizes(),
              " and ", grad.sizes());
  const auto A = features.to(torch::kFloat64), g = grad.to(torch::kFloat64);
  const auto g2 = g.pow(2), g3 = g.pow(3);
  const auto sum_a = A.sum({2, 3}, true);  // {B, C, 1, 1}
  const auto denom = 2 * g2 + sum_a * g3;
  const auto alpha = torch::where(denom != 0, g2 / denom, torch::zeros_like(denom));
  const auto w = (alpha * torch::relu(g)).sum({2, 3}, true);  // {B, C, 1, 1}
  return torch::relu((w * A).sum(1)).to(torch::kFloat32);     // {B, h, w}
}

std::vector<SaliencyMap> explain_policy(Policy& policy, const Observation& obs, uint64_t seed,
                                        int stage) {
  const auto encoders = policy->view_encoders();
  if (encoders.empty())
    throw std::invalid_argument("explain: the " + to_string(policy->config().variant) +
                                " policy has no image encoders to explain");
  policy->eval();
  // The prediction to explain, and the noise of the score.
  auto gen = at::detail::createCPUGenerator(seed);
  const torch::Tensor chunk = policy->sample(obs, 0, gen).detach();
  const torch::Tensor eps = torch::randn(chunk.sizes(), gen);
  const double s = policy->config().edm.sigma_data;
  for (const auto& [name, enc] : encoders) enc->keep_features = true;
  struct Reset {
    const decltype(encoders)& list;
    ~Reset() {
      for (const auto& [name, enc] : list) {
        enc->keep_features = false;
        enc->stage_features.clear();
      }
    }
  } reset{encoders};
  torch::AutoGradMode grad(true);
  const auto cond = policy->encode(obs);
  const auto sigma = torch::full({chunk.size(0)}, s);
  const auto denoised = policy->denoise(chunk + s * eps, sigma, cond);
  const auto score = -(denoised - chunk).pow(2).sum();
  score.backward();

  std::vector<SaliencyMap> out;
  for (const auto& [name, enc] : encoders) {
    const auto& stages = enc->stage_features;
    if (stages.empty()) continue;
    int chosen = stage;
    if (chosen < 0) {
      chosen = 0;
      for (int k = 0; k < int(stages.size()); ++k)
        if (stages[size_t(k)].size(2) >= 4 && stages[size_t(k)].size(3) >= 4) chosen = k;
    }
    if (chosen >= int(stages.size()))
      throw std::invalid_argument("explain: stage " + std::to_string(stage) + " of " + name +
                                  ": the encoder has " + std::to_string(stages.size()) + " stages");
    const auto& A = stages[size_t(chosen)];
    const auto g = A.grad().defined() ? A.grad() : torch::zeros_like(A);
    const auto raw = grad_cam_plus_plus(A.detach(), g.detach());  // {1, h, w}
    // The input's size: the camera's, as the policy was fitted to the dataset.
    const std::string cam = name.substr(name.find('/') + 1);
    int64_t H = 0, W = 0;
    for (const auto& c : policy->config().cameras)
      if (c.name == cam) H = c.height, W = c.width;
    auto up = torch::nn::functional::interpolate(raw.unsqueeze(1),
                                                 torch::nn::functional::InterpolateFuncOptions()
                                                     .size(std::vector<int64_t>{H, W})
                                                     .mode(torch::kBilinear)
                                                     .align_corners(false))
                  .squeeze(1)[0];
    const double peak = raw.max().item<double>();
    if (peak > 0) up = up / up.max().clamp_min(1e-12);
    out.push_back({name, chosen, up.clamp(0, 1).contiguous(), peak});
  }
  // Object points: each map's attention itself, per camera, scaled by the map's largest
  // weight over all cameras (so a camera the map ignores stays dark); peak = the camera's
  // share of the map.
  const auto attention = policy->object_attention(obs);
  const int64_t shown = std::min<int64_t>(4, policy->config().object_points.keypoints);
  for (int64_t k = 0; k < shown && !attention.empty(); ++k) {
    double top = 0;
    for (const auto& a : attention) top = std::max(top, a[0][k].max().item<double>());
    for (size_t c = 0; c < attention.size(); ++c) {
      const auto map = attention[c][0][k];
      out.push_back({"objects" + std::to_string(k) + "/" + policy->config().cameras[c].name, -1,
                     (map / std::max(top, 1e-12)).clamp(0, 1).contiguous(),
                     map.sum().item<double>()});
    }
  }
  return out;
}

}  // namespace pmp::train
