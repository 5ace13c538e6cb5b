// A pipeline of child processes of one executable (what `pmp demo` runs its stages with):
// each stage is the executable run with its own arguments (execv, no shell), stdout to
// LOGS/<name>.out and stderr to LOGS/<name>.log. Stages are listed group by group; groups run
// one after another, and within a group each lane runs its stages one after another while the
// lanes run in parallel. The first stage that fails stops the run: the others are terminated
// (SIGTERM) and waited for, and nothing later starts. Torch-free.
//
//   std::vector<Stage> stages = {{"a", {"-c", "echo a"}, 0, 0}, {"b", {"-c", "echo b"}, 0, 1},
//                                {"c", {"-c", "exit 3"}, 1, 0}};
//   const StageRunResult r = run_stages(stages, {.executable = "/bin/sh", .logs = dir});
//   // a and b in parallel, then c: r.failed == 2, r.stages[2].exit_code == 3
#pragma once

#include <cstddef>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <optional>
#include <string>
#include <vector>

namespace pmp::evaluate {

/// One run of the executable.
struct Stage {
  std::string name;               ///< unique, no '/': names LOGS/<name>.out and LOGS/<name>.log
  std::vector<std::string> args;  ///< argv[1], argv[2], ... (argv[0] is the executable)
  int group = 0;                  ///< consecutive stages with the same group form one group
  int lane = 0;                   ///< within a group, one sequence of stages per lane
};

/// What became of one stage.
struct StageRecord {
  Stage stage;                ///< as started (after StageRunOptions::before_start)
  int exit_code = -1;         ///< -1: not started; 128 + N: ended by signal N (127: could not exec)
  double seconds = 0;         ///< wall time from start to exit
  std::filesystem::path log;  ///< its stderr, LOGS/<name>.log; empty when not started

  bool started() const { return !log.empty(); }
};

struct StageRunOptions {
  std::filesystem::path executable;  ///< run with execv: a path, not searched in PATH
  std::filesystem::path logs;        ///< directory of the logs (created if missing)
  /// The executable's name in the printed commands; empty: its file name.
  std::string label;
  /// Progress: "[i/n] name (lane k)" and "  $ command" as a stage starts, "      name: 1.2 s"
  /// as it succeeds; nullptr: none.
  std::FILE* progress = stdout;
  /// Called just before a stage starts, with its index in the list; may change its args (e.g.
  /// from an earlier stage's output). An exception from it terminates the running stages and
  /// propagates.
  std::function<void(size_t index, Stage& stage)> before_start;
};

struct StageRunResult {
  std::vector<StageRecord> stages;  ///< one per stage, in the order given
  std::optional<size_t> failed;     ///< the stage that failed (exit code not 0), if one did
  std::string failed_log_tail;      ///< the last 2000 bytes of its log

  bool ok() const { return !failed.has_value(); }
  /// "stage 'NAME' failed (exit N); log PATH" and, when the log is not empty, ":\n" and its
  /// tail. Only when !ok().
  std::string failure_message() const;
};

/// Runs `stages` as described at the top; returns when all succeeded or one failed (then the
/// others have been terminated and waited for). Reaps children with waitpid(-1): the calling
/// process must not have other children it waits for. Throws std::invalid_argument for an
/// empty executable or log directory, an empty, duplicate or '/'-containing name, or a group listed
/// in two places; std::runtime_error naming the stage when it cannot be started (fork), after
/// terminating the running ones; whatever before_start throws.
StageRunResult run_stages(std::vector<Stage> stages, const StageRunOptions& options);

/// `program` and `args` as one command line for people: each argument that is empty or holds
/// a space or shell character in single quotes ("pmp train --set 'a=[1, 2]'").
std::string command_line(const std::string& program, const std::vector<std::string>& args);

}  // namespace pmp::evaluate
