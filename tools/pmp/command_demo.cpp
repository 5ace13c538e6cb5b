// `pmp demo`: pmp's main job on built-in data, nothing downloaded. The default runs the whole
// pipeline (evaluate/include/pmp/evaluate/demo_pipeline.hpp) as the commands a user would type:
// scripted-expert demonstrations of the built-in tasks (pmp sim demos) -> pmp ingest teleop ->
// point maps and normalisers (pmp preprocess) -> train the lanes (PMP with object points, RGB,
// PMP-xyz, privileged state) -> closed-loop evaluation of each (pmp eval) -> pmp report. This
// file parses the options; `--synthetic` (below) runs
// the data path alone on synthetic RGB-D demonstrations: write a dataset, compute point maps
// and a DP3-style point cloud, verify every checksum, read everything back and compare with the
// generator, export an array and render a picture.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <vector>

#include "cli.hpp"
#include "pmp/core/error.hpp"
#include "pmp/core/time.hpp"
#include "pmp/evaluate/demo_pipeline.hpp"
#include "pmp/formats/npy.hpp"
#include "pmp/formats/render.hpp"
#include "pmp/formats/synthetic.hpp"
#include "pmp/preprocess/pointmap.hpp"
#include "pmp/preprocess/sampling.hpp"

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
  const Stopwatch clock;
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

  const double seconds = clock.seconds();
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

// --- The full pipeline (evaluate/include/pmp/evaluate/demo_pipeline.hpp) -------------------

int run_pipeline(evaluate::DemoOptions options) {
#if !PMP_WITH_TORCH
  (void)options;
  throw UserError(
      "demo: training needs LibTorch, which this pmp was built without; "
      "`pmp demo --synthetic` runs the data path alone");
#else
  options.threads = threads_or_cores(options.threads);
  evaluate::DemoPlan plan;
  try {
    plan = evaluate::plan_demo(options);
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  evaluate::DemoRunOptions run;
  run.executable = fs::read_symlink("/proc/self/exe");
  try {
    (void)evaluate::run_demo(plan, run);
  } catch (const pmp::Error&) {
    throw;  // keeps its code
  } catch (const std::runtime_error& e) {
    throw UserError(e.what());
  }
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
  auto p = std::make_shared<evaluate::DemoOptions>();
  p->threads = 0;  // one per core, resolved by run_pipeline
  auto out = std::make_shared<std::string>("pmp-demo");
  auto s = std::make_shared<SyntheticArgs>();
  auto synthetic = std::make_shared<bool>(false);
  sub->add_option("--out", *out, "Output directory")->capture_default_str();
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
  set_body(sub, [p, out, s, synthetic] {
    if (*synthetic) {
      s->out = *out;
      return run_synthetic(s.get());
    }
    p->out = *out;
    return run_pipeline(*p);
  });
}

}  // namespace pmp::cli
