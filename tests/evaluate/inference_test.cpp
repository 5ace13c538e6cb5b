// In-process inference (evaluate/src/inference.cpp): raw observations become exactly the
// training reader's inputs, chunks are seeded and denormalised, bad observations name the field.
#include "pmp/evaluate/inference.hpp"

#include <gtest/gtest.h>

#include "pmp/evaluate/prepare.hpp"
#include "pmp/preprocess/pointmap.hpp"
#include "serve_fixtures.hpp"

namespace pmp::evaluate {
namespace {

using testing::ServeEnvironment;

// The loader's sample of (episode, step): batch size 1, no shuffle, so sample i of the epoch
// is the i-th step in storage order.
datasets::Batch loader_sample(int64_t episode, int64_t step) {
  auto& env = ServeEnvironment::get();
  auto loader = datasets::Loader::open(env.dataset_path(), testing::micro_loader());
  EXPECT_TRUE(loader.ok()) << loader.status().message;
  int64_t skip = step;
  for (int64_t e = 0; e < episode; ++e) skip += env.dataset().episodes()[size_t(e)].num_steps;
  for (int64_t i = 0; i < skip; ++i) (*loader)->next();
  auto b = (*loader)->next();
  EXPECT_TRUE(b.has_value());
  EXPECT_EQ(b->samples[0].episode, episode);
  EXPECT_EQ(b->samples[0].step, step);
  return std::move(*b);
}

bool same_bytes(const torch::Tensor& t, const datasets::Tensor& ref) {
  const auto c = t.contiguous();
  return size_t(c.numel() * c.element_size()) == ref.bytes &&
         std::memcmp(c.data_ptr(), ref.data, ref.bytes) == 0;
}

TEST(InferenceTest, InputsAreBitIdenticalToTheTrainingReader) {
  auto& env = ServeEnvironment::get();
  auto policy = env.policy();
  const auto meta = describe_policy(policy);
  for (const auto& [episode, step] : std::vector<std::pair<int64_t, int64_t>>{{0, 0}, {1, 3}}) {
    const auto batch = loader_sample(episode, step);
    const auto frame = env.frame(episode, step);
    const auto obs = prepare_observation(policy, meta, frame.obs);
    for (const std::string cam : {"static", "gripper"}) {
      // On-the-fly point map (unproject_depth with min/max depth) + mean-std normalisation.
      EXPECT_TRUE(same_bytes(obs.pointmap.at(cam), batch.at("pointmap/" + cam)))
          << cam << " at " << episode << "/" << step;
      EXPECT_TRUE(same_bytes(obs.rgb.at(cam), batch.at("rgb/" + cam))) << cam;
    }
    EXPECT_TRUE(same_bytes(obs.state, batch.at("state")));  // min-max normalised
    ASSERT_EQ(obs.instructions.size(), 1u);
  }
}

TEST(InferenceTest, ChunkIsTheSeededSampleDenormalisedWithTheActionStatistics) {
  auto& env = ServeEnvironment::get();
  PolicyRunner runner(env.policy());
  const auto frame = env.frame(0, 2);
  const auto chunk = runner.act(frame.obs, 5);
  ASSERT_EQ(chunk.horizon, 4);
  ASSERT_EQ(chunk.action_dim, 8);
  EXPECT_EQ(chunk.seed, 5u);
  EXPECT_EQ(chunk.checkpoint_step, 7);

  // The same computation spelled out: prepared inputs, DDIM from a generator seeded with 5,
  // the reader's action normaliser inverted.
  auto policy = env.policy();
  const auto obs = prepare_observation(policy, describe_policy(policy), frame.obs);
  auto x = policy.policy->sample(obs, 0, at::detail::createCPUGenerator(5)).contiguous();
  std::vector<float> expected(x.data_ptr<float>(), x.data_ptr<float>() + x.numel());
  env.normalization().invert("actions", expected);
  EXPECT_EQ(chunk.actions, expected);

  // Denormalised: inside the dataset's action range (min-max maps [-1, 1] back to [min, max]
  // only for in-range predictions, so check the chunk is not still in normalised units).
  std::vector<float> normalised(x.data_ptr<float>(), x.data_ptr<float>() + x.numel());
  EXPECT_NE(chunk.actions, normalised);
}

TEST(InferenceTest, RelativeActionsGetTheObservedStateAddedBack) {
  auto& env = ServeEnvironment::get();
  const auto frame = env.frame(1, 2);
  PolicyRunner absolute(env.policy());
  auto relative_policy = env.policy();
  relative_policy.loader.relative_actions = 3;  // as if trained with loader.relative_actions=3
  PolicyRunner relative(std::move(relative_policy));
  const auto a = absolute.act(frame.obs, 11);
  const auto r = relative.act(frame.obs, 11);
  ASSERT_EQ(a.actions.size(), r.actions.size());
  ASSERT_EQ(frame.obs.state.dtype, formats::DType::kFloat32);
  const auto* state = static_cast<const float*>(frame.obs.state.data);
  for (int64_t t = 0; t < a.horizon; ++t)
    for (int64_t d = 0; d < a.action_dim; ++d) {
      const size_t i = size_t(t * a.action_dim + d);
      EXPECT_FLOAT_EQ(r.actions[i], a.actions[i] + (d < 3 ? state[d] : 0.0f)) << t << "/" << d;
    }
  // Without a state there is nothing to add back to: a named error, not a wrong chunk.
  auto no_state = frame.obs;
  no_state.state = {};
  EXPECT_THROW(relative.act(no_state, 11), ObservationError);
}

TEST(InferenceTest, SameSeedSameChunkOtherSeedOtherChunk) {
  auto& env = ServeEnvironment::get();
  PolicyRunner runner(env.policy());
  const auto frame = env.frame(1, 1);
  const auto a = runner.act(frame.obs, 1);
  const auto b = runner.act(frame.obs, 1);
  const auto c = runner.act(frame.obs, 2);
  EXPECT_TRUE(testing::same_actions(a, b));
  EXPECT_FALSE(testing::same_actions(a, c));
  // Unseeded calls take RunnerOptions::seed, +1, ... and report it, so they can be replayed.
  PolicyRunner counted(env.policy(), {.seed = 100});
  const auto u0 = counted.act(frame.obs, std::nullopt);
  const auto u1 = counted.act(frame.obs, std::nullopt);
  EXPECT_EQ(u0.seed, 100u);
  EXPECT_EQ(u1.seed, 101u);
  EXPECT_TRUE(testing::same_actions(u1, runner.act(frame.obs, 101)));
}

TEST(InferenceTest, SeveralSamplesReduceToTheirMeanOrTheirMedoid) {
  auto& env = ServeEnvironment::get();
  const auto frame = env.frame(1, 1);
  using Reduce = RunnerOptions::SampleReduce;
  PolicyRunner one(env.policy());
  PolicyRunner mean(env.policy(), {.samples = 8, .sample_reduce = Reduce::kMean});
  PolicyRunner medoid(env.policy(), {.samples = 8, .sample_reduce = Reduce::kMedoid});
  PolicyRunner all_neighbours(
      env.policy(), {.samples = 8, .sample_reduce = Reduce::kMedoid, .medoid_neighbours = 8});
  // The medoid's neighbourhood of every sample is the mean; the medoid alone is not.
  const auto m = mean.act(frame.obs, 3);
  EXPECT_EQ(m.horizon, one.act(frame.obs, 3).horizon);
  const auto n = all_neighbours.act(frame.obs, 3);
  ASSERT_EQ(m.actions.size(), n.actions.size());
  for (size_t i = 0; i < m.actions.size(); ++i) EXPECT_NEAR(m.actions[i], n.actions[i], 1e-5);
  EXPECT_FALSE(testing::same_actions(m, medoid.act(frame.obs, 3)));
  // Averaging 8 samples shrinks the spread over seeds (about 1/sqrt(8) for independent noise).
  auto spread = [&](PolicyRunner& r) {
    std::vector<ActionChunk> chunks;
    for (uint64_t seed = 0; seed < 12; ++seed) chunks.push_back(r.act(frame.obs, seed));
    double var = 0;
    for (size_t i = 0; i < chunks[0].actions.size(); ++i) {
      double mu = 0, sq = 0;
      for (const auto& c : chunks) mu += c.actions[i];
      mu /= double(chunks.size());
      for (const auto& c : chunks) sq += (c.actions[i] - mu) * (c.actions[i] - mu);
      var += sq / double(chunks.size());
    }
    return var;
  };
  EXPECT_LT(spread(mean), 0.5 * spread(one));
}

TEST(InferenceTest, ReadyPointMapsAndUint16DepthGiveTheSameInputs) {
  auto& env = ServeEnvironment::get();
  auto policy = env.policy();
  const auto meta = describe_policy(policy);
  auto frame = env.frame(0, 1);
  const auto from_depth = prepare_observation(policy, meta, frame.obs);

  // A ready point map computed by the client with the same function and range.
  std::map<std::string, std::vector<float>> points;
  RawObservation ready = frame.obs;
  for (auto& [cam, c] : ready.cameras) {
    auto& p = points[cam];
    p.resize(size_t(testing::kHeight * testing::kWidth * 3));
    std::vector<uint8_t> valid(size_t(testing::kHeight * testing::kWidth));
    preprocess::UnprojectOptions o;
    o.min_depth = policy.loader.min_depth;
    o.max_depth = policy.loader.max_depth;
    Pose pose;
    std::copy(c.camera_to_world->begin(), c.camera_to_world->end(), pose.begin());
    preprocess::unproject_depth(static_cast<const float*>(c.depth.data), *c.intrinsics, pose, o,
                                p.data(), valid.data());
    c.pointmap = ArrayView::of(p.data(), {testing::kHeight, testing::kWidth, 3});
    c.depth = {};
    c.intrinsics.reset();
  }
  const auto from_ready = prepare_observation(policy, meta, ready);
  for (const std::string cam : {"static", "gripper"})
    EXPECT_TRUE(torch::equal(from_depth.pointmap.at(cam), from_ready.pointmap.at(cam))) << cam;

  // uint16 millimetres with depth_scale: the reader's unproject_depth(uint16) path.
  std::map<std::string, std::vector<uint16_t>> mm;
  RawObservation u16 = frame.obs;
  for (auto& [cam, c] : u16.cameras) {
    const auto* d = static_cast<const float*>(c.depth.data);
    auto& v = mm[cam];
    for (int64_t i = 0; i < c.depth.elements(); ++i)
      v.push_back(std::isfinite(d[i]) ? uint16_t(std::lround(d[i] * 1000)) : 0);
    c.depth = ArrayView::of(v.data(), {testing::kHeight, testing::kWidth});
    c.depth_scale = 0.001f;
  }
  const auto from_mm = prepare_observation(policy, meta, u16);
  for (const std::string cam : {"static", "gripper"}) {
    // Millimetre rounding moves points by at most ~1 mm (before normalisation by the std).
    const auto diff = (from_mm.pointmap.at(cam) - from_depth.pointmap.at(cam)).abs().max();
    EXPECT_LT(diff.item<float>(), 0.05f) << cam;
    EXPECT_FALSE(torch::equal(from_mm.pointmap.at(cam), from_depth.pointmap.at(cam))) << cam;
  }
}

TEST(InferenceTest, MetadataDescribesInputsSizesAndLanguage) {
  auto& env = ServeEnvironment::get();
  const auto m = describe_policy(env.policy());
  ASSERT_EQ(m.cameras.size(), 2u);
  EXPECT_EQ(m.cameras[0].name, "static");
  EXPECT_EQ(m.cameras[0].height, testing::kHeight);
  EXPECT_EQ(m.cameras[0].width, testing::kWidth);
  EXPECT_TRUE(m.cameras[0].rgb);
  EXPECT_TRUE(m.cameras[0].pointmap);
  EXPECT_FALSE(m.cameras[0].depth);
  EXPECT_EQ(m.action_dim, 8);
  EXPECT_EQ(m.horizon, 4);
  EXPECT_EQ(m.state_dim, 8);
  EXPECT_EQ(m.state_key, "state");
  EXPECT_EQ(m.language, "vocabulary");
  EXPECT_EQ(m.vocabulary.size(), 2u);
  EXPECT_EQ(m.sampling_steps, 2);
  EXPECT_FLOAT_EQ(m.max_depth, 3.0f);
  EXPECT_TRUE(m.normalization.contains("actions"));
  // The JSON form reads back to the same metadata.
  EXPECT_EQ(PolicyMetadata::from_json(m.to_json()).to_json(), m.to_json());
}

TEST(InferenceTest, BadObservationsNameTheField) {
  auto& env = ServeEnvironment::get();
  PolicyRunner runner(env.policy());
  const auto frame = env.frame(0, 0);
  const auto expect_error = [&](RawObservation obs, const std::string& needle) {
    try {
      runner.act(obs, 0);
      ADD_FAILURE() << "no error; expected one mentioning " << needle;
    } catch (const ObservationError& e) {
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    }
  };
  auto o = frame.obs;
  o.cameras.erase("gripper");
  expect_error(o, "camera 'gripper' is missing");
  o = frame.obs;
  o.cameras["static"].rgb.shape = {testing::kHeight, 3};
  expect_error(o, "camera 'static': rgb: expected uint8 [12,16,3]");
  o = frame.obs;
  o.cameras["static"].rgb.dtype = formats::DType::kUInt16;
  expect_error(o, "camera 'static': rgb");
  o = frame.obs;
  o.cameras["gripper"].intrinsics.reset();
  expect_error(o, "camera 'gripper': depth needs intrinsics");
  o = frame.obs;
  o.cameras["gripper"].camera_to_world.reset();
  expect_error(o, "camera 'gripper': depth needs camera_to_world");
  o = frame.obs;
  o.cameras["gripper"].depth = {};
  expect_error(o, "send depth with K and camera_to_world");
  o = frame.obs;
  o.cameras["static"].intrinsics->fx = 0;
  expect_error(o, "fx > 0");
  o = frame.obs;
  o.state = {};
  expect_error(o, "state");
  o = frame.obs;
  o.state.shape = {3};
  expect_error(o, "state: expected float32 [8]");
  o = frame.obs;
  o.instruction = "make coffee";
  expect_error(o, "not in the policy's vocabulary");
  o = frame.obs;
  o.instruction.clear();
  expect_error(o, "instruction");
}

TEST(InferenceTest, HistoryAboveOneIsRefused) {
  auto loader = testing::micro_loader();
  loader.history = 2;
  EXPECT_THROW(PolicyRunner(ServeEnvironment::get().policy(loader)), std::invalid_argument);
}

}  // namespace
}  // namespace pmp::evaluate
