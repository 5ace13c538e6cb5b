// `pmp demo`: pmp's main job on built-in data. For now the data path: generate synthetic RGB-D
// demonstrations, write them as a dataset, compute point maps from depth and camera poses and a
// DP3-style point cloud, verify every checksum, read everything back and compare with the
// generator, export an array and render a picture.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>

#include "cli.hpp"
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
}  // namespace

void register_demo(CLI::App& app) {
  auto* sub = app.add_subcommand(
      "demo", "Run pmp's main job on built-in data: synthetic RGB-D demonstrations -> dataset "
              "-> point maps and point clouds -> verify, read back, export, render");
  struct Args {
    std::string out = "pmp-demo";
    int episodes = 6;
    int steps = 40;
    uint64_t seed = 0;
  };
  auto args = std::make_shared<Args>();
  sub->add_option("--out", args->out, "Output directory (dataset, .npy, .png)")
      ->capture_default_str();
  sub->add_option("--episodes", args->episodes, "Synthetic episodes")->capture_default_str()
      ->check(CLI::Range(1, 100000));
  sub->add_option("--steps", args->steps, "Steps per episode")->capture_default_str()
      ->check(CLI::Range(1, 100000));
  sub->add_option("--seed", args->seed, "Generator seed")->capture_default_str();
  set_body(sub, [args] {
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
    if (problems > 0) throw UserError(std::to_string(problems) + " problems in " + dataset_path.string());

    std::printf("[5/7] reading every stream back and comparing with the generator\n");
    SyntheticOptions with_pointmaps = options;
    with_pointmaps.pointmaps = true;  // the generator's exact point maps, to check ours against
    uint64_t raw_bytes = 0, stored_bytes = 0;
    for (const auto& e : dataset->episodes()) {
      const auto expected = make_synthetic_episode(with_pointmaps, static_cast<int>(e.index));
      if (expected.key != e.key) throw UserError("episode " + std::to_string(e.index) + " is '" + e.key + "', expected '" + expected.key + "'");
      for (const auto& [name, array] : expected.streams) {
        const auto got = check(dataset->read_array(e.index, name));
        const bool computed = name.rfind("pointmap", 0) == 0;  // by preprocess, not stored
        if (got.shape != array.shape || (!computed && got.bytes != array.bytes) ||
            (computed && max_abs_difference(got, array) > 1e-4))
          throw UserError("dataset " + dataset_path.string() + ": episode " +
                          std::to_string(e.index) + ", stream '" + name +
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
    std::printf("ok: %zu episodes, %lld steps, %zu streams; %.1f MiB raw stored in %.1f MiB "
                "(ratio %.2f); stored streams read back identical, point maps within 1e-4 m; %.1f s\n",
                dataset->episodes().size(), static_cast<long long>(dataset->total_steps()),
                dataset->manifest().streams.size(), double(raw_bytes) / (1 << 20),
                double(stored_bytes) / (1 << 20),
                stored_bytes ? double(raw_bytes) / double(stored_bytes) : 0.0, seconds);
    std::printf("next: pmp inspect %s\n", dataset_path.c_str());
    return kExitOk;
  });
}

}  // namespace pmp::cli
