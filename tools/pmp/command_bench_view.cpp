// `pmp bench view`: the viewer's requests against in-process decoding (benchmarks/view/).
#include <cstdio>
#include <memory>

#include "cli.hpp"
#include "view/view_bench.hpp"

namespace pmp::cli {

void register_bench_view(CLI::App* bench) {
  auto* sub = bench->add_subcommand("view", "pmp view's frame, cloud and list requests");
  sub->footer(
      "Writes (or reuses) a synthetic dataset of depth-only episodes (point maps computed by "
      "the viewer), starts two pmp view servers on loopback (cache off, cache on) and times "
      "each request kind the page makes while scrubbing: the episode list, an RGB frame, a "
      "colour-mapped depth frame, a point map unprojected from depth, the fused cloud of both "
      "cameras and the plot series; each against decoding the same stream steps in-process "
      "(the floor), with one client, with --clients at once, and repeated (cached). Exit 1 "
      "if any request failed.");
  auto o = std::make_shared<bench::ViewBenchOptions>();
  o->dir = "bench-view-dataset";
  auto json = std::make_shared<bool>(false);
  sub->add_option("--dir", o->dir, "Dataset directory (created, or reused)")->capture_default_str();
  sub->add_option("--episodes", o->episodes, "Episodes")
      ->capture_default_str()
      ->check(CLI::Range(1, 1000000));
  sub->add_option("--steps", o->steps, "Steps per episode")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000));
  sub->add_option("--requests", o->requests, "Requests per case")
      ->capture_default_str()
      ->check(CLI::Range(1, 1000000));
  sub->add_option("--clients", o->clients, "Concurrent clients")
      ->capture_default_str()
      ->check(CLI::Range(1, 256));
  sub->add_option("--size", o->width, "Image side, pixels (square)")
      ->capture_default_str()
      ->check(CLI::Range(8, 1024));
  sub->add_flag("--json", *json, "Print JSON on stdout instead of the table");
  set_body(sub, [o, json] {
    o->height = o->width;
    o->progress = [](const std::string& line) {
      std::fprintf(stderr, "bench: %s\n", line.c_str());
    };
    const auto report = check(bench::run_view_bench(*o));
    if (*json)
      std::printf("%s\n", report.to_json().dump(2).c_str());
    else
      std::fputs(report.table().c_str(), stdout);
    std::fflush(stdout);
    if (!report.passed()) throw UserError("bench view: some requests failed");
    return kExitOk;
  });
}

}  // namespace pmp::cli
