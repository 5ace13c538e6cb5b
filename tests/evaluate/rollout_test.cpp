// Closed-loop rollouts on the built-in suite: the scripted expert through the evaluation's
// rollout code reproduces sim::run_expert episode by episode, results do not depend on the
// thread count, random actions do worse, chains and rollout pictures are written.
#include "pmp/evaluate/rollout.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <opencv2/imgcodecs.hpp>

#include "pmp/formats/dataset.hpp"
#include "test_support.hpp"

namespace pmp::evaluate {
namespace {

namespace fs = std::filesystem;

sim::EnvOptions state_only() {
  sim::EnvOptions o;
  o.render = false;
  return o;
}

TEST(RolloutTest, ExpertThroughTheRolloutLoopMatchesRunExpert) {
  // Without stopping at the first success the loop is run_expert's: same seeds, same outcome
  // and the same number of steps, for every task.
  for (const auto& task : sim::tasks()) {
    sim::Env reference(task.name, state_only()), env(task.name, state_only());
    ExpertController expert;
    RolloutOptions ro;
    ro.stop_on_success = false;
    for (uint64_t seed : {100000000u, 100000001u}) {
      const sim::RolloutResult want = sim::run_expert(reference, seed);
      const Rollout got = run_rollout(env, expert, seed, ro);
      EXPECT_EQ(got.outcome.success, want.success) << task.name << " seed " << seed;
      EXPECT_EQ(got.outcome.steps, want.steps) << task.name << " seed " << seed;
      EXPECT_EQ(got.outcome.task, task.name);
      // The expert's TCP reaches the named object (its grasp point is the object's centre);
      // the drawer tasks name none.
      if (task.name == "pick_color" || task.name == "pick_shape" || task.name == "place_on_pad" ||
          task.name == "stack_blocks") {
        EXPECT_GE(got.outcome.target_distance_m, 0) << task.name;
        EXPECT_LT(got.outcome.target_distance_m, 0.02) << task.name << " seed " << seed;
      } else {
        EXPECT_LT(got.outcome.target_distance_m, 0) << task.name;
      }
    }
  }
}

TEST(RolloutTest, SuiteEvaluationOfTheExpertGivesItsSuccessRateOnAnyThreadCount) {
  SuiteOptions s;
  s.tasks = {"pick_color", "open_drawer", "press_button"};
  s.episodes = 4;
  s.env = state_only();
  s.rollout.stop_on_success = false;
  auto expert = [](int) { return std::make_unique<ExpertController>(); };
  s.threads = 1;
  const EvalResults one = evaluate_suite(s, expert);
  s.threads = 3;
  const EvalResults three = evaluate_suite(s, expert);
  ASSERT_EQ(one.episodes.size(), 12u);
  ASSERT_EQ(one.tasks.size(), 3u);
  EXPECT_EQ(one.policy, "expert");
  EXPECT_EQ(three.settings.threads, 3);
  // The known rate: sim::run_expert on the same seeds.
  int64_t expected = 0;
  for (const auto& task : s.tasks) {
    sim::Env env(task, state_only());
    for (int i = 0; i < s.episodes; ++i)
      expected += sim::run_expert(env, s.seed + uint64_t(i)).success;
  }
  EXPECT_EQ(one.average.successes, expected);
  EXPECT_GE(double(expected) / 12.0, 0.75);  // the scripted expert solves the tasks
  for (size_t i = 0; i < one.episodes.size(); ++i) {
    EXPECT_EQ(one.episodes[i].task, three.episodes[i].task);
    EXPECT_EQ(one.episodes[i].seed, three.episodes[i].seed);
    EXPECT_EQ(one.episodes[i].success, three.episodes[i].success) << i;
    EXPECT_EQ(one.episodes[i].steps, three.episodes[i].steps) << i;
  }
  EXPECT_EQ(one.tasks[1].task, "open_drawer");
  EXPECT_EQ(one.tasks[1].category, "articulated");
  EXPECT_EQ(one.tasks[1].stats.episodes, 4);
}

// State-only episodes of `tasks` on 2 threads.
SuiteOptions state_only_suite(std::vector<std::string> tasks, int episodes) {
  SuiteOptions s;
  s.tasks = std::move(tasks);
  s.episodes = episodes;
  s.env = state_only();
  s.threads = 2;
  return s;
}

TEST(RolloutTest, RandomActionsDoWorseThanTheExpert) {
  const SuiteOptions s = state_only_suite({"pick_color", "open_drawer"}, 4);
  const EvalResults random =
      evaluate_suite(s, [](int) { return std::make_unique<RandomController>(); });
  const EvalResults expert =
      evaluate_suite(s, [](int) { return std::make_unique<ExpertController>(); });
  EXPECT_EQ(random.policy, "random");
  EXPECT_LT(random.average.rate, expert.average.rate);
  // Random episodes run to the step limit unless they succeed by chance.
  for (const auto& e : random.episodes)
    if (!e.success) {
      EXPECT_EQ(e.steps, sim::task_info(e.task).max_steps);
    }
}

TEST(RolloutTest, JointErrorMakesTheExpertFailMoreOften) {
  const SuiteOptions s = state_only_suite({"pick_color", "stack_blocks"}, 6);
  auto with_error = [&](double rad) {
    return evaluate_suite(s, [rad](int) { return std::make_unique<ExpertController>(1.0, rad); });
  };
  const EvalResults clean = with_error(0), small = with_error(0.005), large = with_error(0.08);
  EXPECT_EQ(clean.average.successes, 12);
  // 5 mrad is within the tasks' tolerance (~1 mm at the gripper); 80 mrad (~4 cm) is not.
  EXPECT_GE(small.average.successes, 10);
  EXPECT_LE(large.average.successes, 4);
  // Seeded by the episode: the same error gives the same outcomes.
  const EvalResults again = with_error(0.08);
  for (size_t i = 0; i < large.episodes.size(); ++i)
    EXPECT_EQ(large.episodes[i].success, again.episodes[i].success) << i;
}

// Records the object state each plan sees; the expert drives.
class ObjectStateRecorder : public Controller {
 public:
  void reset(uint64_t seed) override {
    expert_.reset(seed);
    seen.clear();
  }
  PlannedChunk plan(const sim::Env& env, const sim::Observation& obs) override {
    seen.push_back(obs.object_state);
    truth.push_back(env.object_state());
    return expert_.plan(env, obs);
  }
  bool needs_images() const override { return false; }
  bool done() const override { return expert_.done(); }
  std::string kind() const override { return "recorder"; }
  std::vector<std::vector<float>> seen, truth;

