// `pmp demo`'s plan (the stages, their groups, lanes and arguments), the reading of its
// results, and run_demo end to end with a stand-in for the pmp binary (a shell script), so
// all of it runs without LibTorch. tests/evaluate/demo_test.cpp runs the real thing.
#include "pmp/evaluate/demo_pipeline.hpp"

#include <gtest/gtest.h>
#include <sys/stat.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "pmp/evaluate/results.hpp"
#include "test_support.hpp"

namespace pmp::evaluate {
namespace {

namespace fs = std::filesystem;
using Args = std::vector<std::string>;

const Stage& stage(const DemoPlan& plan, const std::string& name) {
  for (const auto& s : plan.stages)
    if (s.name == name) return s;
  throw std::runtime_error("no stage " + name);
}

bool has_set(const Stage& s, const std::string& value) {
  for (size_t i = 0; i + 1 < s.args.size(); ++i)
    if (s.args[i] == "--set" && s.args[i + 1] == value) return true;
  return false;
}

Args tail(const Args& args, size_t n) { return Args(args.end() - long(n), args.end()); }

DemoOptions quick_options(const fs::path& out) {
  DemoOptions o;
  o.out = out;
  o.quick = true;
  o.threads = 2;
  return o;
}

TEST(DemoPipelineTest, QuickPlanHasTheStagesGroupsLanesAndArguments) {
  const fs::path out = "/tmp/pmp-demo-plan";
  const DemoPlan plan = plan_demo(quick_options(out));
  EXPECT_EQ(plan.out, out);
  EXPECT_EQ(plan.tasks, (Args{"pick_color", "open_drawer"}));
  EXPECT_EQ(plan.lanes.size(), 4u);
  EXPECT_EQ(plan.budget_s, 180);

  std::vector<std::string> names;
  std::vector<int> groups, lanes;
  for (const auto& s : plan.stages) {
    names.push_back(s.name);
    groups.push_back(s.group);
    lanes.push_back(s.lane);
  }
  const Args expected = {"demos-pick_color",
                         "demos-open_drawer",
                         "ingest",
                         "pointmaps",
                         "stats",
                         "train-pmp",
                         "train-rgb",
                         "train-pmp-xyz",
                         "train-state",
                         "eval-pmp",
                         "eval-train-scenes-pmp",
                         "eval-rgb",
                         "eval-train-scenes-rgb",
                         "eval-pmp-xyz",
                         "eval-train-scenes-pmp-xyz",
                         "eval-state",
                         "eval-train-scenes-state",
                         "report"};
  EXPECT_EQ(names, expected);
  EXPECT_EQ(groups, (std::vector<int>{0, 0, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 3, 3, 3, 3, 3}));
  // Two cores: the PMP lane (three encoders) alone, the other three on the second lane.
  EXPECT_EQ(lanes, (std::vector<int>{0, 0, 0, 0, 0, 0, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0}));

  EXPECT_EQ(stage(plan, "demos-open_drawer").args,
            (Args{"sim", "demos", "--task", "open_drawer", "--episodes", "8", "--out",
                  (out / "demos").string(), "--size", "48x48", "--threads", "2", "--dart", "0",
                  "--json"}));
  EXPECT_EQ(plan.ingest_stage, 2u);
  EXPECT_TRUE(plan.stages[2].args.empty());  // filled from the demos' output when it starts
  EXPECT_EQ(stage(plan, "pointmaps").args,
            (Args{"preprocess", (out / "dataset").string(), "pointmaps"}));

  const Stage& pmp = stage(plan, "train-pmp");
  EXPECT_EQ(
      Args(pmp.args.begin(), pmp.args.begin() + 5),
      (Args{"train", "--data", (out / "dataset").string(), "--out", (out / "runs/pmp").string()}));
  EXPECT_TRUE(has_set(pmp,
                      "policy={preset: tiny-pmp, cameras: [{name: front, width: 48, "
                      "height: 48}], state_dim: 8}"));
  EXPECT_TRUE(has_set(pmp, "steps=240"));  // one camera: twice the steps
  EXPECT_TRUE(has_set(pmp, "val_every=48"));
  EXPECT_TRUE(has_set(pmp, "checkpoint_every=240"));
  EXPECT_TRUE(has_set(pmp, "loader.batch_size=32"));
  EXPECT_TRUE(has_set(pmp, "threads=1"));
  EXPECT_TRUE(has_set(pmp, "optim.lr=1e-3"));
  EXPECT_TRUE(has_set(pmp, "policy.probe={weight: 1, feed: true, points: [[0, 1, -1]]}"));
  EXPECT_EQ(pmp.args.back(), "--json");
  const Stage& rgb = stage(plan, "train-rgb");
  EXPECT_TRUE(has_set(rgb,
                      "policy={preset: tiny-rgb, cameras: [{name: front, width: 48, "
                      "height: 48}, {name: wrist, width: 48, height: 48}], state_dim: 8}"));
  EXPECT_TRUE(has_set(rgb, "steps=120"));
  EXPECT_FALSE(has_set(rgb, "optim.lr=1e-3"));
  EXPECT_TRUE(has_set(stage(plan, "train-state"), "policy={preset: tiny-state}"));
  const bool workspace = std::any_of(pmp.args.begin(), pmp.args.end(), [](const auto& a) {
    return a.rfind("loader.workspace={min: [", 0) == 0;
  });
  EXPECT_TRUE(workspace);

  // Each lane's best execution: temporal ensembling for PMP, open-loop chunks of 5 otherwise.
  EXPECT_EQ(tail(stage(plan, "eval-pmp").args, 2), (Args{"--ensemble", "-0.3"}));
  EXPECT_EQ(tail(stage(plan, "eval-rgb").args, 2), (Args{"--execute", "5"}));
  EXPECT_EQ(
      Args(stage(plan, "eval-rgb").args.begin(), stage(plan, "eval-rgb").args.begin() + 11),
      (Args{"eval", "--checkpoint", (out / "runs/rgb").string(), "--tasks",
            "pick_color,open_drawer", "--episodes", "3", "--threads", "2", "--label", "RGB"}));
  const Args& scenes = stage(plan, "eval-train-scenes-state").args;
  const Args on_training_scenes = {"--episodes", "1", "--seed", "0"};
  EXPECT_NE(std::search(scenes.begin(), scenes.end(), on_training_scenes.begin(),
                        on_training_scenes.end()),
            scenes.end());

  const Args& report = stage(plan, "report").args;
  EXPECT_EQ(report[1], (out / "runs/pmp").string());
  EXPECT_EQ(report[5], (out / "runs/pmp/eval-train-scenes").string());
  EXPECT_EQ(tail(report, 7),
            (Args{"--out", (out / "report").string(), "--labels",
                  "PMP + object points,RGB,PMP-xyz,State (privileged),PMP + object points "
                  "[training scenes],RGB [training scenes],PMP-xyz [training scenes],State "
                  "(privileged) [training scenes]",
                  "--title", "pmp demo --quick", "--json"}));
}

TEST(DemoPipelineTest, OptionsChangeThePlan) {
  DemoOptions o = quick_options("/tmp/x");
  o.execution = "open-loop";
  o.execute = 3;
  o.lanes = {"state", "pmp"};
  o.sets = {"optim.lr=5e-4"};
  o.train_scene_episodes = 0;
  o.threads = 1;
  const DemoPlan plan = plan_demo(o);
  ASSERT_EQ(plan.lanes.size(), 2u);  // in the table's order, not the option's
  EXPECT_EQ(plan.lanes[0].dir, "pmp");
  EXPECT_EQ(plan.lanes[1].dir, "state");
  EXPECT_EQ(tail(stage(plan, "eval-pmp").args, 2), (Args{"--execute", "3"}));
  EXPECT_TRUE(has_set(stage(plan, "train-state"), "optim.lr=5e-4"));
  EXPECT_EQ(stage(plan, "train-state").lane, 0);  // one core: one lane
  for (const auto& s : plan.stages) EXPECT_EQ(s.name.find("train-scenes"), std::string::npos);
  EXPECT_EQ(stage(plan, "report").args.size(), 1u + 2u + 7u);
}

TEST(DemoPipelineTest, LongPlanEvaluatesTheEarlierCheckpoints) {
  DemoOptions o;
  o.out = "/tmp/x";
  o.long_run = true;
  o.tasks = {"open_drawer"};
  o.lanes = {"pmp", "state"};
  o.train_steps = 15;
  o.threads = 2;
  const DemoPlan plan = plan_demo(o);
  EXPECT_EQ(plan.curve_points, 3);
  EXPECT_EQ(plan.steps, 60);
  EXPECT_TRUE(has_set(stage(plan, "train-state"), "steps=60"));
  EXPECT_TRUE(has_set(stage(plan, "train-state"), "checkpoint_every=15"));
  EXPECT_TRUE(has_set(stage(plan, "train-pmp"), "steps=120"));
  const Args& at15 = stage(plan, "eval-step15-state").args;
  EXPECT_EQ(at15[2], "/tmp/x/runs/state/checkpoints/step_15.pt");
  EXPECT_EQ(tail(at15, 4), (Args{"--out", "/tmp/x/runs/state/eval-step15", "--execute", "5"}));
  (void)stage(plan, "eval-step30-state");
  (void)stage(plan, "eval-step30-pmp");
  (void)stage(plan, "eval-step60-pmp");
  EXPECT_THROW((void)stage(plan, "eval-step60-state"), std::runtime_error);  // the final eval
}

TEST(DemoPipelineTest, BadOptionsAreRefused) {
  DemoOptions o = quick_options("/tmp/x");
  o.lanes = {"pmp", "bogus"};
  try {
    (void)plan_demo(o);
    FAIL() << "an unknown lane was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("unknown lane 'bogus'"), std::string::npos) << e.what();
  }
  o = quick_options("/tmp/x");
  o.long_run = true;
  try {
    (void)plan_demo(o);
    FAIL() << "--quick with --long was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("--quick and --long"), std::string::npos) << e.what();
  }
  o = quick_options("/tmp/x");
  o.tasks = {"no_such_task"};
  EXPECT_THROW((void)plan_demo(o), std::invalid_argument);
  o.tasks = {"open_drawer", "open_drawer"};
  EXPECT_THROW((void)plan_demo(o), std::invalid_argument);
  o = quick_options("/tmp/x");
  o.threads = 0;
  EXPECT_THROW((void)plan_demo(o), std::invalid_argument);
}

TEST(DemoPipelineTest, IngestArgumentsComeFromTheDemosOutput) {
  testing::TempDir dir;
  const fs::path printed = dir / "demos.out";
  std::FILE* f = std::fopen(printed.c_str(), "w");
  ASSERT_NE(f, nullptr);
  std::fputs(
      R"({"episodes": 8, "ingest_command": "pmp ingest teleop '/d/my demos' OUT --rate 10"})", f);
  std::fclose(f);
  EXPECT_EQ(ingest_args(printed, "/data/set"), (Args{"ingest", "teleop", "/d/my demos", "/data/set",
                                                     "--rate", "10", "--rgb-codec", "lz4"}));
  try {
    (void)ingest_args(dir / "missing.out", "/data/set");
    FAIL() << "no output was accepted";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("missing.out"), std::string::npos) << e.what();
  }
}

TEST(DemoPipelineTest, CategorySummaryShowsNewAndTrainingScenes) {
  const auto rates = category_rates_from_report(
      R"({"markdown": "r.md", "category_rates": {"colour": {"RGB": 0.25},
          "all": {"RGB": 0.5, "RGB [training scenes]": 0.75, "PMP-xyz": 0.1}}})");
  ASSERT_EQ(rates.size(), 2u);
  EXPECT_DOUBLE_EQ(rates.at("all").at("RGB [training scenes]"), 0.75);
  DemoOptions o = quick_options("/tmp/x");
  o.lanes = {"rgb"};
  EXPECT_EQ(category_summary_text(plan_demo(o).lanes, rates),
            "\nsuccess rate (mean over tasks; new scenes / training scenes):\n"
            "  all           RGB  50.0 /  75.0 %\n"
            "  colour        RGB  25.0 %\n");
  EXPECT_TRUE(category_rates_from_report("not json").empty());
  EXPECT_EQ(category_summary_text(plan_demo(o).lanes, {}), "");
}

