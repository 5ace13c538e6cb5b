// The score network's building blocks (MODEL.md §3): the mLSTM layer of xLSTM with soft-capped
// exponential gates, the X-Block (mLSTM + SwiGLU, pre-RMSNorm), the pre-norm Transformer block
// of the ablation, and the decoder-only score network over in-context tokens
// [σ, conditioning tokens..., H noisy action tokens].
//
// Shapes: B batch, S sequence length, d width, NH heads.
#pragma once

#include <torch/torch.h>

#include <cstdint>

#include "pmp/train/policy_config.hpp"

namespace pmp::train {

/// The stabilised mLSTM cell, parallel form (what training uses). q, k {B, NH, S, dqk},
/// v {B, NH, S, dv}, gate pre-activations i, f {B, NH, S} (already soft-capped). Returns the
/// hidden states {B, NH, S, dv}. Causal: step t sees steps s ≤ t.
torch::Tensor mlstm_parallel(const torch::Tensor& q, const torch::Tensor& k, const torch::Tensor& v,
                             const torch::Tensor& i, const torch::Tensor& f, double eps = 1e-6);
/// The same cell step by step (the recurrent form, state C = 0, n = 0, m = −∞ at the start);
/// equal to mlstm_parallel to float tolerance. Used by tests and as the reference.
torch::Tensor mlstm_recurrent(const torch::Tensor& q, const torch::Tensor& k,
                              const torch::Tensor& v, const torch::Tensor& i,
                              const torch::Tensor& f, double eps = 1e-6);

/// RMSNorm with a learned scale (no bias): x / sqrt(mean(x²) + eps) · w, over the last dim.
class RMSNormImpl : public torch::nn::Module {
 public:
  explicit RMSNormImpl(int64_t dim, double eps = 1e-6);
  torch::Tensor forward(const torch::Tensor& x);
  torch::Tensor weight;

 private:
  double eps_;
};
TORCH_MODULE(RMSNorm);

/// The xLSTM-large mLSTM layer: q, k = W x {d/2}, v = W x {d}, o = sigmoid(W_o x),
/// gates ĩ, f̃ = W x + b {NH} soft-capped as 15·tanh(g/15),
/// y = W_out (o ⊙ MultiHeadLayerNorm(mLSTM(q, k, v, ĩ, f̃))). Only the gates have biases.
class MLstmLayerImpl : public torch::nn::Module {
 public:
  /// forget_bias_init: the forget gates' biases are linspace(3, 6) over the heads, as the
  /// original xLSTM initialises them (the memory keeps ~95-99.8 % per token), instead of 0
  /// (X-IL's re-initialisation: it halves at every token).
  MLstmLayerImpl(int64_t width, int64_t heads, bool forget_bias_init = false);
  /// x {B, S, d} -> {B, S, d}; `recurrent` runs the step-by-step form (for tests).
  torch::Tensor forward(const torch::Tensor& x, bool recurrent = false);
  torch::nn::Linear q{nullptr}, k{nullptr}, v{nullptr}, ogate{nullptr}, igate{nullptr},
      fgate{nullptr}, out{nullptr};
  torch::Tensor norm_weight;  ///< multi-head layer norm scale {d}

 private:
  int64_t width_, heads_;
};
TORCH_MODULE(MLstmLayer);

/// SwiGLU feed-forward W_down[SiLU(W_gate x) ⊙ W_up x] without biases,
/// hidden size 64·ceil(2.6667·d/64).
class SwiGluImpl : public torch::nn::Module {
 public:
  explicit SwiGluImpl(int64_t width);
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::Linear gate{nullptr}, up{nullptr}, down{nullptr};
};
TORCH_MODULE(SwiGlu);

/// The X-Block's feed-forward hidden size for width d: 64·ceil(2.6667·d/64).
int64_t xblock_ffn_size(int64_t width);

/// x ← x + mLSTM(RMSNorm(x)); x ← x + SwiGLU(RMSNorm(x)).
class XBlockImpl : public torch::nn::Module {
 public:
  XBlockImpl(int64_t width, int64_t heads, bool forget_bias_init = false);
  /// x {B, S, d} -> {B, S, d}.
  torch::Tensor forward(const torch::Tensor& x, bool recurrent = false);
  RMSNorm norm_mlstm{nullptr}, norm_ffn{nullptr};
  MLstmLayer mlstm{nullptr};
  SwiGlu ffn{nullptr};
};
TORCH_MODULE(XBlock);

/// Pre-norm Transformer block: x ← x + MHA(LN(x)); x ← x + MLP(LN(x)) (GELU, 4d hidden).
/// Used by the backbone ablation (causal) and by the PMP-Attn / PointPatch encoders.
class TransformerBlockImpl : public torch::nn::Module {
 public:
  TransformerBlockImpl(int64_t width, int64_t heads, bool causal);
  /// x {B, S, d} -> {B, S, d}.
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::LayerNorm norm_attn{nullptr}, norm_mlp{nullptr};
  torch::nn::Linear qkv{nullptr}, proj{nullptr}, fc1{nullptr}, fc2{nullptr};

 private:
  int64_t heads_;
  bool causal_;
};
TORCH_MODULE(TransformerBlock);

/// Sinusoidal embedding {N, dim} of scalars x {N}: [sin(x·ω_j), cos(x·ω_j)], ω_j = 10000^(−j/half),
/// j = 0 … half−1, half = dim/2.
torch::Tensor sinusoidal_embedding(const torch::Tensor& x, int64_t dim);

/// The decoder-only score network F_θ. Tokens: [σ-token, cond tokens {T}, H action tokens];
/// σ-token = Linear(2d,d)(Mish(Linear(d,2d)(sinusoidal(c_noise)))) without position; the
/// others get learned positions; action tokens = Linear(A, d) of the scaled noisy chunk; the
/// output Linear(d, A) reads the last H tokens after the final RMSNorm (or LayerNorm for the
/// Transformer).
class ScoreNetworkImpl : public torch::nn::Module {
 public:
  ScoreNetworkImpl(const BackboneConfig& config, int64_t action_dim, int64_t horizon,
                   int64_t cond_tokens);
  /// x_in {B, H, A} (= c_in·x), c_noise {B}, cond {B, T, d} -> F {B, H, A}.
  torch::Tensor forward(const torch::Tensor& x_in, const torch::Tensor& c_noise,
                        const torch::Tensor& cond, bool recurrent = false);
  int64_t cond_tokens() const { return cond_tokens_; }

  torch::nn::Linear sigma_fc1{nullptr}, sigma_fc2{nullptr}, action_in{nullptr}, action_out{nullptr};
  torch::Tensor positions;  ///< {1, T + H, d}
  torch::nn::ModuleList blocks;
  RMSNorm final_rms{nullptr};              ///< X-Block backbone
  torch::nn::LayerNorm final_ln{nullptr};  ///< Transformer backbone

 private:
  BackboneConfig config_;
  int64_t horizon_, cond_tokens_;
};
TORCH_MODULE(ScoreNetwork);

}  // namespace pmp::train
