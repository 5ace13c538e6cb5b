// End to end through the pmp binary: `pmp demo --quick` on one task (scripted demos, ingest,
// point maps, four tiny policies trained, evaluated closed-loop on new and training scenes,
// report), then the trained PMP policy against random actions on the same episodes.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <nlohmann/json.hpp>
#include <sstream>

#include "test_support.hpp"
#include "tools/pmp_runner.hpp"

namespace pmp {
namespace {

namespace fs = std::filesystem;

TEST(DemoTest, QuickDemoRunsEveryStageAndTheTrainedPolicyBeatsRandomActions) {
  // About 30 s on an idle 2-core machine (--quick on one task: 120 steps per policy).
  const std::string exe = testing::pmp_binary();
  ASSERT_FALSE(exe.empty()) << testing::kNoPmpBinary;
  testing::TempDir dir;
  const fs::path out = dir / "demo";
  const auto demo = testing::run_pmp(
      exe, dir.path(),
      "demo --quick --tasks open_drawer --threads 2 --out " + testing::quote(out.string()));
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
        "train-pmp-xyz", "train-state", "eval-pmp", "eval-rgb", "eval-pmp-xyz", "eval-state",
        "eval-train-scenes-pmp", "eval-train-scenes-state", "report"})
    EXPECT_NE(std::find(names.begin(), names.end(), stage), names.end()) << stage;
  const std::string md = testing::read_all(out / "report/report.md");
  EXPECT_NE(
      md.find("| Task | Category | PMP + object points | RGB | PMP-xyz | State (privileged) |"),
      std::string::npos)
      << md;
  EXPECT_NE(md.find("PMP + object points [training scenes]"), std::string::npos) << md;
  EXPECT_NE(md.find("| open_drawer | articulated |"), std::string::npos);
  EXPECT_TRUE(fs::exists(out / "report/success.png"));
  EXPECT_TRUE(fs::exists(out / "report/loss.png"));

  // The point-map policy reads its point maps through the tasks' workspace box, and its
  // checkpoint carries that normaliser (pmp eval applies it).
  const auto config = nlohmann::json::parse(testing::read_all(out / "runs/pmp/config.json"));
  EXPECT_EQ(config["loader"]["workspace"]["min"].size(), 3u) << config["loader"].dump();
  EXPECT_EQ(config["loader"]["workspace"]["max"].size(), 3u);
  // Its lane's recipe: object points, the probe teaching the first map the target's x, y.
  EXPECT_EQ(config["policy"]["object_points"]["keypoints"], 8) << config["policy"].dump();
  EXPECT_EQ(config["policy"]["probe"]["points"], nlohmann::json::parse("[[0, 1, -1]]"));
  EXPECT_EQ(config["policy"]["probe"]["feed"], true);
  // It reads the front camera alone and trains twice the steps of the others (--quick: 120).
  ASSERT_EQ(config["policy"]["cameras"].size(), 1u) << config["policy"]["cameras"].dump();
  EXPECT_EQ(config["policy"]["cameras"][0]["name"], "front");
  EXPECT_EQ(config["steps"], 240) << config.dump();
  const auto rgb_config = nlohmann::json::parse(testing::read_all(out / "runs/rgb/config.json"));
  EXPECT_EQ(rgb_config["policy"]["cameras"].size(), 2u);
  EXPECT_EQ(rgb_config["steps"], 120);

