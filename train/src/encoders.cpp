// Image and point encoders (encoders.hpp).
#include "pmp/train/encoders.hpp"

#include <array>

namespace pmp::train {
namespace {

namespace nn = torch::nn;

nn::Conv2d conv(int64_t in, int64_t out, int64_t kernel, int64_t stride, int64_t padding,
                int64_t groups = 1, bool bias = false) {
  nn::Conv2d c(
      nn::Conv2dOptions(in, out, kernel).stride(stride).padding(padding).groups(groups).bias(bias));
  return c;
}

// The ResNets' normalisation: BatchNorm, or GroupNorm with about `group_channels` channels per
// group (the largest group count <= channels / group_channels that divides the channels).
struct NormLayer {
  Norm kind = Norm::kBatch;
  int64_t group_channels = 16;
};

nn::AnyModule make_norm(NormLayer norm, int64_t channels) {
  if (norm.kind == Norm::kGroup) {
    int64_t groups = std::max<int64_t>(1, channels / std::max<int64_t>(1, norm.group_channels));
    while (channels % groups != 0) --groups;
    return nn::AnyModule(nn::GroupNorm(nn::GroupNormOptions(groups, channels)));
  }
  return nn::AnyModule(nn::BatchNorm2d(channels));
}

// torchvision's BasicBlock (ResNet-18/34): conv3x3-norm-relu-conv3x3-norm + shortcut, relu.
class BasicBlockImpl : public nn::Module {
 public:
  BasicBlockImpl(int64_t in, int64_t planes, int64_t stride, NormLayer norm) {
    conv1_ = register_module("conv1", conv(in, planes, 3, stride, 1));
    bn1_ = make_norm(norm, planes);
    register_module("bn1", bn1_.ptr());
    conv2_ = register_module("conv2", conv(planes, planes, 3, 1, 1));
    bn2_ = make_norm(norm, planes);
    register_module("bn2", bn2_.ptr());
    if (stride != 1 || in != planes) {
      downsample_ = nn::Sequential(conv(in, planes, 1, stride, 0), make_norm(norm, planes));
      register_module("downsample", downsample_);
    }
  }
  torch::Tensor forward(const torch::Tensor& x) {
    auto h = torch::relu(bn1_.forward(conv1_(x)));
    h = bn2_.forward(conv2_(h));
    return torch::relu(h + (downsample_ ? downsample_->forward(x) : x));
  }

 private:
  nn::Conv2d conv1_{nullptr}, conv2_{nullptr};
  nn::AnyModule bn1_, bn2_;
  nn::Sequential downsample_{nullptr};
};
TORCH_MODULE(BasicBlock);

// torchvision's Bottleneck (ResNet-50, stride on the 3x3 conv): 1x1-3x3-1x1, 4x expansion.
class BottleneckImpl : public nn::Module {
 public:
  BottleneckImpl(int64_t in, int64_t planes, int64_t stride, NormLayer norm) {
    conv1_ = register_module("conv1", conv(in, planes, 1, 1, 0));
    bn1_ = make_norm(norm, planes);
    register_module("bn1", bn1_.ptr());
    conv2_ = register_module("conv2", conv(planes, planes, 3, stride, 1));
    bn2_ = make_norm(norm, planes);
    register_module("bn2", bn2_.ptr());
    conv3_ = register_module("conv3", conv(planes, 4 * planes, 1, 1, 0));
    bn3_ = make_norm(norm, 4 * planes);
    register_module("bn3", bn3_.ptr());
    if (stride != 1 || in != 4 * planes) {
      downsample_ = nn::Sequential(conv(in, 4 * planes, 1, stride, 0), make_norm(norm, 4 * planes));
      register_module("downsample", downsample_);
    }
  }
  torch::Tensor forward(const torch::Tensor& x) {
    auto h = torch::relu(bn1_.forward(conv1_(x)));
    h = torch::relu(bn2_.forward(conv2_(h)));
    h = bn3_.forward(conv3_(h));
    return torch::relu(h + (downsample_ ? downsample_->forward(x) : x));
  }

