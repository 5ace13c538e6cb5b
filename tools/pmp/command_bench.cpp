// `pmp bench format`: codec and read/write throughput of the dataset format against memcpy
// and zstd baselines (benchmarks/formats/format_bench.hpp). `pmp bench scale`: commit and open
// cost against dataset size (benchmarks/formats/scale_bench.hpp).
#include <algorithm>
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "cli.hpp"
#include "formats/format_bench.hpp"
#include "formats/scale_bench.hpp"
#include "pmp/core/file.hpp"

namespace pmp::cli {

namespace {

struct BenchFormatArgs {
  double mib = 64;
  bool json = false;
  bool clean_depth = false;
  std::string out;
};

/// Prints a bench report (JSON with --json, else its table) and writes the JSON to `out` when
/// given, atomically.
void emit_report(const nlohmann::json& json, const std::string& table, bool as_json,
                 const std::string& out) {
  if (!out.empty()) pmp::write_file_atomic_or_throw(out, json.dump(2) + "\n");
  if (as_json)
    std::printf("%s\n", json.dump(2).c_str());
  else
    std::fputs(table.c_str(), stdout);
  std::fflush(stdout);
}

void register_bench_scale(CLI::App* bench) {
  struct Args {
    std::vector<int64_t> sizes = {1000, 10000, 100000};
    int64_t old_max = 10000;
    int commits = 100;
    int merge_shards = 100;
    int64_t merge_shard_episodes = 1000;
    std::string dir, out;
    bool json = false;
  };
  auto args = std::make_shared<Args>();
  auto* sub = bench->add_subcommand(
      "scale", "Commit and open time against dataset size, next to the fsync floor");
  sub->footer(
      "Grows a dataset of tiny episodes (two steps of actions, state, 8x8 RGB and depth, with "
      "metadata, language and intrinsics, so the index dominates) to each size, then times "
      "single-episode commits, Dataset::open, open plus decoding one episode, and open plus "
      "the loader's sample index over every episode, and pmp merge of --merge-shards compacted "
      "shards. Format 2 (log + checkpoints) runs at "
      "every size, format 1 (one manifest per commit) up to --old-max. The fsync floor is a "
      "minimal commit measured in the same run. Scratch data goes to --dir or a temporary "
      "directory (about 200 MB at 100k episodes). Progress goes to stderr.");
  sub->add_option("--sizes", args->sizes, "Episode counts, ascending")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  sub->add_option("--old-max", args->old_max, "Largest size format 1 is measured at")
      ->capture_default_str();
  sub->add_option("--commits", args->commits, "Single-episode commits timed per size")
      ->capture_default_str()
      ->check(CLI::Range(2, 100000));
  sub->add_option("--merge-shards", args->merge_shards,
                  "Shards joined by pmp merge's measurement (0 skips it)")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  sub->add_option("--merge-shard-episodes", args->merge_shard_episodes, "Episodes per shard")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  sub->add_option("--dir", args->dir, "Scratch directory (kept afterwards)");
  sub->add_option("--out", args->out, "Also write the JSON report to this file");
  sub->add_flag("--json", args->json, "Print JSON on stdout instead of the table");
  set_body(sub, [args] {
    if (!std::is_sorted(args->sizes.begin(), args->sizes.end()))
      throw UserError("--sizes must be ascending");
    bench::ScaleBenchOptions options;
    options.sizes = args->sizes;
    options.old_layout_max = args->old_max;
    options.commits = args->commits;
    options.dir = args->dir;
    options.merge_shards = args->merge_shards;
    options.merge_shard_episodes = args->merge_shard_episodes;
    options.progress = [](const std::string& line) {
      std::fprintf(stderr, "bench: %s\n", line.c_str());
    };
    const auto report = check(bench::run_scale_bench(options));
    emit_report(report.to_json(), report.table(), args->json, args->out);
    return kExitOk;
  });
}

}  // namespace

void register_bench(CLI::App& app) {
  auto* bench = app.add_subcommand("bench", "Measure pmp's performance on this machine");
  bench->require_subcommand(0, 1);
  register_bench_pointmap(bench);
  register_bench_fill_depth(bench);
  register_bench_sampling(bench);
  register_bench_loader(bench);
  register_bench_sim(bench);
  register_bench_view(bench);
  register_bench_scale(bench);
#if PMP_WITH_TORCH
  register_bench_train(bench);
#endif

  auto* format = bench->add_subcommand(
      "format", "Throughput and compression of each codec, against memcpy and zstd");
  format->footer(
      "Measures write/read throughput and compression ratio of every codec on synthetic RGB, depth "
      "and "
      "point-map frames (written to a temporary dataset, then removed), next to memcpy and plain "
      "zstd decompression of the same stored bytes. "
      "Checks that reading zstd depth runs at >= 0.5x zstd's own decompressor (exit 1 if not). "
      "Throughputs are of raw bytes, MB = 10^6 bytes. Progress goes to stderr.");
  auto args = std::make_shared<BenchFormatArgs>();
  format->add_option("--mib", args->mib, "Raw MiB of frames per case (default 64)")
      ->check(CLI::Range(0.01, 65536.0));
  format->add_flag("--json", args->json, "Print JSON on stdout instead of the table");
  format->add_option("--out", args->out, "Also write the JSON report to this file");
  format->add_flag(
      "--clean-depth", args->clean_depth,
      "Use the noise-free ray-cast depth and point maps instead of adding depth-camera "
      "noise (1.5 mm * z^2, whole millimetres); they compress far better than real "
      "sensor data");

  set_body(format, [args] {
    bench::FormatBenchOptions options;
    options.mib = args->mib;
    options.sensor_noise = !args->clean_depth;
    options.progress = [](const std::string& line) {
      std::fprintf(stderr, "bench: %s\n", line.c_str());
    };
    const bench::FormatBenchReport report = check(bench::run_format_bench(options));
    emit_report(report.to_json(), report.table(), args->json, args->out);
    if (!report.passed()) {
      char msg[160];
      std::snprintf(msg, sizeof msg,
                    "zstd depth reads ran at %.2fx of ZSTD_decompress (target >= %.1f)",
                    report.worst_ratio(), options.target_ratio);
      throw UserError(msg);
    }
    return kExitOk;
  });
}

}  // namespace pmp::cli
