// `pmp sim tasks|render|demos`: the built-in MuJoCo task suite (sim/README.md).
#include <cstdio>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "cli.hpp"
#include "pmp/sim/dump.hpp"
#include "pmp/sim/env.hpp"

namespace pmp::cli {

namespace {

namespace fs = std::filesystem;
using nlohmann::json;

/// Parses --size "WxH" (pixels, 8..4096 each); throws UsageError naming the flag.
void parse_sim_size(const std::string& text, int& width, int& height) {
  if (!parse_size(text, width, height, 8, 4096))
    throw UsageError("--size " + text + ": expected WIDTHxHEIGHT, e.g. 96x96 (8..4096 each)");
}

const sim::TaskInfo& known_task(const std::string& name) {
  try {
    return sim::task_info(name);
  } catch (const std::invalid_argument& e) {
    throw UsageError(std::string("--task: ") + e.what());
  }
}

struct RenderArgs {
  std::string task, out, size = "96x96";
  uint64_t seed = 0;
  int steps = 0, scale = 0;
  bool randomize_cameras = false;
};

struct DemosArgs {
  std::string task, out, size = "96x96", dump = "teleop";
  int episodes = 10, threads = 0;
  uint64_t seed = 0;
  bool randomize_cameras = false, keep_failures = false, json = false;
  double noise = 1.0;
  double dart = 0.0;
};

}  // namespace

void register_sim(CLI::App& app) {
  auto* simc =
      app.add_subcommand("sim", "The built-in MuJoCo task suite (no GPU, nothing downloaded)");
  simc->require_subcommand(1, 1);
  simc->footer(
      "A tabletop with a 7-joint Panda-like arm and a parallel gripper, language-conditioned "
      "tasks that need colour, geometry or articulation, RGB-D cameras 'front', 'side' and "
      "'wrist' rendered by ray casting, and a scripted expert per task. See sim/README.md.");

  auto* list = simc->add_subcommand("tasks", "List the tasks with their category and an example");
  auto as_json = std::make_shared<bool>(false);
  list->add_flag("--json", *as_json, "Print JSON on stdout");
  set_body(list, [as_json] {
    json out = json::array();
    for (const auto& t : sim::tasks())
      out.push_back({{"name", t.name},
                     {"category", sim::category_name(t.category)},
                     {"description", t.description},
                     {"example", t.example},
                     {"max_steps", t.max_steps}});
    if (*as_json) {
      std::printf("%s\n", out.dump(2).c_str());
    } else {
      std::printf("%-14s %-12s %-10s %s\n", "task", "category", "max_steps", "example instruction");
      for (const auto& t : sim::tasks())
        std::printf("%-14s %-12s %-10d %s\n", t.name.c_str(), sim::category_name(t.category),
                    t.max_steps, t.example.c_str());
    }
    return kExitOk;
  });

  auto* render = simc->add_subcommand("render", "A picture of a task's scene from every camera");
  render->footer(
      "Writes one PNG: per camera (front, side, wrist) a column with the RGB image above its "
      "depth as a colour map (black: nothing hit; the range in metres is printed). --steps N "
      "first runs the scripted expert for N control steps.");
  auto r = std::make_shared<RenderArgs>();
  render->add_option("--task", r->task, "Task name (pmp sim tasks)")->required();
  render->add_option("--out", r->out, "PNG file to write")->required();
  render->add_option("--seed", r->seed, "Episode seed")->capture_default_str();
  render->add_option("--size", r->size, "Image size of every camera, WIDTHxHEIGHT")
      ->capture_default_str();
  render->add_option("--steps", r->steps, "Expert control steps to run first")
      ->check(CLI::Range(0, 10000))
      ->capture_default_str();
  render->add_option("--scale", r->scale, "Pixel enlargement (default: cameras >= 256 px tall)")
      ->check(CLI::Range(0, 32));
  render->add_flag("--randomize-cameras", r->randomize_cameras, "Perturb the static cameras");
  set_body(render, [r] {
    sim::EnvOptions o;
    parse_sim_size(r->size, o.width, o.height);
    o.randomize_cameras = r->randomize_cameras;
    known_task(r->task);
    sim::Env env(r->task, o);
    env.reset(r->seed);
    sim::Expert expert(r->seed);
    for (int s = 0; s < r->steps && s < env.max_steps(); ++s) env.step(expert.act(env));
    try {
      sim::write_views_png(env, r->out, r->scale);
    } catch (const std::exception& e) {
      throw UserError(e.what());
    }
    std::printf("%s: %s (seed %llu, step %d)\n", r->out.c_str(), env.instruction().c_str(),
                static_cast<unsigned long long>(r->seed), env.steps_taken());
    return kExitOk;
  });

  auto* demos = simc->add_subcommand("demos", "Record scripted-expert demonstrations as raw dumps");
  demos->footer(
      "--dump teleop (default) writes the leader-follower log layout of ingest/TELEOP_LOG.md: "
      "per episode the expert's joint commands as leader.csv/leader_gripper.csv (10 Hz), the "
      "measured joints as follower.csv/follower_gripper.csv and the TCP pose as ee_pose.csv "
      "(50 Hz), and per camera colour + 16-bit depth PNGs with their own timestamps (a camera "
      "machine clock and a per-camera latency). --dump robomimic writes OUT/demos.hdf5 in "
      "robomimic's layout with depth as MuJoCo's normalised z-buffer, plus OUT/cameras.json. "
      "The command that ingests the dump is printed at the end. Episode i of a task uses seed "
      "SEED + i; an episode whose expert fails is retried with another seed unless "
      "--keep-failures. Output is identical for any --threads.");
  auto a = std::make_shared<DemosArgs>();
  demos->add_option("--task", a->task, "Task name, or 'all'")->required();
  demos->add_option("--episodes", a->episodes, "Episodes per task")
      ->check(CLI::Range(1, 1000000))
      ->capture_default_str();
  demos->add_option("--out", a->out, "Output folder (created; episodes must not exist yet)")
      ->required();
  demos->add_option("--seed", a->seed, "First episode seed")->capture_default_str();
  demos->add_option("--size", a->size, "Image size of every camera, WIDTHxHEIGHT")
      ->capture_default_str();
  demos->add_option("--dump", a->dump, "teleop or robomimic")
      ->check(CLI::IsMember({"teleop", "robomimic"}))
      ->capture_default_str();
  demos->add_option("--threads", a->threads, "Episodes in parallel (default: all cores)")
      ->check(CLI::Range(0, 256));
  demos->add_option("--noise", a->noise, "Expert noise scale (0: none)")
      ->check(CLI::Range(0.0, 5.0))
      ->capture_default_str();
  demos
      ->add_option("--dart", a->dart,
                   "DART: execute each joint target plus N(0, SIGMA^2) rad noise and record the "
                   "expert's clean command (0: off)")
      ->check(CLI::Range(0.0, 0.5))
      ->capture_default_str();
  demos->add_flag("--randomize-cameras", a->randomize_cameras,
                  "Perturb the static cameras per episode");
  demos->add_flag("--keep-failures", a->keep_failures,
                  "Record failed expert episodes too (no retries)");
  demos->add_flag("--json", a->json, "Print a JSON summary on stdout");
  set_body(demos, [a] {
    sim::DemoOptions o;
    parse_sim_size(a->size, o.width, o.height);
    if (a->task == "all") {
      for (const auto& t : sim::tasks()) o.tasks.push_back(t.name);
    } else {
      o.tasks = {known_task(a->task).name};
    }
    o.episodes = a->episodes;
    o.seed = a->seed;
    o.noise = a->noise;
    o.dart_sigma = a->dart;
    o.randomize_cameras = a->randomize_cameras;
    o.keep_failures = a->keep_failures;
    o.threads = threads_or_cores(a->threads);
    o.format = a->dump == "robomimic" ? sim::DumpFormat::kRobomimic : sim::DumpFormat::kTeleop;
    ProgressBar bar("sim demos", o.tasks.size() * size_t(o.episodes));
    o.progress = [&bar](size_t done, size_t, const std::string& name) {
      bar.set_detail(name);
      bar.update(done);
    };
    sim::DemoReport report;
    try {
      report = sim::generate_demos(a->out, o);
    } catch (const std::invalid_argument& e) {
      throw UsageError(e.what());
    } catch (const std::exception& e) {
      throw UserError(e.what());
    }
    bar.clear();
    size_t ok = 0;
    json episodes = json::array();
    for (const auto& e : report.episodes) {
      ok += e.success;
      episodes.push_back({{"name", e.name},
                          {"task", e.task},
                          {"instruction", e.instruction},
                          {"seed", e.seed},
                          {"steps", e.steps},
                          {"attempts", e.attempts},
                          {"success", e.success}});
    }
    const double minutes = report.seconds / 60.0;
    if (a->json) {
      json out = {
          {"output", report.output.string()},
          {"format", a->dump},
          {"episodes", episodes},
          {"successful", ok},
          {"control_steps", report.control_steps},
          {"seconds", report.seconds},
          {"episodes_per_minute", minutes > 0 ? double(report.episodes.size()) / minutes : 0},
          {"ingest_command", report.ingest_command}};
      std::printf("%s\n", out.dump(2).c_str());
    } else {
      std::printf("%zu episodes (%zu successful, %lld control steps) in %.1f s -> %s\n",
                  report.episodes.size(), ok, static_cast<long long>(report.control_steps),
                  report.seconds, report.output.c_str());
      std::printf("ingest with: %s\n", report.ingest_command.c_str());
    }
    return kExitOk;
  });
}

}  // namespace pmp::cli