 private:
  ExpertController expert_;
};

TEST(RolloutTest, ObjectStateErrorIsOneOffsetPerEpisodeOnThePositions) {
  sim::Env env("place_on_pad", state_only());
  const auto offsets = [&](double error, uint64_t seed) {
    ObjectStateRecorder rec;
    RolloutOptions ro;
    ro.object_state_error = error;
    ro.max_steps = 12;
    run_rollout(env, rec, seed, ro);
    std::vector<std::vector<float>> d;
    for (size_t t = 0; t < rec.seen.size(); ++t) {
      d.emplace_back(rec.seen[t].size());
      for (size_t i = 0; i < d.back().size(); ++i) d.back()[i] = rec.seen[t][i] - rec.truth[t][i];
    }
    return d;
  };
  for (const auto& step : offsets(0, 5))
    for (const float v : step) EXPECT_EQ(v, 0.0f);
  const auto a = offsets(0.02, 5), b = offsets(0.02, 5), c = offsets(0.02, 6);
  ASSERT_GE(a.size(), 2u);
  ASSERT_EQ(a[0].size(), size_t(sim::kObjectStateDim));
  double sum_sq = 0;
  for (size_t t = 0; t < a.size(); ++t)
    for (int i = 0; i < sim::kObjectStateDim; ++i) {
      const bool position = std::find(sim::kObjectStatePositionIndices.begin(),
                                      sim::kObjectStatePositionIndices.end(),
                                      i) != sim::kObjectStatePositionIndices.end();
      if (!position) {
        EXPECT_EQ(a[t][size_t(i)], 0.0f) << "value " << i;
      }
      EXPECT_NEAR(a[t][size_t(i)], a[0][size_t(i)], 1e-6) << "constant within the episode";
      EXPECT_EQ(a[t][size_t(i)], b[t][size_t(i)]) << "seeded by the episode";
      if (position && t == 0) sum_sq += double(a[0][size_t(i)]) * a[0][size_t(i)];
    }
  EXPECT_GT(sum_sq, 0);
  EXPECT_LT(std::sqrt(sum_sq / 6), 0.02 * 3);  // std 2 cm: six draws well within 3 sigma RMS
  EXPECT_NE(a[0][0], c[0][0]) << "another episode, another offset";
}

TEST(RolloutTest, ChainsStopAtTheFirstFailureAndScoreLikeCalvin) {
  SuiteOptions s;
  s.tasks = {"pick_color", "press_button"};
  s.episodes = 0;
  s.chains = 3;
  s.chain_length = 3;
  s.env = state_only();
  const EvalResults r = evaluate_suite(s, [](int) { return std::make_unique<ExpertController>(); });
  ASSERT_EQ(r.chains.size(), 3u);
  ASSERT_TRUE(r.chain.has_value());
  double total = 0;
  for (const auto& c : r.chains) {
    EXPECT_EQ(c.tasks.size(), 3u);
    ASSERT_FALSE(c.outcomes.empty());
    // Outcomes stop right after the first failure.
    for (size_t k = 0; k + 1 < c.outcomes.size(); ++k) EXPECT_TRUE(c.outcomes[k]);
    total += completed_in_a_row(c.outcomes);
  }
  EXPECT_DOUBLE_EQ(r.chain->average_length, total / 3.0);
  EXPECT_TRUE(r.episodes.empty());
}

TEST(RolloutTest, SavedRolloutsHavePictureStripsAndGifsPerCamera) {
  testing::TempDir dir;
  SuiteOptions s;
  s.tasks = {"open_drawer"};
  s.episodes = 2;
  s.save_rollouts = 1;
  s.env.width = 32;
  s.env.height = 24;
  s.rollout.max_steps = 6;
  s.rollout.record_columns = 4;
  s.media_dir = dir / "rollouts";
  const EvalResults r = evaluate_suite(s, [](int) { return std::make_unique<ExpertController>(); });
  ASSERT_EQ(r.rollouts.size(), 1u);  // only the first episode is saved
  const RolloutMedia& m = r.rollouts[0];
  EXPECT_EQ(m.seed, s.seed);
  ASSERT_EQ(m.files.size(), 2 * sim::kCameraNames.size());
  for (const auto& f : m.files) {
    const fs::path path = dir / f;  // "rollouts/<file>", relative to the eval directory
    ASSERT_TRUE(fs::exists(path)) << path;
    if (path.extension() == ".png") {
      const cv::Mat strip = cv::imread(path.string());
      ASSERT_FALSE(strip.empty());
      EXPECT_GT(strip.rows, 3 * 96);  // three rows (rgb, depth, point map) of 96-pixel tiles
    } else {
      std::ifstream in(path, std::ios::binary);
      std::string head(6, '\0');
      in.read(head.data(), 6);
      EXPECT_EQ(head, "GIF89a");
    }
  }
}

TEST(RolloutTest, SavedRolloutsAreRecordedStepByStepAsADataset) {
  testing::TempDir dir;
  SuiteOptions s;
  s.tasks = {"pick_color", "open_drawer"};
  s.episodes = 2;
  s.save_rollouts = 1;
  s.env.width = 32;
  s.env.height = 24;
  s.rollout.max_steps = 8;
  s.media_dir = dir / "rollouts";
  s.recordings_dir = dir / "recordings";
  fs::create_directories(s.recordings_dir / "stale");  // an older run's: replaced
  const EvalResults r = evaluate_suite(s, [](int) { return std::make_unique<ExpertController>(); });
  auto opened = formats::Dataset::open(s.recordings_dir);
  ASSERT_TRUE(opened.ok()) << opened.status().message;
  const formats::Dataset& ds = **opened;
  EXPECT_FALSE(fs::exists(s.recordings_dir / "stale"));
  ASSERT_EQ(ds.episodes().size(), 2u);  // the first episode of each task
  for (size_t i = 0; i < 2; ++i) {
    const formats::EpisodeInfo& e = ds.episodes()[i];
    const EpisodeOutcome* outcome = nullptr;
    for (const auto& o : r.episodes)
      if (e.key == o.task + "_" + std::to_string(o.seed)) outcome = &o;
    ASSERT_NE(outcome, nullptr) << e.key;
    EXPECT_EQ(e.num_steps, outcome->steps);  // one row per executed action
    EXPECT_EQ(e.metadata["success"], outcome->success);
    EXPECT_EQ(e.metadata["task"], outcome->task);
    ASSERT_EQ(e.language.size(), 1u);
    EXPECT_FALSE(e.language[0].text.empty());
    for (const auto& cam : sim::kCameraNames) {
      EXPECT_TRUE(e.has_stream("rgb/" + std::string(cam)));
      EXPECT_TRUE(e.has_stream("depth/" + std::string(cam)));
      EXPECT_TRUE(e.has_stream("extrinsics/" + std::string(cam)));
      EXPECT_EQ(e.cameras.at(std::string(cam)).width, 32);
    }
    // Replaying the recorded actions from the same seed reproduces the recorded TCP path.
    sim::EnvOptions eo = s.env;
    sim::Env env(outcome->task, eo);
    env.reset(outcome->seed);
    auto actions = ds.read_array(e.index, "actions");
    auto tcp = ds.read_array(e.index, "tcp");
    auto plan = ds.read_array(e.index, "plan_tcp");
    ASSERT_TRUE(actions.ok() && tcp.ok() && plan.ok());
    const int64_t a = actions->shape[1];
    for (int64_t t = 0; t < e.num_steps; ++t) {
      const auto pose = env.tcp_pose();
      for (int k = 0; k < 3; ++k)
        ASSERT_NEAR(tcp->as<float>()[size_t(3 * t + k)], pose[size_t(k)], 1e-5) << t;
      // The expert plans one action at a time: its plan is where that action commands the TCP.
      const std::vector<float> action(actions->as<float>().begin() + t * a,
                                      actions->as<float>().begin() + (t + 1) * a);
      const auto commanded = env.commanded_tcp_positions({action});
      const float* p = plan->as<float>().data() + t * int64_t(kRecordedPlanPoints) * 3;
      for (int k = 0; k < 3; ++k) ASSERT_NEAR(p[k], commanded[0][size_t(k)], 1e-5) << t;
      EXPECT_TRUE(std::isnan(p[3]));  // past the plan's end
      env.step(action);
    }
  }
}

/// Chunks of H = 4 actions whose every value is 100 p + t for the p-th call and action t,
/// except the last (gripper) dimension, which is `gripper`.
class CountingSource : public ActionSource {
 public:
  explicit CountingSource(int64_t action_dim) {
    meta_.action_dim = action_dim;
    meta_.horizon = 4;
  }
  const PolicyMetadata& metadata() const override { return meta_; }
  ActionChunk act(const RawObservation&, std::optional<uint64_t>) override {
    ActionChunk c;
    c.horizon = meta_.horizon;
    c.action_dim = meta_.action_dim;
    for (int64_t t = 0; t < c.horizon; ++t)
      for (int64_t d = 0; d < c.action_dim; ++d)
        c.actions.push_back(d + 1 == c.action_dim ? gripper : float(100 * calls + t));
    ++calls;
    return c;
  }
  int64_t calls = 0;
  float gripper = 0.03f;

