// `pmp serve` and `pmp bench serve` (tools/pmp/command_serve.cpp) as a user runs them: the
// binary (PMP_BINARY) serves a saved checkpoint; its chunks equal in-process inference of the
// same checkpoint for the same seeds; SIGTERM stops it cleanly; bad checkpoints exit 1.
#include <gtest/gtest.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>

#include <cstdlib>
#include <fstream>
#include <thread>

#include "pmp/evaluate/client.hpp"
#include "pmp/evaluate/results.hpp"
#include "serve_fixtures.hpp"
#include "tools/pmp_runner.hpp"

extern char** environ;

namespace pmp::evaluate {
namespace {

using pmp::testing::pmp_binary;
using testing::ServeEnvironment;

// Runs `cmd` through the shell; returns (exit code, stdout + stderr).
std::pair<int, std::string> run(const std::string& cmd) {
  std::string out;
  FILE* p = ::popen((cmd + " 2>&1").c_str(), "r");
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, p)) > 0) out.append(buf, n);
  const int status = ::pclose(p);
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, out};
}

// Starts `pmp serve` on a free port for `run_dir`; returns its pid and the port it wrote to
// `port_file` ("" if it did not start within 60 s, e.g. on a loaded CI machine).
std::pair<pid_t, std::string> spawn_serve(const std::string& run_dir, const std::string& pf,
                                          const std::vector<std::string>& extra = {}) {
  const std::string bin = pmp_binary();
  std::vector<std::string> args = {bin,           "serve", "--checkpoint", run_dir, "--port", "0",
                                   "--port-file", pf,      "--threads",    "1",     "--quiet"};
  args.insert(args.end(), extra.begin(), extra.end());
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  pid_t pid = 0;
  if (::posix_spawn(&pid, bin.c_str(), nullptr, nullptr, argv.data(), environ) != 0) return {0, ""};
  std::string port_text;
  for (int i = 0; i < 600 && port_text.empty(); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    std::ifstream in(pf);
    std::getline(in, port_text);
  }
  return {pid, port_text};
}

class ServeCliTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_FALSE(pmp_binary().empty()) << pmp::testing::kNoPmpBinary;
    auto& env = ServeEnvironment::get();
    const auto p = env.policy();
    train::CheckpointState state;
    state.model = p.policy;
    state.meta.step = 42;
    state.meta.config = {{"policy", train::policy_config_to_json(p.policy->config())}};
    state.meta.loader = p.loader;
    state.meta.normalization = p.normalization;
    state.meta.dataset = p.dataset;
    checkpoint_ = train::save_run_checkpoint(dir_.path() / "run", 42, state, 1);
  }

  pmp::testing::TempDir dir_;
  std::filesystem::path checkpoint_;
};

TEST_F(ServeCliTest, ServesACheckpointLikeInProcessInferenceAndStopsOnSigterm) {
  const std::string pf = (dir_ / "port").string();
  const auto [pid, port_text] = spawn_serve((dir_.path() / "run").string(), pf);
  ASSERT_GT(pid, 0);
  ASSERT_FALSE(port_text.empty()) << "pmp serve did not write " << pf;
  const auto port = uint16_t(std::stoi(port_text));

  {
    PolicyClient client({"127.0.0.1", port, "", 30});
    EXPECT_EQ(client.metadata().checkpoint.step.value_or(-1), 42);
    EXPECT_EQ(client.metadata().horizon, 4);
    // In-process inference of the same file, on one thread like the server.
    PolicyRunner local(train::load_policy(checkpoint_));
    for (const auto& [episode, step, seed] :
         std::vector<std::tuple<int, int, uint64_t>>{{0, 1, 0}, {1, 3, 123}}) {
      const auto frame = ServeEnvironment::get().frame(episode, step);
      const auto served = client.act(frame.obs, seed);
      EXPECT_TRUE(testing::same_actions(served, local.act(frame.obs, seed)));
      EXPECT_EQ(served.checkpoint_step, 42);
    }
  }
  ASSERT_EQ(::kill(pid, SIGTERM), 0);
  int status = 0;
  ASSERT_EQ(::waitpid(pid, &status, 0), pid);
  ASSERT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 0);
}

TEST_F(ServeCliTest, SamplingOptionsServeWhatTheSameInProcessOptionsGive) {
  const std::string pf = (dir_ / "port").string();
  const auto [pid, port_text] =
      spawn_serve((dir_.path() / "run").string(), pf,
                  {"--samples", "4", "--sample-reduce", "mean", "--temperature", "0.5"});
  ASSERT_GT(pid, 0);
  ASSERT_FALSE(port_text.empty()) << "pmp serve did not write " << pf;
  {
    PolicyClient client({"127.0.0.1", uint16_t(std::stoi(port_text)), "", 30});
    RunnerOptions o;
    o.samples = 4;
    o.sample_reduce = RunnerOptions::SampleReduce::kMean;
    o.temperature = 0.5;
    PolicyRunner local(train::load_policy(checkpoint_), o);
    PolicyRunner plain(train::load_policy(checkpoint_));
    const auto frame = ServeEnvironment::get().frame(1, 2);
    const auto served = client.act(frame.obs, 7);
    EXPECT_TRUE(testing::same_actions(served, local.act(frame.obs, 7)));
    EXPECT_FALSE(testing::same_actions(served, plain.act(frame.obs, 7)));
  }
  ASSERT_EQ(::kill(pid, SIGTERM), 0);
  int status = 0;
  ASSERT_EQ(::waitpid(pid, &status, 0), pid);
}

