// The task-suite benchmark behind `pmp bench sim`: cost of a control step (physics + scripted
// expert + rendering the front, side and wrist RGB-D cameras) on each task, next to rendering
// the same depth images with MuJoCo's mj_ray per pixel over all geoms (no culling) as the
// baseline, measured in the same run on a sample of the steps, with the depth of both
// compared; then demonstrations per minute recording teleop dumps on one thread.
#pragma once

#include <cstdint>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace pmp::bench {

struct SimBenchOptions {
  std::vector<std::string> tasks;  ///< task names (sim::tasks()); empty: every task
  int episodes = 3;                ///< timed expert episodes per task
  int demo_episodes = 4;           ///< recorded demonstrations per task; 0 skips them
  int width = 96, height = 96;     ///< camera size
  double target_ms = 10.0;         ///< ms per control step; reported, not enforced
  /// Called after each task's timed episodes with (tasks done, tasks in all).
  std::function<void(size_t, size_t)> progress;
};

struct SimBenchTask {
  std::string name;
  int64_t steps = 0;
  double physics_ms_per_step = 0;  ///< physics + expert
  double render_ms_per_step = 0;   ///< the three cameras
};

struct SimBenchReport {
  int width = 0, height = 0;
  std::vector<SimBenchTask> tasks;  ///< in the order they ran
  int64_t control_steps = 0;
  double physics_ms_per_step = 0, render_ms_per_step = 0;
  double ms_per_step = 0;      ///< wall: physics + expert + rendering
  double cpu_ms_per_step = 0;  ///< the same on the thread's CPU clock
  double target_ms_per_step = 0;
  double baseline_render_ms_per_step = 0;  ///< mj_ray per pixel, three cameras
  double render_speedup = 0;               ///< baseline over ours, on the same sampled steps
  double depth_mismatch_fraction = 0;      ///< of pixels whose depths differ by > 1 mm
  int64_t demo_episodes = 0;
  double demos_per_minute = 0;

  bool meets_target() const { return ms_per_step <= target_ms_per_step; }
  /// Faster than the baseline and the same depth on at least 99.9 % of pixels.
  bool passed() const { return render_speedup > 1.0 && depth_mismatch_fraction < 1e-3; }
  nlohmann::json to_json() const;
  /// The text of `pmp bench sim`: a line per task (by name, as to_json lists them), then the
  /// control step, rendering against mj_ray and, if any were recorded, demos per minute.
  std::string table() const;
};

/// Throws std::invalid_argument for an unknown task name.
SimBenchReport run_sim_bench(const SimBenchOptions& options = {});

}  // namespace pmp::bench
