// EDM diffusion over action chunks (Karras et al. 2022; MODEL.md §4): preconditioning, the
// training σ distribution, the weighted denoising loss, the exponential σ schedule and the
// first-order DDIM sampler.
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <functional>

#include "pmp/train/policy_config.hpp"

namespace pmp::train {

/// The preconditioning coefficients of σ, each with σ's shape:
///   c_skip = σ_d² / (σ² + σ_d²), c_out = σ σ_d / sqrt(σ² + σ_d²), c_in = 1 / sqrt(σ² + σ_d²),
///   c_noise = ln(σ) / 4.
struct EdmScalings {
  torch::Tensor c_skip, c_out, c_in, c_noise;
};
EdmScalings edm_scalings(const torch::Tensor& sigma, double sigma_data);

/// CDF of the training σ distribution before truncation: the log-logistic
/// F(σ) = sigmoid((ln σ − loc) / scale).
double training_sigma_cdf(double sigma, const EdmConfig& edm);

/// `n` training noise levels {n} (float32): σ = exp(loc + scale·logit(u)) with
/// u ~ U[F(σ_min), F(σ_max)], i.e. the log-logistic truncated to [σ_min, σ_max].
torch::Tensor sample_training_sigma(int64_t n, const EdmConfig& edm,
                                    c10::optional<at::Generator> generator = c10::nullopt);

/// The sampling schedule {steps + 1} (float32): exp(linspace(ln σ_max, ln σ_min, steps)), then 0.
torch::Tensor exponential_schedule(int steps, const EdmConfig& edm);

/// A denoiser D(x; σ): x {B, H, A}, σ {B} -> the denoised chunk {B, H, A}.
using Denoiser = std::function<torch::Tensor(const torch::Tensor& x, const torch::Tensor& sigma)>;

/// DDIM (first order): x_{i+1} = (σ_{i+1}/σ_i) x_i + (1 − σ_{i+1}/σ_i) D(x_i; σ_i) over the
/// schedule `sigmas` {n + 1} (last 0), from x {B, H, A} (already scaled by sigmas[0]). Calls the
/// denoiser exactly n times; returns the final chunk {B, H, A}.
torch::Tensor ddim_sample(const Denoiser& denoiser, torch::Tensor x, const torch::Tensor& sigmas);

/// The EDM-weighted denoising loss: with x = a + σ ε,
///   mean over unmasked elements of (F(c_in x, c_noise) − (a − c_skip x) / c_out)²,
/// which equals λ(σ)·‖D(x;σ) − a‖² with λ = 1 / c_out². `network` maps the scaled input
/// {B, H, A} and c_noise {B} to F {B, H, A}; `actions` {B, H, A}, `sigma` {B}, `noise` like
/// actions; `is_pad` {B, H} bool (true = padded step, excluded) or undefined.
torch::Tensor edm_loss(
    const std::function<torch::Tensor(const torch::Tensor&, const torch::Tensor&)>& network,
    const torch::Tensor& actions, const torch::Tensor& sigma, const torch::Tensor& noise,
    const torch::Tensor& is_pad, double sigma_data);

}  // namespace pmp::train
