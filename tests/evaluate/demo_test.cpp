// End to end through the pmp binary: `pmp demo --quick` on one task (scripted demos, ingest,
// point maps, three tiny policies trained, evaluated closed-loop, report), then the trained
// PMP policy against random actions on the same episodes.
#include <gtest/gtest.h>

#include <cstdlib>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "test_support.hpp"

namespace pmp {
namespace {

namespace fs = std::filesystem;

std::string read_text(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

int run(const std::string& args, const fs::path& log) {
  const char* exe = std::getenv("PMP_BINARY");
  if (!exe) return -1;
  const std::string cmd = "'" + std::string(exe) + "' " + args + " >'" + log.string() + "' 2>&1";
  const int status = std::system(cmd.c_str());
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

TEST(DemoTest, QuickDemoRunsEveryStageAndTheTrainedPolicyBeatsRandomActions) {
  if (!std::getenv("PMP_BINARY")) GTEST_SKIP() << "PMP_BINARY is not set";
  // About 30 s on an idle 2-core machine (--quick on one task: 120 steps per policy).
  testing::TempDir dir;
  const fs::path out = dir / "demo";
  const int rc = run("demo --quick --tasks open_drawer --threads 2 --out '" + out.string() + "'",
                     dir / "demo.log");
  ASSERT_EQ(rc, 0) << read_text(dir / "demo.log");

  const auto summary = nlohmann::json::parse(read_text(out / "demo.json"));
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
  const std::string md = read_text(out / "report/report.md");
  EXPECT_NE(md.find("| Task | Category | PMP (Cat) | RGB | PMP-xyz |"), std::string::npos) << md;
  EXPECT_NE(md.find("| open_drawer | articulated |"), std::string::npos);
  EXPECT_TRUE(fs::exists(out / "report/success.png"));
  EXPECT_TRUE(fs::exists(out / "report/loss.png"));

  // The same episodes with random actions.
  const auto pmp = nlohmann::json::parse(read_text(out / "runs/pmp/eval/results.json"));
  const int episodes = pmp["settings"]["episodes"];
  ASSERT_EQ(run("eval --random --tasks open_drawer --episodes " + std::to_string(episodes) +
                    " --out '" + (dir / "random").string() + "'",
                dir / "random.log"),
            0)
      << read_text(dir / "random.log");
  const auto random = nlohmann::json::parse(read_text(dir / "random/results.json"));
  EXPECT_GT(pmp["average"]["success_rate"].get<double>(),
            random["average"]["success_rate"].get<double>())
      << "PMP " << pmp["tasks"].dump() << "\nrandom " << random["tasks"].dump();
}

}  // namespace
}  // namespace pmp