EvalResults results_with(int successes, int episodes) {
  EvalResults r;
  for (int i = 0; i < episodes; ++i)
    r.episodes.push_back({"open_drawer", uint64_t(i), i < successes, 10});
  finalize(r);
  return r;
}

TEST(DemoPipelineTest, LearningCurveReadsEachCheckpointsResults) {
  testing::TempDir dir;
  DemoOptions o;
  o.out = dir.path();
  o.long_run = true;
  o.tasks = {"open_drawer"};
  o.lanes = {"state"};
  o.train_steps = 15;
  const DemoPlan plan = plan_demo(o);
  fs::create_directories(plan.runs / "state/eval-step15");
  fs::create_directories(plan.runs / "state/eval");
  write_results(results_with(1, 4), plan.runs / "state/eval-step15/results.json");
  write_results(results_with(3, 4), plan.runs / "state/eval/results.json");
  // eval-step30 is missing: a gap.
  const auto curves = read_learning_curves(plan);
  ASSERT_EQ(curves.size(), 1u);
  EXPECT_EQ(curves[0].label, "State (privileged)");
  EXPECT_EQ(curves[0].steps, (std::vector<int>{15, 30, 60}));
  ASSERT_EQ(curves[0].success_rates.size(), 3u);
  EXPECT_DOUBLE_EQ(curves[0].success_rates[0], 0.25);
  EXPECT_TRUE(std::isnan(curves[0].success_rates[1]));
  EXPECT_DOUBLE_EQ(curves[0].success_rates[2], 0.75);
  const std::string text = learning_curve_text(plan, curves);
  EXPECT_NE(text.find("  State (privileged)    25.0 (    15)   nan (    30)  75.0 (    60)\n"),
            std::string::npos)
      << text;

  fs::create_directories(plan.report);
  write_learning_curve(plan, curves);
  EXPECT_TRUE(fs::exists(plan.report / "learning_curve.png"));
  const auto j = nlohmann::json::parse(testing::read_all(plan.report / "learning_curve.json"));
  const auto& points = j["State (privileged)"];
  ASSERT_EQ(points.size(), 3u);
  EXPECT_EQ(points[1]["steps"], 30);
  EXPECT_TRUE(points[1]["success_rate"].is_null());
  EXPECT_DOUBLE_EQ(points[2]["success_rate"].get<double>(), 0.75);
}

