// EDM, the mLSTM cell and the score network (train/src/diffusion.cpp), including golden values
// from tests/train/golden/make_golden.py (an independent float64 PyTorch reference).
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "pmp/train/backbone.hpp"
#include "pmp/train/edm.hpp"
#include "pmp/train/runtime.hpp"

namespace pmp::train {
namespace {

// One thread, LibTorch's and OpenBLAS's: the models here are tiny, and on a shared 2-core
// machine every parallel region of a second thread waits for a descheduled core (measured 1 s
// per training step).
[[maybe_unused]] const bool kThreadsSet = [] {
  set_num_threads(1);
  return true;
}();

double max_abs_diff(const torch::Tensor& a, const torch::Tensor& b) {
  return (a - b).abs().max().item<double>();
}

TEST(EdmTest, ScalingsSatisfyThePreconditioningIdentities) {
  const double sd = 0.5;
  const auto sigma = torch::tensor({0.001, 0.05, 0.5, 1.857, 80.0}, torch::kFloat64);
  const auto c = edm_scalings(sigma, sd);
  // c_in normalises the input variance: c_in² (σ² + σ_d²) = 1.
  EXPECT_LT(max_abs_diff(c.c_in.pow(2) * (sigma.pow(2) + sd * sd), torch::ones_like(sigma)), 1e-12);
  // c_skip = σ_d² c_in², and c_out² = c_skip σ² (unit-variance training target).
  EXPECT_LT(max_abs_diff(c.c_skip, sd * sd * c.c_in.pow(2)), 1e-12);
  EXPECT_LT(max_abs_diff(c.c_out.pow(2), c.c_skip * sigma.pow(2)), 1e-12);
  // Var[(a − c_skip x)/c_out] = 1 for Var[a] = σ_d², x = a + σ ε.
  const auto target_var =
      ((1 - c.c_skip).pow(2) * sd * sd + c.c_skip.pow(2) * sigma.pow(2)) / c.c_out.pow(2);
  EXPECT_LT(max_abs_diff(target_var, torch::ones_like(sigma)), 1e-9);
  EXPECT_LT(max_abs_diff(c.c_noise, sigma.log() / 4), 1e-12);
  EXPECT_NEAR(c.c_skip[0].item<double>(), 1.0, 1e-5);  // σ → 0: D ≈ x
  EXPECT_NEAR(c.c_out[4].item<double>(), sd, 1e-4);    // σ → ∞: D ≈ σ_d F
}

TEST(EdmTest, TrainingSigmaQuantilesMatchTheTruncatedLogLogistic) {
  EdmConfig edm;
  auto gen = at::detail::createCPUGenerator(1234);
  const auto s = sample_training_sigma(200000, edm, gen).to(torch::kFloat64);
  EXPECT_GE(s.min().item<double>(), edm.sigma_min);
  EXPECT_LE(s.max().item<double>(), edm.sigma_max);
  const auto sorted = std::get<0>(s.sort());
  const double lo = training_sigma_cdf(edm.sigma_min, edm),
               hi = training_sigma_cdf(edm.sigma_max, edm);
  for (double p : {0.01, 0.1, 0.25, 0.5, 0.75, 0.9, 0.99}) {
    const double u = lo + p * (hi - lo);
    const double analytic = std::exp(edm.sigma_loc + edm.sigma_scale * std::log(u / (1 - u)));
    const double empirical = sorted[int64_t(p * (s.size(0) - 1))].item<double>();
    EXPECT_NEAR(std::log(empirical), std::log(analytic), 0.02) << "quantile " << p;
  }
  // The median of the untruncated law is exp(loc) = 0.5.
  EXPECT_NEAR(sorted[s.size(0) / 2].item<double>(), 0.5, 0.01);
}

TEST(EdmTest, ExponentialScheduleOfFourStepsMatchesThePaper) {
  const auto s = exponential_schedule(4, EdmConfig{});
  ASSERT_EQ(s.size(0), 5);
  const double expect[] = {80.0, 1.857, 0.0431, 0.001, 0.0};
  for (int i = 0; i < 5; ++i)
    EXPECT_NEAR(s[i].item<double>(), expect[i], expect[i] * 1e-3 + 1e-9) << i;
}

TEST(EdmTest, DdimWithAnExactDenoiserReturnsTheTargetInStepsEvaluations) {
  const auto target = torch::randn({3, 10, 7});
  for (int steps : {1, 4, 10}) {
    int calls = 0;
    const Denoiser exact = [&](const torch::Tensor& x, const torch::Tensor& sigma) {
      EXPECT_EQ(sigma.size(0), x.size(0));
      ++calls;
      return target;  // the data distribution is one point: D(x; σ) = a for every x, σ
    };
    const auto sigmas = exponential_schedule(steps, EdmConfig{});
    const auto x0 = torch::randn({3, 10, 7}) * 80.0;
    const auto out = ddim_sample(exact, x0, sigmas);
    EXPECT_EQ(calls, steps);
    EXPECT_LT(max_abs_diff(out, target), 1e-5);
  }
}

TEST(EdmTest, DdimFollowsTheFirstOrderUpdate) {
  // D(x) = x / 2: x_{i+1} = (r + (1 − r)/2) x_i with r = σ_{i+1}/σ_i.
  const auto sigmas = torch::tensor({4.0f, 2.0f, 1.0f});
  const auto x0 = torch::ones({1, 2, 2});
  const auto out =
      ddim_sample([](const torch::Tensor& x, const torch::Tensor&) { return x / 2; }, x0, sigmas);
  EXPECT_NEAR(out[0][0][0].item<double>(), 0.75 * 0.75, 1e-6);
}

TEST(EdmTest, LossIsZeroForThePerfectNetworkAndIgnoresPaddedSteps) {
  const double sd = 0.5;
  const auto a = torch::randn({4, 6, 3});
  const auto sigma = torch::tensor({0.01f, 0.3f, 1.0f, 20.0f});
  const auto noise = torch::randn({4, 6, 3});
  const auto perfect = [&](const torch::Tensor& x_in, const torch::Tensor& c_noise) {
    const auto s = (4 * c_noise).exp().view({-1, 1, 1});
    const auto c = edm_scalings(s, sd);
    const auto x = x_in / c.c_in;
    return (a - c.c_skip * x) / c.c_out;
  };
  EXPECT_LT(edm_loss(perfect, a, sigma, noise, {}, sd).item<double>(), 1e-8);
  // A network wrong only on padded steps has zero loss when they are masked.
  auto is_pad = torch::zeros({4, 6}, torch::kBool);
  is_pad.slice(1, 4).fill_(true);
  const auto wrong_on_pad = [&](const torch::Tensor& x_in, const torch::Tensor& c_noise) {
    auto f = perfect(x_in, c_noise).clone();
    f.slice(1, 4).add_(5.0);
    return f;
  };
  EXPECT_LT(edm_loss(wrong_on_pad, a, sigma, noise, is_pad, sd).item<double>(), 1e-8);
  EXPECT_GT(edm_loss(wrong_on_pad, a, sigma, noise, {}, sd).item<double>(), 1.0);
}

TEST(MLstmTest, ParallelFormEqualsTheRecurrentForm) {
  torch::manual_seed(7);
  const int64_t B = 2, NH = 4, S = 16, dqk = 8, dv = 16;
  const auto q = torch::randn({B, NH, S, dqk}), k = torch::randn({B, NH, S, dqk});
  const auto v = torch::randn({B, NH, S, dv});
  // Wide gate ranges (soft-capped like the layer does) exercise the stabiliser.
  const auto i = 15 * torch::tanh(torch::randn({B, NH, S}) * 10 / 15);
  const auto f = 15 * torch::tanh(torch::randn({B, NH, S}) * 10 / 15);
  const auto par = mlstm_parallel(q, k, v, i, f);
  const auto rec = mlstm_recurrent(q, k, v, i, f);
  ASSERT_EQ(par.sizes(), rec.sizes());
  EXPECT_LT(max_abs_diff(par, rec), 1e-5 * std::max(1.0, rec.abs().max().item<double>()));
  // A different input gate at the last step changes only the last output (causality).
  auto i2 = i.clone();
  i2.select(2, S - 1).add_(3.0);
  const auto par2 = mlstm_parallel(q, k, v, i2, f);
  EXPECT_LT(max_abs_diff(par2.slice(2, 0, S - 1), par.slice(2, 0, S - 1)), 1e-6);
  EXPECT_GT(max_abs_diff(par2.select(2, S - 1), par.select(2, S - 1)), 1e-4);
}

TEST(MLstmTest, LayerAndBlockAgreeInBothForms) {
  torch::manual_seed(3);
  XBlock block(64, 4);
  const auto x = torch::randn({2, 16, 64});
  EXPECT_LT(max_abs_diff(block(x, false), block(x, true)), 1e-5);
}

TEST(BackboneTest, FeedForwardSizeFollowsTheXLstmRule) {
  EXPECT_EQ(xblock_ffn_size(512), 1408);
  EXPECT_EQ(xblock_ffn_size(256), 704);
  EXPECT_EQ(xblock_ffn_size(128), 384);
}

TEST(BackboneTest, ScoreNetworksAreCausalOverActionTokens) {
  torch::manual_seed(5);
  for (auto kind : {BackboneKind::kXBlock, BackboneKind::kTransformer}) {
    ScoreNetwork net(BackboneConfig{kind, 2, 4, 32}, 3, 5, 2);
    const auto x = torch::randn({2, 5, 3}), c_noise = torch::randn({2}),
               cond = torch::randn({2, 2, 32});
    const auto y = net(x, c_noise, cond);
    ASSERT_EQ(y.sizes(), (std::vector<int64_t>{2, 5, 3}));
    auto x2 = x.clone();
    x2.select(1, 4).add_(1.0);
    const auto y2 = net(x2, c_noise, cond);
    EXPECT_LT(max_abs_diff(y2.slice(1, 0, 4), y.slice(1, 0, 4)), 1e-6) << to_string(kind);
    EXPECT_GT(max_abs_diff(y2.select(1, 4), y.select(1, 4)), 1e-5) << to_string(kind);
    // The observation tokens precede every action token, so all of them see a changed one.
    const auto y3 = net(x, c_noise, cond + torch::randn_like(cond));
    EXPECT_GT(max_abs_diff(y3.select(1, 0), y.select(1, 0)), 1e-5) << to_string(kind);
  }
}

// ----------------------------------------------------------------------------- golden values

class Golden {
 public:
  Golden() {
    const std::string dir = PMP_GOLDEN_DIR;
    std::ifstream js(dir + "/golden.json");
    index_ = nlohmann::json::parse(js)["tensors"];
    std::ifstream bin(dir + "/golden.bin", std::ios::binary);
    bin.seekg(0, std::ios::end);
    data_.resize(size_t(bin.tellg()) / sizeof(float));
    bin.seekg(0);
    bin.read(reinterpret_cast<char*>(data_.data()), std::streamsize(data_.size() * sizeof(float)));
  }
  torch::Tensor get(const std::string& name) const {
    const auto& e = index_.at(name);
    const auto shape = e.at("shape").get<std::vector<int64_t>>();
    const auto offset = e.at("offset").get<size_t>();
    return torch::from_blob(const_cast<float*>(data_.data() + offset), shape, torch::kFloat32)
        .clone();
  }
  // Copies every golden tensor named prefix + <parameter name> into the module; all must exist.
  void load(torch::nn::Module& m, const std::string& prefix) const {
    torch::NoGradGuard g;
    for (auto& p : m.named_parameters()) {
      ASSERT_TRUE(index_.contains(prefix + p.key())) << prefix + p.key();
      const auto t = get(prefix + p.key());
      ASSERT_EQ(t.sizes(), p.value().sizes()) << p.key();
      p.value().copy_(t);
    }
  }

