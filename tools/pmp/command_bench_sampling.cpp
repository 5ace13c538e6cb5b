// `pmp bench sampling`: pmp's FPS and KNN against PCL (benchmarks/preprocess/sampling_bench.hpp).
#include <cstdio>
#include <memory>

#include "cli.hpp"
#include "preprocess/sampling_bench.hpp"

namespace pmp::cli {

void register_bench_sampling(CLI::App* bench) {
  auto* sub = bench->add_subcommand("sampling", "Farthest point sampling and KNN, pmp vs PCL");
  sub->footer(
      "On a cloud of 49,152 points (3 synthetic views x 128x128 point maps), times farthest "
      "point sampling to 1024 points with pmp and with pcl::FarthestPointSampling from the "
      "same start, and 256 centres x 32 nearest neighbours with pmp's grid and "
      "pcl::KdTreeFLANN (build + queries); median of --runs runs (KNN: 4x as many). Checks "
      "both select the same points and that pmp is >= 10x faster at FPS and faster at KNN "
      "(exit 1 if not). Progress goes to stderr.");
  auto o = std::make_shared<bench::SamplingBenchOptions>();
  auto json = std::make_shared<bool>(false);
  sub->add_flag("--json", *json, "Print JSON on stdout instead of the table");
  sub->add_option("--runs", o->runs, "Timed runs per case (default 5)")->check(CLI::Range(1, 1000));
  sub->add_option("--threads", o->threads, "pmp worker threads (default: every hardware thread)")
      ->check(CLI::Range(0, 256));
  set_body(sub, [o, json] {
    o->progress = [](const std::string& line) {
      std::fprintf(stderr, "bench: %s\n", line.c_str());
    };
    const auto report = check(bench::run_sampling_bench(*o));
    if (*json)
      std::printf("%s\n", report.to_json().dump(2).c_str());
    else
      std::fputs(report.table().c_str(), stdout);
    std::fflush(stdout);
    if (!report.passed())
      throw UserError("bench sampling: a selection differs or a target was missed");
    return kExitOk;
  });
}

}  // namespace pmp::cli