  // Input ablation: permuting an input a trained policy reads changes its loss;
  // an input it does not read is refused.
  const auto ablate = [&](const std::string& run, const std::string& input) {
    return testing::run_pmp(exe, dir.path(),
                            "eval --checkpoint " + testing::quote((out / "runs" / run).string()) +
                                " --data " + testing::quote((out / "dataset").string()) +
                                " --split all --max-batches 2 --ablate " + input + " --json");
  };
  for (const auto& [run, input] : {std::pair<std::string, std::string>{"rgb", "rgb"},
                                   {"pmp-xyz", "pointmap"},
                                   {"state", "object_state"}}) {
    const auto r = ablate(run, input);
    ASSERT_EQ(r.rc, 0) << r.out << r.err;
    const auto j = nlohmann::json::parse(r.out)["offline"];
    ASSERT_TRUE(j.contains("ablation")) << j.dump();
    EXPECT_EQ(j["ablation"]["input"], input);
    EXPECT_EQ(j["rms_per_index"].size(), j["ablation"]["rms_per_index"].size());
    EXPECT_GT(std::abs(j["ablation"]["loss_ratio"].get<double>() - 1.0), 1e-6)
        << run << " " << input << ": " << j.dump();
  }
  // One held-out computation (train/held_out.hpp): `pmp eval --data --split val` on the final
  // checkpoint reports the run's own last validation numbers (same split, batches and noise).
  for (const char* run : {"state", "pmp"}) {
    const fs::path dir_run = out / "runs" / run;
    const auto r =
        testing::run_pmp(exe, dir.path(),
                         "eval --checkpoint " + testing::quote(dir_run.string()) + " --data " +
                             testing::quote((out / "dataset").string()) + " --split val --json");
    ASSERT_EQ(r.rc, 0) << r.out << r.err;
    const auto offline = nlohmann::json::parse(r.out)["offline"];
    nlohmann::json last;
    std::istringstream rows(testing::read_all(dir_run / "metrics.jsonl"));
    for (std::string line; std::getline(rows, line);)
      if (!line.empty()) last = nlohmann::json::parse(line);
    ASSERT_TRUE(last.contains("val_loss")) << run << ": " << last.dump();
    ASSERT_EQ(last["step"], offline["checkpoint_step"]) << run;
    const double loss = last["val_loss"], mse = last["val_action_mse"];
    EXPECT_NEAR(offline["denoising_loss"].get<double>(), loss, 1e-6 * std::abs(loss)) << run;
    EXPECT_NEAR(offline["action_mse"].get<double>(), mse, 1e-6 * std::abs(mse)) << run;
  }
  // A policy trained with its images zeroed (loader.blank) has nothing in them to use: the
  // ablation reports exactly no change, where the same lane trained on images does.
  const fs::path blank_run = out / "runs" / "rgb-blank";
  const auto blank_train =
      testing::run_pmp(exe, dir.path(),
                       "train --config " + testing::quote((out / "runs/rgb/config.json").string()) +
                           " --data " + testing::quote((out / "dataset").string()) + " --out " +
                           testing::quote(blank_run.string()) +
                           " --set 'loader.blank=[rgb/]' --set steps=30 --set val_every=30"
                           " --set checkpoint_every=30");
  ASSERT_EQ(blank_train.rc, 0) << blank_train.out << blank_train.err;
  const auto blank = ablate("rgb-blank", "rgb");
  ASSERT_EQ(blank.rc, 0) << blank.out << blank.err;
  const auto bj = nlohmann::json::parse(blank.out)["offline"]["ablation"];
  EXPECT_NEAR(bj["loss_ratio"].get<double>(), 1.0, 1e-9) << bj.dump();
  EXPECT_NEAR(bj["rms_ratio"].get<double>(), 1.0, 1e-9) << bj.dump();

  const auto refused = ablate("state", "rgb");
  EXPECT_NE(refused.rc, 0);
  EXPECT_NE(refused.err.find("does not read it"), std::string::npos) << refused.err;

  // Teacher forcing on the demonstrations' own scenes: per chunk index and along/across the
  // path; with the policy driving, also its success.
  for (const bool policy_drives : {false, true}) {
    const fs::path tf = dir / (policy_drives ? "tf-policy" : "tf-expert");
    const auto r = testing::run_pmp(
        exe, dir.path(),
        "eval --checkpoint " + testing::quote((out / "runs/state").string()) +
            " --teacher-forced --seed 0 --episodes 2 --tasks open_drawer --out " +
            testing::quote(tf.string()) + (policy_drives ? " --policy-drives" : ""));
    ASSERT_EQ(r.rc, 0) << r.out << r.err;
    const auto j = nlohmann::json::parse(testing::read_all(tf / "teacher_forced.json"));
    EXPECT_EQ(j["driver"], policy_drives ? "policy" : "expert");
    EXPECT_EQ(j["all"]["rms_per_index"].size(), config["policy"]["horizon"].get<size_t>());
    EXPECT_GT(j["all"]["actions"].get<int64_t>(), 20);
    EXPECT_GT(j["all"]["action_rms"].get<double>(), 0.0);
    EXPECT_EQ(j["tasks"]["open_drawer"].contains("success_rate"), policy_drives);
  }
  // Grad-CAM++ of the PMP policy: one map per camera and modality, then the attention of its
  // first four object points per camera (it has one).
  const auto explain = testing::run_pmp(
      exe, dir.path(),
      "explain --checkpoint " + testing::quote((out / "runs/pmp").string()) + " --data " +
          testing::quote((out / "dataset").string()) + " --episode 0 --frame 3 --json --out " +
          testing::quote((dir / "explain").string()));
  ASSERT_EQ(explain.rc, 0) << explain.out << explain.err;
  const auto ex = nlohmann::json::parse(explain.out);
  ASSERT_EQ(ex["inputs"].size(), 2u + 4u) << ex.dump();
  EXPECT_EQ(ex["inputs"][0]["input"], "rgb/front");
  EXPECT_EQ(ex["inputs"][1]["input"], "pointmap/front");
  EXPECT_EQ(ex["inputs"][2]["input"], "objects0/front");
  EXPECT_EQ(ex["inputs"][5]["input"], "objects3/front");
  EXPECT_TRUE(fs::exists(dir / "explain/explain.png"));

