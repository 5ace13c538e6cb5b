#include "pmp/evaluate/stage_runner.hpp"

#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <set>
#include <stdexcept>

#include "pmp/core/file.hpp"
#include "pmp/core/time.hpp"

namespace pmp::evaluate {

namespace fs = std::filesystem;

namespace {

constexpr size_t kLogTailBytes = 2000;

struct RunningStage {
  pid_t pid;
  size_t index;
  Stopwatch clock;
};

void validate_stages(const std::vector<Stage>& stages, const StageRunOptions& options) {
  if (options.executable.empty()) throw std::invalid_argument("stages: no executable given");
  if (options.logs.empty()) throw std::invalid_argument("stages: no log directory given");
  std::set<std::string> names;
  std::set<int> finished_groups;
  for (size_t i = 0; i < stages.size(); ++i) {
    const Stage& s = stages[i];
    if (s.name.empty() || s.name.find('/') != std::string::npos)
      throw std::invalid_argument("stages: stage " + std::to_string(i + 1) + " has name '" +
                                  s.name + "' (give a non-empty name without '/')");
    if (!names.insert(s.name).second)
      throw std::invalid_argument("stages: two stages are named '" + s.name + "'");
    if (i > 0 && stages[i - 1].group != s.group) finished_groups.insert(stages[i - 1].group);
    if (finished_groups.count(s.group))
      throw std::invalid_argument("stages: stage '" + s.name + "' is in group " +
                                  std::to_string(s.group) +
                                  ", which ended earlier (list stages group by group)");
  }
}

int exit_code_of(int status) {
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
}

class Runner {
 public:
  Runner(std::vector<Stage> stages, const StageRunOptions& options) : options_(options) {
    exe_ = options.executable.string();
    label_ = options.label.empty() ? options.executable.filename().string() : options.label;
    for (auto& s : stages) result_.stages.push_back(StageRecord{std::move(s)});
  }

  StageRunResult run() {
    try {
      run_groups();
    } catch (...) {
      stop_running();
      throw;
    }
    return std::move(result_);
  }

 private:
  const StageRunOptions& options_;
  std::string exe_, label_;
  StageRunResult result_;
  std::vector<RunningStage> running_;

  void run_groups() {
    std::FILE* const progress = options_.progress;
    auto& records = result_.stages;
    size_t next = 0;
    while (next < records.size()) {
      size_t end = next;
      while (end < records.size() && records[end].stage.group == records[next].stage.group) ++end;
      std::vector<size_t> pending;
      std::vector<int> lanes;
      for (size_t i = next; i < end; ++i) {
        pending.push_back(i);
        if (std::find(lanes.begin(), lanes.end(), records[i].stage.lane) == lanes.end())
          lanes.push_back(records[i].stage.lane);
      }
      // Each lane's first stage starts now, its next one when it frees.
      auto start_lane = [&](int lane) {
        const auto it = std::find_if(pending.begin(), pending.end(),
                                     [&](size_t i) { return records[i].stage.lane == lane; });
        if (it == pending.end()) return;
        const size_t index = *it;
        pending.erase(it);
        StageRecord& r = records[index];
        if (options_.before_start) options_.before_start(index, r.stage);
        const std::string where =
            lanes.size() > 1 ? " (lane " + std::to_string(lane + 1) + ")" : "";
        if (progress)
          std::fprintf(progress, "[%zu/%zu] %s%s\n", index + 1, records.size(),
                       r.stage.name.c_str(), where.c_str());
        start(index);
      };
      for (const int lane : lanes) start_lane(lane);
      while (!running_.empty()) {
        const size_t index = wait_one();
        const StageRecord& r = records[index];
        if (r.exit_code != 0) {
          stop_running();
          result_.failed = index;
          const std::string log = read_file(r.log).value_or("");
          result_.failed_log_tail =
              log.substr(log.size() > kLogTailBytes ? log.size() - kLogTailBytes : 0);
          return;
        }
        if (progress) {
          std::fprintf(progress, "      %s: %.1f s\n", r.stage.name.c_str(), r.seconds);
          std::fflush(progress);
        }
        start_lane(r.stage.lane);
      }
      next = end;
    }
  }

  void start(size_t index) {
    StageRecord& r = result_.stages[index];
    const fs::path out_file = options_.logs / (r.stage.name + ".out");
    const fs::path log = options_.logs / (r.stage.name + ".log");
    // Everything the child needs is prepared before fork: after it, in a process that may
    // have threads, only async-signal-safe calls are allowed.
    std::vector<char*> argv;
    argv.push_back(exe_.data());
    for (auto& a : r.stage.args) argv.push_back(a.data());
    argv.push_back(nullptr);
    if (std::FILE* const progress = options_.progress) {
      std::fprintf(progress, "  $ %s\n", command_line(label_, r.stage.args).c_str());
      std::fflush(progress);
    }
    const pid_t pid = ::fork();
    if (pid < 0)
      throw std::runtime_error("cannot start stage '" + r.stage.name +
                               "': " + std::strerror(errno));
    if (pid == 0) {
      const int out = ::open(out_file.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
      const int err = ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
      if (out < 0 || err < 0 || ::dup2(out, 1) < 0 || ::dup2(err, 2) < 0) ::_exit(127);
      ::execv(argv[0], argv.data());
      ::_exit(127);
    }
    r.log = log;
    running_.push_back({pid, index, Stopwatch()});
  }

  /// Waits for one of the running stages to exit and records it; returns its index.
  size_t wait_one() {
    for (;;) {
      int status = 0;
      const pid_t pid = ::waitpid(-1, &status, 0);
      if (pid < 0) {
        if (errno == EINTR) continue;
        throw std::runtime_error(std::string("waiting for the running stages: ") +
                                 std::strerror(errno));
      }
      const auto it = std::find_if(running_.begin(), running_.end(),
                                   [&](const RunningStage& s) { return s.pid == pid; });
      if (it == running_.end()) continue;  // not a stage
      StageRecord& r = result_.stages[it->index];
      r.seconds = it->clock.seconds();
      r.exit_code = exit_code_of(status);
      const size_t index = it->index;
      running_.erase(it);
      return index;
    }
  }

  /// Terminates the running stages and waits for them (their exit codes are recorded).
  void stop_running() noexcept {
    for (const auto& s : running_) ::kill(s.pid, SIGTERM);
    try {
      while (!running_.empty()) (void)wait_one();
    } catch (const std::exception&) {
      running_.clear();  // nothing left to wait for
    }
  }
};

}  // namespace

std::string StageRunResult::failure_message() const {
  if (!failed) return "";
  const StageRecord& r = stages.at(*failed);
  return "stage '" + r.stage.name + "' failed (exit " + std::to_string(r.exit_code) + "); log " +
         r.log.string() + (failed_log_tail.empty() ? "" : ":\n" + failed_log_tail);
}

StageRunResult run_stages(std::vector<Stage> stages, const StageRunOptions& options) {
  validate_stages(stages, options);
  fs::create_directories(options.logs);
  return Runner(std::move(stages), options).run();
}

std::string command_line(const std::string& program, const std::vector<std::string>& args) {
  std::string s = program;
  for (const auto& a : args) {
    const bool plain = !a.empty() && a.find_first_of(" '\"$`\\*?()[]{};&|<>") == std::string::npos;
    s += " " + (plain ? a : "'" + a + "'");
  }
  return s;
}

}  // namespace pmp::evaluate
