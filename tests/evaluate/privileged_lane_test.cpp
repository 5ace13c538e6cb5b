// The privileged-state lane and the object-state probe end to end through the pmp binary:
// expert demonstrations of one task with their true object state, ingested once for the suite.
// A tiny-state policy trained at the demo's learning rate must solve the task without
// perception in the way (at least 80 % of new scenes), and lose it when the object state it
// reads is off by a perception module's error. An image policy with an object-state probe
// logs the probe's held-out error and reports it per task offline.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <nlohmann/json.hpp>

#include "test_support.hpp"
#include "tools/pmp_runner.hpp"

namespace pmp {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using testing::quote;

class PrivilegedLaneTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    if (testing::pmp_binary().empty()) return;  // SetUp fails each test
    dir_ = new testing::TempDir();
    const fs::path raw = *dir_ / "raw";
    for (const std::string& args :
         {"sim demos --task open_drawer --episodes 24 --size 16x16 --threads 2 --out " +
              quote(raw.string()),
          "ingest teleop " + quote(raw.string()) + " " + ds() +
              " --rate 10 --latency front=12ms,side=17ms,wrist=8ms",
          "preprocess " + ds() + " pointmaps", "preprocess " + ds() + " stats"}) {
      const auto rc = testing::run_pmp(testing::pmp_binary(), dir_->path(), args);
      if (rc.rc != 0) {
        setup_error_ = args + ": " + rc.out + rc.err;
        return;
      }
    }
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  void SetUp() override {
    exe_ = testing::pmp_binary();
    ASSERT_FALSE(exe_.empty()) << testing::kNoPmpBinary;
    ASSERT_TRUE(setup_error_.empty()) << setup_error_;
  }
  static std::string ds() { return quote((*dir_ / "ds").string()); }
  testing::Outcome pmp(const std::string& args) const {
    return testing::run_pmp(exe_, dir_->path(), args);
  }
  // pmp train of a tiny-pmp policy on the suite's dataset (16x16 front camera, joint state,
  // one thread), with `policy_keys` added to its policy and `sets` to its command line.
  testing::Outcome train_tiny_pmp(const fs::path& run, const std::string& policy_keys,
                                  const std::string& sets) const {
    return pmp("train --data " + ds() + " --out " + quote(run.string()) +
               " --set 'policy={preset: tiny-pmp, cameras: [{name: front, width: 16, height: "
               "16}], state_dim: 8, " +
               policy_keys + "}' --set policy.encoder.base_width=8 --set threads=1" + sets);
  }
  static double success(const fs::path& results) {
    return json::parse(testing::read_all(results))["average"]["success_rate"].get<double>();
  }

  static testing::TempDir* dir_;
  static std::string setup_error_;
  std::string exe_;
};
testing::TempDir* PrivilegedLaneTest::dir_ = nullptr;
std::string PrivilegedLaneTest::setup_error_;

TEST_F(PrivilegedLaneTest, LearnsOneTaskFromTrueObjectStateAndLosesItToLocalisationError) {
  const fs::path run = *dir_ / "state";
  auto rc = pmp("train --data " + ds() + " --out " + quote(run.string()) +
                " --set 'policy={preset: tiny-state}' --set steps=1000"
                " --set optim.lr=1e-3 --set loader.batch_size=32 --set threads=2"
                " --set checkpoint_every=1000 --set 'loader.shuffle=full_random'");
  ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  rc = pmp("eval --checkpoint " + quote(run.string()) +
           " --tasks open_drawer --episodes 10 --execute 5 --threads 2");
  ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  const double exact = success(run / "eval/results.json");
  EXPECT_GE(exact, 0.8);
  // The same policy reading handle positions off by 5 cm (one offset per episode).
  const fs::path off = *dir_ / "state-error";
  rc = pmp("eval --checkpoint " + quote(run.string()) + " --out " + quote(off.string()) +
           " --tasks open_drawer --episodes 10 --execute 5 --threads 2"
           " --object-state-error 0.05");
  ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  const auto r = json::parse(testing::read_all(off / "results.json"));
  EXPECT_EQ(r["settings"]["object_state_error_m"].get<double>(), 0.05);
  EXPECT_LE(success(off / "results.json"), exact - 0.3);
}

