// `pmp bench loader`: the streaming training reader's throughput against a per-sample
// baseline (benchmarks/datasets/loader_bench.hpp).
#include <cstdio>
#include <memory>
#include <sstream>
#include <string>

#include "cli.hpp"
#include "datasets/loader_bench.hpp"

namespace pmp::cli {

namespace {

struct BenchLoaderArgs {
  int batch = 128;
  std::string workers = "1,2";
  int steps = 12;
  bool stored_only = false, on_the_fly_only = false, json = false;
  int episodes = 16, episode_steps = 48;
  int static_size = 200, gripper_size = 84;
  double cache_mib = 128;
  int baseline_samples = 256;
  bool no_calvin = false;
  std::string rgb_codec = "png";
  std::string dir;
};

std::vector<int> parse_workers(const std::string& list) {
  std::vector<int> out;
  std::stringstream ss(list);
  std::string item;
  while (std::getline(ss, item, ',')) {
    size_t used = 0;
    int n = 0;
    try {
      n = std::stoi(item, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used != item.size() || n < 1 || n > 256)
      throw UsageError("--workers: '" + item + "' is not a worker count in 1..256");
    out.push_back(n);
  }
  if (out.empty()) throw UsageError("--workers: give at least one count, e.g. 1,2");
  return out;
}

}  // namespace

void register_bench_loader(CLI::App* bench) {
  auto* sub = bench->add_subcommand(
      "loader", "Training reader throughput (samples/s, MB/s) against per-sample reads");
  auto args = std::make_shared<BenchLoaderArgs>();
  sub->add_option("--batch", args->batch, "Samples per batch (default 128)")
      ->check(CLI::Range(1, 65536));
  sub->add_option("--workers", args->workers, "Worker thread counts to run, e.g. 1,2 (default)");
  sub->add_option("--steps", args->steps,
                  "Timed batches per case, after a warm-up that allocates every recycled batch "
                  "buffer (default 12)")
      ->check(CLI::Range(1, 100000));
  sub->add_flag("--stored", args->stored_only, "Only the case with stored point maps");
  sub->add_flag("--on-the-fly", args->on_the_fly_only,
                "Only the case with point maps computed from depth");
  sub->add_flag("--json", args->json, "Print JSON instead of the table");
  sub->add_option("--episodes", args->episodes, "Episodes in the generated dataset (default 16)")
      ->check(CLI::Range(1, 100000));
  sub->add_option("--episode-steps", args->episode_steps, "Steps per episode (default 48)")
      ->check(CLI::Range(1, 100000));
  sub->add_option("--static-size", args->static_size, "Static camera side, pixels (default 200)")
      ->check(CLI::Range(8, 4096));
  sub->add_option("--gripper-size", args->gripper_size, "Gripper camera side, pixels (default 84)")
      ->check(CLI::Range(8, 4096));
  sub->add_option("--cache-mib", args->cache_mib, "Loader chunk cache, MiB (default 128)")
      ->check(CLI::Range(0.0, 1e6));
  sub->add_option("--baseline-samples", args->baseline_samples,
                  "Samples timed for the baseline (default 256)")
      ->check(CLI::Range(1, 10000000));
  sub->add_flag("--no-calvin", args->no_calvin,
                "Skip the CALVIN per-frame npz baseline (python3 + NumPy)");
  sub->add_option("--rgb-codec", args->rgb_codec,
                  "Codec of the RGB streams: png (default, what ingest writes), lz4 or zstd")
      ->check(CLI::IsMember({"png", "lz4", "zstd"}));
  sub->add_option("--dir", args->dir,
                  "Keep the generated dataset here (reused by later runs) instead of a "
                  "temporary directory");
  sub->footer(
      "Generates a CALVIN-shaped synthetic dataset (static 200x200 and gripper 84x84 cameras: "
      "PNG RGB, zstd depth and point maps; state; actions), larger than the loader's chunk "
      "cache, then times batches of the streaming reader (chunk-buffer shuffle, action chunk "
      "10) for each worker count, with stored point maps and with point maps computed on the "
      "fly from depth, next to a baseline measured in the same run: per-sample "
      "Dataset::read_array in random order on one thread, and CALVIN's own loading (one .npz "
      "per frame, np.load for each frame of a sample's window, in /usr/bin/python3). Reports "
      "samples/s, MB/s of batch "
      "tensors (MB = 10^6 bytes) and the training steps per second that would feed. Target: "
      ">= 2000 samples/s (reported, not enforced). Progress goes to stderr.");
  set_body(sub, [args] {
    if (args->stored_only && args->on_the_fly_only)
      throw UsageError("--stored and --on-the-fly exclude each other (give neither for both)");
    bench::LoaderBenchOptions o;
    o.batch = args->batch;
    o.workers = parse_workers(args->workers);
    o.batches = args->steps;
    o.stored = !args->on_the_fly_only;
    o.on_the_fly = !args->stored_only;
    o.episodes = args->episodes;
    o.episode_steps = args->episode_steps;
    o.static_size = args->static_size;
    o.gripper_size = args->gripper_size;
    o.cache_bytes = int64_t(args->cache_mib * (1 << 20));
    o.baseline_samples = args->baseline_samples;
    o.calvin_baseline = !args->no_calvin;
    o.rgb_codec = args->rgb_codec;
    o.dir = args->dir;
    o.progress = [](const std::string& line) { std::fprintf(stderr, "bench: %s\n", line.c_str()); };
    const auto report = check(bench::run_loader_bench(o));
    if (args->json)
      std::printf("%s\n", report.to_json().dump(2).c_str());
    else
      std::fputs(report.table().c_str(), stdout);
    return kExitOk;
  });
}

}  // namespace pmp::cli
