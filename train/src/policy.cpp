// The policy (policy.hpp): encoders per variant, language, score network, EDM loss and DDIM.
#include "pmp/train/policy.hpp"

#include <ATen/Parallel.h>
#include <dlfcn.h>
#include <malloc.h>
#include <torch/script.h>

#include <fstream>
#include <iterator>
#include <stdexcept>

#include "pmp/train/runtime.hpp"

namespace pmp::train {

namespace {

// OpenBLAS's thread control, looked up in whatever BLAS LibTorch loaded through libblas.so.3.
// pmp does not link OpenBLAS itself: linking `-lopenblas` pulls in the pthread build beside
// the OpenMP build that the alternatives system gives LibTorch, and the symbol interposition
// then sends every sgemm to the pthread build, which is ~1.3x slower for training and keeps
// its own spinning pool. Null when the BLAS is not OpenBLAS (e.g. the reference BLAS).
using BlasSetThreads = void (*)(int);
using BlasGetThreads = int (*)();
BlasSetThreads blas_set_threads_fn() {
  static auto fn =
      reinterpret_cast<BlasSetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads"));
  return fn;
}
BlasGetThreads blas_get_threads_fn() {
  static auto fn =
      reinterpret_cast<BlasGetThreads>(dlsym(RTLD_DEFAULT, "openblas_get_num_threads"));
  return fn;
}

}  // namespace

void tune_allocator_for_training() {
  static const bool done = [] {
    // The largest mmap threshold glibc accepts on 64-bit is 32 MiB; bigger blocks stay mmapped.
    mallopt(M_MMAP_THRESHOLD, 32 << 20);
    mallopt(M_TRIM_THRESHOLD, 1 << 30);
    mallopt(M_TOP_PAD, 64 << 20);
    return true;
  }();
  (void)done;
}

void set_num_threads(int n) {
  TORCH_CHECK(n >= 1, "Expected at least one thread, got ", n);
  at::set_num_threads(n);
  set_blas_num_threads(n);
}

int blas_num_threads() {
  auto fn = blas_get_threads_fn();
  return fn != nullptr ? fn() : at::get_num_threads();
}

void set_blas_num_threads(int n) {
  TORCH_CHECK(n >= 1, "Expected at least one thread, got ", n);
  if (auto fn = blas_set_threads_fn()) fn(n);
}

namespace {

namespace nn = torch::nn;

// Drops the reader's history axis of length 1: {B, 1, ...} -> {B, ...}.
torch::Tensor drop_history(const torch::Tensor& t, int64_t plain_dims) {
  if (t.dim() == plain_dims + 1 && t.size(1) == 1) return t.squeeze(1);
  return t;
}

const torch::Tensor& need(const std::map<std::string, torch::Tensor>& m, const std::string& cam,
                          const char* kind) {
  const auto it = m.find(cam);
  TORCH_CHECK(it != m.end() && it->second.defined(), "Expected observation ", kind, "/", cam,
              " for this policy variant");
  return it->second;
}

// {B, H, W, C} uint8 or float -> {B, C, H, W} float.
torch::Tensor channels_first(const torch::Tensor& t, const char* what) {
  TORCH_CHECK(t.dim() == 4, "Expected ", what, " {B, H, W, C}, got ", t.sizes());
  return t.permute({0, 3, 1, 2}).to(torch::kFloat32);
}

// RGB in [0, 1] standardised with the ImageNet statistics (what pretrained encoders expect).
torch::Tensor rgb_input(const torch::Tensor& raw) {
  auto t = drop_history(raw, 4);
  const bool bytes = t.scalar_type() == torch::kUInt8;
  auto x = channels_first(t, "rgb");
  if (bytes) x = x / 255.0;
  const auto mean = torch::tensor({0.485f, 0.456f, 0.406f}).view({1, 3, 1, 1});
  const auto std = torch::tensor({0.229f, 0.224f, 0.225f}).view({1, 3, 1, 1});
  return (x - mean.to(x.device())) / std.to(x.device());
}

torch::Tensor xyz_input(const torch::Tensor& raw) {
  return channels_first(drop_history(raw, 4), "pointmap");
}

// Depth {B, H, W} or {B, H, W, 1}, either with the reader's history axis ({B, 1, H, W},
// {B, 1, H, W, 1}) -> {B, 1, H, W}.
torch::Tensor depth_input(const torch::Tensor& raw) {
  auto t = raw.dim() == 5 || (raw.dim() == 4 && raw.size(-1) != 1) ? raw.squeeze(1) : raw;
  TORCH_CHECK(t.dim() == 3 || (t.dim() == 4 && t.size(-1) == 1),
              "Expected depth {B, H, W} or {B, H, W, 1}, got ", raw.sizes());
  if (t.dim() == 3) t = t.unsqueeze(-1);
  return channels_first(t, "depth");
}

}  // namespace

// ---------------------------------------------------------------------------- ViewEncoder

ViewEncoderImpl::ViewEncoderImpl(const ImageEncoderConfig& config, int64_t in_channels,
                                 int64_t cond_dim, int64_t width) {
  encoder = register_module("encoder", make_vision_encoder(config, in_channels, cond_dim));
  proj = register_module("proj", nn::Linear(encoder->out_dim(), width));
}

torch::Tensor ViewEncoderImpl::forward(const torch::Tensor& x, const torch::Tensor& cond) {
  return proj(encoder->forward(x, cond));
}

// --------------------------------------------------------------------------------- Policy

PolicyImpl::PolicyImpl(PolicyConfig config) : config_(std::move(config)) {
  validate(config_);
  const int64_t d = config_.backbone.width;
  const auto& lang = config_.language;
  const bool has_lang = lang.source != LanguageSource::kNone;
  const int64_t film_dim = has_lang && config_.encoder.film ? lang.dim : 0;
  int64_t tokens = 0;

  if (has_lang) {
    lang_proj_ = register_module("lang_proj", nn::Linear(lang.dim, d));
    ++tokens;
  }
  if (lang.source == LanguageSource::kVocabulary) {
    lang_vocab_ =
        register_module("lang_vocab", nn::Embedding(int64_t(lang.vocabulary.size()), lang.dim));
    for (size_t i = 0; i < lang.vocabulary.size(); ++i)
      vocab_index_[lang.vocabulary[i]] = int64_t(i);
  } else if (lang.source == LanguageSource::kTorchScript) {
    text_encoder_ = std::make_shared<torch::jit::Module>(torch::jit::load(lang.torchscript_path));
    text_encoder_->eval();
  }

  const auto v = config_.variant;
  for (size_t c = 0; c < config_.cameras.size() && uses_images(v); ++c) {
    const std::string cam = std::to_string(c);
    const auto add = [&](std::vector<ViewEncoder>& list, const char* kind, int64_t channels) {
      ImageEncoderConfig enc = config_.encoder;
      // Expected input values are world positions only for point maps.
      enc.keypoint_xyz = enc.keypoint_xyz && std::string(kind) == "xyz";
      list.push_back(register_module(std::string("enc_") + kind + "_" + cam,
                                     ViewEncoder(enc, channels, film_dim, d)));
    };
    const bool rgb = v == Variant::kRgb || v == Variant::kPmpAdd || v == Variant::kPmpCat ||
                     v == Variant::kPmpAttn;
    const bool xyz = v == Variant::kPmpXyz || v == Variant::kPmpAdd || v == Variant::kPmpCat ||
                     v == Variant::kPmpAttn;
    if (rgb) add(rgb_, "rgb", 3);
    if (xyz) add(xyz_, "xyz", 3);
    if (v == Variant::kDepth) add(depth_, "depth", 1);
    if (v == Variant::kPmp6ch) add(rgbxyz_, "rgbxyz", 6);
    tokens += v == Variant::kPmpCat ? 2 : 1;
    if (config_.object_points.keypoints > 0) {
      const auto& op = config_.object_points;
      const int64_t in = 3 + (reads_rgb(v) ? 3 : 0);
      objects_.push_back(register_module(
          "objects_" + cam, ObjectPoints(in, op.width, op.layers, op.keypoints, film_dim)));
    }
  }
  if (!objects_.empty()) {  // one token: the maps attend over every camera's points at once
    objects_proj_ =
        register_module("objects_proj", nn::Linear(4 * config_.object_points.keypoints, d));
    ++tokens;
  }
  if (v == Variant::kPmpAttn) {
    fusion_ = register_module("fusion", nn::ModuleList());
    for (int l = 0; l < config_.fusion_layers; ++l)
      fusion_->push_back(TransformerBlock(d, config_.backbone.heads, /*causal=*/false));
    fusion_cls_ = register_parameter("fusion_cls", torch::randn({1, 1, d}) * 0.02);
    fusion_modality_ = register_parameter("fusion_modality", torch::randn({1, 2, d}) * 0.02);
  }
  if (v == Variant::kPointNetXyz || v == Variant::kPointNetColor) {
    pointnet_ = register_module("pointnet", PointNetEncoder(v == Variant::kPointNetXyz ? 3 : 6, d));
    ++tokens;
  }
  if (v == Variant::kPointPatch) {
    pointpatch_ = register_module("pointpatch", PointPatchEncoder(3, d, config_.points.patch_layers,
                                                                  config_.points.patch_heads));
    ++tokens;
  }
  perception_tokens_ = tokens;
  if (config_.state_dim > 0) {
    state_proj_ = register_module("state_proj", nn::Linear(config_.state_dim, d));
    ++tokens;
  }
  if (config_.object_state_dim > 0) {
    object_state_proj_ =
        register_module("object_state_proj", nn::Linear(config_.object_state_dim, d));
    ++tokens;
  } else if (config_.probe.feed && config_.probe.weight > 0 && config_.probe.dim > 0) {
    // The probe's estimate takes the true object state's place as a token.
    object_state_proj_ = register_module("object_state_proj", nn::Linear(config_.probe.dim, d));
    ++tokens;
  }
  score_ = register_module(
      "score", ScoreNetwork(config_.backbone, config_.action_dim, config_.horizon, tokens));
  if (config_.probe.weight > 0) {
    if (config_.probe.dim <= 0)
      throw std::invalid_argument(
          "policy config: probe.dim: the probe needs the object-state size");
    if (perception_tokens_ == 0)
      throw std::invalid_argument(
          "policy config: probe: the policy has no language or perception tokens to probe");
    probe_ =
        register_module("probe", nn::Sequential(nn::Linear(perception_tokens_ * d, 256), nn::GELU(),
                                                nn::Linear(256, config_.probe.dim)));
    if (!config_.probe.points.empty()) {
      // validate() checked the indices against probe.dim and the object points' count.
      std::vector<int64_t> index, source;  // object-state index <- flattened {J, 3} coordinate
      for (const auto& c : probe_point_coordinates(config_.probe)) {
        index.push_back(c.index);
        source.push_back(int64_t(3 * c.point + c.axis));
      }
      const auto n = int64_t(index.size());
      probe_point_index_ = torch::tensor(index, torch::kInt64);
      probe_point_source_ = torch::tensor(source, torch::kInt64);
      const auto& scale = config_.probe.point_scale;
      const auto& offset = config_.probe.point_offset;
      // Buffers: they move with the module to its device.
      probe_point_scale_ = register_buffer(
          "probe_point_scale", scale.empty()
                                   ? torch::ones({n})
                                   : torch::tensor(scale, torch::kFloat64).to(torch::kFloat32));
      probe_point_offset_ = register_buffer(
          "probe_point_offset", offset.empty()
                                    ? torch::zeros({n})
                                    : torch::tensor(offset, torch::kFloat64).to(torch::kFloat32));
    }
  }
}

torch::Tensor PolicyImpl::probe_head(const torch::Tensor& cond) {
  auto x = cond.slice(1, 0, perception_tokens_).flatten(1);
  auto out = probe_->forward(config_.probe.detach ? x.detach() : x);
  if (config_.probe.points.empty()) return out;
  // The positions come from the object points alone, through a fixed affine (the units of
  // the point maps as they enter -> the normalised object state): nothing learnt between
  // the attention and the target, so only finding the object fits it.
  TORCH_CHECK(last_object_points_.defined() && last_object_points_.size(0) == cond.size(0),
              "probe.points: the object points of this observation were not computed");
  const int64_t j = int64_t(config_.probe.points.size());
  auto kp = last_object_points_.slice(1, 0, j).slice(2, 0, 3).flatten(1);  // {B, 3J}
  if (config_.probe.detach) kp = kp.detach();
  const auto picked = kp.index_select(1, probe_point_source_.to(kp.device()));
  return out.index_copy(1, probe_point_index_.to(out.device()),
                        picked * probe_point_scale_ + probe_point_offset_);
}

torch::Tensor PolicyImpl::probe(const Observation& obs) {
  if (!probe_) return {};
  torch::NoGradGuard no_grad;
  return probe_head(encode(obs));
}

torch::Tensor PolicyImpl::probe_from_tokens(const torch::Tensor& cond) {
  if (!probe_) return {};
  torch::NoGradGuard no_grad;
  return probe_head(cond);
}

torch::Tensor PolicyImpl::language_feature(const Observation& obs) {
  const auto& lang = config_.language;
  switch (lang.source) {
    case LanguageSource::kStored: {
      TORCH_CHECK(obs.lang_emb.defined(), "Expected observation lang_emb {B, ", lang.dim, "}");
      auto e = drop_history(obs.lang_emb, 2).to(torch::kFloat32);
      TORCH_CHECK(e.dim() == 2 && e.size(1) == lang.dim, "Expected lang_emb {B, ", lang.dim,
                  "}, got ", obs.lang_emb.sizes());
      return e;
    }
    case LanguageSource::kVocabulary: {
      torch::Tensor ids = obs.lang_id;
      if (!ids.defined()) {
        TORCH_CHECK(!obs.instructions.empty(), "Expected observation lang_id or instructions");
        std::vector<int64_t> v;
        for (const auto& s : obs.instructions) {
          const auto it = vocab_index_.find(s);
          TORCH_CHECK(it != vocab_index_.end(), "Instruction \"", s,
                      "\" is not in the policy's vocabulary");
          v.push_back(it->second);
        }
        ids = torch::tensor(v, torch::kInt64);
      }
      return lang_vocab_(ids.view({-1}).to(torch::kInt64).to(lang_proj_->weight.device()));
    }
    case LanguageSource::kTorchScript: {
      torch::NoGradGuard no_grad;  // the text encoder is frozen
      torch::Tensor e;
      if (!obs.instructions.empty()) {
        std::vector<torch::Tensor> rows;
        for (const auto& s : obs.instructions) {
          auto it = text_cache_.find(s);
          if (it == text_cache_.end()) {
            c10::List<std::string> one;
            one.push_back(s);
            const auto out = text_encoder_->forward({one}).toTensor();
            TORCH_CHECK(out.dim() == 2 && out.size(0) == 1 && out.size(1) == lang.dim,
                        "Expected the text encoder to return {1, ", lang.dim, "}, got ",
                        out.sizes());
            it = text_cache_.emplace(s, out[0].to(torch::kFloat32)).first;
          }
          rows.push_back(it->second);
        }
        e = torch::stack(rows);
      } else {
        TORCH_CHECK(obs.lang_tokens.defined(), "Expected observation instructions or lang_tokens");
        e = text_encoder_->forward({obs.lang_tokens}).toTensor().to(torch::kFloat32);
      }
      TORCH_CHECK(e.dim() == 2 && e.size(1) == lang.dim, "Expected the text encoder to return {B, ",
                  lang.dim, "}, got ", e.sizes());
      return e.to(lang_proj_->weight.device());
    }
    default:
      return {};
  }
}

torch::Tensor PolicyImpl::view_tokens(const Observation& obs, const CameraConfig& cam, size_t index,
                                      const torch::Tensor& cond,
                                      std::vector<torch::Tensor>& tokens) {
  const auto film = config_.encoder.film ? cond : torch::Tensor();
  switch (config_.variant) {
    case Variant::kRgb:
      tokens.push_back(rgb_[index](rgb_input(need(obs.rgb, cam.name, "rgb")), film));
      break;
    case Variant::kDepth:
      tokens.push_back(depth_[index](depth_input(need(obs.depth, cam.name, "depth")), film));
      break;
    case Variant::kPmpXyz:
      tokens.push_back(xyz_[index](xyz_input(need(obs.pointmap, cam.name, "pointmap")), film));
      break;
    case Variant::kPmp6ch: {
      const auto x = torch::cat({xyz_input(need(obs.pointmap, cam.name, "pointmap")),
                                 rgb_input(need(obs.rgb, cam.name, "rgb"))},
                                1);
      tokens.push_back(rgbxyz_[index](x, film));
      break;
    }
    default: {
      const auto r = rgb_[index](rgb_input(need(obs.rgb, cam.name, "rgb")), film);
      const auto p = xyz_[index](xyz_input(need(obs.pointmap, cam.name, "pointmap")), film);
      if (config_.variant == Variant::kPmpAdd) {
        tokens.push_back(r + p);
      } else if (config_.variant == Variant::kPmpCat) {
        tokens.push_back(r);
        tokens.push_back(p);
      } else {  // PMP-Attn: [class, RGB, XYZ] through the fusion transformer, class token out
        auto h = torch::cat(
            {fusion_cls_.expand({r.size(0), 1, -1}), torch::stack({r, p}, 1) + fusion_modality_},
            1);
        for (const auto& b : *fusion_) h = b->as<TransformerBlockImpl>()->forward(h);
        tokens.push_back(h.select(1, 0));
      }
    }
  }
  return tokens.back();
}

std::vector<torch::Tensor> PolicyImpl::object_logits(const Observation& obs,
                                                     const torch::Tensor& cond,
                                                     std::vector<torch::Tensor>* points) {
  const auto film = config_.encoder.film ? cond : torch::Tensor();
  std::vector<torch::Tensor> logits;
  for (size_t c = 0; c < objects_.size(); ++c) {
    const auto& cam = config_.cameras[c];
    const auto xyz = xyz_input(need(obs.pointmap, cam.name, "pointmap"));  // {B, 3, H, W}
    const auto features = reads_rgb(config_.variant)
                              ? torch::cat({xyz, rgb_input(need(obs.rgb, cam.name, "rgb"))}, 1)
                              : xyz;
    logits.push_back(
        objects_[c]->logits(features, film).view({xyz.size(0), -1, xyz.size(2), xyz.size(3)}));
    if (points) points->push_back(xyz.flatten(2).transpose(1, 2));
  }
  return logits;
}

torch::Tensor PolicyImpl::object_points(const Observation& obs, const torch::Tensor& cond) {
  std::vector<torch::Tensor> points;
  auto logits = object_logits(obs, cond, &points);
  for (auto& l : logits) l = l.flatten(2);
  return pool_points(torch::cat(logits, 2), torch::cat(points, 1));
}

std::vector<torch::Tensor> PolicyImpl::object_attention(const Observation& obs) {
  if (objects_.empty()) return {};
  torch::NoGradGuard no_grad;
  const auto logits = object_logits(obs, language_feature(obs), nullptr);
  std::vector<torch::Tensor> flat;
  for (const auto& l : logits) flat.push_back(l.flatten(2));
  const auto maps = torch::cat(flat, 2).softmax(-1);  // one softmax over every camera
  std::vector<torch::Tensor> out;
  int64_t at = 0;
  for (const auto& l : logits) {
    const int64_t n = l.size(2) * l.size(3);
    out.push_back(maps.slice(2, at, at + n).view(l.sizes()));
    at += n;
  }
  return out;
}

torch::Tensor PolicyImpl::encode(const Observation& obs) {
  ++encodings_;
  std::vector<torch::Tensor> tokens;
  const auto lang = language_feature(obs);
  if (lang.defined()) tokens.push_back(lang_proj_(lang));
  if (uses_images(config_.variant)) {
    for (size_t c = 0; c < config_.cameras.size(); ++c)
      view_tokens(obs, config_.cameras[c], c, lang, tokens);
    if (!objects_.empty()) {
      last_object_points_ = object_points(obs, lang);
      tokens.push_back(objects_proj_(last_object_points_.flatten(1)));
    }
  } else if (pointnet_) {
    TORCH_CHECK(obs.point_cloud.defined(), "Expected observation point_cloud {B, N, 3 or 6}");
    auto pc = drop_history(obs.point_cloud, 3).to(torch::kFloat32);
    const int64_t channels = config_.variant == Variant::kPointNetXyz ? 3 : 6;
    TORCH_CHECK(pc.dim() == 3 && pc.size(-1) >= channels, "Expected point_cloud {B, N, ", channels,
                "}, got ", pc.sizes());
    tokens.push_back(pointnet_(pc.slice(-1, 0, channels)));
  } else if (pointpatch_) {
    TORCH_CHECK(obs.patches.defined(), "Expected observation patches {B, P, K, 3}");
    const auto patches = drop_history(obs.patches, 4).to(torch::kFloat32).slice(-1, 0, 3);
    const auto centers = obs.patch_centers.defined()
                             ? drop_history(obs.patch_centers, 3).to(torch::kFloat32)
                             : torch::Tensor();
    tokens.push_back(pointpatch_(patches, centers));
  }
  if (state_proj_) {
    TORCH_CHECK(obs.state.defined(), "Expected observation state {B, ", config_.state_dim, "}");
    tokens.push_back(state_proj_(drop_history(obs.state, 2).to(torch::kFloat32)));
  }
  if (object_state_proj_ && config_.object_state_dim == 0) {
    // probe.feed: the estimate from the perception tokens, detached so that the action loss
    // does not pull the estimate away from the object state the probe is trained on.
    const auto estimate = probe_head(torch::stack(tokens, 1)).detach();
    tokens.push_back(object_state_proj_(estimate));
  } else if (object_state_proj_) {
    TORCH_CHECK(obs.object_state.defined(), "Expected observation object_state {B, ",
                config_.object_state_dim, "}");
    tokens.push_back(object_state_proj_(drop_history(obs.object_state, 2).to(torch::kFloat32)));
  }
  return torch::stack(tokens, 1);
}

torch::Tensor PolicyImpl::denoise(const torch::Tensor& x, const torch::Tensor& sigma,
                                  const torch::Tensor& cond) {
  ++evaluations_;
  const auto c = edm_scalings(sigma.view({-1, 1, 1}), config_.edm.sigma_data);
  return c.c_skip * x + c.c_out * score_(c.c_in * x, c.c_noise.view({-1}), cond);
}

torch::Tensor PolicyImpl::loss(const Batch& batch, c10::optional<at::Generator> generator) {
  const auto& a = batch.actions;
  TORCH_CHECK(a.dim() == 3, "Expected actions {B, H, A}, got ", a.sizes());
  const auto sigma = sample_training_sigma(a.size(0), config_.edm, generator);
  const auto noise = torch::randn(a.sizes(), generator, a.options());
  return loss(batch, sigma, noise);
}

torch::Tensor PolicyImpl::loss(const Batch& batch, const torch::Tensor& sigma,
                               const torch::Tensor& noise) {
  return loss_terms(batch, sigma, noise).total;
}

PolicyImpl::LossTerms PolicyImpl::loss_terms(const Batch& batch, const torch::Tensor& sigma,
                                             const torch::Tensor& noise) {
  const auto& a = batch.actions;
  TORCH_CHECK(a.dim() == 3 && a.size(1) == config_.horizon && a.size(2) == config_.action_dim,
              "Expected actions {B, ", config_.horizon, ", ", config_.action_dim, "}, got ",
              a.sizes());
  const auto cond = encode(batch.observation);
  const auto network = [&](const torch::Tensor& x_in, const torch::Tensor& c_noise) {
    ++evaluations_;
    return score_(x_in, c_noise, cond);
  };
  LossTerms terms;
  terms.denoising = edm_loss(network, a, sigma.to(a.device()), noise.to(a.device()),
                             batch.actions_is_pad, config_.edm.sigma_data);
  terms.total = terms.denoising;
  const auto& target = batch.observation.object_state;
  if (probe_ && target.defined()) {
    const auto t = drop_history(target, 2).to(torch::kFloat32);
    TORCH_CHECK(t.dim() == 2 && t.size(1) == config_.probe.dim, "Expected the probe's target {B, ",
                config_.probe.dim, "}, got ", target.sizes());
    terms.probe = (probe_head(cond) - t).pow(2).mean();
    terms.total = terms.total + config_.probe.weight * terms.probe;
  }
  return terms;
}

torch::Tensor PolicyImpl::sample(const Observation& obs, int steps,
                                 c10::optional<at::Generator> generator) {
  torch::NoGradGuard no_grad;
  return sample_from_tokens(encode(obs), steps, generator);  // encoded once for every step
}

torch::Tensor PolicyImpl::sample_from_tokens(const torch::Tensor& cond, int steps,
                                             c10::optional<at::Generator> generator,
                                             double temperature) {
  torch::NoGradGuard no_grad;
  const auto sigmas =
      exponential_schedule(steps > 0 ? steps : config_.edm.sampling_steps, config_.edm);
  const auto x =
      torch::randn({cond.size(0), config_.horizon, config_.action_dim}, generator, cond.options()) *
      (sigmas[0].item<double>() * temperature);
  return ddim_sample(
      [&](const torch::Tensor& xi, const torch::Tensor& sigma) { return denoise(xi, sigma, cond); },
      x, sigmas);
}

std::vector<std::pair<std::string, std::shared_ptr<VisionEncoder>>> PolicyImpl::view_encoders()
    const {
  std::vector<std::pair<std::string, std::shared_ptr<VisionEncoder>>> out;
  for (size_t c = 0; c < config_.cameras.size(); ++c) {
    const std::string& cam = config_.cameras[c].name;
    if (c < rgb_.size()) out.emplace_back("rgb/" + cam, rgb_[c]->encoder);
    if (c < xyz_.size()) out.emplace_back("pointmap/" + cam, xyz_[c]->encoder);
    if (c < depth_.size()) out.emplace_back("depth/" + cam, depth_[c]->encoder);
    if (c < rgbxyz_.size()) out.emplace_back("rgbxyz/" + cam, rgbxyz_[c]->encoder);
  }
  return out;
}

ParameterCounts PolicyImpl::parameter_counts() const {
  ParameterCounts c;
  for (const auto& p : named_parameters()) {
    if (!p.value().requires_grad()) continue;
    const int64_t n = p.value().numel();
    const auto& k = p.key();
    if (k.rfind("score.", 0) == 0)
      c.backbone += n;
    else if (k.rfind("lang_", 0) == 0)
      c.language += n;
    else
      c.encoders += n;
    c.total += n;
  }
  return c;
}

Observation PolicyImpl::example_observation(int64_t batch, int64_t points, int64_t patches,
                                            int64_t patch_size) const {
  Observation o;
  const auto v = config_.variant;
  for (const auto& cam : config_.cameras) {
    if (!uses_images(v)) break;
    if (v != Variant::kPmpXyz && v != Variant::kDepth)
      o.rgb[cam.name] = torch::randint(0, 256, {batch, cam.height, cam.width, 3}, torch::kUInt8);
    if (v != Variant::kRgb && v != Variant::kDepth)
      o.pointmap[cam.name] = torch::randn({batch, cam.height, cam.width, 3});
    if (v == Variant::kDepth) o.depth[cam.name] = torch::rand({batch, cam.height, cam.width}) * 2;
  }
  if (v == Variant::kPointNetXyz || v == Variant::kPointNetColor)
    o.point_cloud =
        torch::cat({torch::randn({batch, points, 3}), torch::rand({batch, points, 3})}, -1);
  if (v == Variant::kPointPatch) o.patches = torch::randn({batch, patches, patch_size, 3});
  if (config_.state_dim > 0) o.state = torch::randn({batch, config_.state_dim});
  if (config_.object_state_dim > 0)
    o.object_state = torch::randn({batch, config_.object_state_dim});
  switch (config_.language.source) {
    case LanguageSource::kStored:
      o.lang_emb = torch::randn({batch, config_.language.dim});
      break;
    case LanguageSource::kVocabulary:
      o.lang_id =
          torch::randint(0, int64_t(config_.language.vocabulary.size()), {batch}, torch::kInt64);
      break;
    case LanguageSource::kTorchScript:
      o.instructions.assign(size_t(batch), "pick up the red block");
      break;
    default:
      break;
  }
  return o;
}

ParameterCounts count_parameters(const PolicyConfig& config) {
  PolicyConfig c = config;
  // The count does not depend on the text encoder, which is frozen and not part of the policy.
  if (c.language.source == LanguageSource::kTorchScript)
    c.language.source = LanguageSource::kStored;
  return Policy(c)->parameter_counts();
}

// ------------------------------------------------------------------------ weight loading

LoadReport load_state_dict_file(torch::nn::Module& module, const std::string& path,
                                const std::string& strip_prefix, const std::string& add_prefix) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::invalid_argument("cannot open state dict " + path);
  const std::vector<char> bytes((std::istreambuf_iterator<char>(in)),
                                std::istreambuf_iterator<char>());
  const auto value = torch::pickle_load(bytes);
  if (!value.isGenericDict())
    throw std::invalid_argument(path + ": expected a dict of tensors (torch.save(state_dict()))");
  std::map<std::string, torch::Tensor> file;
  for (const auto& e : value.toGenericDict()) {
    if (!e.key().isString() || !e.value().isTensor()) continue;
    std::string k = e.key().toStringRef();
    if (k.rfind(strip_prefix, 0) != 0) continue;
    file[add_prefix + k.substr(strip_prefix.size())] = e.value().toTensor();
  }
  LoadReport report;
  torch::NoGradGuard no_grad;
  std::map<std::string, bool> used;
  const auto copy = [&](const std::string& name, torch::Tensor& target) {
    const auto it = file.find(name);
    if (it == file.end()) {
      if (name.rfind(add_prefix, 0) == 0) report.missing.push_back(name);
      return;
    }
    if (it->second.sizes() != target.sizes())
      throw std::invalid_argument(path + ": " + name + " has shape " +
                                  c10::str(it->second.sizes()) + ", the module expects " +
                                  c10::str(target.sizes()));
    target.copy_(it->second);
    report.loaded.push_back(name);
    used[name] = true;
  };
  for (auto& p : module.named_parameters()) copy(p.key(), p.value());
  for (auto& b : module.named_buffers()) copy(b.key(), b.value());
  for (const auto& [k, t] : file)
    if (!used.count(k)) report.unexpected.push_back(k);
  return report;
}

}  // namespace pmp::train
