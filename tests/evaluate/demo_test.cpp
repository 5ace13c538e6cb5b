// End to end through the pmp binary: `pmp demo --quick` on one task (scripted demos, ingest,
// point maps, three tiny policies trained, evaluated closed-loop, report), then the trained
// PMP policy against random actions on the same episodes.
#include <gtest/gtest.h>

#include <cstdlib>
#include <nlohmann/json.hpp>

#include "test_support.hpp"
#include "tools/pmp_runner.hpp"

namespace pmp {
namespace {

namespace fs = std::filesystem;

TEST(DemoTest, QuickDemoRunsEveryStageAndTheTrainedPolicyBeatsRandomActions) {
  if (!std::getenv("PMP_BINARY")) GTEST_SKIP() << "PMP_BINARY is not set";
  // About 30 s on an idle 2-core machine (--quick on one task: 120 steps per policy).
  const std::string exe = std::getenv("PMP_BINARY");
  testing::TempDir dir;
  const fs::path out = dir / "demo";
  const auto demo = testing::run_pmp(
      exe, dir.path(), "demo --quick --tasks open_drawer --threads 2 --out " + testing::quote(out.string()));
  ASSERT_EQ(demo.rc, 0) << demo.out << demo.err;

  const auto summary = nlohmann::json::parse(testing::read_all(out / "demo.json"));
  EXPECT_EQ(summary["status"], "ok");
  std::vector<std::string> names;
  for (const auto& s : summary["stages"]) {
    EXPECT_EQ(s["exit_code"], 0) << s["name"];
    names.push_back(s["name"]);
  }
  for (const char* stage :
       {"demos-open_drawer", "ingest", "pointmaps", "stats", "train-pmp", "train-rgb",
        "train-pmp-xyz", "eval-pmp", "eval-rgb", "eval-pmp-xyz", "report"})
    EXPECT_NE(std::find(names.begin(), names.end(), stage), names.end()) << stage;
  const std::string md = testing::read_all(out / "report/report.md");
  EXPECT_NE(md.find("| Task | Category | PMP (Cat) | RGB | PMP-xyz |"), std::string::npos) << md;
  EXPECT_NE(md.find("| open_drawer | articulated |"), std::string::npos);
  EXPECT_TRUE(fs::exists(out / "report/success.png"));
  EXPECT_TRUE(fs::exists(out / "report/loss.png"));

  // The point-map policy reads its point maps through the tasks' workspace box, and its
  // checkpoint carries that normaliser (pmp eval applies it).
  const auto config = nlohmann::json::parse(testing::read_all(out / "runs/pmp/config.json"));
  EXPECT_EQ(config["loader"]["workspace"]["min"].size(), 3u) << config["loader"].dump();
  EXPECT_EQ(config["loader"]["workspace"]["max"].size(), 3u);

  // The same episodes with random actions.
  const auto pmp = nlohmann::json::parse(testing::read_all(out / "runs/pmp/eval/results.json"));
  const int episodes = pmp["settings"]["episodes"];
  const auto random_run = testing::run_pmp(exe, dir.path(),
                                           "eval --random --tasks open_drawer --episodes " +
                                               std::to_string(episodes) + " --out " +
                                               testing::quote((dir / "random").string()));
  ASSERT_EQ(random_run.rc, 0) << random_run.out << random_run.err;
  const auto random = nlohmann::json::parse(testing::read_all(dir / "random/results.json"));
  EXPECT_GT(pmp["average"]["success_rate"].get<double>(),
            random["average"]["success_rate"].get<double>())
      << "PMP " << pmp["tasks"].dump() << "\nrandom " << random["tasks"].dump();
}

}  // namespace
}  // namespace pmp
