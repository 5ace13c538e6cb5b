// `pmp bench sim`: cost of a control step of the task suite (physics + expert + three RGB-D
// cameras) and demonstrations per minute, against rendering the same cameras with MuJoCo's
// mj_ray per pixel (no culling) as the baseline, measured in the same run
// (benchmarks/sim/sim_bench.hpp).
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "cli.hpp"
#include "pmp/sim/env.hpp"
#include "sim/sim_bench.hpp"

namespace pmp::cli {

namespace {

struct BenchSimArgs {
  int episodes = 3, demo_episodes = 4, width = 96, height = 96;
  std::string task = "all";
  bool json = false;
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
    bench::SimBenchOptions o;
    for (const auto& t : sim::tasks())
      if (a->task == "all" || a->task == t.name) o.tasks.push_back(t.name);
    if (o.tasks.empty()) throw UsageError("--task: unknown task '" + a->task + "' (pmp sim tasks)");
    o.episodes = a->episodes;
    o.demo_episodes = a->demo_episodes;
    o.width = a->width;
    o.height = a->height;
    ProgressBar bar("bench sim", o.tasks.size());
    o.progress = [&bar](size_t done, size_t) { bar.update(done); };
    const bench::SimBenchReport report = bench::run_sim_bench(o);
    bar.clear();
    if (a->json)
      std::printf("%s\n", report.to_json().dump(2).c_str());
    else
      std::fputs(report.table().c_str(), stdout);
    if (!report.passed())
      throw UserError("the ray-cast renderer is not faster than mj_ray or its depth differs");
    return kExitOk;
  });
}

}  // namespace pmp::cli
