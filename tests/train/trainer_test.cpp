// The trainer (train/trainer.hpp, `pmp train`): configuration checks, the batch adapter,
// checkpoints and load_policy, bit-exact resume after SIGKILL, SIGTERM, NaN stops, and data
// parallel on loopback. Runs the pmp binary (PMP_BINARY) on small synthetic datasets with a
// tiny policy and one intra-op thread.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <torch/torch.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <fstream>
#include <thread>

#include "pmp/datasets/loader.hpp"
#include "pmp/formats/synthetic.hpp"
#include "pmp/preprocess/normalizers.hpp"
#include "pmp/train/batch_adapter.hpp"
#include "pmp/train/checkpoint.hpp"
#include "pmp/train/distributed.hpp"
#include "pmp/train/run_config.hpp"
#include "pmp/train/runtime.hpp"
#include "test_support.hpp"
#include "tools/pmp_runner.hpp"

namespace pmp::train {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using pmp::testing::Outcome;
using pmp::testing::quote;

// A tiny PMP (two 32x32 views), one thread, small batches: a step takes milliseconds.
const std::string kTiny =
    " --set policy=tiny-pmp --set policy.encoder.base_width=4 --set policy.backbone.blocks=1"
    " --set policy.backbone.width=32 --set policy.backbone.heads=2 --set policy.horizon=4"
    " --set threads=1 --set loader.workers=1 --set loader.batch_size=6 --set val_every=0";

void make_dataset(const fs::path& dir, int episodes, int steps, uint64_t seed = 0) {
  formats::SyntheticOptions o;
  o.episodes = episodes;
  o.steps = steps;
  o.width = o.height = 32;
  o.seed = seed;
  formats::WriterOptions w;
  w.commit_every_episodes = 1000;
  ASSERT_TRUE(formats::write_synthetic_dataset(dir, o, w).ok());
  auto ds = formats::Dataset::open(dir);
  ASSERT_TRUE(ds.ok());
  auto n = preprocess::compute_normalizers(**ds, preprocess::default_stat_streams(**ds));
  ASSERT_TRUE(n.ok()) << n.status().message;
  ds.value().reset();
  ASSERT_TRUE(preprocess::store_normalizers(dir, *n).ok());
}

// Every tensor of the "model" and "ema" records of a checkpoint, by name.
std::map<std::string, torch::Tensor> checkpoint_tensors(const fs::path& file) {
  const auto meta = read_checkpoint_meta(file);
  const auto config = policy_config_from_json(meta.config["policy"]);
  Policy model(config), ema(config);
  load_checkpoint(file, {model, ema, nullptr, {}});
  std::map<std::string, torch::Tensor> out;
  for (const auto& p : model->named_parameters()) out["model." + p.key()] = p.value();
  for (const auto& p : ema->named_parameters()) out["ema." + p.key()] = p.value();
  return out;
}

double max_abs_diff(const std::map<std::string, torch::Tensor>& a,
                    const std::map<std::string, torch::Tensor>& b) {
  double d = 0;
  for (const auto& [k, t] : a) d = std::max(d, (t - b.at(k)).abs().max().item<double>());
  return d;
}

std::vector<json> metrics(const fs::path& run) {
  std::vector<json> rows;
  std::ifstream in(run / "metrics.jsonl");
  for (std::string line; std::getline(in, line);) {
    const json row = json::parse(line, nullptr, /*allow_exceptions=*/false);
    if (row.is_discarded()) break;  // a line being written
    rows.push_back(row);
  }
  return rows;
}

std::string latest(const fs::path& run) {
  std::string s = pmp::testing::read_all(run / "checkpoints" / "latest");
  while (!s.empty() && s.back() == '\n') s.pop_back();
  return s;
}

class TrainerTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    pmp::train::set_num_threads(1);
    dir_ = new pmp::testing::TempDir();
    make_dataset(*dir_ / "ds", 4, 12);
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  void SetUp() override {
    binary_ = pmp::testing::pmp_binary();
    ASSERT_FALSE(binary_.empty()) << pmp::testing::kNoPmpBinary;
  }
  Outcome pmp(const std::string& args) const {
    return pmp::testing::run_pmp(binary_, scratch_.path(), args);
  }
  static std::string ds() { return quote((*dir_ / "ds").string()); }
  fs::path out(const std::string& name) const { return scratch_ / name; }
  std::string train(const std::string& run, const std::string& more = "") const {
    return "train --data " + ds() + " --out " + quote(out(run).string()) + kTiny + more;
  }