/// A stand-in for the pmp binary: prints what the demo reads from its stages and fails the
/// command named by FAIL_ON with exit code 5.
void write_fake_pmp(const fs::path& path, const std::string& fail_on) {
  std::FILE* f = std::fopen(path.c_str(), "w");
  ASSERT_NE(f, nullptr);
  std::fprintf(f,
               "#!/bin/sh\n"
               "[ \"$1\" = '%s' ] && { echo \"$1 went wrong\" >&2; exit 5; }\n"
               "case \"$1\" in\n"
               "  sim) echo '{\"ingest_command\": \"pmp ingest teleop /raw OUT --rate 10\"}' ;;\n"
               "  ingest) echo \"$@\" ;;\n"
               "  report) echo '{\"category_rates\": {\"all\": {\"RGB\": 0.5}}}' ;;\n"
               "esac\n"
               "exit 0\n",
               fail_on.c_str());
  std::fclose(f);
  ASSERT_EQ(::chmod(path.c_str(), 0755), 0);
}

std::string run_to_text(const DemoPlan& plan, const fs::path& exe, DemoRunResult* result) {
  std::FILE* out = std::tmpfile();
  if (!out) throw std::runtime_error("no tmpfile");
  DemoRunOptions run;
  run.executable = exe;
  run.out = out;
  std::string text;
  try {
    *result = run_demo(plan, run);
  } catch (...) {
    std::fclose(out);
    throw;
  }
  std::rewind(out);
  for (int c; (c = std::fgetc(out)) != EOF;) text += char(c);
  std::fclose(out);
  return text;
}

