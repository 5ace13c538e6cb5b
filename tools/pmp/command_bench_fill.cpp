// `pmp bench fill-depth`: speed and accuracy of depth repair (benchmarks/preprocess/
// fill_depth_bench.hpp).
#include <cstdio>
#include <memory>

#include "cli.hpp"
#include "preprocess/fill_depth_bench.hpp"

namespace pmp::cli {

namespace {

struct BenchFillArgs {
  bool json = false;
  int frames = 4;
  int repeats = 3;
  double holes = 0.05;
};

}  // namespace

void register_bench_fill_depth(CLI::App* bench) {
  auto* sub = bench->add_subcommand(
      "fill-depth", "Milliseconds per frame and RMSE of depth hole filling, against nearest");
  sub->footer(
      "Renders synthetic RGB-D frames at 200x200 and 480x640, punches simulated sensor dropout "
      "into the ground-truth depth (depth edges and blobs), and fills it with the colour-guided "
      "Laplacian (CHOLMOD), the same without the colour guide, and the nearest valid pixel. "
      "Reports the median time per frame over frames x repeats and the RMSE over the punched "
      "pixels. 'invalid' also counts pixels the synthetic camera never saw (sky, beyond 3 m), "
      "which are filled too but not scored. Progress goes to stderr.");
  auto args = std::make_shared<BenchFillArgs>();
  sub->add_flag("--json", args->json, "Print JSON on stdout instead of the table");
  sub->add_option("--frames", args->frames, "Distinct frames per size (default 4)")
      ->check(CLI::Range(1, 1000));
  sub->add_option("--repeats", args->repeats, "Timed runs per frame (default 3)")
      ->check(CLI::Range(1, 1000));
  sub->add_option("--holes", args->holes, "Fraction of pixels to punch out (default 0.05)")
      ->check(CLI::Range(0.0, 0.5));
  set_body(sub, [args] {
    bench::FillDepthBenchOptions options;
    options.frames = args->frames;
    options.repeats = args->repeats;
    options.hole_fraction = args->holes;
    options.progress = [](const std::string& line) {
      std::fprintf(stderr, "bench: %s\n", line.c_str());
    };
    const auto report = check(bench::run_fill_depth_bench(options));
    if (args->json) {
      std::printf("%s\n", report.to_json().dump(2).c_str());
    } else {
      std::fputs(report.table().c_str(), stdout);
    }
    std::fflush(stdout);
    return kExitOk;
  });
}

}  // namespace pmp::cli
