// Observation encoders (MODEL.md §2): FiLM-ResNet-18/34/50 and ConvNeXt-V2 for images and
// point maps, the DP3 PointNet and the PointPatch encoder for point clouds. Each gives one
// global feature per input; the policy projects it to the backbone width.
//
// Module names of the ResNets follow torchvision (conv1, bn1, layer1.0.conv1, ...,
// layerN.M.downsample.0/1) so that a torchvision state dict loads with load_state_dict_file.
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <string>

#include "pmp/train/backbone.hpp"
#include "pmp/train/policy_config.hpp"

namespace pmp::train {

/// An image-like encoder: x {B, C, H, W} float, cond {B, L} (language feature; undefined = no
/// FiLM) -> {B, out_dim()}.
class VisionEncoder : public torch::nn::Module {
 public:
  virtual torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& cond) = 0;
  virtual int64_t out_dim() const = 0;

  /// Saliency (train/explain.hpp): when true, forward() keeps each stage's output
  /// {B, C_s, h_s, w_s} in stage_features, with its gradient retained.
  bool keep_features = false;
  std::vector<torch::Tensor> stage_features;

 protected:
  /// Called with each stage's output during forward().
  void keep(const torch::Tensor& h) {
    if (!keep_features) return;
    if (h.requires_grad()) h.retain_grad();
    stage_features.push_back(h);
  }
};

/// FiLM after a stage: x ← (1 + γ(c))·x + β(c), γ and β one zero-initialised Linear(L, 2C), so
/// an encoder starts as its unconditioned self.
class FilmImpl : public torch::nn::Module {
 public:
  FilmImpl(int64_t cond_dim, int64_t channels);
  /// x {B, C, H, W} (or {B, H, W, C} with channels_last), cond {B, L}.
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& cond);
  torch::nn::Linear proj{nullptr};
};
TORCH_MODULE(Film);

/// Spatial softmax: x {B, C, H, W} -> 1x1 conv to K maps -> softmax over the H·W positions ->
/// the expected (x, y) of each map, pixel centres spanning [-1, 1] -> {B, 2K} as
/// (x_1, y_1, ..., x_K, y_K).
class SpatialSoftmaxImpl : public torch::nn::Module {
 public:
  SpatialSoftmaxImpl(int64_t channels, int64_t keypoints);
  /// values {B, V, H', W'} (optional): also the expectation of `values`, average-pooled to the
  /// feature map's size, under each map -> {B, 2K + V·K} as (x, y per keypoint, then V values
  /// per keypoint).
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& values = {});
  torch::nn::Conv2d to_maps{nullptr};

 private:
  /// {H·W, 2} (y, x) pixel-centre coordinates, rebuilt only when the size, dtype or device of
  /// the feature map changes (not a buffer: it is not state to save).
  torch::Tensor grid_;
  int64_t grid_h_ = 0, grid_w_ = 0;
};
TORCH_MODULE(SpatialSoftmax);

/// Object points (pmp's own; not in the paper): a full-resolution conv net over a view's
/// inputs (RGB and/or point map, stacked), FiLM-conditioned on the language feature, gives K
/// maps; a softmax over each map's pixels weights the view's points, and the weighted mean is
/// the world position of what the map attends to. Strided stages and global pooling lose
/// positions finer than their cells (a 48x48 front view puts 1.4 cm on a pixel and 3 px on a
/// block); a mean of the attended points keeps them to a fraction of a pixel, and the conv
/// maps are translation-equivariant, so what finds an object in one place finds it anywhere.
class ObjectPointsImpl : public torch::nn::Module {
 public:
  /// layers 3x3 convolutions of `width` channels at stride 1 (the last two dilated by 2 for
  /// context), GroupNorm + ReLU, FiLM after each when cond_dim > 0; a 1x1 conv to K maps.
  ObjectPointsImpl(int64_t in_channels, int64_t width, int64_t layers, int64_t keypoints,
                   int64_t cond_dim);
  /// features {B, C, H, W}, cond {B, L} or undefined -> the maps' logits {B, K, H·W}.
  torch::Tensor logits(const torch::Tensor& features, const torch::Tensor& cond);
  /// One view on its own: pool_points(logits(features, cond), xyz as {B, H·W, 3}).
  /// features {B, C, H, W}, xyz {B, 3, H, W} (the point map) -> {B, K, 4}.
  torch::Tensor forward(const torch::Tensor& features, const torch::Tensor& xyz,
                        const torch::Tensor& cond);