 private:
  PolicyMetadata meta_;
};

TEST(RolloutTest, TemporalEnsemblingAveragesEveryPredictionCoveringTheStep) {
  sim::Env env("press_button", state_only());
  env.reset(1);
  const sim::Observation obs = env.observe();
  // With plain means, step s averages the predictions of calls p = max(0, s - 3) .. s, each
  // 100 p + (s - p); with exp(-m i) weights, the i-th oldest weighs exp(-m i).
  for (const double m : {0.0, -0.3, 0.5}) {
    CountingSource source(env.action_dim());
    ChunkExecution ex;
    ex.ensemble = m;
    PolicyController controller(source, 5, ex);
    controller.reset(7);
    for (int s = 0; s < 7; ++s) {
      const PlannedChunk plan = controller.plan(env, obs);
      ASSERT_EQ(plan.actions.size(), 1u) << "one action per control step";
      double num = 0, den = 0;
      for (int p = std::max(0, s - 3), i = 0; p <= s; ++p, ++i) {
        num += std::exp(-m * i) * (100.0 * p + (s - p));
        den += std::exp(-m * i);
      }
      EXPECT_NEAR(plan.actions[0][0], num / den, 1e-3) << "m " << m << " step " << s;
      EXPECT_NEAR(plan.actions[0].back(), 0.03f, 1e-6);  // no snapping asked for
    }
    EXPECT_EQ(source.calls, 7);
    // A new episode forgets the old predictions.
    controller.reset(8);
    EXPECT_NEAR(controller.plan(env, obs).actions[0][0], 700.0, 1e-3);
  }
  // A window of 2: only the two newest predictions.
  CountingSource source(env.action_dim());
  ChunkExecution ex;
  ex.ensemble = 0.0;
  ex.ensemble_window = 2;
  ex.gripper_open = 0.08f;
  PolicyController windowed(source, 5, ex);
  windowed.reset(1);
  for (int s = 0; s < 5; ++s) {
    const auto a = windowed.plan(env, obs).actions.at(0);
    const double want = s == 0 ? 0.0 : 0.5 * ((100.0 * (s - 1) + 1) + 100.0 * s);
    EXPECT_NEAR(a[0], want, 1e-3) << s;
    EXPECT_EQ(a.back(), 0.0f) << "0.03 m snaps to closed";
  }
  // A tolerance far below the predictions' disagreement (>= 99 units) leaves the newest alone.
  CountingSource far(env.action_dim());
  ChunkExecution tight;
  tight.ensemble = 0.0;
  tight.ensemble_tolerance = 1.0;
  PolicyController faded(far, 5, tight);
  faded.reset(1);
  for (int s = 0; s < 4; ++s) EXPECT_NEAR(faded.plan(env, obs).actions.at(0)[0], 100.0 * s, 1e-3);
  // Without ensembling: the first `execute` actions of each chunk, the gripper snapped open.
  source.gripper = 0.05f;
  PolicyController open_loop(source, 3, {.gripper_open = 0.08f});
  open_loop.reset(1);
  const PlannedChunk plan = open_loop.plan(env, obs);
  ASSERT_EQ(plan.actions.size(), 3u);
  EXPECT_EQ(plan.actions[2][0], float(100 * (source.calls - 1) + 2));
  EXPECT_EQ(plan.actions[2].back(), 0.08f);
}

TEST(RolloutTest, MissingCamerasAreNamed) {
  sim::EnvOptions o;
  o.width = 16;
  o.height = 16;
  sim::Env env("open_drawer", o);
  env.reset(1);
  const sim::Observation obs = env.observe();
  const RawObservation all = to_raw_observation(obs);
  EXPECT_EQ(all.cameras.size(), sim::kCameraNames.size());
  EXPECT_EQ(all.cameras.at("front").rgb.shape, (std::vector<int64_t>{16, 16, 3}));
  EXPECT_EQ(all.state.shape, (std::vector<int64_t>{sim::kStateDim}));
  PolicyMetadata meta;
  meta.cameras.push_back({"overhead", 16, 16, true, false, false});
  try {
    to_raw_observation(obs, &meta);
    FAIL();
  } catch (const ObservationError& e) {
    EXPECT_NE(std::string(e.what()).find("camera 'overhead'"), std::string::npos) << e.what();
  }
  EXPECT_THROW(evaluate_suite({.tasks = {"no_such_task"}},
                              [](int) { return std::make_unique<ExpertController>(); }),
               std::invalid_argument);
}

}  // namespace
}  // namespace pmp::evaluate
