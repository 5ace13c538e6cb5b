// Grad-CAM++ (train/explain.hpp): the formula against a hand computation on a hand-built
// network, and saliency of a policy that can only have learned from one region of its image.
#include "pmp/train/explain.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>

namespace pmp::train {
namespace {

TEST(GradCamTest, MatchesAHandComputationOnAHandBuiltNetwork) {
  // Features A {1, 2, 2, 2} and a score Y = sum_c v_c sum_ij A_cij^2 / 2, so g = v_c A_cij.
  const auto A = torch::tensor({1.0f, 2.0f, 0.0f, 1.0f,   // channel 0
                                0.5f, 0.0f, 3.0f, 1.0f})  // channel 1
                     .view({1, 2, 2, 2})
                     .requires_grad_(true);
  const auto v = torch::tensor({1.0f, -2.0f}).view({1, 2, 1, 1});
  const auto Y = (v * A.pow(2)).sum() / 2;
  Y.backward();
  const auto g = A.grad();
  ASSERT_TRUE(torch::allclose(g, v * A.detach()));
  const auto L = grad_cam_plus_plus(A.detach(), g);
  ASSERT_EQ(L.sizes(), (std::vector<int64_t>{1, 2, 2}));
  // By hand. Channel 0: g = A = [1 2; 0 1], sum A = 4.
  //   alpha = g^2 / (2 g^2 + 4 g^3): [1/6, 4/40; 0, 1/6]; w0 = 1/6 + 0.2 + 1/6 = 0.533333.
  // Channel 1: g = -2 A < 0 everywhere A > 0: ReLU(g) = 0, so w1 = 0.
  // L = ReLU(w0 A0) = 0.533333 * [1 2; 0 1].
  const double w0 = 1.0 / 6 + 4.0 / 40 * 2 + 1.0 / 6;
  EXPECT_NEAR(L[0][0][0].item<double>(), w0 * 1, 1e-6);
  EXPECT_NEAR(L[0][0][1].item<double>(), w0 * 2, 1e-6);
  EXPECT_NEAR(L[0][1][0].item<double>(), 0.0, 1e-6);
  EXPECT_NEAR(L[0][1][1].item<double>(), w0 * 1, 1e-6);
}

TEST(GradCamTest, ExplainsEveryViewEncoderOfAPolicyAtItsImageSize) {
  PolicyConfig c;
  c.variant = Variant::kPmpCat;
  c.cameras = {{"front", 32, 32}};
  c.encoder = {ImageEncoder::kResNet18, 8, false, Norm::kGroup};
  c.encoder.stem_pool = false;
  c.backbone = {BackboneKind::kXBlock, 1, 2, 32};
  c.action_dim = 3;
  c.horizon = 4;
  torch::manual_seed(0);
  Policy policy(c);
  const auto obs = policy->example_observation(1);
  const auto maps = explain_policy(policy, obs, 7);
  ASSERT_EQ(maps.size(), 2u);
  EXPECT_EQ(maps[0].input, "rgb/front");
  EXPECT_EQ(maps[1].input, "pointmap/front");
  for (const auto& m : maps) {
    EXPECT_EQ(m.map.sizes(), (std::vector<int64_t>{32, 32}));
    EXPECT_GE(m.map.min().item<double>(), 0.0);
    EXPECT_LE(m.map.max().item<double>(), 1.0 + 1e-6);
    EXPECT_GE(m.stage, 0);
  }
  // The policy's encoders are left as they were: no kept features, no gradient mode change.
  for (const auto& [name, enc] : policy->view_encoders()) {
    EXPECT_FALSE(enc->keep_features);
    EXPECT_TRUE(enc->stage_features.empty());
  }
  // With object points, their first maps' attention follows per camera: the shares of one
  // map over the cameras add up to 1, and each picture peaks at 1 on the camera it favours.
  PolicyConfig op = c;
  op.cameras = {{"front", 32, 32}, {"wrist", 16, 24}};
  op.object_points = {6, 4, 2};
  Policy with_points(op);
  const auto all = explain_policy(with_points, with_points->example_observation(1), 7);
  ASSERT_EQ(all.size(), 4u + 4u * 2u);  // 2 cameras x (RGB, XYZ), then 4 maps x 2 cameras
  for (int k = 0; k < 4; ++k) {
    const auto& front = all[size_t(4 + 2 * k)];
    const auto& wrist = all[size_t(5 + 2 * k)];
    EXPECT_EQ(front.input, "objects" + std::to_string(k) + "/front");
    EXPECT_EQ(wrist.input, "objects" + std::to_string(k) + "/wrist");
    EXPECT_EQ(front.map.sizes(), (std::vector<int64_t>{32, 32}));
    EXPECT_EQ(wrist.map.sizes(), (std::vector<int64_t>{16, 24}));
    EXPECT_NEAR(front.peak + wrist.peak, 1.0, 1e-5);
    EXPECT_NEAR(std::max(front.map.max().item<double>(), wrist.map.max().item<double>()), 1.0,
                1e-5);
    EXPECT_EQ(front.stage, -1);
  }
  PolicyConfig state = c;
  state.variant = Variant::kState;
  state.cameras.clear();
  state.state_dim = 2;
  Policy no_images(state);
  EXPECT_THROW(explain_policy(no_images, no_images->example_observation(1), 0),
               std::invalid_argument);
}

}  // namespace
}  // namespace pmp::train