  // The same episodes with random actions.
  const auto pmp = nlohmann::json::parse(testing::read_all(out / "runs/pmp/eval/results.json"));
  const int episodes = pmp["settings"]["episodes"];
  // Each lane is evaluated with its measured best execution: the PMP lane with temporal
  // ensembling, the others with open-loop chunks of 5 actions.
  EXPECT_DOUBLE_EQ(pmp["settings"]["ensemble"].get<double>(), -0.3) << pmp["settings"].dump();
  const auto state = nlohmann::json::parse(testing::read_all(out / "runs/state/eval/results.json"));
  EXPECT_FALSE(state["settings"].contains("ensemble")) << state["settings"].dump();
  EXPECT_EQ(state["settings"]["execute"], 5) << state["settings"].dump();
  const auto random_run =
      testing::run_pmp(exe, dir.path(),
                       "eval --random --tasks open_drawer --episodes " + std::to_string(episodes) +
                           " --out " + testing::quote((dir / "random").string()));
  ASSERT_EQ(random_run.rc, 0) << random_run.out << random_run.err;
  const auto random = nlohmann::json::parse(testing::read_all(dir / "random/results.json"));
  // Ensembling re-plans at every step, so an open-loop length beside it is refused.
  const auto both = testing::run_pmp(exe, dir.path(),
                                     "eval --random --tasks open_drawer --episodes 1 --ensemble 0 "
                                     "--execute 5 --out " +
                                         testing::quote((dir / "both").string()));
  EXPECT_EQ(both.rc, 2) << both.out << both.err;
  EXPECT_NE(both.err.find("excludes --execute"), std::string::npos) << both.err;
  EXPECT_GT(pmp["average"]["success_rate"].get<double>(),
            random["average"]["success_rate"].get<double>())
      << "PMP " << pmp["tasks"].dump() << "\nrandom " << random["tasks"].dump();
}

TEST(DemoTest, LongDemoDrawsTheLearningCurveOfEachLane) {
  const std::string exe = testing::pmp_binary();
  ASSERT_FALSE(exe.empty()) << testing::kNoPmpBinary;
  testing::TempDir dir;
  const fs::path out = dir / "demo";
  // --long at a toy size: 4x 15 steps of the state lane, evaluated at 15, 30 and 60 steps.
  const auto demo = testing::run_pmp(
      exe, dir.path(),
      "demo --long --tasks open_drawer --lanes state --demos 4 --train-steps 15 "
      "--eval-episodes 1 --train-scene-episodes 0 --size 16x16 --threads 2 --out " +
          testing::quote(out.string()));
  ASSERT_EQ(demo.rc, 0) << demo.out << demo.err;
  EXPECT_NE(demo.out.find("learning curve"), std::string::npos) << demo.out;
  const auto curve = nlohmann::json::parse(testing::read_all(out / "report/learning_curve.json"));
  ASSERT_TRUE(curve.contains("State (privileged)")) << curve.dump();
  const auto& points = curve["State (privileged)"];
  ASSERT_EQ(points.size(), 3u);
  EXPECT_EQ(points[0]["steps"], 15);
  EXPECT_EQ(points[1]["steps"], 30);
  EXPECT_EQ(points[2]["steps"], 60);
  for (const auto& p : points) EXPECT_TRUE(p["success_rate"].is_number()) << p.dump();
  EXPECT_TRUE(fs::exists(out / "report/learning_curve.png"));
  EXPECT_TRUE(fs::exists(out / "runs/state/eval-step30/results.json"));
}

}  // namespace
}  // namespace pmp
