// The policy: observation encoders + fusion variant + language + EDM score network behind one
// interface. Training calls loss(batch); sampling runs the encoders once and the score network
// `sampling_steps` times (DDIM) and returns a normalised chunk.
//
//   Policy policy(preset("tiny-pmp"));
//   auto loss = policy->loss(batch);             // inputs and batch.actions normalised
//   policy->eval();
//   torch::Tensor chunk = policy->sample(obs);   // {B, H, A}, normalised
//   normalization.invert("actions", {chunk.data_ptr<float>(), size_t(chunk.numel())});
//
// `normalization` is the datasets::Normalization the reader applied in training (a checkpoint
// carries it: train::LoadedPolicy::normalization). Robot code uses evaluate::PolicyRunner,
// which also builds point maps and normalises raw observations as training did.
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "pmp/train/backbone.hpp"
#include "pmp/train/edm.hpp"
#include "pmp/train/encoders.hpp"
#include "pmp/train/policy_config.hpp"

namespace torch::jit {
struct Module;
}

namespace pmp::train {

/// One batch of observations, keyed like the streaming reader's streams (rgb/<cam> ->
/// rgb[cam]). Image-like tensors may carry the reader's history axis of length 1
/// ({B, 1, H, W, C}); it is dropped. Only what the variant uses needs to be present.
struct Observation {
  std::map<std::string, torch::Tensor> rgb;       ///< {B, H, W, 3} uint8, or float in [0, 1]
  std::map<std::string, torch::Tensor> pointmap;  ///< {B, H, W, 3} float, metres (world frame)
  std::map<std::string, torch::Tensor> depth;     ///< {B, H, W} or {B, H, W, 1} float, metres
  torch::Tensor point_cloud;    ///< {B, N, 3} xyz metres, or {B, N, 6} xyz + rgb in [0, 1]
  torch::Tensor patches;        ///< {B, P, K, >=3}: K neighbours of P centres, xyz first
  torch::Tensor patch_centers;  ///< {B, P, 3} or undefined (patch means are used)
  torch::Tensor state;          ///< {B, state_dim} float (already normalised)
  torch::Tensor object_state;   ///< {B, object_state_dim} float (already normalised)
  torch::Tensor lang_emb;       ///< kStored: {B, language.dim} float
  torch::Tensor lang_id;        ///< kVocabulary: {B} int64 indices into the vocabulary
  torch::Tensor lang_tokens;    ///< kTorchScript: {B, T} int64 token ids, if the module takes ids
  std::vector<std::string> instructions;  ///< kVocabulary / kTorchScript: B instruction strings
};

/// A training batch: observations and the target chunk.
struct Batch {
  Observation observation;
  torch::Tensor actions;         ///< {B, H, A} float, normalised
  torch::Tensor actions_is_pad;  ///< {B, H} bool (true = padding past the episode end) or undefined
};

/// One view and modality: a 2-D encoder and its Linear projection to the backbone width.
class ViewEncoderImpl : public torch::nn::Module {
 public:
  ViewEncoderImpl(const ImageEncoderConfig& config, int64_t in_channels, int64_t cond_dim,
                  int64_t width);
  /// x {B, C, H, W}, cond {B, L} or undefined -> token {B, d}.
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& cond);
  std::shared_ptr<VisionEncoder> encoder;
  torch::nn::Linear proj{nullptr};
};
TORCH_MODULE(ViewEncoder);

/// The policy network. Conditioning tokens, in order: [language, per camera the variant's
/// tokens (Cat: RGB then XYZ) and its object-points token (config.object_points), point-cloud
/// token, state]; the score network prepends the σ token
/// and appends the H action tokens.
class PolicyImpl : public torch::nn::Module {
 public:
  /// Validates and builds the configuration (throws std::invalid_argument on a bad one; loads
  /// the TorchScript text encoder, which throws c10::Error if the file is not a module).
  explicit PolicyImpl(PolicyConfig config);

  const PolicyConfig& config() const { return config_; }
  /// Number of conditioning tokens T.
  int64_t cond_tokens() const { return score_->cond_tokens(); }

