// `pmp demo`: pmp's main job on built-in data, nothing downloaded. The default runs the whole
// pipeline as the commands a user would type (each stage is this binary run again, its output
// logged): scripted-expert demonstrations of the built-in tasks (pmp sim demos) -> pmp ingest
// teleop -> point maps and normalisers (pmp preprocess) -> train PMP (Cat), RGB-only and
// PMP-xyz (small presets) -> closed-loop evaluation of all three (pmp eval) -> pmp report.
// `--synthetic` runs the data path alone on synthetic RGB-D demonstrations: write a dataset,
// compute point maps and a DP3-style point cloud, verify every checksum, read everything back
// and compare with the generator, export an array and render a picture.
#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "cli.hpp"
#include "pmp/core/file.hpp"
#include "pmp/formats/npy.hpp"
#include "pmp/formats/render.hpp"
#include "pmp/formats/synthetic.hpp"
#include "pmp/plot/plot.hpp"
#include "pmp/preprocess/pointmap.hpp"
#include "pmp/preprocess/sampling.hpp"
#include "pmp/sim/env.hpp"

namespace pmp::cli {

namespace fs = std::filesystem;

namespace {
/// Largest |a - b| over two float32 arrays of the same size (metres for point maps).
double max_abs_difference(const formats::Array& a, const formats::Array& b) {
  if (a.dtype != formats::DType::kFloat32 || b.dtype != formats::DType::kFloat32) {
    return a.bytes == b.bytes ? 0.0 : 1e30;  // masks: exact
  }
  const auto x = a.as<float>(), y = b.as<float>();
  double worst = x.size() == y.size() ? 0.0 : 1e30;
  for (size_t i = 0; i < std::min(x.size(), y.size()); ++i)
    worst = std::max(worst, double(std::abs(x[i] - y[i])));
  return worst;
}

struct SyntheticArgs {
  std::string out;
  int episodes = 6;
  int steps = 40;
  uint64_t seed = 0;
};

/// The data path alone on synthetic RGB-D demonstrations (`pmp demo --synthetic`).
int run_synthetic(const SyntheticArgs* args) {
  using namespace formats;
  const auto t0 = std::chrono::steady_clock::now();
  const fs::path out = args->out;
  const fs::path dataset_path = out / "dataset";
  SyntheticOptions options;
  options.episodes = args->episodes;
  options.steps = args->steps;
  options.seed = args->seed;
  options.pointmaps = false;  // computed below by preprocess, as for real data

  std::printf("[1/7] writing %d synthetic episodes to %s\n", options.episodes,
              dataset_path.c_str());
  WriterOptions writer_options;
  writer_options.writer = "pmp demo";
  std::fflush(stdout);
  {
    ProgressBar progress("  episodes", size_t(options.episodes));
    check(write_synthetic_dataset(dataset_path, options, writer_options,
                                  [&](int done, int) { progress.update(size_t(done)); }));
  }

  std::printf("[2/7] computing point maps from depth, intrinsics and camera poses\n");
  std::fflush(stdout);
  {
    ProgressBar progress("  episodes", size_t(options.episodes));
    preprocess::PointmapJobOptions pointmaps;
    pointmaps.progress = [&](size_t done, size_t) { progress.update(done); };
    check(preprocess::compute_pointmaps(dataset_path, pointmaps));
  }
  std::printf("[3/7] fusing cameras into 1024-point xyz+rgb clouds (farthest point sampling)\n");
  std::fflush(stdout);
  {
    ProgressBar progress("  episodes", size_t(options.episodes));
    preprocess::PointCloudOptions cloud;
    cloud.source.color = true;
    cloud.progress = [&](size_t done, size_t) { progress.update(done); };
    check(preprocess::add_pointcloud_stream(dataset_path, cloud));
  }

  auto dataset = check(Dataset::open(dataset_path));
  std::printf("[4/7] verifying every block checksum of version %lld\n",
              static_cast<long long>(dataset->version()));
  const int64_t problems =
      dataset->verify([](const std::string& p) { std::fprintf(stderr, "  %s\n", p.c_str()); });
  std::fflush(stdout);
  if (problems > 0)
    throw UserError(std::to_string(problems) + " problems in " + dataset_path.string());

  std::printf("[5/7] reading every stream back and comparing with the generator\n");
  SyntheticOptions with_pointmaps = options;
  with_pointmaps.pointmaps = true;  // the generator's exact point maps, to check ours against
  uint64_t raw_bytes = 0, stored_bytes = 0;
  for (const auto& e : dataset->episodes()) {
    const auto expected = make_synthetic_episode(with_pointmaps, static_cast<int>(e.index));
    if (expected.key != e.key)
      throw UserError("episode " + std::to_string(e.index) + " is '" + e.key + "', expected '" +
                      expected.key + "'");
    for (const auto& [name, array] : expected.streams) {
      const auto got = check(dataset->read_array(e.index, name));
      const bool computed = name.rfind("pointmap", 0) == 0;  // by preprocess, not stored
      if (got.shape != array.shape || (!computed && got.bytes != array.bytes) ||
          (computed && max_abs_difference(got, array) > 1e-4))
        throw UserError(formats::episode_context(*dataset, e) + ", stream '" + name +
                        "' differs from the generator");
    }
    for (const auto& [_, blocks] : e.blocks)
      for (const auto& b : blocks) {
        stored_bytes += b.size;
        raw_bytes += b.raw_size;
      }
  }

  std::printf("[6/7] exporting episode 0 depth/static to %s\n", (out / "depth_static.npy").c_str());
  check(write_npy(out / "depth_static.npy", check(dataset->read_array(0, "depth/static"))));
  std::printf("[7/7] rendering episode 0, step 0 to %s\n", (out / "episode0_step0.png").c_str());
  check(render_step_png(*dataset, 0, 0, out / "episode0_step0.png"));

  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf(
      "ok: %zu episodes, %lld steps, %zu streams; %.1f MiB raw stored in %.1f MiB "
      "(ratio %.2f); stored streams read back identical, point maps within 1e-4 m; %.1f s\n",
      dataset->episodes().size(), static_cast<long long>(dataset->total_steps()),
      dataset->manifest().streams.size(), double(raw_bytes) / (1 << 20),
      double(stored_bytes) / (1 << 20),
      stored_bytes ? double(raw_bytes) / double(stored_bytes) : 0.0, seconds);
  std::printf("next: pmp inspect %s\n", dataset_path.c_str());
  return kExitOk;
}

// --- The full pipeline --------------------------------------------------------------------

struct PipelineArgs {
  std::string out = "pmp-demo";
  bool quick = false;
  bool long_run = false;  ///< --long: 4x the steps, learning curves at 1x, 2x, 4x
  std::vector<std::string> tasks;
  int demos = 0, train_steps = 0, eval_episodes = 0, threads = 0;
  int train_scene_episodes = -1;  ///< -1: the default (a quarter of eval_episodes)
  std::string size;
  std::vector<std::string> lanes;  ///< variant names; empty: all four
  std::vector<std::string> sets;   ///< --set overrides for every training run
  double dart = 0;                 ///< pmp sim demos --dart
  int execute = 5;
  /// "best": each lane evaluated with its measured best execution (kDemoPmpExecution);
  /// "open-loop": every lane executes `execute` actions of each chunk, then re-plans.
  std::string execution = "best";
};

/// One stage's run: this binary with `args`, stdout and stderr to OUT/logs/<name>.{out,err}.
/// Stages of one `group` run at once, one sequence per `lane`; groups run one after another.
/// (Training is the only group with several lanes: one process per core trains faster than
/// one process on every core, because a tiny policy's kernels scale poorly to two threads.)
struct Stage {
  std::string name;
  std::vector<std::string> args;
  int group = 0, lane = 0;
  int exit_code = -1;
  double seconds = 0;
  fs::path log;
  std::chrono::steady_clock::time_point started{};
};

#if PMP_WITH_TORCH  // the pipeline helpers; without LibTorch only --synthetic runs
std::string shell_words(const std::vector<std::string>& args) {
  std::string s = "pmp";
  for (const auto& a : args) {
    const bool plain = !a.empty() && a.find_first_of(" '\"$`\\*?()[]{};&|<>") == std::string::npos;
    s += " " + (plain ? a : "'" + a + "'");
  }
  return s;
}

/// Starts this binary (not a shell) with `stage.args`; returns the child's pid.
pid_t start_stage(Stage& stage, const fs::path& logs) {
  const std::string exe = fs::read_symlink("/proc/self/exe").string();
  stage.log = logs / (stage.name + ".log");
  const fs::path out_file = logs / (stage.name + ".out");
  std::printf("  $ %s\n", shell_words(stage.args).c_str());
  std::fflush(stdout);
  stage.started = std::chrono::steady_clock::now();
  const pid_t pid = ::fork();
  if (pid < 0) throw UserError(std::string("demo: cannot start a stage: ") + std::strerror(errno));
  if (pid == 0) {
    const int out = ::open(out_file.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    const int err = ::open(stage.log.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (out < 0 || err < 0 || ::dup2(out, 1) < 0 || ::dup2(err, 2) < 0) ::_exit(127);
    std::vector<char*> argv;
    argv.push_back(const_cast<char*>(exe.c_str()));
    for (auto& a : stage.args) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    ::execv(exe.c_str(), argv.data());
    ::_exit(127);
  }
  return pid;
}

/// Waits for any started stage; fills in its exit code and time. Returns its index in `stages`.
size_t wait_stage(std::vector<Stage>& stages, std::vector<std::pair<pid_t, size_t>>& running) {
  int status = 0;
  pid_t pid;
  while ((pid = ::waitpid(-1, &status, 0)) < 0 && errno == EINTR) {
  }
  for (auto it = running.begin(); it != running.end(); ++it) {
    if (it->first != pid) continue;
    Stage& s = stages[it->second];
    s.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - s.started).count();
    s.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    const size_t index = it->second;
    running.erase(it);
    return index;
  }
  throw UserError("demo: waitpid returned an unknown child " + std::to_string(pid));
}

/// The file's text, or "" when it does not exist (yet): a stage's output is optional.
std::string read_all(const fs::path& path) { return read_file(path).value_or(""); }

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

#endif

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

int run_pipeline(const PipelineArgs& a) {
#if !PMP_WITH_TORCH
  (void)a;
  throw UserError(
      "demo: training needs LibTorch, which this pmp was built without; "
      "`pmp demo --synthetic` runs the data path alone");
#else
  const auto t0 = std::chrono::steady_clock::now();
  const fs::path out = fs::absolute(a.out);
  const fs::path logs = out / "logs", demos = out / "demos", dataset = out / "dataset";
  const fs::path runs = out / "runs", report = out / "report";
  std::vector<std::string> tasks = a.tasks;
  if (tasks.empty()) {
    if (a.quick)
      tasks = {"pick_color", "open_drawer"};
    else
      for (const auto& t : sim::tasks()) tasks.push_back(t.name);
  }
  for (const auto& t : tasks) {
    try {
      (void)sim::task_info(t);
    } catch (const std::invalid_argument& e) {
      throw UsageError(std::string("demo: ") + e.what());
    }
  }
  const int demos_per_task = a.demos > 0 ? a.demos : a.quick ? 8 : 40;
  if (a.quick && a.long_run) throw UsageError("demo: --quick and --long exclude each other");
  // --long trains 4x the steps and evaluates the checkpoints at 1x, 2x and 4x.
  const int base_steps = a.train_steps > 0 ? a.train_steps : a.quick ? 120 : 1500;
  const int curve_points = a.long_run ? 3 : 1;
  const int steps = base_steps << (curve_points - 1);
  const int batch = a.quick ? 32 : 64;
  const int episodes = a.eval_episodes > 0 ? a.eval_episodes : a.quick ? 3 : 20;
  const int threads = threads_or_cores(a.threads);
  const std::string size = !a.size.empty() ? a.size : "48x48";
  const double budget_s = a.quick ? 180 : a.long_run ? 7200 : 1200;
  if (fs::exists(dataset) || fs::exists(runs))
    throw UserError("demo: " + out.string() + " holds an earlier demo; give another --out");
  fs::create_directories(logs);
  std::string task_list;
  for (const auto& t : tasks) task_list += (task_list.empty() ? "" : ",") + t;
  std::printf(
      "pmp demo%s: %zu tasks (%s), %d demonstrations each, %s cameras, %d training "
      "steps per policy (the PMP lane, one camera: twice that), %d evaluation episodes per "
      "task, %d threads -> %s\n",
      a.quick ? " --quick" : "", tasks.size(), task_list.c_str(), demos_per_task, size.c_str(),
      steps, episodes, threads, out.c_str());

  struct Variant {
    std::string dir, preset, label;
    int encoders;  // image encoders per camera: the training cost, for placing it on a lane
    const std::vector<std::string>* recipe;     // the lane's --set overrides
    const std::vector<std::string>* execution;  // the lane's pmp eval flags (--execution best)
    std::vector<std::string> views;             // the cameras it reads (image lanes)
    int step_factor;                            // its training steps, in units of the base steps
  };
  // The privileged-state lane sees the true object poses instead of images: what the policy,
  // the action space and the data reach without perception (an upper bound for the others).
  const std::vector<Variant> all_variants = {
      {"pmp",
       "tiny-pmp",
       "PMP + object points",
       3,
       &kDemoPmpRecipe,
       &kDemoPmpExecution,
       {"front"},
       2},
      {"rgb", "tiny-rgb", "RGB", 1, &kDemoImageRecipe, &kDemoOpenLoop, {"front", "wrist"}, 1},
      {"pmp-xyz",
       "tiny-xyz",
       "PMP-xyz",
       1,
       &kDemoImageRecipe,
       &kDemoOpenLoop,
       {"front", "wrist"},
       1},
      {"state", "tiny-state", "State (privileged)", 0, &kDemoStateRecipe, &kDemoOpenLoop, {}, 1}};
  std::vector<Variant> variants;
  for (const auto& v : all_variants)
    if (a.lanes.empty() || std::find(a.lanes.begin(), a.lanes.end(), v.dir) != a.lanes.end())
      variants.push_back(v);
  for (const auto& l : a.lanes)
    if (std::none_of(all_variants.begin(), all_variants.end(),
                     [&](const Variant& v) { return v.dir == l; }))
      throw UsageError("demo: --lanes: unknown lane '" + l + "' (pmp, rgb, pmp-xyz, state)");
  if (variants.empty()) throw UsageError("demo: --lanes names no lane");
  const int train_scene_episodes =
      a.train_scene_episodes >= 0 ? a.train_scene_episodes : std::max(1, episodes / 4);
  // The presets name their cameras "static" and "gripper"; the built-in scenes' are a static
  // front camera and the wrist camera. Every variant also reads the robot's joint state.
  const std::string wh = size.substr(0, size.find('x')), ht = size.substr(size.find('x') + 1);
  auto cameras_of = [&](const std::vector<std::string>& views) {
    std::string list;
    for (const auto& view : views)
      list += (list.empty() ? "" : ", ") + std::string("{name: ") + view + ", width: " + wh +
              ", height: " + ht + "}";
    return "[" + list + "]";
  };
  // Training lanes: longest first onto the least-loaded lane, one lane per core.
  const int lanes = std::max(1, std::min<int>(threads, int(variants.size())));
  std::vector<int> lane_of(variants.size()), lane_load(size_t(lanes), 0);
  for (size_t i = 0; i < variants.size(); ++i) {  // variants are listed costliest first
    const auto least = std::min_element(lane_load.begin(), lane_load.end());
    lane_of[i] = int(least - lane_load.begin());
    *least += variants[i].encoders;
  }
  const int train_threads = std::max(1, threads / lanes);
  std::vector<Stage> stages;
  int group = 0;
  auto add = [&](std::string name, std::vector<std::string> args, int lane = 0) {
    Stage st;
    st.name = std::move(name);
    st.args = std::move(args);
    st.group = group;
    st.lane = lane;
    stages.push_back(std::move(st));
  };
  for (const auto& t : tasks)
    add("demos-" + t, {"sim", "demos", "--task", t, "--episodes", std::to_string(demos_per_task),
                       "--out", demos.string(), "--size", size, "--threads",
                       std::to_string(threads), "--dart", number_text(a.dart, 6), "--json"});
  ++group;
  const size_t ingest_stage = stages.size();
  add("ingest", {});  // arguments from the demos' printed ingest command
  add("pointmaps", {"preprocess", dataset.string(), "pointmaps"});
  add("stats", {"preprocess", dataset.string(), "stats"});
  ++group;
  // Point maps enter the encoders mapped from the tasks' workspace to [-1, 1] (the RGB variant
  // reads none, so it is unaffected).
  const Box3 box = sim::task_workspace();
  const std::string workspace = "loader.workspace={min: " + nlohmann::json(box.min).dump() +
                                ", max: " + nlohmann::json(box.max).dump() + "}";
  for (size_t i = 0; i < variants.size(); ++i) {
    const auto& v = variants[i];
    const std::string policy = v.views.empty()
                                   ? "policy={preset: " + v.preset + "}"
                                   : "policy={preset: " + v.preset +
                                         ", cameras: " + cameras_of(v.views) + ", state_dim: 8}";
    const int lane_steps = steps * v.step_factor;
    std::vector<std::string> train = {
        "train",
        "--data",
        dataset.string(),
        "--out",
        (runs / v.dir).string(),
        "--set",
        policy,
        "--set",
        "steps=" + std::to_string(lane_steps),
        "--set",
        "val_every=" + std::to_string(std::max(1, lane_steps / 5)),
        "--set",
        "checkpoint_every=" + std::to_string(base_steps * v.step_factor),
        "--set",
        "keep_checkpoints=4",
        "--set",
        "loader.batch_size=" + std::to_string(batch),
        "--set",
        "loader.workers=1",
        "--set",
        workspace,
        "--set",
        "threads=" + std::to_string(train_threads)};
    // The best measured recipe per lane (evaluate/LEARNING.md).
    for (const auto& set : *v.recipe) train.insert(train.end(), {"--set", set});
    for (const auto& set : a.sets) train.insert(train.end(), {"--set", set});
    train.push_back("--json");
    add("train-" + v.dir, train, lane_of[i]);
  }
  ++group;
  for (const auto& v : variants) {
    // Half of each 10-step chunk open loop, then re-plan: measured best of 2, 5 and 10 for the
    // small presets (RGB 8.6, 18.6 and 11.4 % over the seven tasks); or the lane's own.
    std::vector<std::string> execution = {"--execute", std::to_string(a.execute)};
    if (a.execution == "best" && !v.execution->empty()) execution = *v.execution;
    auto with_execution = [&](std::vector<std::string> args) {
      args.insert(args.end(), execution.begin(), execution.end());
      return args;
    };
    add("eval-" + v.dir,
        with_execution({"eval", "--checkpoint", (runs / v.dir).string(), "--tasks", task_list,
                        "--episodes", std::to_string(episodes), "--threads",
                        std::to_string(threads), "--label", v.label}));
    // The scenes the demonstrations were recorded in (seeds 0, 1, ...): fitting vs
    // generalising.
    // --long: the earlier checkpoints of the learning curve (1x and 2x the steps).
    for (int c = 0; c + 1 < curve_points; ++c) {
      const std::string at = std::to_string((base_steps * v.step_factor) << c);
      add("eval-step" + at + "-" + v.dir,
          with_execution({"eval", "--checkpoint",
                          (runs / v.dir / "checkpoints" / ("step_" + at + ".pt")).string(),
                          "--tasks", task_list, "--episodes", std::to_string(episodes), "--threads",
                          std::to_string(threads), "--label", v.label + " @" + at,
                          "--save-rollouts", "0", "--out",
                          (runs / v.dir / ("eval-step" + at)).string()}));
    }
    if (train_scene_episodes > 0)
      add("eval-train-scenes-" + v.dir,
          with_execution({"eval", "--checkpoint", (runs / v.dir).string(), "--tasks", task_list,
                          "--episodes", std::to_string(train_scene_episodes), "--seed", "0",
                          "--threads", std::to_string(threads), "--label",
                          v.label + " [training scenes]", "--save-rollouts", "0", "--out",
                          (runs / v.dir / "eval-train-scenes").string()}));
  }
  std::vector<std::string> report_args = {"report"};
  std::string labels;
  for (const auto& v : variants) {
    report_args.push_back((runs / v.dir).string());
    labels += (labels.empty() ? "" : ",") + v.label;
  }
  if (train_scene_episodes > 0)
    for (const auto& v : variants) {
      report_args.push_back((runs / v.dir / "eval-train-scenes").string());
      labels += "," + v.label + " [training scenes]";
    }
  report_args.insert(report_args.end(),
                     {"--out", report.string(), "--labels", labels, "--title",
                      std::string("pmp demo") + (a.quick ? " --quick" : ""), "--json"});
  add("report", report_args);

  auto write_summary = [&](const std::string& status) {
    nlohmann::json j = {
        {"status", status},
        {"quick", a.quick},
        {"tasks", tasks},
        {"report", (report / "report.md").string()},
        {"seconds", std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count()}};
    nlohmann::json list = nlohmann::json::array();
    for (const auto& s : stages)
      list.push_back({{"name", s.name},
                      {"command", shell_words(s.args)},
                      {"exit_code", s.exit_code},
                      {"seconds", s.seconds},
                      {"log", s.log.string()}});
    j["stages"] = list;
    pmp::write_file_atomic_or_throw(out / "demo.json", j.dump(2) + "\n");
  };
  // The ingest command the demos printed, OUT = our dataset.
  auto fill_ingest = [&](Stage& s) {
    const fs::path printed = logs / (stages[0].name + ".out");
    const auto j = nlohmann::json::parse(read_all(printed), nullptr, false);
    if (!j.is_object() || !j.contains("ingest_command"))
      throw UserError("demo: " + printed.string() +
                      ": no ingest_command in `pmp sim demos --json` output");
    auto words = split_words(j["ingest_command"].get<std::string>());
    if (!words.empty() && words[0] == "pmp") words.erase(words.begin());
    for (auto& w : words)
      if (w == "OUT") w = dataset.string();
    // lz4 RGB: PNG decoding would cost the training processes ~0.7 ms per sample.
    words.insert(words.end(), {"--rgb-codec", "lz4"});
    s.args = words;
  };
  std::vector<std::pair<pid_t, size_t>> running;
  auto fail = [&](const Stage& s) {
    for (const auto& [pid, index] : running) ::kill(pid, SIGTERM);
    while (!running.empty()) (void)wait_stage(stages, running);
    write_summary("failed at " + s.name);
    const std::string tail = read_all(s.log);
    throw UserError(
        "demo: stage '" + s.name + "' failed (exit " + std::to_string(s.exit_code) + "); log " +
        s.log.string() +
        (tail.empty() ? "" : ":\n" + tail.substr(tail.size() > 2000 ? tail.size() - 2000 : 0)));
  };
  size_t next = 0;
  while (next < stages.size()) {
    // One group: each lane's first stage starts now, the next when its lane frees.
    size_t end = next;
    while (end < stages.size() && stages[end].group == stages[next].group) ++end;
    std::vector<size_t> pending;
    for (size_t i = next; i < end; ++i) pending.push_back(i);
    std::vector<int> group_lanes;
    for (size_t i : pending)
      if (std::find(group_lanes.begin(), group_lanes.end(), stages[i].lane) == group_lanes.end())
        group_lanes.push_back(stages[i].lane);
    auto start_lane = [&](int lane) {
      for (auto it = pending.begin(); it != pending.end(); ++it) {
        if (stages[*it].lane != lane) continue;
        Stage& s = stages[*it];
        if (*it == ingest_stage) fill_ingest(s);
        const std::string where =
            group_lanes.size() > 1 ? " (lane " + std::to_string(lane + 1) + ")" : "";
        std::printf("[%zu/%zu] %s%s\n", *it + 1, stages.size(), s.name.c_str(), where.c_str());
        running.emplace_back(start_stage(s, logs), *it);
        pending.erase(it);
        return;
      }
    };
    for (int lane : group_lanes) start_lane(lane);
    while (!running.empty()) {
      const Stage& s = stages[wait_stage(stages, running)];
      if (s.exit_code != 0) fail(s);
      std::printf("      %s: %.1f s\n", s.name.c_str(), s.seconds);
      std::fflush(stdout);
      start_lane(s.lane);
    }
    next = end;
  }
  write_summary("ok");

  // What the report found, per category.
  const auto r = nlohmann::json::parse(read_all(logs / "report.out"), nullptr, false);
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (r.is_object() && r.contains("category_rates")) {
    std::printf("\nsuccess rate (mean over tasks; new scenes / training scenes):\n");
    for (const auto& [cat, rates] : r["category_rates"].items()) {
      std::printf("  %-12s", cat.c_str());
      for (const auto& v : variants) {
        if (!rates.contains(v.label)) continue;
        std::printf("  %s %5.1f", v.label.c_str(), rates[v.label].get<double>() * 100);
        const std::string train_label = v.label + " [training scenes]";
        if (rates.contains(train_label))
          std::printf(" / %5.1f", rates[train_label].get<double>() * 100);
        std::printf(" %%");
      }
      std::printf("\n");
    }
  }
  if (curve_points > 1) {
    // The learning curve: mean success over the tasks at 1x, 2x, 4x the steps, per lane.
    plot::LineChart chart;
    chart.title = "pmp demo --long: success against training steps";
    chart.x_label = "training steps";
    chart.y_label = "success rate (mean over tasks, %)";
    nlohmann::json curve = nlohmann::json::object();
    std::printf("\nlearning curve (success %%, new scenes; steps):\n  %-20s", "");
    for (int c = 0; c < curve_points; ++c) std::printf(" %13dx", 1 << c);
    std::printf("\n");
    for (const auto& v : variants) {
      plot::Series series{v.label, {}, {}};
      std::printf("  %-20s", v.label.c_str());
      for (int c = 0; c < curve_points; ++c) {
        const int at = (base_steps * v.step_factor) << c;
        const fs::path file =
            c + 1 == curve_points
                ? runs / v.dir / "eval" / "results.json"
                : runs / v.dir / ("eval-step" + std::to_string(at)) / "results.json";
        const auto j = nlohmann::json::parse(read_all(file), nullptr, false);
        const double rate =
            j.is_object() ? j["average"]["success_rate"].get<double>() * 100 : std::nan("");
        series.x.push_back(at);
        series.y.push_back(rate);
        curve[v.label].push_back({{"steps", at}, {"success_rate", rate / 100}});
        std::printf(" %5.1f (%6d)", rate, at);
      }
      std::printf("\n");
      chart.series.push_back(std::move(series));
    }
    plot::write_line_chart(chart, report / "learning_curve.png");
    pmp::write_file_atomic_or_throw(report / "learning_curve.json", curve.dump(2) + "\n");
    std::printf("  plot: %s\n", (report / "learning_curve.png").c_str());
  }
  std::printf("\ndone in %.1f s (budget %.0f s%s); report: %s\n", seconds, budget_s,
              seconds > budget_s ? ", OVER" : "", (report / "report.html").c_str());
  return kExitOk;
#endif
}

}  // namespace

void register_demo(CLI::App& app) {
  auto* sub = app.add_subcommand(
      "demo",
      "Run pmp's main job on the built-in tasks: demonstrations -> dataset -> point maps "
      "-> train PMP, RGB, PMP-xyz and the privileged-state lane -> closed-loop evaluation on "
      "new and training scenes -> report");
  auto p = std::make_shared<PipelineArgs>();
  auto s = std::make_shared<SyntheticArgs>();
  auto synthetic = std::make_shared<bool>(false);
  sub->add_option("--out", p->out, "Output directory")->capture_default_str();
  sub->add_flag("--long", p->long_run,
                "4x the training steps (budget 2 h), with learning curves: every lane evaluated "
                "at 1x, 2x and 4x the steps (OUT/report/learning_curve.png)");
  sub->add_flag(
      "--quick", p->quick,
      "Small and fast (the CI smoke test; budget 3 min): 2 tasks, 8 demonstrations, 120 steps");
  sub->add_option("--tasks", p->tasks, "Tasks, comma-separated (default: all; --quick: 2)")
      ->delimiter(',');
  sub->add_option("--demos", p->demos, "Demonstrations per task (default 40; --quick 8)")
      ->check(CLI::Range(1, 100000));
  sub->add_option("--train-steps", p->train_steps,
                  "Training steps per policy (default 1500; --quick 120); the PMP lane, which "
                  "reads one camera, trains twice that")
      ->check(CLI::Range(1, 10000000));
  sub->add_option("--eval-episodes", p->eval_episodes,
                  "Closed-loop episodes per task and policy (default 20; --quick 3)")
      ->check(CLI::Range(1, 100000));
  sub->add_option("--size", p->size, "Camera size WIDTHxHEIGHT (default 48x48)");
  sub->add_option("--lanes", p->lanes,
                  "Policies to train and evaluate, comma-separated: pmp, rgb, pmp-xyz, state "
                  "(the privileged-state lane); default all")
      ->delimiter(',');
  sub->add_option("--train-scene-episodes", p->train_scene_episodes,
                  "Episodes per task also evaluated on the demonstrations' own scenes (seeds 0, "
                  "1, ...; default a quarter of --eval-episodes, 0: none)")
      ->check(CLI::Range(0, 100000));
  sub->add_option("--set", p->sets,
                  "KEY=VALUE override for every training run (as `pmp train --set`), repeatable");
  sub->add_option("--dart", p->dart,
                  "DART noise (rad) of the demonstrations (pmp sim demos --dart; default 0)")
      ->check(CLI::Range(0.0, 0.5));
  sub->add_option("--execute", p->execute,
                  "Actions of each chunk executed before re-planning in evaluation, for the "
                  "lanes that run open-loop chunks (default 5)")
      ->check(CLI::Range(1, 1000));
  sub->add_option("--execution", p->execution,
                  "best: each lane its measured best (the PMP lane temporal ensembling, "
                  "--ensemble -0.3; the others --execute); open-loop: every lane --execute")
      ->check(CLI::IsMember({"best", "open-loop"}))
      ->capture_default_str();
  sub->add_option("--threads", p->threads,
                  "Parallel demos, rollouts and training lanes (0: one per core)")
      ->check(CLI::Range(0, 1024));
  sub->add_flag("--synthetic", *synthetic,
                "Run only the data path on synthetic RGB-D data: dataset -> point maps and point "
                "clouds -> verify, read back, export, render");
  sub->add_option("--episodes", s->episodes, "--synthetic: episodes")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000));
  sub->add_option("--steps", s->steps, "--synthetic: steps per episode")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000));
  sub->add_option("--seed", s->seed, "--synthetic: generator seed")->capture_default_str();
  sub->footer(
      "Every stage is the pmp command a user would run (printed as it starts); its output goes "
      "to OUT/logs/<stage>.log, a summary of the stages to OUT/demo.json and the report to "
      "OUT/report/report.{md,html}. Policies train on one lane per core (--threads), one "
      "LibTorch thread each. Nothing is downloaded.");
  set_body(sub, [p, s, synthetic] {
    if (*synthetic) {
      s->out = p->out;
      return run_synthetic(s.get());
    }
    return run_pipeline(*p);
  });
}

}  // namespace pmp::cli
