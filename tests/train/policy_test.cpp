// Policies (train/src/policy.cpp, encoders.cpp, policy_config.cpp): configuration, every
// variant's shapes and gradients, overfitting, language sources and weight loading.
#include "pmp/train/policy.hpp"

#include <gtest/gtest.h>

#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <tuple>

#include "test_support.hpp"

namespace pmp::train {
namespace {

// A policy small enough to run a few hundred training steps in seconds on 2 cores.
PolicyConfig micro(Variant v, BackboneKind backbone = BackboneKind::kXBlock,
                   ImageEncoder encoder = ImageEncoder::kResNet18) {
  PolicyConfig c;
  c.name = "micro-" + to_string(v);
  c.variant = v;
  c.cameras = {{"static", 32, 32}, {"gripper", 24, 24}};
  c.encoder = {encoder, 8, true, Norm::kGroup};
  c.points = {1, 2};
  c.fusion_layers = 1;
  c.backbone = {backbone, 2, 2, 32};
  c.language = {LanguageSource::kVocabulary, 16, {"open the drawer", "push the button"}, ""};
  c.action_dim = 3;
  c.horizon = 4;
  c.state_dim = 5;
  return c;
}

const Variant kAllVariants[] = {Variant::kRgb,       Variant::kDepth,       Variant::kPmpXyz,
                                Variant::kPmp6ch,    Variant::kPmpAdd,      Variant::kPmpCat,
                                Variant::kPmpAttn,   Variant::kPointNetXyz, Variant::kPointNetColor,
                                Variant::kPointPatch};

// The privileged-state variant: no images, state and object-state tokens.
PolicyConfig micro_state() {
  PolicyConfig c = micro(Variant::kState);
  c.cameras.clear();
  c.object_state_dim = 4;
  return c;
}

Batch example_batch(Policy& policy, int64_t batch) {
  Batch b;
  b.observation = policy->example_observation(batch, 64, 8, 8);
  b.actions = torch::rand({batch, policy->config().horizon, policy->config().action_dim}) * 2 - 1;
  return b;
}

// The conditioning tokens of `o` that differ from `base` (encode() of another observation).
std::vector<int64_t> changed_tokens(Policy& policy, const Observation& o,
                                    const torch::Tensor& base) {
  const auto t = policy->encode(o);
  std::vector<int64_t> tokens;
  for (int64_t i = 0; i < t.size(1); ++i)
    if ((t.select(1, i) - base.select(1, i)).abs().max().item<double>() > 1e-6) tokens.push_back(i);
  return tokens;
}

bool python_torch_available() {
  return std::system("/usr/bin/python3 -c 'import torch' > /dev/null 2>&1") == 0;
}

TEST(PolicyConfigTest, JsonRoundTripsEveryPreset) {
  for (const auto& p : preset_list()) {
    const auto c = preset(p.name);
    const auto j = policy_config_to_json(c);
    EXPECT_EQ(policy_config_to_json(policy_config_from_json(j)), j) << p.name;
  }
}

TEST(PolicyConfigTest, StateVariantReadsObjectStateAndNoImages) {
  const PolicyConfig c = preset("tiny-state");
  EXPECT_EQ(c.variant, Variant::kState);
  EXPECT_TRUE(c.cameras.empty());
  EXPECT_EQ(c.object_state_dim, 8);
  EXPECT_FALSE(uses_images(c.variant));
  EXPECT_EQ(policy_config_from_json(policy_config_to_json(c)).object_state_dim, 8);
  nlohmann::json bad = policy_config_to_json(c);
  bad["state_dim"] = 0;
  bad["object_state_dim"] = 0;
  EXPECT_THROW(policy_config_from_json(bad), std::invalid_argument);
  Policy policy(c);
  EXPECT_EQ(policy->cond_tokens(), 3);  // language, state, object state
  auto obs = policy->example_observation(2, 0, 0, 0);
  EXPECT_TRUE(obs.rgb.empty() && obs.pointmap.empty());
  obs.object_state = torch::Tensor();
  EXPECT_THROW(policy->encode(obs), c10::Error);
}

// The object-state probe: its MSE is added to the loss with its weight; it reads the language
// and camera tokens only; attached it trains the encoders, detached it leaves their gradients
// exactly as without it.
TEST(ProbeTest, AddsItsWeightedErrorAndTeachesTheEncodersOnlyWhenAttached) {
  PolicyConfig c = micro(Variant::kPmpCat);
  c.probe = {0.5, false, false, 4};
  {
    const auto j = policy_config_to_json(c);
    EXPECT_EQ(policy_config_to_json(policy_config_from_json(j)), j);
    auto bad = j;
    bad["probe"]["weight"] = -1;
    EXPECT_THROW(policy_config_from_json(bad), std::invalid_argument);
  }
  // Encoder gradients of the loss, with or without the probe's target in the batch.
  const auto encoder_grads = [](Policy& policy, Batch batch, bool with_target) {
    if (!with_target) batch.observation.object_state = torch::Tensor();
    policy->zero_grad();
    const auto sigma = torch::full({batch.actions.size(0)}, 0.7);
    const auto noise = torch::ones_like(batch.actions) * 0.3;
    const auto terms = policy->loss_terms(batch, sigma, noise);
    EXPECT_EQ(terms.total.item<double>(), policy->loss(batch, sigma, noise).item<double>());
    EXPECT_EQ(terms.probe.defined(), with_target);
    terms.total.backward();
    std::map<std::string, torch::Tensor> g;
    for (const auto& p : policy->named_parameters())
      if (p.key().rfind("enc_", 0) == 0 && p.value().grad().defined())
        g[p.key()] = p.value().grad().clone();
    const double mse = terms.probe.defined() ? terms.probe.item<double>() : 0.0;
    return std::make_tuple(terms.total.item<double>(), terms.denoising.item<double>(), mse, g);
  };
  const auto max_diff = [](const std::map<std::string, torch::Tensor>& a,
                           const std::map<std::string, torch::Tensor>& b) {
    double d = 0;
    for (const auto& [k, t] : a) d = std::max(d, (t - b.at(k)).abs().max().item<double>());
    return d;
  };
  for (const bool detach : {false, true}) {
    SCOPED_TRACE(detach ? "detached" : "attached");
    c.probe.detach = detach;
    torch::manual_seed(3);
    Policy policy(c);
    Batch batch = example_batch(policy, 3);
    batch.observation.object_state = torch::randn({3, 4});
    const auto [plain, plain_denoising, no_mse, g_plain] = encoder_grads(policy, batch, false);
    EXPECT_EQ(plain, plain_denoising);
    const auto [total, denoising, mse, g_total] = encoder_grads(policy, batch, true);
    ASSERT_TRUE(std::isfinite(mse) && mse > 0);
    EXPECT_EQ(denoising, plain);
    EXPECT_NEAR(total, plain + 0.5 * mse, 1e-5 * (1 + total));
    ASSERT_FALSE(g_plain.empty());
    if (detach)
      EXPECT_EQ(max_diff(g_plain, g_total), 0.0);
    else
      EXPECT_GT(max_diff(g_plain, g_total), 1e-7);
    for (const auto& p : policy->named_parameters())
      if (p.key().rfind("probe.", 0) == 0) {
        ASSERT_TRUE(p.value().grad().defined()) << p.key();
        EXPECT_GT(p.value().grad().abs().sum().item<double>(), 0.0) << p.key();
      }
    // The prediction: {B, dim}, and blind to the joint state.
    policy->eval();
    const auto a = policy->probe(batch.observation);
    EXPECT_EQ(a.sizes(), (std::vector<int64_t>{3, 4}));
    batch.observation.state = batch.observation.state + 5;
    EXPECT_EQ((policy->probe(batch.observation) - a).abs().max().item<double>(), 0.0);
  }
  // feed: the estimate becomes a token, and the true object state is never read.
  {
    PolicyConfig f = micro(Variant::kPmpCat);
    f.probe = {1.0, false, true, 4};
    torch::manual_seed(4);
    Policy policy(f);
    PolicyConfig plain = f;
    plain.probe = {};
    EXPECT_EQ(policy->cond_tokens(), Policy(plain)->cond_tokens() + 1);
    Batch batch = example_batch(policy, 2);
    batch.observation.object_state = torch::Tensor();
    policy->eval();
    const auto tokens = policy->encode(batch.observation);
    const auto estimate = policy->probe(batch.observation);
    EXPECT_EQ(tokens.size(1), policy->cond_tokens());
    // The last token is the projection of the estimate.
    EXPECT_TRUE(tokens.select(1, tokens.size(1) - 1).defined());
    EXPECT_EQ(estimate.sizes(), (std::vector<int64_t>{2, 4}));
    // From tokens already encoded: the same estimate and the same chunk, one encoding.
    EXPECT_TRUE(torch::equal(policy->probe_from_tokens(tokens), estimate));
    const int64_t encoded = policy->encoder_evaluations();
    const auto chunk = policy->sample_from_tokens(tokens, 0, at::detail::createCPUGenerator(9));
    EXPECT_EQ(policy->encoder_evaluations(), encoded);
    EXPECT_TRUE(torch::equal(
        chunk, policy->sample(batch.observation, 0, at::detail::createCPUGenerator(9))));
    auto j = policy_config_to_json(f);
    EXPECT_TRUE(j["probe"]["feed"].get<bool>());
    j["object_state_dim"] = 4;
    EXPECT_THROW(policy_config_from_json(j), std::invalid_argument);
    j["object_state_dim"] = 0;
    j["probe"]["weight"] = 0;
    EXPECT_THROW(policy_config_from_json(j), std::invalid_argument);
  }
  // No head without a weight; a head needs its size.
  c.probe = {};
  EXPECT_FALSE(Policy(c)->probe(Policy(c)->example_observation(1)).defined());
  c.probe.weight = 1;
  EXPECT_THROW(Policy{c}, std::invalid_argument);
}

TEST(PolicyConfigTest, ErrorsNameTheKey) {
  const auto message = [](const nlohmann::json& j) {
    try {
      (void)policy_config_from_json(j);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  EXPECT_NE(message({{"backbone", {{"heads", 0}}}}).find("backbone.heads"), std::string::npos);
  EXPECT_NE(message({{"backbone", {{"width", 64}, {"heads", 5}}}}).find("backbone.heads"),
            std::string::npos);
  EXPECT_NE(message({{"variant", "pmp-xyzz"}}).find("pmp-xyz"), std::string::npos);
  EXPECT_NE(message({{"encoder", {{"knd", "resnet18"}}}}).find("encoder.knd"), std::string::npos);
  EXPECT_NE(message({{"cameras", {{{"name", "a"}, {"height", "x"}}}}}).find("cameras[0].height"),
            std::string::npos);
  EXPECT_NE(message({{"language", {{"source", "vocabulary"}}}}).find("language.vocabulary"),
            std::string::npos);
  EXPECT_EQ(message({{"variant", "pmp-attn"}, {"backbone", {{"blocks", 2}}}}), "");
  EXPECT_THROW(preset("nope"), std::invalid_argument);
}

TEST(PolicyConfigTest, PaperPresetsHaveThePapersParameterCounts) {
  // MODEL.md §5: 147.5M (CALVIN), 111.9M (RoboCasa xyz), 94.9M (real, ResNet-34s).
  const auto within = [](const std::string& name, double expect_m) {
    const double m = double(count_parameters(preset(name)).total) / 1e6;
    EXPECT_NEAR(m, expect_m, 0.02 * expect_m) << name << ": " << m << "M";
  };
  within("calvin", 147.5);
  within("robocasa", 111.9);
  within("real", 94.9);
}

TEST(PolicyTest, EveryVariantHasTheRightShapesAndGradientsReachEveryParameter) {
  std::vector<PolicyConfig> configs;
  for (auto v : kAllVariants) configs.push_back(micro(v));
  configs.push_back(micro(Variant::kPmpCat, BackboneKind::kTransformer));
  configs.push_back(micro(Variant::kPmpCat, BackboneKind::kXBlock, ImageEncoder::kConvNeXtV2Atto));
  configs.back().cameras = {{"static", 32, 32}, {"gripper", 32, 40}};
  configs.push_back(micro(Variant::kPmpXyz, BackboneKind::kXBlock, ImageEncoder::kResNet50));
  configs.back().language = {LanguageSource::kStored, 12, {}, ""};
  configs.back().state_dim = 0;
  configs.push_back(micro_state());
  configs.push_back(micro(Variant::kPmpCat));
  configs.back().name += "+object-points";
  configs.back().object_points = {3, 8, 2};
  configs.push_back(micro(Variant::kPmpXyz));
  configs.back().name += "+object-points";
  configs.back().object_points = {2, 4, 3};
  torch::manual_seed(0);
  for (const auto& c : configs) {
    SCOPED_TRACE(c.name + " " + to_string(c.backbone.kind) + " " + to_string(c.encoder.kind));
    Policy policy(c);
    auto batch = example_batch(policy, 3);
    const auto tokens = policy->encode(batch.observation);
    EXPECT_EQ(tokens.sizes(), (std::vector<int64_t>{3, policy->cond_tokens(), 32}));
    const auto loss = policy->loss(batch);
    ASSERT_EQ(loss.dim(), 0);
    EXPECT_TRUE(std::isfinite(loss.item<double>()));
    loss.backward();
    for (const auto& p : policy->named_parameters()) {
      ASSERT_TRUE(p.value().grad().defined()) << p.key() << " gets no gradient";
      EXPECT_GT(p.value().grad().abs().sum().item<double>(), 0.0) << p.key() << " gradient is 0";
    }
    policy->eval();
    const int64_t before = policy->network_evaluations(), encoded = policy->encoder_evaluations();
    const auto chunk = policy->sample(batch.observation);
    EXPECT_EQ(chunk.sizes(), (std::vector<int64_t>{3, 4, 3}));
    EXPECT_EQ(policy->network_evaluations() - before, c.edm.sampling_steps);
    // The observation tokens are computed once and reused by every denoising step.
    EXPECT_EQ(policy->encoder_evaluations() - encoded, 1);
  }
}

// The PyTorch reference that `pmp bench policy` times (benchmarks/train/policy_reference.py,
// an independent implementation) builds the same architecture: equal parameter counts for
// every variant, both backbones, both encoder families, with and without state and FiLM.
TEST(EncoderTest, SpatialSoftmaxGivesTheExpectedCoordinatesOfEachMap) {
  SpatialSoftmax ss(2, 2);
  {
    torch::NoGradGuard g;
    // Keypoint 0 follows input channel 0, keypoint 1 channel 1, sharply (x 50).
    ss->to_maps->weight.zero_();
    ss->to_maps->bias.zero_();
    ss->to_maps->weight[0][0][0][0] = 50;
    ss->to_maps->weight[1][1][0][0] = 50;
  }
  auto x = torch::zeros({1, 2, 5, 9});
  x[0][0][0][8] = 1;  // top right: (x, y) = (1, -1)
  x[0][1][2][4] = 1;  // centre: (0, 0)
  const auto out = ss(x);
  ASSERT_EQ(out.sizes(), (std::vector<int64_t>{1, 4}));
  EXPECT_NEAR(out[0][0].item<float>(), 1.0f, 1e-4);
  EXPECT_NEAR(out[0][1].item<float>(), -1.0f, 1e-4);
  EXPECT_NEAR(out[0][2].item<float>(), 0.0f, 1e-4);
  EXPECT_NEAR(out[0][3].item<float>(), 0.0f, 1e-4);
  // A flat map has its expectation at the centre.
  EXPECT_LT(ss(torch::zeros({1, 2, 5, 9})).abs().max().item<float>(), 1e-5);
  // Another map size after the first (same H·W, transposed): its own coordinates.
  auto t = torch::zeros({1, 2, 9, 5});
  t[0][0][8][0] = 1;  // bottom left: (-1, 1)
  const auto out_t = ss(t);
  EXPECT_NEAR(out_t[0][0].item<float>(), -1.0f, 1e-4);
  EXPECT_NEAR(out_t[0][1].item<float>(), 1.0f, 1e-4);
}

// GroupNorm's groups follow encoder.group_channels: the stem (width 16) of the tiny presets has
// one group by default, i.e. it normalises all its channels together; 4 channels per group give
// it four, and every group count divides its layer's channels.
TEST(EncoderTest, GroupChannelsSetTheGroupNormGroups) {
  auto groups_of = [](int group_channels) {
    ImageEncoderConfig e{ImageEncoder::kResNet18, 16, false, Norm::kGroup};
    e.group_channels = group_channels;
    auto encoder = make_vision_encoder(e, 3, 0);
    std::vector<int64_t> groups;
    for (const auto& m : encoder->modules(/*include_self=*/false))
      if (const auto* g = m->as<torch::nn::GroupNormImpl>()) {
        EXPECT_EQ(g->options.num_channels() % g->options.num_groups(), 0);
        groups.push_back(g->options.num_groups());
      }
    return groups;
  };
  const auto by16 = groups_of(16), by4 = groups_of(4), by12 = groups_of(12);
  ASSERT_FALSE(by16.empty());
  EXPECT_EQ(by16.front(), 1);  // the stem: 16 channels
  EXPECT_EQ(by4.front(), 4);
  EXPECT_EQ(by12.front(), 1);  // 16 / 12 -> 1
  EXPECT_EQ(by12.back(), 8);   // the last stage, 128 channels: 10 groups do not divide, 8 do
  EXPECT_EQ(by16.back(), 8);
  // The setting travels through the configuration's JSON.
  PolicyConfig c = preset("tiny-pmp");
  c.encoder.group_channels = 4;
  EXPECT_EQ(policy_config_from_json(policy_config_to_json(c)).encoder.group_channels, 4);
}

TEST(EncoderTest, KeypointsAndTheStemPoolChangeTheResNetsOutput) {
  ImageEncoderConfig e{ImageEncoder::kResNet18, 8, false, Norm::kGroup};
  const auto x = torch::rand({2, 3, 32, 32});
  auto pooled = make_vision_encoder(e, 3, 0);
  EXPECT_EQ(pooled->forward(x, {}).sizes(), (std::vector<int64_t>{2, 64}));
  e.keypoints = 16;
  auto keypoints = make_vision_encoder(e, 3, 0);
  const auto k = keypoints->forward(x, {});
  EXPECT_EQ(keypoints->out_dim(), 32);
  EXPECT_EQ(k.sizes(), (std::vector<int64_t>{2, 32}));
  EXPECT_LE(k.abs().max().item<float>(), 1.0f);
  // Without the max-pool the last map has twice the resolution: same parameters, 4x the work.
  e.keypoints = 0;
  e.stem_pool = false;
  auto unpooled = make_vision_encoder(e, 3, 0);
  EXPECT_EQ(unpooled->forward(x, {}).sizes(), (std::vector<int64_t>{2, 64}));
  int64_t a = 0, b = 0;
  for (const auto& p : pooled->parameters()) a += p.numel();
  for (const auto& p : unpooled->parameters()) b += p.numel();
  EXPECT_EQ(a, b);
  // ConvNeXt-V2 with keypoints: 2K features after its head LayerNorm.
  ImageEncoderConfig cx{ImageEncoder::kConvNeXtV2Atto, 8, false, Norm::kBatch};
  cx.keypoints = 6;
  auto convnext = make_vision_encoder(cx, 3, 0);
  EXPECT_EQ(convnext->out_dim(), 12);
  EXPECT_EQ(convnext->forward(x, {}).sizes(), (std::vector<int64_t>{2, 12}));
  // Both options survive the JSON round trip and are checked.
  PolicyConfig c = micro(Variant::kRgb);
  c.encoder.keypoints = 12;
  c.encoder.stem_pool = false;
  const PolicyConfig back = policy_config_from_json(policy_config_to_json(c));
  EXPECT_EQ(back.encoder.keypoints, 12);
  EXPECT_FALSE(back.encoder.stem_pool);
  c.encoder.kind = ImageEncoder::kConvNeXtV2Atto;
  EXPECT_THROW(validate(c), std::invalid_argument);
}

// A flat map attends to every point alike: the mean and the RMS spread of the points.
TEST(EncoderTest, ObjectPointsOfAFlatMapAreTheMeanAndSpreadOfThePoints) {
  ObjectPoints op(3, 4, 2, 2, 0);
  {
    torch::NoGradGuard g;
    for (auto& p : op->named_parameters())
      if (p.key().rfind("to_maps.", 0) == 0) p.value().zero_();
  }
  const auto xyz = torch::rand({2, 3, 5, 7}) * 2 - 1;
  EXPECT_EQ(op->logits(xyz, {}).sizes(), (std::vector<int64_t>{2, 2, 35}));
  const auto out = op(xyz, xyz, torch::Tensor());
  ASSERT_EQ(out.sizes(), (std::vector<int64_t>{2, 2, 4}));  // (x, y, z, spread) per map
  const auto points = xyz.flatten(2);                       // {B, 3, H·W}
  const auto mean = points.mean(2);                         // {B, 3}
  const auto spread = (points - mean.unsqueeze(2)).pow(2).sum(1).mean(1).sqrt();  // {B}
  for (int k = 0; k < 2; ++k) {
    EXPECT_LT((out.select(1, k).slice(1, 0, 3) - mean).abs().max().item<float>(), 1e-5);
    EXPECT_LT((out.select(1, k).select(1, 3) - spread).abs().max().item<float>(), 1e-5);
  }
  // A sharp map returns its point exactly, and several views pool as one set of points.
  auto logits = torch::full({1, 1, 6}, -100.0);
  logits[0][0][4] = 100;
  const auto pts = torch::rand({1, 6, 3});
  const auto one = pool_points(logits, pts);
  EXPECT_LT((one[0][0].slice(0, 0, 3) - pts[0][4]).abs().max().item<float>(), 1e-5);
  EXPECT_LT(one[0][0][3].item<float>(), 1e-3);
  EXPECT_THROW(pool_points(logits, torch::rand({1, 5, 3})), c10::Error);
}

// What object points are for: trained on the position of a marked 2x2 "object" among a
// distractor of another colour, they place it to a small fraction of a pixel. Average
// pooling cannot: its output does not depend on where the object is.
TEST(EncoderTest, ObjectPointsLearnToPlaceAMarkedObjectBelowAPixel) {
  torch::manual_seed(3);
  const int64_t n = 16, batch = 32;
  const auto lin = torch::linspace(-1, 1, n);
  const auto grid = torch::stack(torch::meshgrid({lin, lin}, "ij"), 0);  // {2, n, n} (y, x)
  const auto make = [&](torch::Tensor& features, torch::Tensor& xyz, torch::Tensor& target) {
    features = torch::zeros({batch, 2, n, n});
    xyz = torch::zeros({batch, 3, n, n});
    target = torch::zeros({batch, 3});
    const auto where = torch::randint(0, n - 1, {batch, 4}, torch::kInt64);
    for (int64_t b = 0; b < batch; ++b) {
      const int64_t r = where[b][0].item<int64_t>(), c = where[b][1].item<int64_t>();
      const int64_t dr = where[b][2].item<int64_t>(), dc = where[b][3].item<int64_t>();
      xyz[b][0] = grid[1];
      xyz[b][1] = grid[0];
      features[b][1].slice(0, dr, dr + 2).slice(1, dc, dc + 2) = 1;  // the distractor
      features[b][0].slice(0, r, r + 2).slice(1, c, c + 2) = 1;      // the object
      features[b][1].slice(0, r, r + 2).slice(1, c, c + 2) = 0;
      xyz[b][2].slice(0, r, r + 2).slice(1, c, c + 2) = 0.5;  // it stands above the table
      target[b] = xyz[b].slice(1, r, r + 2).slice(2, c, c + 2).mean({1, 2});
    }
    features = torch::cat({features, xyz}, 1);
  };
  ObjectPoints op(5, 8, 2, 1, 0);
  torch::optim::Adam opt(op->parameters(), torch::optim::AdamOptions(1e-2));
  torch::Tensor f, xyz, target;
  for (int step = 0; step < 300; ++step) {
    make(f, xyz, target);
    const auto loss =
        (op(f, xyz, torch::Tensor()).select(1, 0).slice(1, 0, 3) - target).pow(2).mean();
    opt.zero_grad();
    loss.backward();
    opt.step();
  }
  torch::NoGradGuard g;
  make(f, xyz, target);
  const auto error =
      (op(f, xyz, torch::Tensor()).select(1, 0).slice(1, 0, 2) - target.slice(1, 0, 2))
          .pow(2)
          .mean()
          .sqrt();
  const double pixel = 2.0 / double(n - 1);
  EXPECT_LT(error.item<double>(), 0.25 * pixel)
      << "RMS error " << error.item<double>() / pixel << " px";
  // Against knowing nothing: the spread of the object's position is about 0.55 (x and y).
  EXPECT_GT(target.slice(1, 0, 2).std().item<double>(), 0.4);
}

TEST(PolicyConfigTest, ObjectPointsAreReadBackCheckedAndAddOneTokenPerCamera) {
  PolicyConfig c = micro(Variant::kPmpCat);
  c.object_points = {5, 12, 3};
  const PolicyConfig back = policy_config_from_json(policy_config_to_json(c));
  EXPECT_EQ(back.object_points.keypoints, 5);
  EXPECT_EQ(back.object_points.width, 12);
  EXPECT_EQ(back.object_points.layers, 3);
  try {
    PolicyConfig rgb = micro(Variant::kRgb);
    rgb.object_points.keypoints = 2;
    validate(rgb);
    ADD_FAILURE() << "object points on an RGB policy were accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("object_points.keypoints"), std::string::npos) << e.what();
  }
  EXPECT_THROW(policy_config_from_json({{"object_points", {{"keypoint", 2}}}}),
               std::invalid_argument);
  // Tokens: language, per camera (RGB, XYZ), the object points of all cameras, state. The
  // object points read every camera's RGB and point map, and nothing else.
  torch::manual_seed(4);
  Policy policy(c);
  policy->eval();
  const auto obs = policy->example_observation(2);
  torch::NoGradGuard g;
  const auto base = policy->encode(obs);
  ASSERT_EQ(base.size(1), 7);
  const auto changed = [&](const Observation& o) { return changed_tokens(policy, o, base); };
  using V = std::vector<int64_t>;
  auto o = obs;
  o.rgb["static"] = 255 - obs.rgb.at("static");
  EXPECT_EQ(changed(o), (V{1, 5}));
  o = obs;
  o.pointmap["gripper"] = obs.pointmap.at("gripper") * 2 + 1;
  EXPECT_EQ(changed(o), (V{4, 5}));
  o = obs;
  o.state = obs.state + 1;
  EXPECT_EQ(changed(o), (V{6}));
}

// probe.points: the listed object-state values are the object points' positions through
// the per-axis BatchNorm (the identity at initialisation, in eval mode) and nothing else; the
// probe's loss teaches the maps only when attached.
TEST(ProbeTest, PointsAreTheObjectPointsPositionsAndTeachTheMapsWhenAttached) {
  for (const bool detach : {false, true}) {
    SCOPED_TRACE(detach ? "detached" : "attached");
    PolicyConfig c = micro(Variant::kPmpCat);
    c.object_points = {2, 8, 2};
    c.probe.weight = 1;
    c.probe.dim = 6;
    c.probe.detach = detach;
    c.probe.points = {{3, -1, 5}};
    torch::manual_seed(5);
    Policy policy(c);
    auto batch = example_batch(policy, 4);
    batch.observation.object_state = torch::randn({4, 6});
    {
      policy->eval();
      torch::NoGradGuard g;
      const auto tokens = policy->encode(batch.observation);
      const auto estimate = policy->probe_from_tokens(tokens);
      ASSERT_EQ(estimate.sizes(), (std::vector<int64_t>{4, 6}));
      EXPECT_TRUE(torch::allclose(policy->probe(batch.observation), estimate));
      // Index 3 <- x, 5 <- z of the first object point, through the affine set here.
      const auto position = policy->object_points(batch.observation, torch::Tensor());
      ASSERT_EQ(position.sizes(), (std::vector<int64_t>{4, 2, 4}));
      const auto coordinates = probe_point_coordinates(c.probe);
      ASSERT_EQ(coordinates.size(), 2u);
      EXPECT_EQ(coordinates[1].axis, 2);
      EXPECT_EQ(coordinates[1].index, 5);
      PolicyConfig moved_config = c;
      moved_config.probe.point_scale = {2.0, -1.0};
      moved_config.probe.point_offset = {0.5, 0.25};
      Policy moved_policy(moved_config);
      moved_policy->eval();
      {
        auto dst = moved_policy->named_parameters();
        for (const auto& q : policy->named_parameters()) dst[q.key()].copy_(q.value());
      }
      const auto moved = moved_policy->probe_from_tokens(moved_policy->encode(batch.observation));
      EXPECT_TRUE(torch::allclose(moved.select(1, 3), position.select(1, 0).select(1, 0) * 2 + 0.5,
                                  1e-4, 1e-5));
      EXPECT_TRUE(torch::allclose(moved.select(1, 5), 0.25 - position.select(1, 0).select(1, 2),
                                  1e-4, 1e-5));
      // The MLP keeps the values the points do not give.
      EXPECT_TRUE(torch::equal(moved.select(1, 4), estimate.select(1, 4)));
      moved_config.probe.point_scale = {1.0};
      EXPECT_THROW(validate(moved_config), std::invalid_argument);  // 1 value, 2 coordinates
    }
    policy->train();
    const auto sigma = torch::full({4}, 0.5);
    const auto noise = torch::randn({4, c.horizon, c.action_dim});
    const auto terms = policy->loss_terms(batch, sigma, noise);
    ASSERT_TRUE(terms.probe.defined());
    policy->zero_grad();
    terms.probe.backward();
    double maps = 0;
    for (const auto& p : policy->named_parameters())
      if (p.key().rfind("objects_", 0) == 0 && p.key().find("proj") == std::string::npos &&
          p.value().grad().defined())
        maps += p.value().grad().abs().sum().item<double>();
    if (detach)
      EXPECT_EQ(maps, 0.0);
    else
      EXPECT_GT(maps, 0.0);
  }
  PolicyConfig bad = micro(Variant::kPmpCat);
  bad.probe.weight = 1;
  bad.probe.points = {{0, 1, 2}};
  EXPECT_THROW(validate(bad), std::invalid_argument);  // no object points
  bad.object_points.keypoints = 1;
  bad.probe.dim = 2;
  EXPECT_THROW(validate(bad), std::invalid_argument);  // index 2 past 2 values
  EXPECT_THROW(policy_config_from_json({{"probe", {{"weight", 1}, {"points", {{0, 1}}}}}}),
               std::invalid_argument);
}

TEST(PolicyTest, PyTorchReferenceHasTheSameParameterCounts) {
  if (!python_torch_available()) GTEST_SKIP() << "/usr/bin/python3 has no torch";
  testing::TempDir dir;
  std::vector<PolicyConfig> configs;
  for (auto v : kAllVariants) configs.push_back(micro(v));
  configs.push_back(micro(Variant::kPmpCat, BackboneKind::kTransformer));
  configs.push_back(micro(Variant::kPmpAttn, BackboneKind::kXBlock, ImageEncoder::kConvNeXtV2Atto));
  configs.back().cameras = {{"static", 32, 32}};
  configs.push_back(micro(Variant::kPmp6ch, BackboneKind::kXBlock, ImageEncoder::kResNet50));
  configs.back().language = {LanguageSource::kStored, 12, {}, ""};
  configs.back().encoder.norm = Norm::kBatch;
  configs.back().state_dim = 0;
  configs.push_back(micro(Variant::kPmpAdd, BackboneKind::kXBlock, ImageEncoder::kResNet34));
  configs.back().encoder.film = false;
  std::string args;
  for (size_t i = 0; i < configs.size(); ++i) {
    const auto path = (dir / ("c" + std::to_string(i) + ".json")).string();
    std::ofstream(path) << policy_config_to_json(configs[i]).dump();
    args += " " + path;
  }
  const auto out = (dir / "counts.json").string();
  ASSERT_EQ(std::system(("/usr/bin/python3 " PMP_POLICY_REFERENCE_SCRIPT " --count-only --config" +
                         args + " > " + out)
                            .c_str()),
            0);
  std::ifstream in(out);
  const auto counts = nlohmann::json::parse(in).at("parameters");
  ASSERT_EQ(counts.size(), configs.size());
  for (size_t i = 0; i < configs.size(); ++i)
    EXPECT_EQ(counts[i].get<int64_t>(), count_parameters(configs[i]).total)
        << configs[i].name << " " << to_string(configs[i].backbone.kind) << " "
        << to_string(configs[i].encoder.kind);
}

TEST(PolicyTest, PredictIsBatchableAndDenormalises) {
  torch::manual_seed(1);
  Policy policy(micro(Variant::kPmpCat));
  policy->eval();
  const auto obs = policy->example_observation(2);
  // Encoding a batch equals encoding its samples one at a time (GroupNorm, eval mode).
  Observation first = obs;
  for (auto* m : {&first.rgb, &first.pointmap})
    for (auto& [k, t] : *m) t = t.slice(0, 0, 1);
  first.state = obs.state.slice(0, 0, 1);
  first.lang_id = obs.lang_id.slice(0, 0, 1);
  torch::NoGradGuard g;
  EXPECT_LT((policy->encode(obs)[0] - policy->encode(first)[0]).abs().max().item<double>(), 1e-5);
  torch::manual_seed(9);
  const auto raw = policy->sample(obs, 6);
  EXPECT_EQ(policy->network_evaluations(), 6);
  torch::manual_seed(9);  // the same seed, the same chunk
  EXPECT_LT((policy->sample(obs, 6) - raw).abs().max().item<double>(), 1e-6);
}

// The conditioning tokens are [language, per camera RGB then XYZ (Cat), state]: changing one
// input changes only its token. FiLM starts as the identity, so a different instruction changes
// only the language token of an untrained policy.
TEST(PolicyTest, ConditioningTokensAreInTheDocumentedOrder) {
  torch::manual_seed(2);
  Policy policy(micro(Variant::kPmpCat));
  policy->eval();
  const auto obs = policy->example_observation(2);
  torch::NoGradGuard g;
  const auto base = policy->encode(obs);
  ASSERT_EQ(base.size(1), 6);  // language, 2 cameras x (RGB, XYZ), state
  const auto changed = [&](const Observation& o) { return changed_tokens(policy, o, base); };
  using V = std::vector<int64_t>;
  auto o = obs;
  o.lang_id = 1 - obs.lang_id;
  EXPECT_EQ(changed(o), V{0});
  o = obs;
  o.rgb["static"] = 255 - obs.rgb.at("static");
  EXPECT_EQ(changed(o), V{1});
  o = obs;
  o.pointmap["static"] = obs.pointmap.at("static") * 2 + 1;
  EXPECT_EQ(changed(o), V{2});
  o = obs;
  o.rgb["gripper"] = 255 - obs.rgb.at("gripper");
  EXPECT_EQ(changed(o), V{3});
  o = obs;
  o.pointmap["gripper"] = obs.pointmap.at("gripper") * 2 + 1;
  EXPECT_EQ(changed(o), V{4});
  o = obs;
  o.state = obs.state + 1;
  EXPECT_EQ(changed(o), V{5});
  // The language and state tokens are their projections.
  auto params = policy->named_parameters();
  const auto lang = torch::linear(params["lang_vocab.weight"].index_select(0, obs.lang_id),
                                  params["lang_proj.weight"], params["lang_proj.bias"]);
  EXPECT_LT((lang - base.select(1, 0)).abs().max().item<double>(), 1e-6);
  const auto state =
      torch::linear(obs.state, params["state_proj.weight"], params["state_proj.bias"]);
  EXPECT_LT((state - base.select(1, 5)).abs().max().item<double>(), 1e-6);
  // Learned positions for the T conditioning and H action tokens; the σ token has none.
  EXPECT_EQ(policy->score_network()->positions.sizes(),
            (std::vector<int64_t>{1, 6 + policy->config().horizon, 32}));
}

TEST(PolicyTest, DepthAcceptsTheReadersLayouts) {
  torch::manual_seed(4);
  Policy policy(micro(Variant::kDepth));
  policy->eval();
  auto obs = policy->example_observation(2);  // depth {B, H, W}
  torch::NoGradGuard g;
  const auto base = policy->encode(obs);
  for (int layout = 0; layout < 3; ++layout) {
    auto o = obs;
    for (auto& [cam, d] : o.depth)
      d = layout == 0   ? d.unsqueeze(-1)                // {B, H, W, 1}
          : layout == 1 ? d.unsqueeze(1)                 // {B, 1, H, W}: history 1
                        : d.unsqueeze(1).unsqueeze(-1);  // {B, 1, H, W, 1}
    EXPECT_LT((policy->encode(o) - base).abs().max().item<double>(), 1e-6) << layout;
  }
  auto o = obs;
  o.depth["static"] = obs.depth.at("static").unsqueeze(1).repeat({1, 2, 1, 1}).unsqueeze(-1);
  EXPECT_THROW(policy->encode(o), c10::Error);  // history 2
}

TEST(PolicyTest, MissingObservationsAreReportedByName) {
  Policy policy(micro(Variant::kPmpXyz));
  auto obs = policy->example_observation(1);
  obs.pointmap.erase("gripper");
  try {
    policy->encode(obs);
    FAIL() << "expected an error";
  } catch (const c10::Error& e) {
    EXPECT_NE(std::string(e.what()).find("pointmap/gripper"), std::string::npos);
  }
}

// Overfitting: every variant memorises a tiny fixed dataset (two observation/chunk pairs).
// Each Adam step encodes the two observations once and scores each chunk under 32 σ and noise
// draws (the EDM loss of the pair repeated 32 times, at the encoders' cost of two samples), so
// the noisy diffusion objective gets a usable gradient; the learning rate decays (cosine) so
// the end settles. The EDM loss is measured with Policy::loss on the same fixed σ and noise
// draws (64 per pair, from a seeded generator) before and after, and must fall by an order of
// magnitude; the DDIM sample must then reproduce the training chunks (its error falls 10x).
Batch repeat_batch(const Batch& b, int64_t times) {
  Batch r;
  const auto rep = [&](const torch::Tensor& t) {
    if (!t.defined()) return t;
    std::vector<int64_t> reps(size_t(t.dim()), 1);
    reps[0] = times;
    return t.repeat(reps);
  };
  auto& o = r.observation;
  const auto& i = b.observation;
  for (const auto& [k, t] : i.rgb) o.rgb[k] = rep(t);
  for (const auto& [k, t] : i.pointmap) o.pointmap[k] = rep(t);
  for (const auto& [k, t] : i.depth) o.depth[k] = rep(t);
  o.point_cloud = rep(i.point_cloud);
  o.patches = rep(i.patches);
  o.patch_centers = rep(i.patch_centers);
  o.state = rep(i.state);
  o.object_state = rep(i.object_state);
  o.lang_emb = rep(i.lang_emb);
  o.lang_id = rep(i.lang_id);
  r.actions = rep(b.actions);
  return r;
}

void expect_overfits(PolicyConfig c) {
  SCOPED_TRACE(c.name + " " + to_string(c.backbone.kind));
  torch::manual_seed(42);
  Policy policy(c);
  const auto data = example_batch(policy, 2);
  const int64_t draws = 32;
  const int steps = 250;
  const double lr = 5e-3;
  const auto eval_batch = repeat_batch(data, 64);
  const auto actions = data.actions.repeat({draws, 1, 1});
  auto score = policy->score_network();
  const auto eval_loss = [&] {
    torch::NoGradGuard g;
    auto gen = at::detail::createCPUGenerator(77);
    return policy->loss(eval_batch, gen).item<double>();
  };
  const auto sample_error = [&] {
    torch::manual_seed(5);
    return (policy->sample(data.observation) - data.actions).pow(2).mean().item<double>();
  };
  const double initial = eval_loss(), initial_error = sample_error();
  torch::optim::Adam opt(policy->parameters(), torch::optim::AdamOptions(lr));
  for (int step = 0; step < steps; ++step) {
    const double rate = lr * (0.02 + 0.98 * 0.5 * (1 + std::cos(M_PI * step / steps)));
    for (auto& group : opt.param_groups())
      static_cast<torch::optim::AdamOptions&>(group.options()).lr(rate);
    opt.zero_grad();
    const auto cond = policy->encode(data.observation).repeat({draws, 1, 1});
    edm_loss([&](const torch::Tensor& x_in,
                 const torch::Tensor& c_noise) { return score(x_in, c_noise, cond); },
             actions, sample_training_sigma(actions.size(0), c.edm), torch::randn_like(actions), {},
             c.edm.sigma_data)
        .backward();
    opt.step();
  }
  const double final_loss = eval_loss(), final_error = sample_error();
  std::printf("overfit %-16s %-11s loss %.4f -> %.4f (%.1fx), sample error %.4f -> %.5f (%.0fx)\n",
              c.name.c_str(), to_string(c.backbone.kind).c_str(), initial, final_loss,
              initial / final_loss, initial_error, final_error, initial_error / final_error);
  EXPECT_LT(final_loss, initial / 10) << "loss: initial " << initial << " final " << final_loss;
  EXPECT_LT(final_error, initial_error / 10)
      << "sample error: initial " << initial_error << " final " << final_error;
}

class PolicyOverfitTest : public ::testing::TestWithParam<PolicyConfig> {};

TEST_P(PolicyOverfitTest, LossFallsByAnOrderOfMagnitude) { expect_overfits(GetParam()); }

// One 24x24 camera keeps 250 steps of every variant within a few seconds.
std::vector<PolicyConfig> overfit_configs() {
  std::vector<PolicyConfig> configs;
  for (auto v : kAllVariants) configs.push_back(micro(v));
  // The Transformer backbone ablation, and the ConvNeXt-V2 encoder.
  configs.push_back(micro(Variant::kPmpCat, BackboneKind::kTransformer));
  for (auto& c : configs) c.cameras = {{"static", 24, 24}};
  configs.push_back(micro(Variant::kPmpXyz, BackboneKind::kXBlock, ImageEncoder::kConvNeXtV2Atto));
  configs.back().cameras = {{"static", 32, 32}};
  configs.back().encoder.base_width = 8;
  configs.back().name += "-convnext";
  configs.push_back(micro_state());
  return configs;
}

INSTANTIATE_TEST_SUITE_P(EveryVariant, PolicyOverfitTest, ::testing::ValuesIn(overfit_configs()),
                         [](const ::testing::TestParamInfo<PolicyConfig>& info) {
                           std::string n =
                               info.param.name + "_" + to_string(info.param.backbone.kind);
                           for (auto& ch : n)
                             if (!std::isalnum(static_cast<unsigned char>(ch))) ch = '_';
                           return n;
                         });

TEST(LanguageTest, VocabularyInstructionsAndIdsAgree) {
  Policy policy(micro(Variant::kRgb));
  Observation by_text, by_id;
  by_text.instructions = {"push the button", "open the drawer"};
  by_id.lang_id = torch::tensor({1, 0}, torch::kInt64);
  EXPECT_TRUE(policy->language_feature(by_text).equal(policy->language_feature(by_id)));
  by_text.instructions = {"dance"};
  EXPECT_THROW(policy->language_feature(by_text), c10::Error);
}

TEST(LanguageTest, LoadsATorchScriptTextEncoder) {
  if (!python_torch_available()) GTEST_SKIP() << "/usr/bin/python3 has no torch";
  testing::TempDir dir;
  const auto module = (dir / "text.pt").string(), expect = (dir / "expect.txt").string();
  {
    std::ofstream py(dir / "make.py");
    py << "import torch\nfrom typing import List\n"
          "class Enc(torch.nn.Module):\n"
          "    def __init__(self):\n"
          "        super().__init__()\n"
          "        self.table = torch.nn.Parameter(torch.randn(128, 8))\n"
          "    def forward(self, texts: List[str]) -> torch.Tensor:\n"
          "        rows = []\n"
          "        for t in texts:\n"
          "            ids = [ord(c) % 128 for c in t]\n"
          "            rows.append(self.table[torch.tensor(ids)].mean(0))\n"
          "        return torch.stack(rows)\n"
          "torch.manual_seed(0)\n"
          "m = torch.jit.script(Enc())\n"
          "m.save('"
       << module
       << "')\n"
          "e = m(['open the drawer'])[0]\n"
          "open('"
       << expect << "', 'w').write(' '.join(repr(float(v)) for v in e))\n";
  }
  ASSERT_EQ(std::system(("/usr/bin/python3 " + (dir / "make.py").string()).c_str()), 0);
  auto c = micro(Variant::kRgb);
  c.language = {LanguageSource::kTorchScript, 8, {}, module};
  Policy policy(c);
  Observation obs;
  obs.instructions = {"open the drawer", "push the button", "open the drawer"};
  const auto f = policy->language_feature(obs);
  ASSERT_EQ(f.sizes(), (std::vector<int64_t>{3, 8}));
  std::ifstream in(expect);
  for (int i = 0; i < 8; ++i) {
    double v = 0;
    in >> v;
    EXPECT_NEAR(f[0][i].item<double>(), v, 1e-6);
  }
  EXPECT_TRUE(f[0].equal(f[2]));
  EXPECT_FALSE(f[0].equal(f[1]));
  // The encoder is frozen: it contributes no trainable parameters and the policy trains.
  auto batch = example_batch(policy, 2);
  batch.observation.instructions = {"open the drawer", "push the button"};
  policy->loss(batch).backward();
}

TEST(WeightLoadingTest, LoadsAStateDictSavedByPyTorch) {
  if (!python_torch_available()) GTEST_SKIP() << "/usr/bin/python3 has no torch";
  testing::TempDir dir;
  FilmResNet resnet(ImageEncoderConfig{ImageEncoder::kResNet18, 8, true, Norm::kBatch}, 3, 0);
  // The Python side fills every tensor named by the module with (index + 1) / 1000 and adds a
  // classifier entry, as a torchvision state dict has.
  nlohmann::json names = nlohmann::json::array();
  std::vector<std::pair<std::string, torch::Tensor>> entries;
  for (auto& p : resnet.named_parameters()) entries.emplace_back(p.key(), p.value());
  for (auto& b : resnet.named_buffers()) entries.emplace_back(b.key(), b.value());
  for (auto& [k, t] : entries)
    names.push_back({{"name", "backbone." + k}, {"shape", t.sizes().vec()}});
  std::ofstream(dir / "names.json") << names.dump();
  {
    std::ofstream py(dir / "make.py");
    py << "import json, torch\n"
          "names = json.load(open('"
       << (dir / "names.json").string()
       << "'))\n"
          "sd = {}\n"
          "for i, e in enumerate(names):\n"
          "    dtype = torch.int64 if e['name'].endswith('num_batches_tracked') else "
          "torch.float32\n"
          "    sd[e['name']] = torch.full(e['shape'], (i + 1) / 1000.0).to(dtype)\n"
          "sd['backbone.fc.weight'] = torch.zeros(10, 64)\n"
          "torch.save(sd, '"
       << (dir / "sd.pt").string() << "')\n";
  }
  ASSERT_EQ(std::system(("/usr/bin/python3 " + (dir / "make.py").string()).c_str()), 0);
  const auto report = load_state_dict_file(resnet, (dir / "sd.pt").string(), "backbone.", "");
  EXPECT_EQ(report.loaded.size(), entries.size());
  EXPECT_TRUE(report.missing.empty());
  ASSERT_EQ(report.unexpected.size(), 1u);
  EXPECT_EQ(report.unexpected[0], "fc.weight");
  for (size_t i = 0; i < entries.size(); ++i) {
    if (entries[i].second.scalar_type() != torch::kFloat32) continue;
    EXPECT_NEAR(entries[i].second.flatten()[0].item<double>(), double(i + 1) / 1000.0, 1e-7)
        << entries[i].first;
  }
  // A shape mismatch names the key.
  FilmResNet wider(ImageEncoderConfig{ImageEncoder::kResNet18, 16, true, Norm::kBatch}, 3, 0);
  EXPECT_THROW(load_state_dict_file(wider, (dir / "sd.pt").string(), "backbone.", ""),
               std::invalid_argument);
}

}  // namespace
}  // namespace pmp::train
