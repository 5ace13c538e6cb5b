// `pmp bench train`: training throughput and data wait with 1 and more ranks
// (benchmarks/train/train_bench.hpp). Registered in LibTorch builds: it runs `pmp train`.
#include <cstdio>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "cli.hpp"
#include "train/train_bench.hpp"

namespace pmp::cli {

namespace {

struct BenchTrainArgs {
  std::string data, preset = "tiny-pmp", ranks = "1,2", work;
  int steps = 30, batch = 32, episodes = 8, workers = 2;
  std::vector<std::string> sets;
  bool json = false;
};

std::vector<int> parse_rank_counts(const std::string& list) {
  std::vector<int> ranks;
  std::stringstream ss(list);
  for (std::string t; std::getline(ss, t, ',');) {
    try {
      ranks.push_back(std::stoi(t));
    } catch (const std::exception&) {
      throw UsageError("--ranks " + list + ": expected numbers, e.g. 1,2");
    }
    if (ranks.back() < 1) throw UsageError("--ranks: counts must be >= 1");
  }
  return ranks;
}

}  // namespace

void register_bench_train(CLI::App* bench) {
  auto* sub = bench->add_subcommand("train", "Training throughput and data wait, 1 and N ranks");
  auto a = std::make_shared<BenchTrainArgs>();
  sub->add_option("--data", a->data,
                  "Dataset (default: a synthetic one, 64x64, generated under --work)");
  sub->add_option("--preset", a->preset, "Policy preset (default tiny-pmp)");
  sub->add_option("--ranks", a->ranks, "Comma-separated rank counts (default 1,2)");
  sub->add_option("--steps", a->steps, "Steps per run (default 30)")->check(CLI::Range(2, 100000));
  sub->add_option("--batch", a->batch, "Batch per rank (default 32)")->check(CLI::Range(1, 4096));
  sub->add_option("--workers", a->workers, "Reader threads per rank (default 2)")
      ->check(CLI::Range(1, 64));
  sub->add_option("--episodes", a->episodes, "Synthetic episodes (default 8)")
      ->check(CLI::Range(2, 10000));
  sub->add_option("--set", a->sets, "Extra configuration overrides (as for pmp train)");
  sub->add_option("--work", a->work, "Scratch directory (default: a new one under /tmp)");
  sub->add_flag("--json", a->json, "Print JSON on stdout");
  sub->footer(
      "Runs `pmp train` on the CPU for each rank count (--nproc) and reports samples/s (all "
      "ranks), steps/s and the fraction of wall time the ranks waited for the reader, with the "
      "ratio against the first rank count. The whole run is timed, including model "
      "construction and the first step.");
  set_body(sub, [a] {
    bench::TrainBenchOptions o;
    o.ranks = parse_rank_counts(a->ranks);
    o.pmp = std::filesystem::read_symlink("/proc/self/exe");
    o.data = a->data;
    o.preset = a->preset;
    o.steps = a->steps;
    o.batch = a->batch;
    o.workers = a->workers;
    o.episodes = a->episodes;
    o.sets = a->sets;
    o.work = a->work;
    o.progress = [](const std::string& line) { std::fprintf(stderr, "bench: %s\n", line.c_str()); };
    bench::TrainBenchReport report;
    try {
      report = bench::run_train_bench(o);
    } catch (const std::runtime_error& e) {
      throw UserError(e.what());
    }
    if (a->json)
      std::printf("%s\n", report.to_json().dump(2).c_str());
    else
      std::fputs(report.table().c_str(), stdout);
    return kExitOk;
  });
}

}  // namespace pmp::cli
