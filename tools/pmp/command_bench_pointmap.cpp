// `pmp bench pointmap`: point-map computation against memcpy of its output
// (benchmarks/preprocess/pointmap_bench.hpp).
#include <cstdio>
#include <memory>

#include "cli.hpp"
#include "preprocess/pointmap_bench.hpp"

namespace pmp::cli {

namespace {
struct BenchPointmapArgs {
  bool json = false;
  int repeats = 0;
};
}  // namespace

void register_bench_pointmap(CLI::App* bench) {
  auto* sub = bench->add_subcommand(
      "pointmap", "Point maps (unproject, mask, transform) against memcpy of the output");
  auto args = std::make_shared<BenchPointmapArgs>();
  sub->add_flag("--json", args->json, "Print JSON instead of the table");
  sub->add_option("--repeats", args->repeats,
                  "Timed repetitions per case (default: enough for ~0.3 s)")
      ->check(CLI::Range(1, 100000));
  sub->footer(
      "3 cameras of synthetic depth with holes at 128x128 and 480x640: median time per frame "
      "set of unproject + depth mask + box mask + camera-to-world transform, next to a memcpy "
      "of the same output bytes (float32 [H,W,3] points + uint8 [H,W] mask per camera) in the "
      "same run. Target: within 2x of memcpy (reported, not enforced).");
  set_body(sub, [args] {
    bench::PointmapBenchOptions o;
    o.repeats = args->repeats;
    const auto report = bench::run_pointmap_bench(o);
    if (args->json)
      std::printf("%s\n", report.to_json().dump(2).c_str());
    else
      std::fputs(report.table().c_str(), stdout);
    return kExitOk;
  });
}

}  // namespace pmp::cli