  /// The language feature {B, language.dim}, or undefined without language.
  torch::Tensor language_feature(const Observation& obs);
  /// Observation -> conditioning tokens {B, T, d}. Run once per prediction.
  torch::Tensor encode(const Observation& obs);
  /// The preconditioned denoiser D(x; σ) = c_skip x + c_out F(c_in x, c_noise, cond):
  /// x {B, H, A}, sigma {B}, cond {B or 1, T, d} -> {B, H, A}. Counts one network evaluation.
  torch::Tensor denoise(const torch::Tensor& x, const torch::Tensor& sigma,
                        const torch::Tensor& cond);
  /// The EDM training loss (scalar) on a batch with normalised actions; σ from the truncated
  /// log-logistic, padded steps excluded.
  torch::Tensor loss(const Batch& batch, c10::optional<at::Generator> generator = c10::nullopt);
  /// The same loss with the caller's σ {B} and noise {B, H, A} (the trainer draws them per
  /// sample from keyed generators, so a run does not depend on its batching).
  torch::Tensor loss(const Batch& batch, const torch::Tensor& sigma, const torch::Tensor& noise);
  /// The loss's terms (scalars): total = denoising + probe.weight x probe, where probe is the
  /// object-state probe's MSE (normalised units), undefined without a probe or without an
  /// object_state target in the batch.
  struct LossTerms {
    torch::Tensor total, denoising, probe;
  };
  LossTerms loss_terms(const Batch& batch, const torch::Tensor& sigma, const torch::Tensor& noise);
  /// DDIM sampling of a normalised chunk {B, H, A}: encoders once, then `steps` (0 = the
  /// config's sampling_steps) score-network passes. No gradients.
  torch::Tensor sample(const Observation& obs, int steps = 0,
                       c10::optional<at::Generator> generator = c10::nullopt);

  /// The object-state probe's prediction (config().probe): {B, probe.dim} in normalised
  /// units, from the perception tokens of encode(obs). Undefined without a probe. No gradients.
  torch::Tensor probe(const Observation& obs);
  /// The same from tokens encode() already computed (cond {B, T, d}; with probe.points, by the
  /// last encode() call, whose object points it reads), so that a caller who
  /// samples too (sample_from_tokens) runs the encoders once.
  torch::Tensor probe_from_tokens(const torch::Tensor& cond);
  /// config.object_points: every camera's maps over all cameras' points at once -> {B, K, 4}
  /// (world position, workspace-normalised, and spread per map). cond: the language feature
  /// {B, L} (undefined: none; the maps are FiLM-conditioned on it).
  torch::Tensor object_points(const Observation& obs, const torch::Tensor& cond);
  /// config.object_points: each camera's share of the maps, {B, K, H, W} per camera in
  /// config().cameras order (one softmax over all cameras' pixels: the maps of all cameras
  /// sum to 1 together). Empty without object points. No gradients.
  std::vector<torch::Tensor> object_attention(const Observation& obs);
  /// sample() from tokens encode() already computed: cond {B, T, d} -> {B, H, A} normalised.
  /// `temperature` scales the initial noise (sigma_max x temperature; 1: the EDM sampler):
  /// below 1 the deterministic DDIM path starts nearer the distribution's centre, so samples
  /// spread less.
  torch::Tensor sample_from_tokens(const torch::Tensor& cond, int steps = 0,
                                   c10::optional<at::Generator> generator = c10::nullopt,
                                   double temperature = 1.0);

  /// Score-network passes since construction (each denoise() call adds one).
  int64_t network_evaluations() const { return evaluations_; }
  /// encode() calls since construction (sample() adds exactly one).
  int64_t encoder_evaluations() const { return encodings_; }
  /// Trainable parameters by component.
  ParameterCounts parameter_counts() const;
  /// Random inputs of the shapes this policy reads (images at the configured sizes, a cloud
  /// of `points` points, `patches` patches of `patch_size` points), for tests and benchmarks.
  Observation example_observation(int64_t batch, int64_t points = 1024, int64_t patches = 256,
                                  int64_t patch_size = 32) const;