 private:
  nlohmann::json index_;
  std::vector<float> data_;
};

TEST(GoldenTest, MLstmLayerMatchesTheReference) {
  const Golden g;
  MLstmLayer layer(16, 2);
  g.load(*layer, "mlstm/");
  const auto y = layer(g.get("mlstm/input"));
  EXPECT_LT(max_abs_diff(y, g.get("mlstm/output")), 1e-5);
}

TEST(GoldenTest, XBlockMatchesTheReference) {
  const Golden g;
  XBlock block(16, 2);
  g.load(*block, "xblock/");
  EXPECT_LT(max_abs_diff(block(g.get("xblock/input")), g.get("xblock/output")), 1e-5);
}

TEST(GoldenTest, OneDenoisingStepMatchesTheReference) {
  const Golden g;
  ScoreNetwork net(BackboneConfig{BackboneKind::kXBlock, 1, 2, 16}, 3, 4, 2);
  g.load(*net, "step/");
  const auto x = g.get("step/x"), sigma = g.get("step/sigma"), cond = g.get("step/cond");
  const auto c = edm_scalings(sigma.view({-1, 1, 1}), 0.5);
  const auto denoised = c.c_skip * x + c.c_out * net(c.c_in * x, c.c_noise.view({-1}), cond);
  EXPECT_LT(max_abs_diff(denoised, g.get("step/denoised")), 1e-5);
  const auto ratio = (g.get("step/sigma_next") / sigma).view({-1, 1, 1});
  EXPECT_LT(max_abs_diff(ratio * x + (1 - ratio) * denoised, g.get("step/x_next")), 1e-5);
}

}  // namespace
}  // namespace pmp::train
