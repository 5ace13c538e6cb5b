// `pmp bench sim`: cost of a control step of the task suite (physics + expert + three RGB-D
// cameras) and demonstrations per minute, against rendering the same cameras with MuJoCo's
// mj_ray per pixel (no culling) as the baseline, measured in the same run.
#include <time.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cli.hpp"
#include "pmp/sim/dump.hpp"
#include "pmp/sim/env.hpp"
#include "pmp/sim/mujoco_access.hpp"
#include "pmp/sim/render.hpp"
#include "pmp/core/time.hpp"

namespace pmp::cli {

namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;
using nlohmann::json;


/// CPU time of the calling thread, ms: on a loaded machine closer to the idle cost than the
/// wall clock.
double thread_cpu_ms() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return double(ts.tv_sec) * 1e3 + double(ts.tv_nsec) * 1e-6;
}

struct BenchSimArgs {
  int episodes = 3, demo_episodes = 4, width = 96, height = 96;
  std::string task = "all";
  bool json = false;
  double target_ms = 10.0;
};

}  // namespace

void register_bench_sim(CLI::App* bench) {
  auto* sub = bench->add_subcommand(
      "sim", "Task suite: ms per control step (physics + 3 RGB-D cameras) and demos per minute");
  sub->footer(
      "Runs the scripted expert on every task (or --task) with rendering of the front, side and "
      "wrist cameras each control step, and times physics+expert and rendering apart. The "
      "baseline renders the same depth images with MuJoCo's mj_ray per pixel over all geoms, "
      "in the same run; the depth of both is compared too. Then records --demo-episodes "
      "teleop dumps per task with one thread for demonstrations per minute. Exits 1 if the "
      "renderer is not faster than the baseline or its depth differs (> 1 mm on 99.9% of "
      "pixels). The target of <= 10 ms per control step is reported, not enforced: it depends "
      "on the machine's load.");
  auto a = std::make_shared<BenchSimArgs>();
  sub->add_option("--task", a->task, "Task name or 'all'")->capture_default_str();
  sub->add_option("--episodes", a->episodes, "Timed expert episodes per task")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  sub->add_option("--demo-episodes", a->demo_episodes, "Recorded demos per task (0: skip)")
      ->check(CLI::Range(0, 1000))
      ->capture_default_str();
  sub->add_option("--width", a->width, "Camera width")
      ->check(CLI::Range(8, 1024))
      ->capture_default_str();
  sub->add_option("--height", a->height, "Camera height")
      ->check(CLI::Range(8, 1024))
      ->capture_default_str();
  sub->add_flag("--json", a->json, "Print JSON on stdout");
  set_body(sub, [a] {
    std::vector<std::string> names;
    for (const auto& t : sim::tasks())
      if (a->task == "all" || a->task == t.name) names.push_back(t.name);
    if (names.empty()) throw UsageError("--task: unknown task '" + a->task + "' (pmp sim tasks)");
    double physics_ms = 0, render_ms = 0, baseline_ms = 0, sampled_ours_ms = 0, step_cpu_ms = 0;
    int64_t steps = 0, baseline_frames = 0, pixels = 0, far_pixels = 0;
    json per_task = json::object();
    ProgressBar bar("bench sim", names.size());
    for (size_t ti = 0; ti < names.size(); ++ti) {
      sim::EnvOptions o;
      o.width = a->width;
      o.height = a->height;
      sim::Env env(names[ti], o);
      double p_ms = 0, r_ms = 0, cpu_ms = 0;
      int64_t n = 0;
      for (int ep = 0; ep < a->episodes; ++ep) {
        env.reset(uint64_t(ep));
        sim::Expert expert{uint64_t(ep)};
        while (env.steps_taken() < env.max_steps()) {
          const double cpu0 = thread_cpu_ms();
          auto t = Clock::now();
          const auto obs = env.observe();
          r_ms += ms_between(t);
          t = Clock::now();
          env.step(expert.act(env));
          p_ms += ms_between(t);
          cpu_ms += thread_cpu_ms() - cpu0;
          ++n;
          if (env.steps_taken() % 8 == 1) {  // the baseline on a sample of the steps
            t = Clock::now();
            const auto now = env.observe();
            sampled_ours_ms += ms_between(t);
            std::vector<float> depth(size_t(o.width) * size_t(o.height));
            t = Clock::now();
            for (int c = 0; c < 3; ++c) {
              sim::render_depth_mj_ray(sim::model_of(env), sim::data_of(env),
                                       sim::camera_id(env, c), o.width, o.height, depth.data());
              for (size_t i = 0; i < depth.size(); ++i) {
                ++pixels;
                far_pixels += std::fabs(depth[i] - now.cameras[size_t(c)].depth[i]) > 1e-3f;
              }
            }
            baseline_ms += ms_between(t);
            ++baseline_frames;
          }
          if (expert.done()) break;
        }
      }
      step_cpu_ms += cpu_ms;
      physics_ms += p_ms;
      render_ms += r_ms;
      steps += n;
      per_task[names[ti]] = {
          {"steps", n}, {"physics_ms_per_step", p_ms / n}, {"render_ms_per_step", r_ms / n}};
      bar.update(ti + 1);
    }
    const double ours_render = render_ms / double(steps);
    const double baseline_render = baseline_ms / double(baseline_frames);
    double demos_per_minute = 0;
    int64_t demo_count = 0;
    if (a->demo_episodes > 0) {
      const fs::path dir =
          fs::temp_directory_path() / ("pmp_bench_sim_" + std::to_string(::getpid()));
      sim::DemoOptions d;
      d.tasks = names;
      d.episodes = a->demo_episodes;
      d.width = a->width;
      d.height = a->height;
      d.threads = 1;
      const auto report = sim::generate_demos(dir, d);
      fs::remove_all(dir);
      demo_count = int64_t(report.episodes.size());
      demos_per_minute = double(demo_count) / (report.seconds / 60.0);
    }
    bar.clear();
    const double step_ms = (physics_ms + render_ms) / double(steps);
    const double speedup = baseline_render / (sampled_ours_ms / double(baseline_frames));
    const double mismatch = pixels ? double(far_pixels) / double(pixels) : 0;
    const bool passed = speedup > 1.0 && mismatch < 1e-3;
    json report = {{"tasks", per_task},
                   {"size", std::to_string(a->width) + "x" + std::to_string(a->height)},
                   {"control_steps", steps},
                   {"physics_ms_per_step", physics_ms / double(steps)},
                   {"render_ms_per_step", ours_render},
                   {"ms_per_step", step_ms},
                   {"cpu_ms_per_step", step_cpu_ms / double(steps)},
                   {"target_ms_per_step", a->target_ms},
                   {"meets_target", step_ms <= a->target_ms},
                   {"baseline_mj_ray_render_ms_per_step", baseline_render},
                   {"render_speedup_vs_mj_ray", speedup},
                   {"depth_mismatch_fraction", mismatch},
                   {"demo_episodes", demo_count},
                   {"demos_per_minute", demos_per_minute},
                   {"passed", passed}};
    if (a->json) {
      std::printf("%s\n", report.dump(2).c_str());
    } else {
      std::printf("%-14s %10s %12s %12s\n", "task", "steps", "physics ms", "render ms");
      for (const auto& [name, t] : per_task.items())
        std::printf("%-14s %10lld %12.2f %12.2f\n", name.c_str(), t["steps"].get<long long>(),
                    t["physics_ms_per_step"].get<double>(), t["render_ms_per_step"].get<double>());
      std::printf(
          "control step (physics + expert + 3 RGB-D cameras at %dx%d): %.2f ms wall, "
          "%.2f ms CPU (target <= %.0f ms: %s)\n",
          a->width, a->height, step_ms, step_cpu_ms / double(steps), a->target_ms,
          step_ms <= a->target_ms ? "met" : "missed");
      std::printf(
          "rendering 3 cameras: %.2f ms vs mj_ray per pixel %.2f ms: %.1fx faster; "
          "depth differs > 1 mm on %.4f%% of pixels\n",
          ours_render, baseline_render, speedup, 100 * mismatch);
      if (demo_count)
        std::printf("demonstrations: %.1f per minute on one thread (%lld teleop dumps written)\n",
                    demos_per_minute, static_cast<long long>(demo_count));
    }
    if (!passed)
      throw UserError("the ray-cast renderer is not faster than mj_ray or its depth differs");
    return kExitOk;
  });
}

}  // namespace pmp::cli
