// `pmp bench train`'s measurement with a stand-in for the pmp binary (a shell script that
// writes set metrics), so it runs without LibTorch: the steady-state figures, the ratio, the
// arguments each run gets, the table, the JSON and a failing command.
#include <gtest/gtest.h>
#include <sys/stat.h>

#include <cstdio>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "test_support.hpp"
#include "train/train_bench.hpp"

namespace pmp {
namespace {

namespace fs = std::filesystem;

/// `train` writes OUT/metrics.jsonl (a first step that must be skipped, then two steps of
/// 0.5 s at 64 * NPROC samples/s with data waits 0.1 and 0.3) and OUT/args; `generate` exits
/// with `generate_exit`; anything else succeeds.
void write_fake_pmp(const fs::path& path, int generate_exit) {
  std::FILE* f = std::fopen(path.c_str(), "w");
  ASSERT_NE(f, nullptr);
  std::fprintf(f,
               "#!/bin/sh\n"
               "[ \"$1\" = generate ] && exit %d\n"
               "[ \"$1\" = train ] || exit 0\n"
               "out=; n=1; prev=\n"
               "for a in \"$@\"; do\n"
               "  [ \"$prev\" = --out ] && out=$a\n"
               "  [ \"$prev\" = --nproc ] && n=$a\n"
               "  prev=$a\n"
               "done\n"
               "mkdir -p \"$out\"\n"
               "printf '%%s\\n' \"$@\" > \"$out/args\"\n"
               "s=$((64 * n))\n"
               "{ echo '{\"step\": 1, \"step_s\": 5, \"samples_per_s\": 1, \"data_wait\": 0.9}'\n"
               "  echo \"{\\\"step\\\": 2, \\\"step_s\\\": 0.5, \\\"samples_per_s\\\": $s, "
               "\\\"data_wait\\\": 0.1}\"\n"
               "  echo \"{\\\"step\\\": 3, \\\"step_s\\\": 0.5, \\\"samples_per_s\\\": $s, "
               "\\\"data_wait\\\": 0.3}\"; } > \"$out/metrics.jsonl\"\n"
               "echo '{\"samples_per_s\": 50.5, \"data_wait\": 0.25}'\n",
               generate_exit);
  std::fclose(f);
  ASSERT_EQ(::chmod(path.c_str(), 0755), 0);
}

TEST(BenchTrainTest, MeasuresTheSteadyStateOfEachRankCount) {
  testing::TempDir dir;
  write_fake_pmp(dir / "pmp", 0);
  bench::TrainBenchOptions o;
  o.pmp = dir / "pmp";
  o.work = dir / "work";
  o.ranks = {1, 2};
  o.preset = "tiny-xyz";
  o.steps = 3;
  o.sets = {"optim.lr=1e-3", "policy.probe={weight: 1}"};
  std::vector<std::string> lines;
  o.progress = [&](const std::string& line) { lines.push_back(line); };
  const bench::TrainBenchReport r = bench::run_train_bench(o);
  ASSERT_EQ(r.runs.size(), 2u);
  EXPECT_EQ(r.runs[0].ranks, 1);
  EXPECT_DOUBLE_EQ(r.runs[0].samples_per_s, 64);
  EXPECT_DOUBLE_EQ(r.runs[0].steps_per_s, 2);
  EXPECT_DOUBLE_EQ(r.runs[0].data_wait, 0.2);
  EXPECT_DOUBLE_EQ(r.runs[0].run_samples_per_s, 50.5);
  EXPECT_DOUBLE_EQ(r.runs[0].run_data_wait, 0.25);
  EXPECT_DOUBLE_EQ(r.runs[0].ratio, 1);
  EXPECT_DOUBLE_EQ(r.runs[1].samples_per_s, 128);
  EXPECT_DOUBLE_EQ(r.runs[1].ratio, 2);
  ASSERT_EQ(lines.size(), 3u);  // the synthetic dataset, then one line per rank count
  EXPECT_EQ(lines[0], "generating a synthetic dataset in " + (dir / "work/data").string());
  EXPECT_EQ(lines[2], "2 rank(s), 3 steps of batch 32 per rank");

  // Each override is one argument, as the user gave it.
  const std::string args = testing::read_all(dir / "work/run-2/args");
  EXPECT_NE(args.find("train\n--data\n" + (dir / "work/data").string() + "\n--out\n"),
            std::string::npos)
      << args;
  EXPECT_NE(args.find("\n--json\n--nproc\n2\n--set\npolicy=tiny-xyz\n--set\nsteps=3\n"),
            std::string::npos)
      << args;
  EXPECT_NE(args.find("\n--set\npolicy.probe={weight: 1}\n"), std::string::npos) << args;
  EXPECT_TRUE(fs::exists(dir / "work"));  // given, so kept

  EXPECT_EQ(r.table(), "preset tiny-xyz, batch 32 per rank, 3 steps (steady state: steps 2..3), " +
                           std::to_string(r.hardware_threads) +
                           " hardware threads\n"
                           " ranks    samples/s    steps/s  data wait    ratio\n"
                           "     1         64.0       2.00      20.0%    1.00x\n"
                           "     2        128.0       2.00      20.0%    2.00x\n");
  const nlohmann::json j = r.to_json();
  EXPECT_EQ(j["preset"], "tiny-xyz");
  EXPECT_EQ(j["batch_per_rank"], 32);
  EXPECT_EQ(j["steps"], 3);
  ASSERT_EQ(j["runs"].size(), 2u);
  EXPECT_EQ(j["runs"][1]["ranks"], 2);
  EXPECT_DOUBLE_EQ(j["runs"][1]["ratio"].get<double>(), 2);
  EXPECT_DOUBLE_EQ(j["runs"][0]["run_data_wait"].get<double>(), 0.25);
  EXPECT_EQ(j["runs"][0].size(), 7u);
}

TEST(BenchTrainTest, AFailingCommandIsReportedByName) {
  testing::TempDir dir;
  write_fake_pmp(dir / "pmp", 3);
  bench::TrainBenchOptions o;
  o.pmp = dir / "pmp";
  o.work = dir / "work";
  try {
    (void)bench::run_train_bench(o);
    FAIL() << "the failed generate was not reported";
  } catch (const std::runtime_error& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("`pmp generate synthetic "), std::string::npos) << m;
    EXPECT_NE(m.find("failed (exit code 3)"), std::string::npos) << m;
  }
  o.ranks = {1, 0};
  EXPECT_THROW((void)bench::run_train_bench(o), std::invalid_argument);
}

}  // namespace
}  // namespace pmp
