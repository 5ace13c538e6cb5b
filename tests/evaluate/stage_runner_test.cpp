// The stage runner with /bin/sh as the executable: lanes in parallel, groups in order, logs,
// a failing stage stopping the run, the before_start hook and the argument checks.
#include "pmp/evaluate/stage_runner.hpp"

#include <gtest/gtest.h>
#include <signal.h>

#include <cstdio>
#include <stdexcept>

#include "test_support.hpp"

namespace pmp::evaluate {
namespace {

namespace fs = std::filesystem;

Stage sh(std::string name, const std::string& script, int group, int lane) {
  return {std::move(name), {"-c", script}, group, lane};
}

StageRunOptions sh_options(const fs::path& logs) {
  StageRunOptions o;
  o.executable = "/bin/sh";
  o.logs = logs;
  o.progress = nullptr;
  return o;
}

/// A script that creates `mine`, then waits (at most ~60 s) for `theirs`: two of them finish
/// only when they run at the same time.
std::string rendezvous(const fs::path& mine, const fs::path& theirs) {
  return "touch '" + mine.string() + "'; i=0; while [ ! -e '" + theirs.string() +
         "' ]; do i=$((i+1)); [ $i -gt 6000 ] && exit 9; sleep 0.01; done";
}

TEST(StageRunnerTest, RunsLanesInParallelGroupsInOrderAndWritesLogs) {
  testing::TempDir dir;
  const fs::path a = dir / "a", b = dir / "b", order = dir / "order";
  const std::string append = " && echo $0 >> '" + order.string() + "'";
  std::vector<Stage> stages = {
      // Group 0: lanes 0 and 1 wait for each other; lane 0 then runs a second stage.
      {"left",
       {"-c", rendezvous(a, b) + " && echo left-out && echo left-err >&2" + append, "left"},
       0,
       0},
      {"right", {"-c", rendezvous(b, a) + append, "right"}, 0, 1},
      {"left2", {"-c", "echo left2" + append, "left2"}, 0, 0},
      // Group 1 starts when group 0 is done.
      {"last", {"-c", "echo last" + append, "last"}, 1, 0}};
  const StageRunResult r = run_stages(stages, sh_options(dir / "logs"));
  ASSERT_TRUE(r.ok()) << r.failure_message();
  ASSERT_EQ(r.stages.size(), 4u);
  for (const auto& s : r.stages) {
    EXPECT_EQ(s.exit_code, 0) << s.stage.name;
    EXPECT_TRUE(s.started()) << s.stage.name;
    EXPECT_GE(s.seconds, 0.0);
  }
  EXPECT_EQ(testing::read_all(dir / "logs/left.out"), "left-out\n");
  EXPECT_EQ(testing::read_all(dir / "logs/left.log"), "left-err\n");
  EXPECT_EQ(r.stages[0].log, dir / "logs/left.log");
  // left2 after left in its lane, last after everything of group 0.
  const std::string o = testing::read_all(order);
  ASSERT_NE(o.find("left\n"), std::string::npos) << o;
  EXPECT_LT(o.find("left\n"), o.find("left2\n")) << o;
  EXPECT_EQ(o.substr(o.size() - 5), "last\n") << o;
}

TEST(StageRunnerTest, FailingStageStopsTheRunAndIsReportedWithItsLog) {
  testing::TempDir dir;
  std::vector<Stage> stages = {
      sh("fail", "echo first line >&2; echo oops >&2; exit 3", 0, 0),
      sh("slow", "exec sleep 60", 0, 1),  // still running when "fail" fails: terminated
      sh("after-fail", "echo never", 0, 0), sh("later", "echo never", 1, 0)};
  const StageRunResult r = run_stages(stages, sh_options(dir / "logs"));
  ASSERT_FALSE(r.ok());
  ASSERT_EQ(r.failed, 0u);
  EXPECT_EQ(r.stages[0].exit_code, 3);
  EXPECT_EQ(r.failed_log_tail, "first line\noops\n");
  EXPECT_EQ(r.failure_message(), "stage 'fail' failed (exit 3); log " +
                                     (dir / "logs/fail.log").string() + ":\nfirst line\noops\n");
  EXPECT_EQ(r.stages[1].exit_code, 128 + SIGTERM);
  for (size_t i : {2u, 3u}) {
    EXPECT_FALSE(r.stages[i].started()) << r.stages[i].stage.name;
    EXPECT_EQ(r.stages[i].exit_code, -1);
  }
  EXPECT_FALSE(fs::exists(dir / "logs/after-fail.log"));
  EXPECT_FALSE(fs::exists(dir / "logs/later.out"));
}

TEST(StageRunnerTest, AStageThatCannotStartFailsWithExitCode127) {
  testing::TempDir dir;
  StageRunOptions o = sh_options(dir / "logs");
  o.executable = dir / "no-such-program";
  const StageRunResult r = run_stages({sh("x", "true", 0, 0)}, o);
  ASSERT_EQ(r.failed, 0u);
  EXPECT_EQ(r.stages[0].exit_code, 127);
}

TEST(StageRunnerTest, BeforeStartSeesTheIndexAndMayChangeTheArguments) {
  testing::TempDir dir;
  StageRunOptions o = sh_options(dir / "logs");
  std::vector<size_t> seen;
  o.before_start = [&](size_t index, Stage& s) {
    seen.push_back(index);
    if (s.name == "filled")  // from the first stage's output, as the demo fills its ingest
      s.args = {"-c", "echo got $(cat '" + (dir / "logs/first.out").string() + "')"};
  };
  const StageRunResult r =
      run_stages({sh("first", "echo 42", 0, 0), sh("filled", "exit 7", 1, 0)}, o);
  ASSERT_TRUE(r.ok()) << r.failure_message();
  EXPECT_EQ(seen, (std::vector<size_t>{0, 1}));
  EXPECT_EQ(testing::read_all(dir / "logs/filled.out"), "got 42\n");
  EXPECT_EQ(r.stages[1].stage.args.at(0), "-c");
  EXPECT_NE(r.stages[1].stage.args.at(1).find("echo got"), std::string::npos);

  // A hook that throws stops the run; the exception reaches the caller.
  o.before_start = [](size_t index, Stage&) {
    if (index == 1) throw std::runtime_error("no input for stage 2");
  };
  EXPECT_THROW(run_stages({sh("one", "true", 0, 0), sh("two", "true", 1, 0)}, o),
               std::runtime_error);
  EXPECT_FALSE(fs::exists(dir / "logs/two.log"));
}

TEST(StageRunnerTest, PrintsProgressWithTheLabelAndLanes) {
  testing::TempDir dir;
  StageRunOptions o = sh_options(dir / "logs");
  o.label = "shell";
  std::FILE* progress = std::tmpfile();
  ASSERT_NE(progress, nullptr);
  o.progress = progress;
  const StageRunResult r =
      run_stages({sh("a", "true", 0, 0), sh("b", "true", 0, 1), sh("c", "echo x", 1, 0)}, o);
  ASSERT_TRUE(r.ok());
  std::rewind(progress);
  std::string text;
  for (int c; (c = std::fgetc(progress)) != EOF;) text += char(c);
  std::fclose(progress);
  EXPECT_NE(text.find("[1/3] a (lane 1)\n  $ shell -c true\n"), std::string::npos) << text;
  EXPECT_NE(text.find("[2/3] b (lane 2)\n"), std::string::npos) << text;
  EXPECT_NE(text.find("[3/3] c\n  $ shell -c 'echo x'\n"), std::string::npos) << text;
  EXPECT_NE(text.find("      c: "), std::string::npos) << text;
}

TEST(StageRunnerTest, RefusesBadStageListsBeforeStartingAnything) {
  testing::TempDir dir;
  const auto o = sh_options(dir / "logs");
  EXPECT_THROW(run_stages({sh("a", "true", 0, 0), sh("a", "true", 1, 0)}, o),
               std::invalid_argument);
  EXPECT_THROW(run_stages({sh("a", "true", 0, 0), sh("b", "true", 1, 0), sh("c", "true", 0, 0)}, o),
               std::invalid_argument);
  EXPECT_THROW(run_stages({sh("a/b", "true", 0, 0)}, o), std::invalid_argument);
  EXPECT_THROW(run_stages({sh("", "true", 0, 0)}, o), std::invalid_argument);
  StageRunOptions no_exe = o;
  no_exe.executable.clear();
  EXPECT_THROW(run_stages({sh("a", "true", 0, 0)}, no_exe), std::invalid_argument);
  EXPECT_FALSE(fs::exists(dir / "logs"));
}

TEST(StageRunnerTest, CommandLineQuotesWhatAShellWouldSplit) {
  EXPECT_EQ(command_line("pmp", {"train", "--set", "a=[1, 2]", "", "x$y", "plain=1"}),
            "pmp train --set 'a=[1, 2]' '' 'x$y' plain=1");
}

}  // namespace
}  // namespace pmp::evaluate