  ScoreNetwork score_network() const { return score_; }
  /// The per-view image encoders by input, "rgb/<cam>", "pointmap/<cam>", "depth/<cam>" or
  /// "rgbxyz/<cam>" (PMP-6ch), in token order.
  std::vector<std::pair<std::string, std::shared_ptr<VisionEncoder>>> view_encoders() const;

 private:
  torch::Tensor view_tokens(const Observation& obs, const CameraConfig& cam, size_t index,
                            const torch::Tensor& cond, std::vector<torch::Tensor>& tokens);

  /// Per camera the object-point maps' logits {B, K, H, W}; `points` (if given) gets each
  /// camera's points {B, H·W, 3}.
  std::vector<torch::Tensor> object_logits(const Observation& obs, const torch::Tensor& cond,
                                           std::vector<torch::Tensor>* points);
  PolicyConfig config_;
  std::vector<ViewEncoder> rgb_, xyz_, depth_, rgbxyz_;  // per camera, as the variant needs
  torch::nn::ModuleList fusion_{nullptr};                // PMP-Attn
  torch::Tensor fusion_cls_, fusion_modality_;           // PMP-Attn {1,1,d}, {1,2,d}
  // object_points: per camera the maps' conv net; one token for all cameras.
  std::vector<ObjectPoints> objects_;
  torch::nn::Linear objects_proj_{nullptr};
  // The object points {B, K, 4} of the last encode(): probe.points reads them, so
  // probe_from_tokens(cond) needs the encode() that made cond to be the last one.
  torch::Tensor last_object_points_;
  // probe.points, per supervised coordinate: the object-state index, the flattened {J, 3}
  // object-point coordinate it reads, and the fixed affine between them (buffers).
  torch::Tensor probe_point_index_, probe_point_source_, probe_point_scale_, probe_point_offset_;
  PointNetEncoder pointnet_{nullptr};
  PointPatchEncoder pointpatch_{nullptr};
  torch::nn::Linear state_proj_{nullptr}, object_state_proj_{nullptr}, lang_proj_{nullptr};
  torch::nn::Embedding lang_vocab_{nullptr};
  std::map<std::string, int64_t> vocab_index_;
  std::shared_ptr<torch::jit::Module> text_encoder_;
  std::map<std::string, torch::Tensor> text_cache_;  // instruction -> {dim}, TorchScript only
  // cond {B, T, d} -> {B, probe.dim}: the head reads the first perception_tokens_ tokens.
  torch::Tensor probe_head(const torch::Tensor& cond);

  ScoreNetwork score_{nullptr};
  torch::nn::Sequential probe_{nullptr};
  int64_t perception_tokens_ = 0;  // language + camera / point tokens, before the state tokens
  int64_t evaluations_ = 0;
  int64_t encodings_ = 0;
};
TORCH_MODULE(Policy);

/// What load_state_dict_file copied.
struct LoadReport {
  std::vector<std::string> loaded;      ///< parameter/buffer names filled
  std::vector<std::string> missing;     ///< module names without an entry in the file
  std::vector<std::string> unexpected;  ///< file entries without a module name
};

/// Copies a state dict saved from PyTorch with `torch.save(model.state_dict(), path)` (the
/// default zip format) into `module`'s parameters and buffers of the same names, after
/// stripping `strip_prefix` from the file's keys and prepending `add_prefix`. Shapes must match
/// (std::invalid_argument naming the key otherwise). Recipe for a torchvision ResNet-50 into
/// the first RGB encoder of a policy:
///   python: torch.save(torchvision.models.resnet50(weights=...).state_dict(), "r50.pt")
///   C++:    load_state_dict_file(*policy, "r50.pt", "", "enc_rgb_0.encoder.")
/// (the classifier's fc.* keys are reported as unexpected).
LoadReport load_state_dict_file(torch::nn::Module& module, const std::string& path,
                                const std::string& strip_prefix = "",
                                const std::string& add_prefix = "");

}  // namespace pmp::train