TEST_F(ServeCliTest, BadCheckpointsAndFlagsFailClearly) {
  const std::string bin = pmp_binary();
  auto [rc, out] = run(bin + " serve --checkpoint " + (dir_ / "nope").string());
  EXPECT_EQ(rc, 1) << out;
  EXPECT_NE(out.find("nope"), std::string::npos) << out;
  const auto junk = dir_ / "junk.pt";
  std::ofstream(junk) << "not a checkpoint";
  std::tie(rc, out) = run(bin + " serve --checkpoint " + junk.string());
  EXPECT_EQ(rc, 1) << out;
  EXPECT_NE(out.find("junk.pt"), std::string::npos) << out;
  std::tie(rc, out) = run(bin + " serve");
  EXPECT_EQ(rc, 2) << out;
  std::tie(rc, out) = run(bin + " serve --help");
  EXPECT_EQ(rc, 0) << out;
  EXPECT_NE(out.find("SERVE_PROTOCOL.md"), std::string::npos);
}

TEST_F(ServeCliTest, BenchServeReportsOverheadAgainstInProcess) {
  const auto [rc, out] = run(pmp_binary() + " bench serve --cameras 2 --size 32 --runs 3 --json");
  ASSERT_EQ(rc, 0) << out;
  const auto json = nlohmann::json::parse(out.substr(out.find('{')));
  EXPECT_EQ(json["cameras"], 2);
  EXPECT_EQ(json["round_trip"]["runs"], 3);
  EXPECT_GT(json["model"]["median_ms"].get<double>(), 0);
  EXPECT_GT(json["round_trip"]["median_ms"].get<double>(), json["model"]["min_ms"].get<double>());
  EXPECT_GT(json["request_bytes"].get<int64_t>(), 2 * 32 * 32 * 5);  // RGB + uint16 depth
  EXPECT_TRUE(json.contains("overhead_vs_in_process_ms"));
}

}  // namespace
}  // namespace pmp::evaluate

namespace pmp::evaluate {
namespace {

std::string read_bytes(const std::filesystem::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

// `pmp eval --server` runs the same closed-loop rollouts as `pmp eval --checkpoint`: for the
// same seeds the served chunks are bit-identical, so the episodes (steps, success) and the
// saved rollout pictures (which show where the arm went) are identical too.
TEST(EvalThroughServerTest, GivesTheSameRolloutsAsInProcessEvaluation) {
  ASSERT_FALSE(pmp_binary().empty()) << pmp::testing::kNoPmpBinary;
  pmp::testing::TempDir dir;
  // An untrained policy for the built-in cameras: its actions are arbitrary but deterministic.
  train::PolicyConfig config;
  config.name = "micro-sim";
  config.variant = train::Variant::kPmpCat;
  config.cameras = {{"front", 16, 16}, {"wrist", 16, 16}};
  config.encoder = {train::ImageEncoder::kResNet18, 8, true, train::Norm::kGroup};
  config.backbone = {train::BackboneKind::kXBlock, 1, 2, 32};
  config.edm.sampling_steps = 2;
  config.action_dim = 8;
  config.horizon = 4;
  config.state_dim = 8;
  torch::manual_seed(3);
  train::Policy policy(config);
  datasets::LoaderConfig loader;
  loader.observations = {"rgb/front", "pointmap/front", "rgb/wrist", "pointmap/wrist", "state"};
  loader.action_chunk = 4;
  loader.pointmaps = datasets::PointmapSource::kOnTheFly;
  loader.max_depth = 3.0f;
  train::CheckpointState state;
  state.model = policy;
  state.meta.step = 1;
  state.meta.config = {{"policy", train::policy_config_to_json(config)}};
  state.meta.loader = loader;
  train::save_run_checkpoint(dir.path() / "run", 1, state, 1);

  const std::string bin = pmp_binary();
  const std::string common =
      " --tasks press_button --episodes 2 --max-steps 8 --threads 1 --save-rollouts 1 --json";
  const auto local = run(bin + " eval --checkpoint " + (dir / "run").string() + " --out " +
                         (dir / "local").string() + common);
  ASSERT_EQ(local.first, 0) << local.second;

  const auto [pid, port_text] = spawn_serve((dir / "run").string(), (dir / "port").string());
  ASSERT_GT(pid, 0);
  std::pair<int, std::string> served{-1, "pmp serve did not start"};
  if (!port_text.empty())
    served = run(bin + " eval --server 127.0.0.1:" + port_text + " --out " +
                 (dir / "served").string() + common);
  ::kill(pid, SIGTERM);
  int status = 0;
  ::waitpid(pid, &status, 0);
  ASSERT_EQ(served.first, 0) << served.second;

  const auto a = read_results(dir / "local" / "results.json");
  const auto b = read_results(dir / "served" / "results.json");
  ASSERT_EQ(a.episodes.size(), 2u);
  ASSERT_EQ(b.episodes.size(), a.episodes.size());
  for (size_t i = 0; i < a.episodes.size(); ++i) {
    EXPECT_EQ(b.episodes[i].seed, a.episodes[i].seed);
    EXPECT_EQ(b.episodes[i].steps, a.episodes[i].steps);
    EXPECT_EQ(b.episodes[i].success, a.episodes[i].success);
  }
  ASSERT_FALSE(a.rollouts.empty());
  ASSERT_EQ(b.rollouts.size(), a.rollouts.size());
  int compared = 0;
  for (size_t r = 0; r < a.rollouts.size(); ++r)
    for (const auto& f : a.rollouts[r].files) {
      if (f.size() < 4 || f.substr(f.size() - 4) != ".png") continue;
      const auto pa = read_bytes(dir / "local" / f), pb = read_bytes(dir / "served" / f);
      ASSERT_FALSE(pa.empty()) << f;
      EXPECT_EQ(pa, pb) << f << " differs between in-process and served evaluation";
      ++compared;
    }
  EXPECT_GT(compared, 0);
}

}  // namespace
}  // namespace pmp::evaluate
