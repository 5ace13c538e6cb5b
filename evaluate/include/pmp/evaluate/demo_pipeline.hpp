// `pmp demo`'s pipeline: pmp's main job on built-in data, as the commands a user would type.
// Each stage is the pmp binary run again (stage_runner.hpp): scripted-expert demonstrations of
// the built-in tasks (pmp sim demos) -> pmp ingest teleop -> point maps and normalisers (pmp
// preprocess) -> train the lanes (PMP with object points, RGB, PMP-xyz, privileged state) ->
// closed-loop evaluation of each on new and training scenes (pmp eval) -> pmp report.
//
// plan_demo turns the options into the stages (pure: no files touched); run_demo runs them
// and reads the results back (demo.json, the per-category summary, the --long learning
// curve). Torch-free: training happens in the child processes.
#pragma once

#include <cstdio>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "pmp/evaluate/stage_runner.hpp"

namespace pmp::evaluate {

/// `pmp demo`'s settings; 0 or empty: the mode's default (full, --quick or --long).
struct DemoOptions {
  std::filesystem::path out = "pmp-demo";
  bool quick = false;              ///< 2 tasks, 8 demonstrations, 120 steps at batch 32, 3 episodes
  bool long_run = false;           ///< 4x the steps, learning curves at 1x, 2x, 4x
  std::vector<std::string> tasks;  ///< empty: every task (--quick: pick_color, open_drawer)
  int demos = 0;                   ///< demonstrations per task (40; --quick 8)
  int train_steps = 0;             ///< base training steps per policy (1500; --quick 120)
  int eval_episodes = 0;           ///< closed-loop episodes per task and policy (20; --quick 3)
  int threads = 1;                 ///< parallel demos, rollouts and training lanes, >= 1
  int train_scene_episodes = -1;   ///< on the demonstrations' scenes; -1: eval_episodes / 4
  std::string size;                ///< camera size WIDTHxHEIGHT (48x48)
  std::vector<std::string> lanes;  ///< DemoLane::dir names; empty: all
  std::vector<std::string> sets;   ///< `pmp train --set` overrides for every lane
  double dart = 0;                 ///< DART noise of the demonstrations, rad
  int execute = 5;                 ///< open-loop actions per chunk in evaluation
  /// "best": each lane evaluated with its measured best execution (DemoLane::execution);
  /// "open-loop": every lane executes `execute` actions of each chunk, then re-plans.
  std::string execution = "best";
};

/// One policy the demo trains and evaluates.
struct DemoLane {
  std::string dir;     ///< its --lanes name and its run directory OUT/runs/<dir>
  std::string preset;  ///< pmp policy preset
  std::string label;   ///< its name in the report
  int encoders = 0;    ///< image encoders per camera: its training cost, for placing it on a lane
  std::vector<std::string> recipe;     ///< its `pmp train --set` overrides
  std::vector<std::string> execution;  ///< its `pmp eval` flags under "best" (empty: --execute)
  std::vector<std::string> views;      ///< the cameras it reads (none: the privileged state)
  int step_factor = 1;                 ///< its training steps, in units of the base steps
};

/// The demo's lanes with their measured best recipes (evaluate/LEARNING.md), costliest first:
/// pmp, rgb, pmp-xyz, state.
const std::vector<DemoLane>& demo_lanes();

/// What run_demo does: the resolved settings and the stages.
struct DemoPlan {
  std::filesystem::path out;  ///< absolute; below it logs/, demos/, dataset/, runs/, report/
  std::filesystem::path logs, demos, dataset, runs, report;
  bool quick = false;
  std::vector<std::string> tasks;
  std::vector<DemoLane> lanes;  ///< those chosen, in demo_lanes() order
  int demos_per_task = 0;
  int base_steps = 0;    ///< training steps of a step_factor-1 lane at the first curve point
  int curve_points = 1;  ///< 3 with --long: checkpoints at 1x, 2x and 4x base_steps evaluated
  int steps = 0;         ///< base_steps at the last curve point
  int batch = 0, episodes = 0, threads = 0, train_scene_episodes = 0;
  std::string size;
  double budget_s = 0;  ///< the wall time the mode is meant to take, seconds
  /// Groups: demos per task; ingest, point maps, stats; one training lane per core (longest
  /// first onto the least loaded); evaluations; the report.
  std::vector<Stage> stages;
  size_t ingest_stage = 0;  ///< its args come from the demos' output (ingest_args)
};

/// The plan for `options`. Pure but for resolving `out` against the working directory.
/// Throws std::invalid_argument ("demo: ...") for an unknown or repeated task, an unknown
/// lane, no lane, --quick with --long, or threads < 1.
DemoPlan plan_demo(const DemoOptions& options);

/// The `pmp ingest` arguments (without "pmp") from the JSON a `pmp sim demos --json` stage
/// printed to `demos_out`: its ingest_command with OUT replaced by `dataset`, plus lz4 RGB.
/// Throws std::runtime_error naming the file when it holds no ingest_command.
std::vector<std::string> ingest_args(const std::filesystem::path& demos_out,
                                     const std::filesystem::path& dataset);

/// Writes OUT/demo.json: `status` ("ok", "failed at <stage>"), the settings, `seconds` (the
/// whole run's wall time) and per stage its command, exit code, seconds and log. Throws
/// pmp::Error when it cannot be written.
void write_demo_summary(const DemoPlan& plan, const std::vector<StageRecord>& stages,
                        const std::string& status, double seconds);

/// Category -> report label -> mean success rate (0..1), from what `pmp report --json`
/// printed; empty when `report_json` is not such output.
using CategoryRates = std::map<std::string, std::map<std::string, double>>;
CategoryRates category_rates_from_report(const std::string& report_json);

/// The success table per category printed at the end ("  colour  RGB  40.0 / 55.0 %..."):
/// each lane's rate on new scenes and, where evaluated, on the training scenes, in percent.
/// Empty when `rates` is.
std::string category_summary_text(const std::vector<DemoLane>& lanes, const CategoryRates& rates);

/// One lane's success against training steps.
struct LearningCurve {
  std::string label;
  std::vector<int> steps;             ///< training steps at each point
  std::vector<double> success_rates;  ///< mean over tasks, 0..1; NaN when not readable
};

/// The learning curve of each lane from its evaluations at each curve point
/// (OUT/runs/<dir>/eval-step<N>/results.json, the last point OUT/runs/<dir>/eval); a missing
/// or unreadable results file gives NaN.
std::vector<LearningCurve> read_learning_curves(const DemoPlan& plan);

/// The learning-curve table printed with --long.
std::string learning_curve_text(const DemoPlan& plan, const std::vector<LearningCurve>& curves);

/// Writes OUT/report/learning_curve.png and learning_curve.json ({label: [{steps,
/// success_rate}]}, null for a NaN rate). Throws pmp::Error when a file cannot be written.
void write_learning_curve(const DemoPlan& plan, const std::vector<LearningCurve>& curves);

struct DemoRunOptions {
  std::filesystem::path executable;  ///< the pmp binary every stage runs
  std::FILE* out = stdout;           ///< progress and the summaries; nullptr: none
};

struct DemoRunResult {
  std::vector<StageRecord> stages;
  double seconds = 0;  ///< wall time of the whole run
};

/// Runs `plan`: creates OUT/logs, prints the settings, runs the stages (progress as
/// run_stages prints it, labelled "pmp"), writes OUT/demo.json and prints the per-category
/// summary, the learning curve (--long, also written) and the total time against the budget.
/// Throws std::runtime_error when OUT already holds a demo's dataset or runs, when the demos
/// print no ingest command, or when a stage fails (after writing demo.json with status
/// "failed at <stage>"; the message names the stage, its exit code and its log's tail);
/// pmp::Error when a file cannot be written.
DemoRunResult run_demo(const DemoPlan& plan, const DemoRunOptions& options);

}  // namespace pmp::evaluate
