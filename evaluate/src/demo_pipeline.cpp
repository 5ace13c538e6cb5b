#include "pmp/evaluate/demo_pipeline.hpp"

#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "pmp/core/file.hpp"
#include "pmp/core/text.hpp"
#include "pmp/core/time.hpp"
#include "pmp/evaluate/results.hpp"
#include "pmp/plot/plot.hpp"
#include "pmp/sim/env.hpp"

namespace pmp::evaluate {

namespace fs = std::filesystem;

namespace {

/// Training settings per lane, measured in evaluate/LEARNING.md: lr 1e-3 instead of the
/// paper's 1e-4 (for ~10^5 steps) took the privileged-state lane from 32 to 70 % at 1500
/// steps, but the plain image lanes from 19.3 / 13.6 / 5.0 % (PMP, RGB, PMP-xyz) down to
/// 6.4 / 8.6 / 3.6 %, so those keep the default. The PMP lane adds object points whose first
/// map is taught by the probe to sit on the named object (the true target x, y: a training
/// label only, inference reads none) and whose estimate is fed as the object-state token:
/// 28.6 % against 19.3 % (section 6). It sees the front camera only and trains twice the steps:
/// without the wrist camera a step costs 0.56x, and at about the same wall-clock the one-camera
/// policy reached 35.0 % (42.1 % with ensembling) against 28.6 % (37.1 %) with both (section 8).
const std::vector<std::string> kDemoStateRecipe = {"optim.lr=1e-3"};
const std::vector<std::string> kDemoImageRecipe = {};
const std::vector<std::string> kDemoPmpRecipe = {
    "optim.lr=1e-3", "policy.object_points={keypoints: 8, width: 16, layers: 3}",
    "policy.probe={weight: 1, feed: true, points: [[0, 1, -1]]}"};

/// How the lanes' predicted chunks become executed actions in evaluation. Temporal ensembling
/// (newest predictions weighted exp(0.3 i) more, i = 0 the oldest) took the PMP lane's
/// 1500-step policy from 28.6 to 37.1 % on the demo's scenes, +3.6 on two other episode sets,
/// and lost 1.4-2.1 points for the state lane and 5.0 -> 0.7 % for PMP-xyz (LEARNING.md
/// section 7); those keep open-loop chunks.
const std::vector<std::string> kDemoPmpExecution = {"--ensemble", "-0.3"};
const std::vector<std::string> kDemoOpenLoop = {};

/// The words of a command line with single-quoted parts (as sim::DemoReport prints it).
std::vector<std::string> split_words(const std::string& line) {
  std::vector<std::string> words;
  std::string word;
  bool quoted = false, any = false;
  for (char c : line) {
    if (c == '\'') {
      quoted = !quoted;
      any = true;
    } else if (c == ' ' && !quoted) {
      if (any) words.push_back(word);
      word.clear();
      any = false;
    } else {
      word += c;
      any = true;
    }
  }
  if (any) words.push_back(word);
  return words;
}

std::string joined(const std::vector<std::string>& items) {
  std::string list;
  for (const auto& t : items) list += (list.empty() ? "" : ",") + t;
  return list;
}

std::string printf_text(const char* format, auto... values) {
  char buffer[256];
  std::snprintf(buffer, sizeof buffer, format, values...);
  return buffer;
}

/// The results file of `lane`'s evaluation at curve point `c` (the last: the final checkpoint).
fs::path curve_results_file(const DemoPlan& plan, const DemoLane& lane, int c) {
  if (c + 1 == plan.curve_points) return plan.runs / lane.dir / "eval" / "results.json";
  const int at = (plan.base_steps * lane.step_factor) << c;
  return plan.runs / lane.dir / ("eval-step" + std::to_string(at)) / "results.json";
}

}  // namespace

const std::vector<DemoLane>& demo_lanes() {
  // The privileged-state lane sees the true object poses instead of images: what the policy,
  // the action space and the data reach without perception (an upper bound for the others).
  static const std::vector<DemoLane> lanes = {
      {"pmp",
       "tiny-pmp",
       "PMP + object points",
       3,
       kDemoPmpRecipe,
       kDemoPmpExecution,
       {"front"},
       2},
      {"rgb", "tiny-rgb", "RGB", 1, kDemoImageRecipe, kDemoOpenLoop, {"front", "wrist"}, 1},
      {"pmp-xyz", "tiny-xyz", "PMP-xyz", 1, kDemoImageRecipe, kDemoOpenLoop, {"front", "wrist"}, 1},
      {"state", "tiny-state", "State (privileged)", 0, kDemoStateRecipe, kDemoOpenLoop, {}, 1}};
  return lanes;
}

DemoPlan plan_demo(const DemoOptions& a) {
  if (a.threads < 1)
    throw std::invalid_argument("demo: threads must be >= 1, got " + std::to_string(a.threads));
  DemoPlan p;
  p.out = fs::absolute(a.out);
  p.logs = p.out / "logs";
  p.demos = p.out / "demos";
  p.dataset = p.out / "dataset";
  p.runs = p.out / "runs";
  p.report = p.out / "report";
  p.quick = a.quick;
  p.tasks = a.tasks;
  if (p.tasks.empty()) {
    if (a.quick)
      p.tasks = {"pick_color", "open_drawer"};
    else
      for (const auto& t : sim::tasks()) p.tasks.push_back(t.name);
  }
  for (size_t i = 0; i < p.tasks.size(); ++i) {
    try {
      (void)sim::task_info(p.tasks[i]);
    } catch (const std::invalid_argument& e) {
      throw std::invalid_argument(std::string("demo: ") + e.what());
    }
    // Each task's stage and logs are named after it.
    if (std::find(p.tasks.begin(), p.tasks.begin() + i, p.tasks[i]) != p.tasks.begin() + i)
      throw std::invalid_argument("demo: --tasks names '" + p.tasks[i] + "' twice");
  }
  p.demos_per_task = a.demos > 0 ? a.demos : a.quick ? 8 : 40;
  if (a.quick && a.long_run)
    throw std::invalid_argument("demo: --quick and --long exclude each other");
  // --long trains 4x the steps and evaluates the checkpoints at 1x, 2x and 4x.
  p.base_steps = a.train_steps > 0 ? a.train_steps : a.quick ? 120 : 1500;
  p.curve_points = a.long_run ? 3 : 1;
  p.steps = p.base_steps << (p.curve_points - 1);
  p.batch = a.quick ? 32 : 64;
  p.episodes = a.eval_episodes > 0 ? a.eval_episodes : a.quick ? 3 : 20;
  p.threads = a.threads;
  p.size = !a.size.empty() ? a.size : "48x48";
  p.budget_s = a.quick ? 180 : a.long_run ? 7200 : 1200;

  const auto& all_lanes = demo_lanes();
  for (const auto& l : a.lanes)
    if (std::none_of(all_lanes.begin(), all_lanes.end(),
                     [&](const DemoLane& v) { return v.dir == l; }))
      throw std::invalid_argument("demo: --lanes: unknown lane '" + l +
                                  "' (pmp, rgb, pmp-xyz, state)");
  for (const auto& v : all_lanes)
    if (a.lanes.empty() || std::find(a.lanes.begin(), a.lanes.end(), v.dir) != a.lanes.end())
      p.lanes.push_back(v);
  if (p.lanes.empty()) throw std::invalid_argument("demo: --lanes names no lane");
  p.train_scene_episodes =
      a.train_scene_episodes >= 0 ? a.train_scene_episodes : std::max(1, p.episodes / 4);

  // The presets name their cameras "static" and "gripper"; the built-in scenes' are a static
  // front camera and the wrist camera. Every lane also reads the robot's joint state.
  const std::string wh = p.size.substr(0, p.size.find('x'));
  const std::string ht = p.size.substr(p.size.find('x') + 1);
  auto cameras_of = [&](const std::vector<std::string>& views) {
    std::string list;
    for (const auto& view : views)
      list += (list.empty() ? "" : ", ") + std::string("{name: ") + view + ", width: " + wh +
              ", height: " + ht + "}";
    return "[" + list + "]";
  };
  // Training lanes: longest first onto the least-loaded lane, one lane per core. (One process
  // per core trains faster than one process on every core: a tiny policy's kernels scale
  // poorly to two threads.)
  const int lanes = std::max(1, std::min<int>(p.threads, int(p.lanes.size())));
  std::vector<int> lane_of(p.lanes.size()), lane_load(size_t(lanes), 0);
  for (size_t i = 0; i < p.lanes.size(); ++i) {  // lanes are listed costliest first
    const auto least = std::min_element(lane_load.begin(), lane_load.end());
    lane_of[i] = int(least - lane_load.begin());
    *least += p.lanes[i].encoders;
  }
  const int train_threads = std::max(1, p.threads / lanes);

  int group = 0;
  auto add = [&](std::string name, std::vector<std::string> args, int lane = 0) {
    p.stages.push_back({std::move(name), std::move(args), group, lane});
  };
  const std::string threads = std::to_string(p.threads);
  for (const auto& t : p.tasks)
    add("demos-" + t, {"sim", "demos", "--task", t, "--episodes", std::to_string(p.demos_per_task),
                       "--out", p.demos.string(), "--size", p.size, "--threads", threads, "--dart",
                       number_text(a.dart, 6), "--json"});
  ++group;
  p.ingest_stage = p.stages.size();
  add("ingest", {});  // arguments from the demos' printed ingest command (ingest_args)
  add("pointmaps", {"preprocess", p.dataset.string(), "pointmaps"});
  add("stats", {"preprocess", p.dataset.string(), "stats"});
  ++group;
  // Point maps enter the encoders mapped from the tasks' workspace to [-1, 1] (the RGB lane
  // reads none, so it is unaffected).
  const Box3 box = sim::task_workspace();
  const std::string workspace = "loader.workspace={min: " + nlohmann::json(box.min).dump() +
                                ", max: " + nlohmann::json(box.max).dump() + "}";
  for (size_t i = 0; i < p.lanes.size(); ++i) {
    const auto& v = p.lanes[i];
    const std::string policy = v.views.empty()
                                   ? "policy={preset: " + v.preset + "}"
                                   : "policy={preset: " + v.preset +
                                         ", cameras: " + cameras_of(v.views) + ", state_dim: 8}";
    const int lane_steps = p.steps * v.step_factor;
    std::vector<std::string> train = {
        "train",
        "--data",
        p.dataset.string(),
        "--out",
        (p.runs / v.dir).string(),
        "--set",
        policy,
        "--set",
        "steps=" + std::to_string(lane_steps),
        "--set",
        "val_every=" + std::to_string(std::max(1, lane_steps / 5)),
        "--set",
        "checkpoint_every=" + std::to_string(p.base_steps * v.step_factor),
        "--set",
        "keep_checkpoints=4",
        "--set",
        "loader.batch_size=" + std::to_string(p.batch),
        "--set",
        "loader.workers=1",
        "--set",
        workspace,
        "--set",
        "threads=" + std::to_string(train_threads)};
    // The best measured recipe per lane (evaluate/LEARNING.md).
    for (const auto& set : v.recipe) train.insert(train.end(), {"--set", set});
    for (const auto& set : a.sets) train.insert(train.end(), {"--set", set});
    train.push_back("--json");
    add("train-" + v.dir, train, lane_of[i]);
  }
  ++group;
  const std::string task_list = joined(p.tasks);
  for (const auto& v : p.lanes) {
    // Half of each 10-step chunk open loop, then re-plan: measured best of 2, 5 and 10 for the
    // small presets (RGB 8.6, 18.6 and 11.4 % over the seven tasks); or the lane's own.
    std::vector<std::string> execution = {"--execute", std::to_string(a.execute)};
    if (a.execution == "best" && !v.execution.empty()) execution = v.execution;
    auto with_execution = [&](std::vector<std::string> args) {
      args.insert(args.end(), execution.begin(), execution.end());
      return args;
    };
    add("eval-" + v.dir,
        with_execution({"eval", "--checkpoint", (p.runs / v.dir).string(), "--tasks", task_list,
                        "--episodes", std::to_string(p.episodes), "--threads", threads, "--label",
                        v.label}));
    // --long: the earlier checkpoints of the learning curve (1x and 2x the steps).
    for (int c = 0; c + 1 < p.curve_points; ++c) {
      const std::string at = std::to_string((p.base_steps * v.step_factor) << c);
      add("eval-step" + at + "-" + v.dir,
          with_execution({"eval", "--checkpoint",
                          (p.runs / v.dir / "checkpoints" / ("step_" + at + ".pt")).string(),
                          "--tasks", task_list, "--episodes", std::to_string(p.episodes),
                          "--threads", threads, "--label", v.label + " @" + at, "--save-rollouts",
                          "0", "--out", (p.runs / v.dir / ("eval-step" + at)).string()}));
    }
    // The scenes the demonstrations were recorded in (seeds 0, 1, ...): fitting vs
    // generalising.
    if (p.train_scene_episodes > 0)
      add("eval-train-scenes-" + v.dir,
          with_execution({"eval", "--checkpoint", (p.runs / v.dir).string(), "--tasks", task_list,
                          "--episodes", std::to_string(p.train_scene_episodes), "--seed", "0",
                          "--threads", threads, "--label", v.label + " [training scenes]",
                          "--save-rollouts", "0", "--out",
                          (p.runs / v.dir / "eval-train-scenes").string()}));
  }
  std::vector<std::string> report_args = {"report"};
  std::string labels;
  for (const auto& v : p.lanes) {
    report_args.push_back((p.runs / v.dir).string());
    labels += (labels.empty() ? "" : ",") + v.label;
  }
  if (p.train_scene_episodes > 0)
    for (const auto& v : p.lanes) {
      report_args.push_back((p.runs / v.dir / "eval-train-scenes").string());
      labels += "," + v.label + " [training scenes]";
    }
  report_args.insert(report_args.end(),
                     {"--out", p.report.string(), "--labels", labels, "--title",
                      std::string("pmp demo") + (a.quick ? " --quick" : ""), "--json"});
  add("report", report_args);  // after the evaluations, in their group
  return p;
}

std::vector<std::string> ingest_args(const fs::path& demos_out, const fs::path& dataset) {
  const auto j = nlohmann::json::parse(read_file(demos_out).value_or(""), nullptr, false);
  if (!j.is_object() || !j.contains("ingest_command") || !j["ingest_command"].is_string())
    throw std::runtime_error("demo: " + demos_out.string() +
                             ": no ingest_command in `pmp sim demos --json` output");
  auto words = split_words(j["ingest_command"].get<std::string>());
  if (!words.empty() && words[0] == "pmp") words.erase(words.begin());
  for (auto& w : words)
    if (w == "OUT") w = dataset.string();
  // lz4 RGB: PNG decoding would cost the training processes ~0.7 ms per sample.
  words.insert(words.end(), {"--rgb-codec", "lz4"});
  return words;
}

void write_demo_summary(const DemoPlan& plan, const std::vector<StageRecord>& stages,
                        const std::string& status, double seconds) {
  nlohmann::json j = {{"status", status},
                      {"quick", plan.quick},
                      {"tasks", plan.tasks},
                      {"report", (plan.report / "report.md").string()},
                      {"seconds", seconds}};
  nlohmann::json list = nlohmann::json::array();
  for (const auto& s : stages)
    list.push_back({{"name", s.stage.name},
                    {"command", command_line("pmp", s.stage.args)},
                    {"exit_code", s.exit_code},
                    {"seconds", s.seconds},
                    {"log", s.log.string()}});
  j["stages"] = list;
  write_file_atomic_or_throw(plan.out / "demo.json", j.dump(2) + "\n");
}

CategoryRates category_rates_from_report(const std::string& report_json) {
  const auto r = nlohmann::json::parse(report_json, nullptr, false);
  CategoryRates rates;
  if (!r.is_object() || !r.contains("category_rates") || !r["category_rates"].is_object())
    return rates;
  for (const auto& [category, per_label] : r["category_rates"].items()) {
    auto& row = rates[category];
    if (!per_label.is_object()) continue;
    for (const auto& [label, rate] : per_label.items())
      if (rate.is_number()) row[label] = rate.get<double>();
  }
  return rates;
}

std::string category_summary_text(const std::vector<DemoLane>& lanes, const CategoryRates& rates) {
  if (rates.empty()) return "";
  std::string text = "\nsuccess rate (mean over tasks; new scenes / training scenes):\n";
  for (const auto& [category, row] : rates) {
    text += printf_text("  %-12s", category.c_str());
    for (const auto& v : lanes) {
      const auto it = row.find(v.label);
      if (it == row.end()) continue;
      text += printf_text("  %s %5.1f", v.label.c_str(), it->second * 100);
      const auto train = row.find(v.label + " [training scenes]");
      if (train != row.end()) text += printf_text(" / %5.1f", train->second * 100);
      text += " %";
    }
    text += "\n";
  }
  return text;
}

std::vector<LearningCurve> read_learning_curves(const DemoPlan& plan) {
  std::vector<LearningCurve> curves;
  for (const auto& v : plan.lanes) {
    LearningCurve curve{v.label, {}, {}};
    for (int c = 0; c < plan.curve_points; ++c) {
      double rate = std::nan("");
      try {
        rate = read_results(curve_results_file(plan, v, c)).average.rate;
      } catch (const std::exception&) {
        // Not there or not results: the point stays NaN (a gap in the curve).
      }
      curve.steps.push_back((plan.base_steps * v.step_factor) << c);
      curve.success_rates.push_back(rate);
    }
    curves.push_back(std::move(curve));
  }
  return curves;
}

std::string learning_curve_text(const DemoPlan& plan, const std::vector<LearningCurve>& curves) {
  std::string text = printf_text("\nlearning curve (success %%, new scenes; steps):\n  %-20s", "");
  for (int c = 0; c < plan.curve_points; ++c) text += printf_text(" %13dx", 1 << c);
  text += "\n";
  for (const auto& curve : curves) {
    text += printf_text("  %-20s", curve.label.c_str());
    for (size_t i = 0; i < curve.steps.size(); ++i)
      text += printf_text(" %5.1f (%6d)", curve.success_rates[i] * 100, curve.steps[i]);
    text += "\n";
  }
  return text;
}

void write_learning_curve(const DemoPlan& plan, const std::vector<LearningCurve>& curves) {
  plot::LineChart chart;
  chart.title = "pmp demo --long: success against training steps";
  chart.x_label = "training steps";
  chart.y_label = "success rate (mean over tasks, %)";
  nlohmann::json table = nlohmann::json::object();
  for (const auto& curve : curves) {
    plot::Series series{curve.label, {}, {}};
    auto& points = table[curve.label];
    for (size_t i = 0; i < curve.steps.size(); ++i) {
      series.x.push_back(curve.steps[i]);
      series.y.push_back(curve.success_rates[i] * 100);
      points.push_back({{"steps", curve.steps[i]}, {"success_rate", curve.success_rates[i]}});
    }
    chart.series.push_back(std::move(series));
  }
  plot::write_line_chart(chart, plan.report / "learning_curve.png");
  write_file_atomic_or_throw(plan.report / "learning_curve.json", table.dump(2) + "\n");
}

DemoRunResult run_demo(const DemoPlan& plan, const DemoRunOptions& options) {
  const Stopwatch clock;
  std::FILE* const out = options.out;
  if (fs::exists(plan.dataset) || fs::exists(plan.runs))
    throw std::runtime_error("demo: " + plan.out.string() +
                             " holds an earlier demo; give another --out");
  fs::create_directories(plan.logs);
  if (out)
    std::fprintf(out,
                 "pmp demo%s: %zu tasks (%s), %d demonstrations each, %s cameras, %d training "
                 "steps per policy (the PMP lane, one camera: twice that), %d evaluation "
                 "episodes per task, %d threads -> %s\n",
                 plan.quick ? " --quick" : "", plan.tasks.size(), joined(plan.tasks).c_str(),
                 plan.demos_per_task, plan.size.c_str(), plan.steps, plan.episodes, plan.threads,
                 plan.out.c_str());

  StageRunOptions run;
  run.executable = options.executable;
  run.logs = plan.logs;
  run.label = "pmp";
  run.progress = out;
  // The ingest command the demos printed (every demos stage prints the same), OUT = ours.
  run.before_start = [&](size_t index, Stage& stage) {
    if (index == plan.ingest_stage && !plan.stages.empty())
      stage.args = ingest_args(plan.logs / (plan.stages[0].name + ".out"), plan.dataset);
  };
  StageRunResult result = run_stages(plan.stages, run);
  if (!result.ok()) {
    write_demo_summary(plan, result.stages, "failed at " + result.stages[*result.failed].stage.name,
                       clock.seconds());
    throw std::runtime_error("demo: " + result.failure_message());
  }
  write_demo_summary(plan, result.stages, "ok", clock.seconds());

  // What the report found, per category.
  const CategoryRates rates =
      category_rates_from_report(read_file(plan.logs / "report.out").value_or(""));
  const double seconds = clock.seconds();
  if (out) std::fputs(category_summary_text(plan.lanes, rates).c_str(), out);
  if (plan.curve_points > 1) {
    // The learning curve: mean success over the tasks at 1x, 2x, 4x the steps, per lane.
    const auto curves = read_learning_curves(plan);
    if (out) std::fputs(learning_curve_text(plan, curves).c_str(), out);
    write_learning_curve(plan, curves);
    if (out) std::fprintf(out, "  plot: %s\n", (plan.report / "learning_curve.png").c_str());
  }
  if (out)
    std::fprintf(out, "\ndone in %.1f s (budget %.0f s%s); report: %s\n", seconds, plan.budget_s,
                 seconds > plan.budget_s ? ", OVER" : "", (plan.report / "report.html").c_str());
  return {std::move(result.stages), seconds};
}

}  // namespace pmp::evaluate