TEST(DemoPipelineTest, RunDemoRunsThePlanAndWritesTheSummary) {
  testing::TempDir dir;
  write_fake_pmp(dir / "pmp", "none");
  DemoOptions o = quick_options(dir / "demo");
  o.tasks = {"open_drawer"};
  o.lanes = {"rgb", "state"};
  const DemoPlan plan = plan_demo(o);
  DemoRunResult result;
  const std::string text = run_to_text(plan, dir / "pmp", &result);
  ASSERT_EQ(result.stages.size(), plan.stages.size());
  for (const auto& s : result.stages) EXPECT_EQ(s.exit_code, 0) << s.stage.name;
  // The ingest stage ran what the demos printed, into the demo's dataset.
  EXPECT_EQ(testing::read_all(plan.logs / "ingest.out"),
            "ingest teleop /raw " + plan.dataset.string() + " --rate 10 --rgb-codec lz4\n");
  EXPECT_NE(text.find("[" + std::to_string(plan.ingest_stage + 1) + "/" +
                      std::to_string(plan.stages.size()) + "] ingest\n  $ pmp ingest"),
            std::string::npos)
      << text;
  EXPECT_NE(text.find("  all           RGB  50.0 %\n"), std::string::npos) << text;
  EXPECT_NE(text.find("done in "), std::string::npos) << text;

  const auto summary = nlohmann::json::parse(testing::read_all(plan.out / "demo.json"));
  EXPECT_EQ(summary["status"], "ok");
  EXPECT_EQ(summary["quick"], true);
  ASSERT_EQ(summary["stages"].size(), plan.stages.size());
  EXPECT_EQ(summary["stages"][plan.ingest_stage]["name"], "ingest");
  EXPECT_EQ(summary["stages"][plan.ingest_stage]["command"],
            "pmp ingest teleop /raw " + plan.dataset.string() + " --rate 10 --rgb-codec lz4");
  EXPECT_EQ(summary["stages"][plan.ingest_stage]["log"], (plan.logs / "ingest.log").string());

  // A second run into the same directory is refused.
  fs::create_directories(plan.dataset);
  EXPECT_THROW(run_to_text(plan, dir / "pmp", &result), std::runtime_error);
}

