// EDM (edm.hpp) and the score network's blocks (backbone.hpp), in one translation unit to keep
// the number of LibTorch compilations small.
#include <cmath>
#include <limits>

#include "pmp/train/backbone.hpp"
#include "pmp/train/edm.hpp"

namespace pmp::train {

// ---------------------------------------------------------------------------------------- EDM

EdmScalings edm_scalings(const torch::Tensor& sigma, double sigma_data) {
  const double sd2 = sigma_data * sigma_data;
  const auto s2 = sigma * sigma;
  const auto root = torch::sqrt(s2 + sd2);
  return {sd2 / (s2 + sd2), sigma * sigma_data / root, 1.0 / root, torch::log(sigma) / 4.0};
}

double training_sigma_cdf(double sigma, const EdmConfig& edm) {
  return 1.0 / (1.0 + std::exp(-(std::log(sigma) - edm.sigma_loc) / edm.sigma_scale));
}

torch::Tensor sample_training_sigma(int64_t n, const EdmConfig& edm,
                                    c10::optional<at::Generator> generator) {
  const double lo = training_sigma_cdf(edm.sigma_min, edm);
  const double hi = training_sigma_cdf(edm.sigma_max, edm);
  // Inverse-CDF sampling in float64: logit(u) near u = 1 needs the precision at σ_max.
  const auto u = torch::rand({n}, generator, torch::kFloat64) * (hi - lo) + lo;
  const auto sigma = torch::exp(edm.sigma_loc + edm.sigma_scale * torch::logit(u));
  return sigma.clamp(edm.sigma_min, edm.sigma_max).to(torch::kFloat32);
}

torch::Tensor exponential_schedule(int steps, const EdmConfig& edm) {
  TORCH_CHECK(steps >= 1, "Expected at least one sampling step, got ", steps);
  const auto s =
      torch::linspace(std::log(edm.sigma_max), std::log(edm.sigma_min), steps, torch::kFloat64)
          .exp();
  return torch::cat({s, torch::zeros({1}, torch::kFloat64)}).to(torch::kFloat32);
}

torch::Tensor ddim_sample(const Denoiser& denoiser, torch::Tensor x, const torch::Tensor& sigmas) {
  TORCH_CHECK(sigmas.dim() == 1 && sigmas.size(0) >= 2, "Expected a schedule {n + 1}, got ",
              sigmas.sizes());
  const auto s = sigmas.to(torch::kCPU, torch::kFloat64).contiguous();
  const double* sv = s.data_ptr<double>();
  for (int64_t i = 0; i + 1 < s.size(0); ++i) {
    const auto sigma = torch::full({x.size(0)}, sv[i], x.options());
    const auto denoised = denoiser(x, sigma);
    const double ratio = sv[i + 1] / sv[i];
    x = ratio * x + (1.0 - ratio) * denoised;
  }
  return x;
}

torch::Tensor edm_loss(
    const std::function<torch::Tensor(const torch::Tensor&, const torch::Tensor&)>& network,
    const torch::Tensor& actions, const torch::Tensor& sigma, const torch::Tensor& noise,
    const torch::Tensor& is_pad, double sigma_data) {
  TORCH_CHECK(actions.dim() == 3, "Expected actions {B, H, A}, got ", actions.sizes());
  TORCH_CHECK(sigma.dim() == 1 && sigma.size(0) == actions.size(0), "Expected sigma {B}, got ",
              sigma.sizes());
  const auto c = edm_scalings(sigma.view({-1, 1, 1}), sigma_data);
  const auto x = actions + sigma.view({-1, 1, 1}) * noise;
  const auto f = network(c.c_in * x, c.c_noise.view({-1}));
  const auto target = (actions - c.c_skip * x) / c.c_out;
  const auto err = (f - target).pow(2).mean(-1);  // {B, H}
  if (!is_pad.defined()) return err.mean();
  const auto keep = (~is_pad.to(torch::kBool)).to(err.dtype());
  return (err * keep).sum() / keep.sum().clamp_min(1.0);
}

// ------------------------------------------------------------------------------------- mLSTM

torch::Tensor mlstm_parallel(const torch::Tensor& q, const torch::Tensor& k, const torch::Tensor& v,
                             const torch::Tensor& i, const torch::Tensor& f, double eps) {
  const int64_t S = q.size(2);
  // F_ts = Σ_{j=s+1..t} logσ(f̃_j): a cumulative sum down t of logσ(f̃_t)·[t > s]. Summing only
  // the terms of each entry (not cum_t − cum_s) keeps float32 precision with strong forget gates.
  const auto below = torch::ones({S, S}, q.options().dtype(torch::kBool)).tril(-1);
  const auto terms = torch::log_sigmoid(f)
                         .unsqueeze(-1)
                         .expand({-1, -1, S, S})
                         .masked_fill(below.logical_not(), 0.0);
  const auto causal = torch::ones({S, S}, q.options().dtype(torch::kBool)).tril();
  const auto log_d =
      (torch::cumsum(terms, -2) + i.unsqueeze(-2))
          .masked_fill(causal.logical_not(), -std::numeric_limits<float>::infinity());
  const auto m = std::get<0>(log_d.max(-1, /*keepdim=*/true));  // {B, NH, S, 1}
  const auto c = torch::matmul(q, k.transpose(-2, -1)) * (1.0 / std::sqrt(double(q.size(-1)))) *
                 torch::exp(log_d - m);
  const auto n = torch::maximum(c.sum(-1, /*keepdim=*/true).abs(), torch::exp(-m));
  return torch::matmul(c / (n + eps), v);
}

torch::Tensor mlstm_recurrent(const torch::Tensor& q, const torch::Tensor& k,
                              const torch::Tensor& v, const torch::Tensor& i,
                              const torch::Tensor& f, double eps) {
  const int64_t B = q.size(0), NH = q.size(1), S = q.size(2), dqk = q.size(3), dv = v.size(3);
  auto c = torch::zeros({B, NH, dqk, dv}, q.options());
  auto n = torch::zeros({B, NH, dqk}, q.options());
  auto m = torch::full({B, NH, 1}, -std::numeric_limits<float>::infinity(), q.options());
  std::vector<torch::Tensor> hs;
  const double scale = 1.0 / std::sqrt(double(dqk));
  for (int64_t t = 0; t < S; ++t) {
    const auto qt = q.select(2, t) * scale, kt = k.select(2, t), vt = v.select(2, t);
    const auto it = i.select(2, t).unsqueeze(-1),
               logft = torch::log_sigmoid(f.select(2, t)).unsqueeze(-1);
    const auto m_new = torch::maximum(logft + m, it);
    const auto ig = torch::exp(it - m_new), fg = torch::exp(logft + m - m_new);
    c = fg.unsqueeze(-1) * c + ig.unsqueeze(-1) * kt.unsqueeze(-1) * vt.unsqueeze(-2);
    n = fg * n + ig * kt;
    const auto num = (c * qt.unsqueeze(-1)).sum(-2);  // Cᵀ q̂ {B, NH, dv}
    const auto den = torch::maximum((n * qt).sum(-1, true).abs(), torch::exp(-m_new)) + eps;
    hs.push_back(num / den);
    m = m_new;
  }
  return torch::stack(hs, 2);
}

// ------------------------------------------------------------------------------------ blocks

namespace {

torch::nn::Linear linear(int64_t in, int64_t out, bool bias) {
  return torch::nn::Linear(torch::nn::LinearOptions(in, out).bias(bias));
}

// The X-IL initialisation of the X-Block linears: N(0, 0.02), zero bias.
void init_normal(torch::nn::Linear& l) {
  torch::NoGradGuard g;
  l->weight.normal_(0.0, 0.02);
  if (l->bias.defined()) l->bias.zero_();
}

torch::Tensor soft_cap(const torch::Tensor& g, double cap) { return cap * torch::tanh(g / cap); }

}  // namespace

RMSNormImpl::RMSNormImpl(int64_t dim, double eps) : eps_(eps) {
  weight = register_parameter("weight", torch::ones({dim}));
}

torch::Tensor RMSNormImpl::forward(const torch::Tensor& x) {
  return x * torch::rsqrt(x.pow(2).mean(-1, true) + eps_) * weight;
}

MLstmLayerImpl::MLstmLayerImpl(int64_t width, int64_t heads, bool forget_bias_init)
    : width_(width), heads_(heads) {
  TORCH_CHECK(width % 2 == 0 && (width / 2) % heads == 0, "Expected heads (", heads,
              ") to divide d/2 = ", width / 2);
  q = register_module("q", linear(width, width / 2, false));
  k = register_module("k", linear(width, width / 2, false));
  v = register_module("v", linear(width, width, false));
  ogate = register_module("ogate", linear(width, width, false));
  igate = register_module("igate", linear(width, heads, true));
  fgate = register_module("fgate", linear(width, heads, true));
  out = register_module("out", linear(width, width, false));
  for (auto* l : {&q, &k, &v, &ogate, &igate, &fgate, &out}) init_normal(*l);
  if (forget_bias_init) {
    torch::NoGradGuard no_grad;
    fgate->bias.copy_(torch::linspace(3.0, 6.0, heads));
  }
  norm_weight = register_parameter("norm_weight", torch::ones({width}));
}

torch::Tensor MLstmLayerImpl::forward(const torch::Tensor& x, bool recurrent) {
  const int64_t B = x.size(0), S = x.size(1);
  const auto heads = [&](const torch::Tensor& t) {
    return t.view({B, S, heads_, -1}).transpose(1, 2);  // {B, NH, S, d_head}
  };
  const auto qh = heads(q(x)), kh = heads(k(x)), vh = heads(v(x));
  const auto ih = soft_cap(igate(x), 15.0).transpose(1, 2);  // {B, NH, S}
  const auto fh = soft_cap(fgate(x), 15.0).transpose(1, 2);
  auto h = recurrent ? mlstm_recurrent(qh, kh, vh, ih, fh) : mlstm_parallel(qh, kh, vh, ih, fh);
  // Multi-head layer norm: each head normalised on its own, then one scale over d.
  h = torch::layer_norm(h, {h.size(-1)}, {}, {}, 1e-6);
  h = h.transpose(1, 2).reshape({B, S, width_}) * norm_weight;
  return out(torch::sigmoid(ogate(x)) * h);
}

int64_t xblock_ffn_size(int64_t width) {
  return 64 * static_cast<int64_t>(std::ceil(2.6667 * double(width) / 64.0));
}

SwiGluImpl::SwiGluImpl(int64_t width) {
  const int64_t hidden = xblock_ffn_size(width);
  gate = register_module("gate", linear(width, hidden, false));
  up = register_module("up", linear(width, hidden, false));
  down = register_module("down", linear(hidden, width, false));
  for (auto* l : {&gate, &up, &down}) init_normal(*l);
}

torch::Tensor SwiGluImpl::forward(const torch::Tensor& x) {
  return down(torch::silu(gate(x)) * up(x));
}

XBlockImpl::XBlockImpl(int64_t width, int64_t heads, bool forget_bias_init) {
  norm_mlstm = register_module("norm_mlstm", RMSNorm(width));
  mlstm = register_module("mlstm", MLstmLayer(width, heads, forget_bias_init));
  norm_ffn = register_module("norm_ffn", RMSNorm(width));
  ffn = register_module("ffn", SwiGlu(width));
}

torch::Tensor XBlockImpl::forward(const torch::Tensor& x, bool recurrent) {
  const auto h = x + mlstm(norm_mlstm(x), recurrent);
  return h + ffn(norm_ffn(h));
}

TransformerBlockImpl::TransformerBlockImpl(int64_t width, int64_t heads, bool causal)
    : heads_(heads), causal_(causal) {
  TORCH_CHECK(width % heads == 0, "Expected heads (", heads, ") to divide the width ", width);
  norm_attn =
      register_module("norm_attn", torch::nn::LayerNorm(torch::nn::LayerNormOptions({width})));
  qkv = register_module("qkv", linear(width, 3 * width, true));
  proj = register_module("proj", linear(width, width, true));
  norm_mlp =
      register_module("norm_mlp", torch::nn::LayerNorm(torch::nn::LayerNormOptions({width})));
  fc1 = register_module("fc1", linear(width, 4 * width, true));
  fc2 = register_module("fc2", linear(4 * width, width, true));
}

torch::Tensor TransformerBlockImpl::forward(const torch::Tensor& x) {
  const int64_t B = x.size(0), S = x.size(1), d = x.size(2);
  const auto parts = qkv(norm_attn(x)).view({B, S, 3, heads_, d / heads_}).permute({2, 0, 3, 1, 4});
  const auto q = parts[0], k = parts[1], v = parts[2];  // {B, heads, S, d_head}
  auto scores = torch::matmul(q, k.transpose(-2, -1)) * (1.0 / std::sqrt(double(d / heads_)));
  if (causal_) {
    const auto mask = torch::ones({S, S}, x.options().dtype(torch::kBool)).triu(1);
    scores = scores.masked_fill(mask, -std::numeric_limits<float>::infinity());
  }
  const auto attn = torch::matmul(torch::softmax(scores, -1), v).transpose(1, 2).reshape({B, S, d});
  const auto h = x + proj(attn);
  return h + fc2(torch::gelu(fc1(norm_mlp(h))));
}

torch::Tensor sinusoidal_embedding(const torch::Tensor& x, int64_t dim) {
  const int64_t half = dim / 2;
  const auto freqs =
      torch::exp(torch::arange(half, x.options()) * (-std::log(10000.0) / double(half)));
  const auto args = x.view({-1, 1}) * freqs.view({1, -1});
  return torch::cat({torch::sin(args), torch::cos(args)}, -1);
}

ScoreNetworkImpl::ScoreNetworkImpl(const BackboneConfig& config, int64_t action_dim,
                                   int64_t horizon, int64_t cond_tokens)
    : config_(config), horizon_(horizon), cond_tokens_(cond_tokens) {
  const int64_t d = config.width;
  sigma_fc1 = register_module("sigma_fc1", linear(d, 2 * d, true));
  sigma_fc2 = register_module("sigma_fc2", linear(2 * d, d, true));
  action_in = register_module("action_in", linear(action_dim, d, true));
  action_out = register_module("action_out", linear(d, action_dim, true));
  positions = register_parameter("positions", torch::randn({1, cond_tokens + horizon, d}) * 0.02);
  blocks = register_module("blocks", torch::nn::ModuleList());
  for (int b = 0; b < config.blocks; ++b) {
    if (config.kind == BackboneKind::kXBlock)
      blocks->push_back(XBlock(d, config.heads, config.forget_bias_init));
    else
      blocks->push_back(TransformerBlock(d, config.heads, /*causal=*/true));
  }
  if (config.kind == BackboneKind::kXBlock)
    final_rms = register_module("final_norm", RMSNorm(d));
  else
    final_ln =
        register_module("final_norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({d})));
}

torch::Tensor ScoreNetworkImpl::forward(const torch::Tensor& x_in, const torch::Tensor& c_noise,
                                        const torch::Tensor& cond, bool recurrent) {
  TORCH_CHECK(x_in.dim() == 3 && x_in.size(1) == horizon_, "Expected x {B, ", horizon_,
              ", A}, got ", x_in.sizes());
  TORCH_CHECK(cond.dim() == 3 && cond.size(1) == cond_tokens_, "Expected cond {B, ", cond_tokens_,
              ", d}, got ", cond.sizes());
  const int64_t B = x_in.size(0);
  const auto sigma_token =
      sigma_fc2(torch::mish(sigma_fc1(sinusoidal_embedding(c_noise, config_.width))))
          .view({B, 1, -1});
  // Observation tokens are shared by the whole batch of noisy chunks when cond has batch 1.
  const auto cond_b = cond.size(0) == B ? cond : cond.expand({B, -1, -1});
  auto h = torch::cat({sigma_token, torch::cat({cond_b, action_in(x_in)}, 1) + positions}, 1);
  for (const auto& block : *blocks) {
    if (auto* xb = block->as<XBlockImpl>())
      h = xb->forward(h, recurrent);
    else
      h = block->as<TransformerBlockImpl>()->forward(h);
  }
  h = final_rms ? final_rms(h) : final_ln(h);
  return action_out(h.slice(1, h.size(1) - horizon_));
}

}  // namespace pmp::train