 private:
  std::vector<torch::nn::Conv2d> convs_;
  std::vector<torch::nn::GroupNorm> norms_;
  std::vector<Film> films_;
  torch::nn::Conv2d to_maps_{nullptr};
};
TORCH_MODULE(ObjectPoints);

/// logits {B, K, N} over N points {B, N, 3} (one view's pixels, or several views' together)
/// -> {B, K, 4}: per map the expected point under softmax(logits) and its spread (the RMS
/// distance of the attended points from that mean, same units: how sure the map is).
torch::Tensor pool_points(const torch::Tensor& logits, const torch::Tensor& points);

/// ResNet-18/34 (basic blocks) or ResNet-50 (bottlenecks, torchvision v1.5 strides) without
/// the classifier; global average pool -> 8·w (18/34) or 32·w (50) features, w = base width,
/// or a spatial softmax of K keypoints -> 2K features.
class FilmResNet : public VisionEncoder {
 public:
  /// The ResNet `config` describes (kind, base width, norm and its group_channels, keypoints,
  /// stem_pool, keypoint_stage, keypoint_xyz: ImageEncoderConfig) over `in_channels` input
  /// channels; cond_dim 0 = no FiLM.
  FilmResNet(const ImageEncoderConfig& config, int64_t in_channels, int64_t cond_dim);
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& cond) override;
  int64_t out_dim() const override { return out_dim_; }

 private:
  torch::nn::Sequential stem_{nullptr};
  std::vector<torch::nn::Sequential> stages_;
  std::vector<Film> films_;
  SpatialSoftmax keypoints_{nullptr};
  int keypoint_stage_ = 4;  ///< 1-based
  bool keypoint_values_ = false;
  int64_t out_dim_ = 0;
};

/// ConvNeXt-V2: stem (4×4 conv stride 4 + LayerNorm), 4 stages of blocks
/// (depthwise 7×7 → LayerNorm → Linear 4C → GELU → GRN → Linear C, residual) with LayerNorm +
/// 2×2 stride-2 downsampling between stages; global pool + LayerNorm -> 8·w features.
class ConvNeXtV2 : public VisionEncoder {
 public:
  /// keypoints > 0: a spatial softmax (then LayerNorm over its 2K features) instead of pooling.
  ConvNeXtV2(ImageEncoder kind, int64_t in_channels, int64_t base_width, int64_t cond_dim,
             int64_t keypoints = 0);
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& cond) override;
  int64_t out_dim() const override { return out_dim_; }

 private:
  std::vector<torch::nn::Sequential> downsample_, stages_;
  std::vector<Film> films_;
  torch::nn::LayerNorm head_norm_{nullptr};
  SpatialSoftmax keypoints_{nullptr};
  int64_t out_dim_ = 0;
};

/// The encoder `kind` (ResNet or ConvNeXt-V2); base_width 0 = the architecture's default.
std::shared_ptr<VisionEncoder> make_vision_encoder(const ImageEncoderConfig& config,
                                                   int64_t in_channels, int64_t cond_dim);

/// DP3's encoder: per point 3(or 6)→64→128→256 Linear + LayerNorm + ReLU, max-pool over points,
/// Linear(256, d) + LayerNorm. points {B, N, C} -> {B, d}.
class PointNetEncoderImpl : public torch::nn::Module {
 public:
  PointNetEncoderImpl(int64_t in_channels, int64_t out_dim);
  torch::Tensor forward(const torch::Tensor& points);
  torch::nn::Sequential mlp{nullptr}, head{nullptr};
};
TORCH_MODULE(PointNetEncoder);

/// PointPatch: patches {B, P, K, C} of K neighbours around P centres (xyz first); neighbours
/// are taken relative to their centre {B, P, 3} (the patch mean when undefined), a shared
/// MLP + max-pool gives one token per patch, plus an MLP embedding of the centre; a class token
/// and `layers` Transformer blocks over the patch tokens; the class token {B, d} comes out.
class PointPatchEncoderImpl : public torch::nn::Module {
 public:
  PointPatchEncoderImpl(int64_t in_channels, int64_t width, int64_t layers, int64_t heads);
  torch::Tensor forward(const torch::Tensor& patches, const torch::Tensor& centers);
  torch::nn::Sequential point_mlp{nullptr}, center_mlp{nullptr};
  torch::Tensor cls;
  torch::nn::ModuleList blocks;
  torch::nn::LayerNorm norm{nullptr};
};
TORCH_MODULE(PointPatchEncoder);

}  // namespace pmp::train
