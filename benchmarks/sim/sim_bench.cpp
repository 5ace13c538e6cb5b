#include "sim/sim_bench.hpp"

#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <filesystem>

#include "pmp/core/time.hpp"
#include "pmp/sim/dump.hpp"
#include "pmp/sim/env.hpp"
#include "pmp/sim/mujoco_access.hpp"
#include "pmp/sim/render.hpp"

namespace pmp::bench {

namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

/// CPU time of the calling thread, ms: on a loaded machine closer to the idle cost than the
/// wall clock.
double sim_bench_thread_cpu_ms() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return double(ts.tv_sec) * 1e3 + double(ts.tv_nsec) * 1e-6;
}

/// printf onto `out`, any length.
[[gnu::format(printf, 2, 3)]] void sim_bench_appendf(std::string& out, const char* format, ...) {
  va_list args, copy;
  va_start(args, format);
  va_copy(copy, args);
  const int n = std::vsnprintf(nullptr, 0, format, copy);
  va_end(copy);
  if (n > 0) {
    const size_t at = out.size();
    out.resize(at + size_t(n) + 1);
    std::vsnprintf(out.data() + at, size_t(n) + 1, format, args);
    out.resize(at + size_t(n));
  }
  va_end(args);
}

}  // namespace

nlohmann::json SimBenchReport::to_json() const {
  nlohmann::json per_task = nlohmann::json::object();
  for (const auto& t : tasks)
    per_task[t.name] = {{"steps", t.steps},
                        {"physics_ms_per_step", t.physics_ms_per_step},
                        {"render_ms_per_step", t.render_ms_per_step}};
  return {{"tasks", per_task},
          {"size", std::to_string(width) + "x" + std::to_string(height)},
          {"control_steps", control_steps},
          {"physics_ms_per_step", physics_ms_per_step},
          {"render_ms_per_step", render_ms_per_step},
          {"ms_per_step", ms_per_step},
          {"cpu_ms_per_step", cpu_ms_per_step},
          {"target_ms_per_step", target_ms_per_step},
          {"meets_target", meets_target()},
          {"baseline_mj_ray_render_ms_per_step", baseline_render_ms_per_step},
          {"render_speedup_vs_mj_ray", render_speedup},
          {"depth_mismatch_fraction", depth_mismatch_fraction},
          {"demo_episodes", demo_episodes},
          {"demos_per_minute", demos_per_minute},
          {"passed", passed()}};
}

std::string SimBenchReport::table() const {
  std::string out;
  sim_bench_appendf(out, "%-14s %10s %12s %12s\n", "task", "steps", "physics ms", "render ms");
  // By name, as the JSON object lists them.
  std::vector<const SimBenchTask*> by_name;
  for (const auto& t : tasks) by_name.push_back(&t);
  std::stable_sort(by_name.begin(), by_name.end(),
                   [](const auto* a, const auto* b) { return a->name < b->name; });
  for (const auto* t : by_name)
    sim_bench_appendf(out, "%-14s %10lld %12.2f %12.2f\n", t->name.c_str(),
                      static_cast<long long>(t->steps), t->physics_ms_per_step,
                      t->render_ms_per_step);
  sim_bench_appendf(out,
                    "control step (physics + expert + 3 RGB-D cameras at %dx%d): %.2f ms wall, "
                    "%.2f ms CPU (target <= %.0f ms: %s)\n",
                    width, height, ms_per_step, cpu_ms_per_step, target_ms_per_step,
                    meets_target() ? "met" : "missed");
  sim_bench_appendf(out,
                    "rendering 3 cameras: %.2f ms vs mj_ray per pixel %.2f ms: %.1fx faster; "
                    "depth differs > 1 mm on %.4f%% of pixels\n",
                    render_ms_per_step, baseline_render_ms_per_step, render_speedup,
                    100 * depth_mismatch_fraction);
  if (demo_episodes)
    sim_bench_appendf(out,
                      "demonstrations: %.1f per minute on one thread (%lld teleop dumps written)\n",
                      demos_per_minute, static_cast<long long>(demo_episodes));
  return out;
}

SimBenchReport run_sim_bench(const SimBenchOptions& options) {
  std::vector<std::string> names = options.tasks;
  if (names.empty())
    for (const auto& t : sim::tasks()) names.push_back(t.name);
  for (const auto& name : names) sim::task_info(name);  // throws on an unknown name

  SimBenchReport report;
  report.width = options.width;
  report.height = options.height;
  report.target_ms_per_step = options.target_ms;
  double physics_ms = 0, render_ms = 0, baseline_ms = 0, sampled_ours_ms = 0, step_cpu_ms = 0;
  int64_t steps = 0, baseline_frames = 0, pixels = 0, far_pixels = 0;
  for (size_t ti = 0; ti < names.size(); ++ti) {
    sim::EnvOptions o;
    o.width = options.width;
    o.height = options.height;
    sim::Env env(names[ti], o);
    double p_ms = 0, r_ms = 0, cpu_ms = 0;
    int64_t n = 0;
    for (int ep = 0; ep < options.episodes; ++ep) {
      env.reset(uint64_t(ep));
      sim::Expert expert{uint64_t(ep)};
      while (env.steps_taken() < env.max_steps()) {
        const double cpu0 = sim_bench_thread_cpu_ms();
        auto t = Clock::now();
        const auto obs = env.observe();
        r_ms += ms_between(t);
        t = Clock::now();
        env.step(expert.act(env));
        p_ms += ms_between(t);
        cpu_ms += sim_bench_thread_cpu_ms() - cpu0;
        ++n;
        if (env.steps_taken() % 8 == 1) {  // the baseline on a sample of the steps
          t = Clock::now();
          const auto now = env.observe();
          sampled_ours_ms += ms_between(t);
          std::vector<float> depth(size_t(o.width) * size_t(o.height));
          t = Clock::now();
          for (int c = 0; c < 3; ++c) {
            sim::render_depth_mj_ray(sim::model_of(env), sim::data_of(env), sim::camera_id(env, c),
                                     o.width, o.height, depth.data());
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
    report.tasks.push_back({names[ti], n, p_ms / n, r_ms / n});
    if (options.progress) options.progress(ti + 1, names.size());
  }
  if (options.demo_episodes > 0) {
    const fs::path dir =
        fs::temp_directory_path() / ("pmp_bench_sim_" + std::to_string(::getpid()));
    sim::DemoOptions d;
    d.tasks = names;
    d.episodes = options.demo_episodes;
    d.width = options.width;
    d.height = options.height;
    d.threads = 1;
    const auto demos = sim::generate_demos(dir, d);
    fs::remove_all(dir);
    report.demo_episodes = int64_t(demos.episodes.size());
    report.demos_per_minute = double(report.demo_episodes) / (demos.seconds / 60.0);
  }
  report.control_steps = steps;
  report.physics_ms_per_step = physics_ms / double(steps);
  report.render_ms_per_step = render_ms / double(steps);
  report.ms_per_step = (physics_ms + render_ms) / double(steps);
  report.cpu_ms_per_step = step_cpu_ms / double(steps);
  report.baseline_render_ms_per_step = baseline_ms / double(baseline_frames);
  report.render_speedup =
      report.baseline_render_ms_per_step / (sampled_ours_ms / double(baseline_frames));
  report.depth_mismatch_fraction = pixels ? double(far_pixels) / double(pixels) : 0;
  return report;
}

}  // namespace pmp::bench