 private:
  nn::Conv2d conv1_{nullptr}, conv2_{nullptr}, conv3_{nullptr};
  nn::AnyModule bn1_, bn2_, bn3_;
  nn::Sequential downsample_{nullptr};
};
TORCH_MODULE(Bottleneck);

// LayerNorm over the channels of {B, C, H, W} (ConvNeXt's channels_first LayerNorm).
class ChannelsFirstLayerNormImpl : public nn::Module {
 public:
  explicit ChannelsFirstLayerNormImpl(int64_t channels) {
    weight = register_parameter("weight", torch::ones({channels}));
    bias = register_parameter("bias", torch::zeros({channels}));
  }
  torch::Tensor forward(const torch::Tensor& x) {
    const auto h = torch::layer_norm(x.permute({0, 2, 3, 1}), {x.size(1)}, weight, bias, 1e-6);
    // Back to contiguous NCHW: the permuted view is channels-last in memory, and every conv
    // after it would then run channels-last, whose depthwise backward is slower on the CPU.
    return h.permute({0, 3, 1, 2}).contiguous();
  }
  torch::Tensor weight, bias;
};
TORCH_MODULE(ChannelsFirstLayerNorm);

// Global response normalisation on {B, H, W, C}: G = ‖X‖₂ over (H, W) per channel,
// N = G / (mean_C G + 1e-6), y = γ(X⊙N) + β + X, γ = β = 0 at init.
class GrnImpl : public nn::Module {
 public:
  explicit GrnImpl(int64_t channels) {
    gamma = register_parameter("gamma", torch::zeros({1, 1, 1, channels}));
    beta = register_parameter("beta", torch::zeros({1, 1, 1, channels}));
  }
  torch::Tensor forward(const torch::Tensor& x) {
    // One fused norm: sqrt(sum(x^2)) as three ops keeps two more activations for backward.
    const auto g = torch::linalg_vector_norm(x, 2, {1, 2}, /*keepdim=*/true);
    const auto n = g / (g.mean(-1, /*keepdim=*/true) + 1e-6);
    return gamma * (x * n) + beta + x;
  }
  torch::Tensor gamma, beta;
};
TORCH_MODULE(Grn);

class ConvNeXtBlockImpl : public nn::Module {
 public:
  explicit ConvNeXtBlockImpl(int64_t c) {
    dwconv = register_module("dwconv", conv(c, c, 7, 1, 3, c, true));
    norm = register_module("norm", nn::LayerNorm(nn::LayerNormOptions({c}).eps(1e-6)));
    pwconv1 = register_module("pwconv1", nn::Linear(c, 4 * c));
    grn = register_module("grn", Grn(4 * c));
    pwconv2 = register_module("pwconv2", nn::Linear(4 * c, c));
  }
  torch::Tensor forward(const torch::Tensor& x) {
    auto h = dwconv(x).permute({0, 2, 3, 1});  // {B, H, W, C}
    h = pwconv2(grn(torch::gelu(pwconv1(norm(h)))));
    return x + h.permute({0, 3, 1, 2});
  }
  nn::Conv2d dwconv{nullptr};
  nn::LayerNorm norm{nullptr};
  nn::Linear pwconv1{nullptr}, pwconv2{nullptr};
  Grn grn{nullptr};
};
TORCH_MODULE(ConvNeXtBlock);

}  // namespace

FilmImpl::FilmImpl(int64_t cond_dim, int64_t channels) {
  proj = register_module("proj", nn::Linear(cond_dim, 2 * channels));
  torch::NoGradGuard g;
  proj->weight.zero_();
  proj->bias.zero_();
}

torch::Tensor FilmImpl::forward(const torch::Tensor& x, const torch::Tensor& cond) {
  const auto gb = proj(cond).chunk(2, -1);
  const auto shape = std::vector<int64_t>{x.size(0), x.size(1), 1, 1};
  return x * (1 + gb[0].view(shape)) + gb[1].view(shape);
}

SpatialSoftmaxImpl::SpatialSoftmaxImpl(int64_t channels, int64_t keypoints) {
  to_maps = register_module("to_maps", conv(channels, keypoints, 1, 1, 0, 1, true));
}

torch::Tensor SpatialSoftmaxImpl::forward(const torch::Tensor& x, const torch::Tensor& values) {
  const int64_t h = x.size(2), w = x.size(3);
  const auto maps = to_maps(x).flatten(2).softmax(-1);  // {B, K, H·W}
  if (!grid_.defined() || grid_h_ != h || grid_w_ != w || grid_.dtype() != x.dtype() ||
      grid_.device() != x.device()) {
    grid_h_ = h, grid_w_ = w;
    const auto opts = x.options();
    const auto ys = h > 1 ? torch::linspace(-1, 1, h, opts) : torch::zeros({1}, opts);
    const auto xs = w > 1 ? torch::linspace(-1, 1, w, opts) : torch::zeros({1}, opts);
    grid_ = torch::stack(torch::meshgrid({ys, xs}, "ij"), -1).view({h * w, 2});
  }
  const auto yx = torch::matmul(maps, grid_);  // {B, K, 2}
  auto xy = yx.flip(-1).flatten(1);            // (x, y) per keypoint
  if (!values.defined()) return xy;
  const auto pooled = torch::nn::functional::adaptive_avg_pool2d(
      values, torch::nn::functional::AdaptiveAvgPool2dFuncOptions({h, w}));      // {B, V, h, w}
  const auto expected = torch::matmul(maps, pooled.flatten(2).transpose(1, 2));  // {B, K, V}
  return torch::cat({xy, expected.flatten(1)}, 1);
}

ObjectPointsImpl::ObjectPointsImpl(int64_t in_channels, int64_t width, int64_t layers,
                                   int64_t keypoints, int64_t cond_dim) {
  int64_t in = in_channels;
  for (int64_t l = 0; l < layers; ++l) {
    const int64_t dilation = l >= std::max<int64_t>(1, layers - 2) ? 2 : 1;
    const std::string n = std::to_string(l + 1);
    convs_.push_back(register_module(
        "conv" + n,
        nn::Conv2d(
            nn::Conv2dOptions(in, width, 3).padding(dilation).dilation(dilation).bias(false))));
    norms_.push_back(register_module(
        "norm" + n, nn::GroupNorm(nn::GroupNormOptions(std::max<int64_t>(1, width / 8), width))));
    if (cond_dim > 0) films_.push_back(register_module("film" + n, Film(cond_dim, width)));
    in = width;
  }
  to_maps_ = register_module("to_maps", conv(in, keypoints, 1, 1, 0, 1, true));
}

torch::Tensor ObjectPointsImpl::logits(const torch::Tensor& features, const torch::Tensor& cond) {
  TORCH_CHECK(features.dim() == 4, "Expected features {B, C, H, W}, got ", features.sizes());
  auto h = features;
  for (size_t l = 0; l < convs_.size(); ++l) {
    h = norms_[l](convs_[l](h));
    if (!films_.empty() && cond.defined()) h = films_[l](h, cond);
    h = torch::relu(h);
  }
  return to_maps_(h).flatten(2);
}

torch::Tensor ObjectPointsImpl::forward(const torch::Tensor& features, const torch::Tensor& xyz,
                                        const torch::Tensor& cond) {
  TORCH_CHECK(xyz.dim() == 4 && xyz.size(1) == 3 && features.dim() == 4 &&
                  xyz.size(2) == features.size(2) && xyz.size(3) == features.size(3),
              "Expected features {B, C, H, W} and xyz {B, 3, H, W}, got ", features.sizes(),
              " and ", xyz.sizes());
  return pool_points(logits(features, cond), xyz.flatten(2).transpose(1, 2));
}

torch::Tensor pool_points(const torch::Tensor& logits, const torch::Tensor& points) {
  TORCH_CHECK(logits.dim() == 3 && points.dim() == 3 && points.size(2) == 3 &&
                  points.size(1) == logits.size(2) && points.size(0) == logits.size(0),
              "Expected logits {B, K, N} and points {B, N, 3}, got ", logits.sizes(), " and ",
              points.sizes());
  const auto maps = logits.softmax(-1);                    // {B, K, N}
  const auto mean = torch::matmul(maps, points);           // {B, K, 3}
  const auto second = torch::matmul(maps, points.pow(2));  // {B, K, 3}
  const auto spread = (second - mean.pow(2)).sum(-1, /*keepdim=*/true).clamp_min(1e-8).sqrt();
  return torch::cat({mean, spread}, -1);
}

FilmResNet::FilmResNet(const ImageEncoderConfig& config, int64_t in_channels, int64_t cond_dim)
    : keypoint_stage_(config.keypoint_stage > 0 ? config.keypoint_stage : 4),
      keypoint_values_(config.keypoint_xyz) {
  const int64_t w = config.base_width > 0 ? config.base_width : 64;
  const int64_t keypoints = config.keypoints;
  const NormLayer norm{config.norm, config.group_channels};
  const bool bottleneck = config.kind == ImageEncoder::kResNet50;
  const std::array<int, 4> depths = config.kind == ImageEncoder::kResNet18
                                        ? std::array<int, 4>{2, 2, 2, 2}
                                        : std::array<int, 4>{3, 4, 6, 3};
  auto conv1 = register_module("conv1", conv(in_channels, w, 7, 2, 3));
  auto bn1 = make_norm(norm, w);
  register_module("bn1", bn1.ptr());
  stem_ = nn::Sequential(conv1, bn1, nn::Functional(torch::relu));
  if (config.stem_pool)
    stem_->push_back(nn::MaxPool2d(nn::MaxPool2dOptions(3).stride(2).padding(1)));
  int64_t in = w, keypoint_channels = 0;
  // Keypoints off an earlier stage: the later stages would be unused, so they are not built.
  const int stages = keypoints > 0 ? keypoint_stage_ : 4;
  for (int s = 0; s < stages; ++s) {
    const int64_t planes = w << s;
    nn::Sequential stage;
    for (int b = 0; b < depths[s]; ++b) {
      const int64_t stride = (b == 0 && s > 0) ? 2 : 1;
      if (bottleneck) {
        stage->push_back(Bottleneck(in, planes, stride, norm));
        in = 4 * planes;
      } else {
        stage->push_back(BasicBlock(in, planes, stride, norm));
        in = planes;
      }
    }
    stages_.push_back(register_module("layer" + std::to_string(s + 1), stage));
    if (s + 1 == keypoint_stage_) keypoint_channels = in;
    if (cond_dim > 0)
      films_.push_back(register_module("film" + std::to_string(s + 1), Film(cond_dim, in)));
  }
  out_dim_ = in;
  for (auto& m : modules(/*include_self=*/false)) {
    if (auto* c = m->as<nn::Conv2dImpl>())
      nn::init::kaiming_normal_(c->weight, 0.0, torch::kFanOut, torch::kReLU);
  }
  if (keypoints > 0) {  // after the init loop: the keypoint conv keeps PyTorch's default init
    keypoints_ = register_module("keypoints", SpatialSoftmax(keypoint_channels, keypoints));
    out_dim_ = (2 + (keypoint_values_ ? in_channels : 0)) * keypoints;
  }
}

torch::Tensor FilmResNet::forward(const torch::Tensor& x, const torch::Tensor& cond) {
  auto h = stem_->forward(x);
  stage_features.clear();
  for (size_t s = 0; s < stages_.size(); ++s) {
    h = stages_[s]->forward(h);
    if (!films_.empty() && cond.defined()) h = films_[s](h, cond);
    keep(h);
  }
  return keypoints_ ? keypoints_(h, keypoint_values_ ? x : torch::Tensor()) : h.mean({2, 3});
}

ConvNeXtV2::ConvNeXtV2(ImageEncoder kind, int64_t in_channels, int64_t base_width, int64_t cond_dim,
                       int64_t keypoints) {
  int64_t w = 96;
  std::array<int, 4> depths{2, 2, 6, 2};
  switch (kind) {
    case ImageEncoder::kConvNeXtV2Atto:
      w = 40;
      break;
    case ImageEncoder::kConvNeXtV2Femto:
      w = 48;
      break;
    case ImageEncoder::kConvNeXtV2Pico:
      w = 64;
      break;
    case ImageEncoder::kConvNeXtV2Nano:
      w = 80, depths = {2, 2, 8, 2};
      break;
    default:
      w = 96, depths = {3, 3, 9, 3};
      break;
  }
  if (base_width > 0) w = base_width;
  // Official module names (downsample_layers.i, stages.i.j, norm) so released weights load.
  auto down = register_module("downsample_layers", nn::ModuleList());
  auto stages = register_module("stages", nn::ModuleList());
  for (int s = 0; s < 4; ++s) {
    const int64_t c = w << s;
    nn::Sequential d =
        s == 0 ? nn::Sequential(conv(in_channels, c, 4, 4, 0, 1, true), ChannelsFirstLayerNorm(c))
               : nn::Sequential(ChannelsFirstLayerNorm(c / 2), conv(c / 2, c, 2, 2, 0, 1, true));
    down->push_back(d);
    downsample_.push_back(d);
    nn::Sequential stage;
    for (int b = 0; b < depths[s]; ++b) stage->push_back(ConvNeXtBlock(c));
    stages->push_back(stage);
    stages_.push_back(stage);
    if (cond_dim > 0)
      films_.push_back(register_module("film" + std::to_string(s + 1), Film(cond_dim, c)));
  }
  out_dim_ = w << 3;
  head_norm_ = register_module("norm", nn::LayerNorm(nn::LayerNormOptions({out_dim_}).eps(1e-6)));
  torch::NoGradGuard g;
  for (auto& m : modules(/*include_self=*/false)) {
    if (auto* c = m->as<nn::Conv2dImpl>()) {
      c->weight.normal_(0.0, 0.02);
      c->bias.zero_();
    } else if (auto* l = m->as<nn::LinearImpl>()) {
      l->weight.normal_(0.0, 0.02);
      l->bias.zero_();
    }
  }
  for (auto& f : films_) f->proj->weight.zero_();  // FiLM starts as the identity
  if (keypoints > 0) {
    keypoints_ = register_module("keypoints", SpatialSoftmax(out_dim_, keypoints));
    out_dim_ = 2 * keypoints;
    head_norm_ = replace_module("norm", nn::LayerNorm(nn::LayerNormOptions({out_dim_}).eps(1e-6)));
  }
}

torch::Tensor ConvNeXtV2::forward(const torch::Tensor& x, const torch::Tensor& cond) {
  auto h = x;
  stage_features.clear();
  for (size_t s = 0; s < stages_.size(); ++s) {
    h = stages_[s]->forward(downsample_[s]->forward(h));
    if (!films_.empty() && cond.defined()) h = films_[s](h, cond);
    keep(h);
  }
  return head_norm_(keypoints_ ? keypoints_(h) : h.mean({2, 3}));
}

std::shared_ptr<VisionEncoder> make_vision_encoder(const ImageEncoderConfig& config,
                                                   int64_t in_channels, int64_t cond_dim) {
  switch (config.kind) {
    case ImageEncoder::kResNet18:
    case ImageEncoder::kResNet34:
    case ImageEncoder::kResNet50:
      return std::make_shared<FilmResNet>(config, in_channels, cond_dim);
    default:
      return std::make_shared<ConvNeXtV2>(config.kind, in_channels, config.base_width, cond_dim,
                                          config.keypoints);
  }
}

PointNetEncoderImpl::PointNetEncoderImpl(int64_t in_channels, int64_t out_dim) {
  const auto ln = [](int64_t c) { return nn::LayerNorm(nn::LayerNormOptions({c})); };
  mlp = register_module(
      "mlp", nn::Sequential(nn::Linear(in_channels, 64), ln(64), nn::ReLU(), nn::Linear(64, 128),
                            ln(128), nn::ReLU(), nn::Linear(128, 256), ln(256), nn::ReLU()));
  head = register_module("head", nn::Sequential(nn::Linear(256, out_dim), ln(out_dim)));
}

torch::Tensor PointNetEncoderImpl::forward(const torch::Tensor& points) {
  TORCH_CHECK(points.dim() == 3, "Expected points {B, N, C}, got ", points.sizes());
  return head->forward(std::get<0>(mlp->forward(points).max(1)));
}

PointPatchEncoderImpl::PointPatchEncoderImpl(int64_t in_channels, int64_t width, int64_t layers,
                                             int64_t heads) {
  point_mlp =
      register_module("point_mlp", nn::Sequential(nn::Linear(in_channels, 128),
                                                  nn::LayerNorm(nn::LayerNormOptions({128})),
                                                  nn::GELU(), nn::Linear(128, width)));
  center_mlp = register_module(
      "center_mlp", nn::Sequential(nn::Linear(3, 128), nn::GELU(), nn::Linear(128, width)));
  cls = register_parameter("cls", torch::randn({1, 1, width}) * 0.02);
  blocks = register_module("blocks", nn::ModuleList());
  for (int64_t l = 0; l < layers; ++l) blocks->push_back(TransformerBlock(width, heads, false));
  norm = register_module("norm", nn::LayerNorm(nn::LayerNormOptions({width})));
}

torch::Tensor PointPatchEncoderImpl::forward(const torch::Tensor& patches,
                                             const torch::Tensor& centers) {
  TORCH_CHECK(patches.dim() == 4 && patches.size(-1) >= 3, "Expected patches {B, P, K, C>=3}, got ",
              patches.sizes());
  const auto xyz = patches.slice(-1, 0, 3);
  const auto c = centers.defined() ? centers : xyz.mean(2);  // {B, P, 3}
  // Neighbours relative to their centre make the patch shape translation invariant.
  const auto local = torch::cat({xyz - c.unsqueeze(2), patches.slice(-1, 3)}, -1);
  auto tokens = std::get<0>(point_mlp->forward(local).max(2)) + center_mlp->forward(c);
  auto h = torch::cat({cls.expand({patches.size(0), 1, -1}), tokens}, 1);
  for (const auto& b : *blocks) h = b->as<TransformerBlockImpl>()->forward(h);
  return norm(h.select(1, 0));
}

}  // namespace pmp::train
