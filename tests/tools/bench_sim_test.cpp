// `pmp bench sim`: the report's table and JSON from set numbers, and the command run as a user
// runs it on one task at a tiny camera size.
#include <gtest/gtest.h>

#include <cstdlib>
#include <nlohmann/json.hpp>

#include "pmp_runner.hpp"
#include "sim/sim_bench.hpp"
#include "test_support.hpp"

namespace pmp {
namespace {

using pmp::testing::Outcome;

bench::SimBenchReport set_report() {
  bench::SimBenchReport r;
  r.width = 16;
  r.height = 16;
  r.tasks = {{"pick_shape", 10, 1.234, 2.346}, {"pick_color", 20, 0.5, 0.25}};
  r.control_steps = 30;
  r.physics_ms_per_step = 1.75;
  r.render_ms_per_step = 1.25;
  r.ms_per_step = 3.0;
  r.cpu_ms_per_step = 2.5;
  r.target_ms_per_step = 10;
  r.baseline_render_ms_per_step = 4.5;
  r.render_speedup = 6.4;
  r.depth_mismatch_fraction = 1e-4;
  r.demo_episodes = 2;
  r.demos_per_minute = 12.34;
  return r;
}

TEST(BenchSimReportTest, TableListsTasksByNameThenTheTotals) {
  EXPECT_EQ(set_report().table(),
            "task                steps   physics ms    render ms\n"
            "pick_color             20         0.50         0.25\n"
            "pick_shape             10         1.23         2.35\n"
            "control step (physics + expert + 3 RGB-D cameras at 16x16): 3.00 ms wall, 2.50 ms "
            "CPU (target <= 10 ms: met)\n"
            "rendering 3 cameras: 1.25 ms vs mj_ray per pixel 4.50 ms: 6.4x faster; depth "
            "differs > 1 mm on 0.0100% of pixels\n"
            "demonstrations: 12.3 per minute on one thread (2 teleop dumps written)\n");
  bench::SimBenchReport slow = set_report();
  slow.ms_per_step = 11;
  slow.demo_episodes = 0;  // demos skipped: no line for them
  const std::string table = slow.table();
  EXPECT_NE(table.find("(target <= 10 ms: missed)"), std::string::npos) << table;
  EXPECT_EQ(table.find("demonstrations"), std::string::npos) << table;
}

TEST(BenchSimReportTest, JsonHasEveryFieldAndTheVerdicts) {
  bench::SimBenchReport r = set_report();
  nlohmann::json j = r.to_json();
  EXPECT_EQ(j["size"], "16x16");
  EXPECT_EQ(j["tasks"]["pick_shape"]["steps"], 10);
  EXPECT_DOUBLE_EQ(j["tasks"]["pick_color"]["render_ms_per_step"].get<double>(), 0.25);
  EXPECT_EQ(j["control_steps"], 30);
  EXPECT_EQ(j["meets_target"], true);
  EXPECT_DOUBLE_EQ(j["baseline_mj_ray_render_ms_per_step"].get<double>(), 4.5);
  EXPECT_DOUBLE_EQ(j["render_speedup_vs_mj_ray"].get<double>(), 6.4);
  EXPECT_EQ(j["demo_episodes"], 2);
  EXPECT_EQ(j["passed"], true);
  EXPECT_EQ(j.size(), 15u);
  r.depth_mismatch_fraction = 2e-3;  // depth differs on too many pixels
  EXPECT_FALSE(r.passed());
  r = set_report();
  r.render_speedup = 0.9;  // slower than mj_ray
  EXPECT_EQ(r.to_json()["passed"], false);
}

class BenchSimCliTest : public ::testing::Test {
 protected:
  void SetUp() override {
    binary_ = pmp::testing::pmp_binary();
    ASSERT_FALSE(binary_.empty()) << pmp::testing::kNoPmpBinary;
  }
  Outcome pmp(const std::string& args) const {
    return pmp::testing::run_pmp(binary_, dir_.path(), args);
  }
  pmp::testing::TempDir dir_;
  std::string binary_;
};

TEST_F(BenchSimCliTest, OneTaskAtATinySize) {
  // Exit 1 means the renderer lost to mj_ray on this machine: the report is printed anyway.
  Outcome r =
      pmp("bench sim --task pick_color --episodes 1 --demo-episodes 1 --width 16 "
          "--height 16 --json");
  ASSERT_TRUE(r.rc == 0 || r.rc == 1) << r.out << r.err;
  const auto j = nlohmann::json::parse(r.out);
  ASSERT_EQ(j["tasks"].size(), 1u);
  EXPECT_GT(j["tasks"]["pick_color"]["steps"].get<int64_t>(), 0);
  EXPECT_EQ(j["control_steps"], j["tasks"]["pick_color"]["steps"]);
  EXPECT_EQ(j["size"], "16x16");
  EXPECT_EQ(j["demo_episodes"], 1);
  EXPECT_GT(j["demos_per_minute"].get<double>(), 0);
  EXPECT_GT(j["baseline_mj_ray_render_ms_per_step"].get<double>(), 0);
  EXPECT_EQ(j["passed"].get<bool>(), r.rc == 0);

  r = pmp("bench sim --task pick_color --episodes 1 --demo-episodes 0 --width 16 --height 16");
  ASSERT_TRUE(r.rc == 0 || r.rc == 1) << r.out << r.err;
  EXPECT_EQ(r.out.rfind("task ", 0), 0u) << r.out;
  EXPECT_NE(r.out.find("\npick_color "), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("control step (physics + expert + 3 RGB-D cameras at 16x16)"),
            std::string::npos)
      << r.out;
  EXPECT_EQ(r.out.find("demonstrations:"), std::string::npos) << r.out;

  r = pmp("bench sim --task no_such_task");
  EXPECT_EQ(r.rc, 2) << r.err;
  EXPECT_NE(r.err.find("--task: unknown task 'no_such_task'"), std::string::npos) << r.err;
}

}  // namespace
}  // namespace pmp