TEST(DemoPipelineTest, RunDemoReportsAFailedStage) {
  testing::TempDir dir;
  write_fake_pmp(dir / "pmp", "train");
  DemoOptions o = quick_options(dir / "demo");
  o.tasks = {"open_drawer"};
  o.lanes = {"state"};
  const DemoPlan plan = plan_demo(o);
  DemoRunResult result;
  try {
    (void)run_to_text(plan, dir / "pmp", &result);
    FAIL() << "the failed training was not reported";
  } catch (const std::runtime_error& e) {
    const std::string m = e.what();
    EXPECT_EQ(m.rfind("demo: stage 'train-state' failed (exit 5); log ", 0), 0u) << m;
    EXPECT_NE(m.find("train went wrong"), std::string::npos) << m;
  }
  const auto summary = nlohmann::json::parse(testing::read_all(plan.out / "demo.json"));
  EXPECT_EQ(summary["status"], "failed at train-state");
  for (const auto& s : summary["stages"]) {
    if (s["name"] == "train-state") {
      EXPECT_EQ(s["exit_code"], 5);
    }
    if (s["name"] == "eval-state" || s["name"] == "report") {
      EXPECT_EQ(s["exit_code"], -1) << s.dump();
      EXPECT_EQ(s["log"], "") << s.dump();
    }
  }
  EXPECT_FALSE(fs::exists(plan.logs / "eval-state.log"));
}

}  // namespace
}  // namespace pmp::evaluate