TEST_F(PrivilegedLaneTest, AnObjectStateProbeReportsHowWellTheEncodersLocateTheTarget) {
  const fs::path run = *dir_ / "probe";
  auto rc = train_tiny_pmp(run, "probe: {weight: 1}",
                           " --set steps=150 --set val_every=150 --set optim.lr=1e-3"
                           " --set loader.batch_size=32 --set loader.val_fraction=0.2");
  ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  // The log: the probe's training error per step, its held-out RMS per value at validation.
  std::ifstream in(run / "metrics.jsonl");
  json last;
  for (std::string line; std::getline(in, line);) last = json::parse(line);
  ASSERT_TRUE(last.contains("probe_mse")) << last.dump();
  ASSERT_TRUE(last.contains("val_probe_rms")) << last.dump();
  EXPECT_EQ(last["val_probe_rms"].size(), 8u);
  // Offline on the training episodes: per task, in metres, and better than knowing nothing
  // (the spread of the handle's position over the dataset).
  rc = pmp("eval --checkpoint " + quote(run.string()) + " --data " + ds() +
           " --split train --json --threads 2");
  ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  const json probe = json::parse(rc.out)["offline"]["probe"];
  ASSERT_TRUE(probe["per_task"].contains("open_drawer")) << probe.dump();
  ASSERT_TRUE(probe["first_step_per_task"].contains("open_drawer")) << probe.dump();
  // One first step per training episode.
  EXPECT_LT(probe["first_step_per_task"]["open_drawer"]["samples"].get<int64_t>(),
            probe["per_task"]["open_drawer"]["samples"].get<int64_t>());
  EXPECT_GT(probe["first_step_per_task"]["open_drawer"]["samples"].get<int64_t>(), 10);
  for (const char* k : {"rms", "median_abs"}) {
    ASSERT_EQ(probe[k].size(), 8u);
    for (const auto& v : probe[k]) EXPECT_TRUE(std::isfinite(v.get<double>()));
  }
  EXPECT_GT(probe["samples"].get<int64_t>(), 0);
  rc = pmp("inspect " + ds() + " --json");
  ASSERT_EQ(rc.rc, 0) << rc.err;
  const json spread = json::parse(rc.out)["attrs"]["normalizers"]["object_state"]["meanstd"]["std"];
  double rms = 0, std = 0;  // over the handle's x and y
  for (int i : {0, 1}) {
    rms += std::pow(probe["rms"][i].get<double>(), 2);
    std += std::pow(spread[i].get<double>(), 2);
  }
  EXPECT_LT(std::sqrt(rms), 0.8 * std::sqrt(std)) << probe.dump() << " spread " << spread.dump();
  // A dataset without the probe's target (a real robot's) still evaluates offline, without it.
  const fs::path bare_raw = *dir_ / "raw-bare", bare = *dir_ / "ds-bare";
  fs::copy(*dir_ / "raw", bare_raw, fs::copy_options::recursive);
  for (const auto& e : fs::directory_iterator(bare_raw))
    fs::remove(e.path() / "streams" / "object_state.csv");
  for (const std::string& args :
       {"ingest teleop " + quote(bare_raw.string()) + " " + quote(bare.string()) +
            " --rate 10 --latency front=12ms,side=17ms,wrist=8ms",
        "preprocess " + quote(bare.string()) + " pointmaps",
        "preprocess " + quote(bare.string()) + " stats"}) {
    rc = pmp(args);
    ASSERT_EQ(rc.rc, 0) << args << ": " << rc.out << rc.err;
  }
  rc = pmp("eval --checkpoint " + quote(run.string()) + " --data " + quote(bare.string()) +
           " --json --threads 2");
  ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  EXPECT_FALSE(json::parse(rc.out)["offline"].contains("probe"));
  // The inference path never reads the probe's target: a closed-loop episode runs, and its
  // result holds the probe's closed-loop error per value, in metres.
  const fs::path closed = *dir_ / "probe-eval";
  rc = pmp("eval --checkpoint " + quote(run.string()) + " --out " + quote(closed.string()) +
           " --tasks open_drawer --episodes 2 --threads 1 --max-steps 6");
  ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  const json episodes = json::parse(testing::read_all(closed / "results.json"))["episodes"];
  ASSERT_EQ(episodes.size(), 2u);
  for (const auto& e : episodes) {
    ASSERT_EQ(e["probe_abs_error"].size(), 8u) << e.dump();
    ASSERT_EQ(e["probe_abs_error_first"].size(), 8u) << e.dump();
    for (const auto& v : e["probe_abs_error"]) EXPECT_GE(v.get<double>(), 0);
    // The drawer handle within a metre: the estimate is in metres, not normalised units.
    EXPECT_LT(e["probe_abs_error_first"][0].get<double>(), 1.0);
  }
}

// probe.points: pmp train derives the affine from the object points' coordinates (here
// workspace-box units) to the normalised object state from the box and the dataset's
// object_state statistics, and the run's configuration records it. A policy with it trains
// and evaluates closed loop, its probe errors in metres.
TEST_F(PrivilegedLaneTest, ObjectPointsReadTheTargetThroughTheBoxAndTheObjectStateStatistics) {
  const fs::path run = *dir_ / "points";
  auto rc = train_tiny_pmp(
      run,
      "object_points: {keypoints: 2, width: 4, layers: 2}, probe: {weight: 1, feed: true, "
      "points: [[0, 1, -1]]}",
      " --set 'loader.workspace={min: [0.15, -0.45, -0.05], max: [0.95, 0.45, 0.35]}'"
      " --set steps=20 --set val_every=0 --set loader.batch_size=16");
  ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  const json probe = json::parse(testing::read_all(run / "config.json"))["policy"]["probe"];
  rc = pmp("inspect " + ds() + " --json");
  ASSERT_EQ(rc.rc, 0) << rc.err;
  const json stats = json::parse(rc.out)["attrs"]["normalizers"]["object_state"]["meanstd"];
  ASSERT_EQ(probe["point_scale"].size(), 2u) << probe.dump();
  ASSERT_EQ(probe["point_offset"].size(), 2u) << probe.dump();
  const double lo[2] = {0.15, -0.45}, hi[2] = {0.95, 0.45};
  for (int a = 0; a < 2; ++a) {
    // Box coordinate u in [-1, 1] is world lo + (u + 1) (hi - lo) / 2.
    const double mean = stats["mean"][a].get<double>(), std = stats["std"][a].get<double>();
    EXPECT_NEAR(probe["point_scale"][a].get<double>(), (hi[a] - lo[a]) / 2 / std, 1e-3) << a;
    EXPECT_NEAR(probe["point_offset"][a].get<double>(), ((lo[a] + hi[a]) / 2 - mean) / std, 1e-3)
        << a;
  }
  const fs::path closed = *dir_ / "points-eval";
  rc = pmp("eval --checkpoint " + quote(run.string()) + " --episodes 1 --threads 1 --out " +
           quote(closed.string()));
  ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  const json e = json::parse(testing::read_all(closed / "results.json"))["episodes"][0];
  ASSERT_EQ(e["probe_abs_error_first"].size(), 8u) << e.dump();
  EXPECT_LT(e["probe_abs_error_first"][0].get<double>(), 1.0);
}

}  // namespace
}  // namespace pmp