  // Starts pmp in the background (stdout/stderr to files in scratch); returns its pid.
  pid_t spawn(const std::string& args, const std::string& tag,
              const std::vector<std::string>& env = {}) const {
    const std::string cmd = "exec " + quote(binary_) + " " + args + " >" +
                            quote((scratch_ / (tag + ".out")).string()) + " 2>" +
                            quote((scratch_ / (tag + ".err")).string()) + " </dev/null";
    const pid_t pid = fork();
    if (pid == 0) {
      for (const auto& e : env) putenv(strdup(e.c_str()));
      execl("/bin/sh", "sh", "-c", cmd.c_str(), static_cast<char*>(nullptr));
      _exit(127);
    }
    return pid;
  }
  // Waits for `pid` up to `seconds`; returns its wait status, or -1 (then kills it).
  static int wait_for(pid_t pid, double seconds) {
    const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
    int status = 0;
    while (std::chrono::steady_clock::now() < until) {
      if (waitpid(pid, &status, WNOHANG) == pid) return status;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    kill(pid, SIGKILL);
    waitpid(pid, &status, 0);
    return -1;
  }
  // Polls until `ready()` or `seconds` pass.
  template <class F>
  static bool poll(F ready, double seconds) {
    const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
    while (std::chrono::steady_clock::now() < until) {
      if (ready()) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    return false;
  }
  std::string text(const std::string& tag, const char* ext) const {
    return pmp::testing::read_all(scratch_ / (tag + ext));
  }

  static pmp::testing::TempDir* dir_;
  pmp::testing::TempDir scratch_;
  std::string binary_;
};
pmp::testing::TempDir* TrainerTest::dir_ = nullptr;

// ------------------------------------------------------------------- configuration (in process)

TEST(RunConfigTest, YamlAndOverridesBuildTheSameTreeAsJson) {
  const json y = yaml_to_json(
      "policy: {preset: tiny-rgb, backbone: {blocks: 2}}\n"
      "optim:\n  lr: 3.0e-4\n  grad_clip: 0\nsteps: 20\nname_like: '123'\nflag: true\n");
  EXPECT_EQ(y["policy"]["backbone"]["blocks"], 2);
  EXPECT_DOUBLE_EQ(y["optim"]["lr"].get<double>(), 3e-4);
  EXPECT_TRUE(y["name_like"].is_string());  // quoted scalars stay strings
  EXPECT_EQ(y["flag"], true);
  // Plain scalars follow the YAML core schema: integers, floats, and strings otherwise.
  const json n = yaml_to_json(
      "a: -12\nb: +7\nc: .5\nd: 2.\ne: -1.5e-3\nf: 4E+2\ng: 1e\nh: .\ni: 1.2.3\nj: 0x10\n"
      "k: +\nl: .inf\nm: 12345678901234567890123\n");
  EXPECT_TRUE(n["a"].is_number_integer() && n["a"] == -12);
  EXPECT_TRUE(n["b"].is_number_integer() && n["b"] == 7);
  EXPECT_DOUBLE_EQ(n["c"].get<double>(), 0.5);
  EXPECT_DOUBLE_EQ(n["d"].get<double>(), 2.0);
  EXPECT_DOUBLE_EQ(n["e"].get<double>(), -1.5e-3);
  EXPECT_DOUBLE_EQ(n["f"].get<double>(), 400.0);
  for (const char* text : {"g", "h", "i", "j", "k"}) EXPECT_TRUE(n[text].is_string()) << text;
  EXPECT_TRUE(std::isinf(n["l"].get<double>()));
  EXPECT_TRUE(n["m"].is_number_float());  // too large for an integer

  json tree = {{"policy", "tiny-pmp"}};
  apply_override(tree, "policy.backbone.blocks=3");
  apply_override(tree, "optim.lr=1e-3");
  apply_override(tree, "loader.normalize={actions: mean_std}");
  const RunConfig c = parse_run_config(tree);
  EXPECT_EQ(c.policy.variant, Variant::kPmpCat);
  EXPECT_EQ(c.policy.backbone.blocks, 3);
  EXPECT_DOUBLE_EQ(c.optim.lr, 1e-3);
  EXPECT_EQ(c.loader_overrides["normalize"]["actions"], "mean_std");
  // to_json reads back to the same configuration.
  EXPECT_EQ(parse_run_config(c.to_json()).to_json(), c.to_json());
}

TEST(RunConfigTest, BadKeysAndValuesNameTheKey) {
  const auto error = [](const json& tree) {
    try {
      parse_run_config(tree);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  EXPECT_NE(error({{"optimm", json::object()}}).find("optimm"), std::string::npos);
  EXPECT_NE(error({{"optim", {{"lr", -1}}}}).find("optim.lr"), std::string::npos);
  EXPECT_NE(error({{"optim", {{"betas", 1}}}}).find("optim.betas"), std::string::npos);
  EXPECT_NE(error({{"steps", "many"}}).find("steps"), std::string::npos);
  EXPECT_NE(error({{"schedule", {{"kind", "linear"}}}}).find("schedule.kind"), std::string::npos);
  EXPECT_NE(error({{"policy", "no-such-preset"}}).find("no-such-preset"), std::string::npos);
  EXPECT_NE(error({{"policy", {{"backbone", {{"heads", 0}}}}}}).find("backbone.heads"),
            std::string::npos);
  json t;
  EXPECT_THROW(apply_override(t, "novalue"), std::invalid_argument);
}

TEST(RunConfigTest, ScheduleWarmsUpThenFollowsTheCosine) {
  RunConfig c;
  c.steps = 110;
  c.schedule.warmup_steps = 10;
  c.schedule.min_lr_ratio = 0.1;
  c.optim.lr = 1.0;
  EXPECT_DOUBLE_EQ(learning_rate(c, 0), 0.1);
  EXPECT_DOUBLE_EQ(learning_rate(c, 9), 1.0);
  EXPECT_NEAR(learning_rate(c, 60), 0.55, 1e-12);  // half way: (1 + 0.1) / 2
  EXPECT_NEAR(learning_rate(c, 110), 0.1, 1e-12);
  c.schedule.kind = ScheduleKind::kConstant;
  EXPECT_DOUBLE_EQ(learning_rate(c, 100), 1.0);
}

// ------------------------------------------------------------------------- batch adapter

TEST_F(TrainerTest, BatchAdapterWrapsTheReaderBuffersWithoutCopying) {
  auto ds = formats::Dataset::open(*dir_ / "ds");
  ASSERT_TRUE(ds.ok());
  RunConfig c = parse_run_config({{"policy", "tiny-pmp"}});
  fit_policy_to_dataset(c, **ds);
  EXPECT_EQ(c.policy.action_dim, 8);  // synthetic actions are 8-D
  EXPECT_EQ(c.policy.cameras[0].height, 32);
  auto lc = resolve_loader(c, **ds, datasets::SplitPart::kAll);
  lc.batch_size = 8;
  EXPECT_EQ(lc.action_chunk, c.policy.horizon);
  auto loader = datasets::Loader::open(*dir_ / "ds", lc);
  ASSERT_TRUE(loader.ok()) << loader.status().message;
  Batch b;
  std::weak_ptr<void> storage;
  const void* rgb_data = nullptr;
  {
    auto db = (*loader)->next();
    ASSERT_TRUE(db);
    rgb_data = db->at("rgb/static").data;
    storage = db->storage;
    b = to_train_batch(*db);
  }
  // The tensor is the reader's buffer, and it keeps the buffer alive.
  EXPECT_EQ(b.observation.rgb.at("static").data_ptr(), rgb_data);
  EXPECT_FALSE(storage.expired());
  EXPECT_EQ(b.observation.rgb.at("static").sizes(), (std::vector<int64_t>{8, 1, 32, 32, 3}));
  EXPECT_EQ(b.observation.pointmap.at("gripper").scalar_type(), torch::kFloat32);
  EXPECT_EQ(b.actions.sizes(), (std::vector<int64_t>{8, c.policy.horizon, 8}));
  EXPECT_EQ(b.actions_is_pad.scalar_type(), torch::kBool);
  EXPECT_EQ(b.observation.instructions.size(), 8u);
  // The policy trains on it as is.
  Policy p(c.policy);
  EXPECT_TRUE(std::isfinite(p->loss(b).item<double>()));
  b = Batch{};
  EXPECT_TRUE(storage.expired());
}

// ------------------------------------------------------------------------------- pmp train

TEST_F(TrainerTest, BadConfigurationsFailBeforeTrainingNamingTheKeyOrStream) {
  Outcome r = pmp(train("a", " --set optimm.lr=1"));
  EXPECT_EQ(r.rc, 1);
  EXPECT_NE(r.err.find("optimm"), std::string::npos) << r.err;
  r = pmp(train("a", " --set optim.lr=-2"));
  EXPECT_EQ(r.rc, 1);
  EXPECT_NE(r.err.find("optim.lr"), std::string::npos) << r.err;
  r = pmp(train("a", " --set 'policy.cameras=[{name: wrist}]'"));
  EXPECT_EQ(r.rc, 1);
  EXPECT_NE(r.err.find("rgb/wrist"), std::string::npos) << r.err;
  r = pmp(train("a", " --set loader.batch_size=0"));
  EXPECT_EQ(r.rc, 1);
  EXPECT_NE(r.err.find("batch_size"), std::string::npos) << r.err;
  r = pmp(train("a", " --set val_every=5 --set loader.val_fraction=0"));
  EXPECT_EQ(r.rc, 1);
  EXPECT_NE(r.err.find("val_fraction"), std::string::npos) << r.err;
  // The object-state probe names the stream this dataset lacks.
  r = pmp(train("a", " --set policy.probe.weight=1"));
  EXPECT_EQ(r.rc, 1);
  EXPECT_NE(r.err.find("object_state"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("probe"), std::string::npos) << r.err;
  r = pmp("train --data " + ds());
  EXPECT_EQ(r.rc, 2) << r.err;
  EXPECT_FALSE(fs::exists(out("a") / "checkpoints"));

  // A dataset without normalisers: the message says how to compute them.
  formats::SyntheticOptions o;
  o.episodes = 1;
  o.steps = 6;
  o.width = o.height = 32;
  ASSERT_TRUE(formats::write_synthetic_dataset(out("raw"), o).ok());
  r = pmp("train --data " + quote(out("raw").string()) + " --out " + quote(out("b").string()) +
          kTiny);
  EXPECT_EQ(r.rc, 1);
  EXPECT_NE(r.err.find("actions"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("preprocess"), std::string::npos) << r.err;

  // YAML file + --dry-run prints the resolved configuration fitted to the dataset.
  std::ofstream(out("run.yaml")) << "policy: tiny-rgb\noptim:\n  lr: 2.0e-4\nsteps: 7\n";
  r = pmp("train --dry-run --config " + quote(out("run.yaml").string()) + " --data " + ds());
  ASSERT_EQ(r.rc, 0) << r.err;
  const json resolved = json::parse(r.out);
  EXPECT_EQ(resolved["policy"]["variant"], "rgb");
  EXPECT_EQ(resolved["policy"]["action_dim"], 8);
  EXPECT_EQ(resolved["steps"], 7);
  EXPECT_EQ(resolved["loader"]["observations"], json({"rgb/static", "rgb/gripper"}));
  EXPECT_FALSE(resolved["policy"]["language"]["vocabulary"].empty());
}

TEST_F(TrainerTest, RunWritesMetricsPlotsAndCheckpointsThatLoadAsTheEmaPolicy) {
  const Outcome r = pmp(train("run",
                              " --set steps=6 --set checkpoint_every=2 --set "
                              "keep_checkpoints=2 --set val_every=3 --set "
                              "loader.val_fraction=0.25 --json"));
  ASSERT_EQ(r.rc, 0) << r.err;
  const json result = json::parse(r.out);
  EXPECT_EQ(result["step"], 6);
  EXPECT_FALSE(result["interrupted"].get<bool>());
  const fs::path run = out("run");
  for (const char* f : {"config.json", "metrics.jsonl", "metrics.csv", "loss.png"})
    EXPECT_TRUE(fs::exists(run / f)) << f;
  EXPECT_EQ(parse_run_config(json::parse(pmp::testing::read_all(run / "config.json"))).steps, 6);
  const auto rows = metrics(run);
  ASSERT_EQ(rows.size(), 6u);
  for (size_t i = 0; i < rows.size(); ++i) {
    EXPECT_EQ(rows[i]["step"], int64_t(i + 1));
    for (const char* k : {"epoch", "loss", "lr", "grad_norm", "samples_per_s", "data_wait"})
      EXPECT_TRUE(rows[i].contains(k)) << k;
    EXPECT_GT(rows[i]["loss"].get<double>(), 0);
  }
  EXPECT_TRUE(rows[2].contains("val_loss") && rows[2].contains("val_action_mse"));
  EXPECT_FALSE(rows[1].contains("val_loss"));
  const std::string csv = pmp::testing::read_all(run / "metrics.csv");
  EXPECT_EQ(std::count(csv.begin(), csv.end(), '\n'), 7);
  EXPECT_EQ(csv.rfind("step,epoch,loss,lr,grad_norm", 0), 0u);
  // keep_checkpoints=2: steps 4 and 6 remain.
  EXPECT_FALSE(fs::exists(run / "checkpoints" / "step_2.pt"));
  EXPECT_TRUE(fs::exists(run / "checkpoints" / "step_4.pt"));
  EXPECT_EQ(latest(run), "step_6.pt");

  // load_policy returns the EMA weights, not the training weights.
  LoadedPolicy lp = load_policy(run);
  EXPECT_EQ(lp.step, 6);
  EXPECT_EQ(lp.file.filename(), "step_6.pt");
  EXPECT_FALSE(lp.policy->is_training());
  EXPECT_EQ(lp.loader.action_chunk, lp.policy->config().horizon);
  EXPECT_TRUE(lp.normalization.has("actions"));
  EXPECT_EQ(lp.dataset.episodes, 4);
  const auto t = checkpoint_tensors(lp.file);
  double to_ema = 0, to_model = 0;
  for (const auto& p : lp.policy->named_parameters()) {
    to_ema = std::max(to_ema, (p.value() - t.at("ema." + p.key())).abs().max().item<double>());
    to_model =
        std::max(to_model, (p.value() - t.at("model." + p.key())).abs().max().item<double>());
  }
  EXPECT_EQ(to_ema, 0);
  EXPECT_GT(to_model, 0);

  // A prediction from a reader batch, in dataset units.
  auto loader = datasets::Loader::open(*dir_ / "ds", [&] {
    auto c = lp.loader;
    c.batch_size = 2;
    c.split = datasets::SplitPart::kAll;
    return c;
  }());
  ASSERT_TRUE(loader.ok()) << loader.status().message;
  const auto b = to_train_batch(*(*loader)->next());
  const auto chunk = lp.policy->sample(b.observation);
  EXPECT_EQ(chunk.sizes(), (std::vector<int64_t>{2, lp.policy->config().horizon, 8}));

  // Truncated and foreign files are refused naming the path.
  const fs::path cut = out("cut.pt");
  {
    const std::string bytes = pmp::testing::read_all(run / "checkpoints" / "step_6.pt");
    std::ofstream(cut, std::ios::binary) << bytes.substr(0, bytes.size() / 2);
  }
  try {
    load_policy(cut);
    ADD_FAILURE() << "a truncated checkpoint loaded";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("cut.pt"), std::string::npos) << e.what();
  }
  EXPECT_THROW(load_policy(out("nothing-here")), std::runtime_error);
  // A second run into the same directory is refused.
  EXPECT_EQ(pmp(train("run", " --set steps=2")).rc, 1);
}

TEST_F(TrainerTest, ResumeAfterSigkillEndsBitIdenticalToAnUninterruptedRun) {
  const std::string common = " --set steps=60 --set checkpoint_every=4 --set loader.batch_size=4";
  ASSERT_EQ(pmp(train("full", common)).rc, 0);

  const pid_t pid = spawn(train("killed", common), "killed");
  const fs::path ckpt = out("killed") / "checkpoints" / "latest";
  ASSERT_TRUE(poll([&] { return fs::exists(ckpt); }, 60)) << text("killed", ".err");
  kill(pid, SIGKILL);
  int status = 0;
  waitpid(pid, &status, 0);
  ASSERT_TRUE(WIFSIGNALED(status)) << "the run finished before it was killed";
  const int64_t saved = read_checkpoint_meta(resolve_checkpoint(out("killed"))).step;
  ASSERT_LT(saved, 60);

  const Outcome r = pmp("train --resume " + quote(out("killed").string()));
  ASSERT_EQ(r.rc, 0) << r.err;
  const auto a = checkpoint_tensors(resolve_checkpoint(out("full")));
  const auto b = checkpoint_tensors(resolve_checkpoint(out("killed")));
  EXPECT_EQ(max_abs_diff(a, b), 0.0);
  for (const auto& [k, t] : a) ASSERT_TRUE(torch::equal(t, b.at(k))) << k;
  // The metrics have one row per step, none duplicated by the restart.
  const auto rows = metrics(out("killed"));
  ASSERT_EQ(rows.size(), 60u);
  EXPECT_EQ(rows.back()["step"], 60);
  EXPECT_EQ(rows[10]["loss"], metrics(out("full"))[10]["loss"]);

  // Resuming on another dataset is refused.
  make_dataset(out("other"), 4, 12, /*seed=*/7);
  const Outcome o = pmp("train --resume " + quote(out("killed").string()) + " --data " +
                        quote(out("other").string()) + " --set steps=80");
  EXPECT_EQ(o.rc, 1);
  EXPECT_NE(o.err.find("dataset"), std::string::npos) << o.err;
}

TEST_F(TrainerTest, SigtermCheckpointsAndExitsCleanly) {
  const pid_t pid =
      spawn(train("term", " --set steps=100000 --set checkpoint_every=100000"), "term");
  ASSERT_TRUE(poll([&] { return metrics(out("term")).size() >= 3; }, 60)) << text("term", ".err");
  kill(pid, SIGTERM);
  const int status = wait_for(pid, 60);
  ASSERT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << text("term", ".err");
  EXPECT_NE(text("term", ".out").find("stopped at step"), std::string::npos);
  const auto meta = read_checkpoint_meta(resolve_checkpoint(out("term")));
  EXPECT_GE(meta.step, 3);
  EXPECT_LT(meta.step, 100000);
}

TEST_F(TrainerTest, NonFiniteLossStopsAndKeepsTheLastGoodCheckpoint) {
  const Outcome r = pmp(train("nan",
                              " --set steps=20 --set checkpoint_every=1 --set "
                              "optim.lr=1e30 --set optim.grad_clip=0 --set "
                              "schedule.warmup_steps=0 --set schedule.kind=constant"));
  EXPECT_EQ(r.rc, 1);
  EXPECT_TRUE(r.err.find("loss is") != std::string::npos ||
              r.err.find("gradient norm is") != std::string::npos)
      << r.err;
  EXPECT_NE(r.err.find("last good checkpoint"), std::string::npos) << r.err;
  const auto step = read_checkpoint_meta(resolve_checkpoint(out("nan"))).step;
  EXPECT_GE(step, 1);
  EXPECT_LT(step, 20);
  for (const auto& [k, t] : checkpoint_tensors(resolve_checkpoint(out("nan"))))
    EXPECT_TRUE(torch::isfinite(t).all().item<bool>()) << k;
}

// ---------------------------------------------------------------------- data parallel

TEST_F(TrainerTest, TwoRanksWithHalfBatchesMatchOneRankWithTheFullBatch) {
  // 3 episodes of 8, 9, 10 steps, chunk 4, no padded windows: 5 + 6 + 7 = 18 samples, so one
  // batch of 18 is the epoch, and each of two ranks' batches of 9 is its half.
  make_dataset(out("dp"), 3, 8);
  const std::string base = "train --data " + quote(out("dp").string()) + kTiny +
                           " --set loader.pad_windows=false --set steps=3";
  ASSERT_EQ(pmp(base + " --out " + quote(out("one").string()) + " --set loader.batch_size=18").rc,
            0);
  const Outcome two = pmp(base + " --out " + quote(out("two").string()) +
                          " --set loader.batch_size=9 --nproc 2 --json");
  ASSERT_EQ(two.rc, 0) << two.err;
  EXPECT_EQ(json::parse(two.out)["world_size"], 2);
  const auto a = checkpoint_tensors(resolve_checkpoint(out("one")));
  const auto b = checkpoint_tensors(resolve_checkpoint(out("two")));
  EXPECT_LT(max_abs_diff(a, b), 1e-4);
  const auto rows_one = metrics(out("one")), rows_two = metrics(out("two"));
  ASSERT_EQ(rows_two.size(), 3u);
  for (size_t i = 0; i < 3; ++i)
    EXPECT_NEAR(rows_one[i]["loss"].get<double>(), rows_two[i]["loss"].get<double>(), 1e-4);
}

TEST_F(TrainerTest, ARankThatDiesStopsTheOthersWithAnError) {
  const std::string port = std::to_string(free_local_port());
  const std::string args =
      train("dead", " --set steps=100000 --set checkpoint_every=100000 --set dist_timeout_s=30");
  std::vector<pid_t> ranks;
  for (int r = 0; r < 2; ++r)
    ranks.push_back(spawn(args, "rank" + std::to_string(r),
                          {"RANK=" + std::to_string(r), "LOCAL_RANK=" + std::to_string(r),
                           "WORLD_SIZE=2", "MASTER_ADDR=127.0.0.1", "MASTER_PORT=" + port}));
  const bool started = poll([&] { return metrics(out("dead")).size() >= 2; }, 60);
  kill(ranks[1], SIGKILL);
  waitpid(ranks[1], nullptr, 0);
  ASSERT_TRUE(started) << text("rank0", ".err");
  const int status = wait_for(ranks[0], 45);
  ASSERT_NE(status, -1) << "rank 0 hung after rank 1 died";
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 1) << text("rank0", ".err");
  EXPECT_NE(text("rank0", ".err").find("failed"), std::string::npos) << text("rank0", ".err");
}

}  // namespace
}  // namespace pmp::train
