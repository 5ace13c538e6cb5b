// The privileged-state lane end to end through the pmp binary: expert demonstrations of one
// task with their true object state, ingested, a tiny-state policy trained at the demo's
// learning rate, evaluated closed loop. Without perception in the way the policy, its actions
// and its data must solve the task: at least 80 % of new scenes.
#include <gtest/gtest.h>

#include <cstdlib>
#include <nlohmann/json.hpp>

#include "test_support.hpp"
#include "tools/pmp_runner.hpp"

namespace pmp {
namespace {

namespace fs = std::filesystem;
using testing::quote;

TEST(PrivilegedLaneTest, LearnsOneTaskFromTrueObjectState) {
  if (!std::getenv("PMP_BINARY")) GTEST_SKIP() << "PMP_BINARY is not set";
  const std::string exe = std::getenv("PMP_BINARY");
  testing::TempDir dir;
  const fs::path raw = dir / "raw", ds = dir / "ds", run = dir / "run";
  auto rc = testing::run_pmp(exe, dir.path(),
                             "sim demos --task open_drawer --episodes 24 --size 16x16 --threads 2 "
                             "--out " + quote(raw.string()));
  ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  rc = testing::run_pmp(exe, dir.path(),
                        "ingest teleop " + quote(raw.string()) + " " + quote(ds.string()) +
                            " --rate 10 --latency front=12ms,side=17ms,wrist=8ms");
  ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  rc = testing::run_pmp(exe, dir.path(), "preprocess " + quote(ds.string()) + " stats");
  ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  rc = testing::run_pmp(exe, dir.path(),
                        "train --data " + quote(ds.string()) + " --out " + quote(run.string()) +
                            " --set 'policy={preset: tiny-state}' --set steps=500"
                            " --set optim.lr=1e-3 --set loader.batch_size=32 --set threads=2"
                            " --set checkpoint_every=500 --set 'loader.shuffle=full_random'");
  ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  rc = testing::run_pmp(exe, dir.path(),
                        "eval --checkpoint " + quote(run.string()) +
                            " --tasks open_drawer --episodes 10 --execute 5 --threads 2");
  ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  const auto r = nlohmann::json::parse(testing::read_all(run / "eval/results.json"));
  EXPECT_GE(r["average"]["success_rate"].get<double>(), 0.8) << r["tasks"].dump();
}

}  // namespace
}  // namespace pmp
