#include "train/train_bench.hpp"

#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <thread>

#include "pmp/core/file.hpp"

namespace pmp::bench {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

std::string describe_status(int status) {
  if (WIFEXITED(status)) return "exit code " + std::to_string(WEXITSTATUS(status));
  if (WIFSIGNALED(status)) return std::string("signal ") + strsignal(WTERMSIG(status));
  return "status " + std::to_string(status);
}

std::string shown(const std::vector<std::string>& args) {
  std::string s = "pmp";
  for (const auto& a : args)
    s += " " + (a.find_first_of(" '\"$*?()[]{};&|<>") == std::string::npos ? a : "'" + a + "'");
  return s;
}

/// Runs `exe` with `args`, its stdout to `stdout_file` (stderr passes through); returns what
/// it printed. Throws std::runtime_error naming the command when it does not exit with 0.
std::string run_pmp(const fs::path& exe, std::vector<std::string> args,
                    const fs::path& stdout_file) {
  std::string path = exe.string();
  std::vector<char*> argv = {path.data()};
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  const pid_t pid = ::fork();
  if (pid < 0)
    throw std::runtime_error("bench train: cannot start `" + shown(args) +
                             "`: " + std::strerror(errno));
  if (pid == 0) {
    const int out = ::open(stdout_file.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (out < 0 || ::dup2(out, 1) < 0) ::_exit(127);
    ::execv(argv[0], argv.data());
    ::_exit(127);
  }
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0)
    if (errno != EINTR)
      throw std::runtime_error("bench train: waiting for `" + shown(args) +
                               "`: " + std::strerror(errno));
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0)
    throw std::runtime_error("bench train: `" + shown(args) + "` failed (" +
                             describe_status(status) + ")");
  return read_file(stdout_file).value_or("");
}

json parse_or_throw(const std::string& text, const std::string& what) {
  try {
    return json::parse(text);
  } catch (const json::exception& e) {
    throw std::runtime_error("bench train: " + what + ": not JSON: " + e.what());
  }
}

/// Steady state from the metrics, skipping the first step (allocation and warm-up).
void read_steady_state(const fs::path& metrics, TrainBenchRun& run) {
  std::ifstream in(metrics);
  if (!in) throw std::runtime_error("bench train: cannot open " + metrics.string());
  double time = 0, waited = 0;
  int64_t samples = 0, steps = 0;
  try {
    for (std::string line; std::getline(in, line);) {
      if (line.empty()) continue;
      const json m = json::parse(line);
      if (m.at("step").get<int64_t>() <= 1) continue;
      const double step_s = m.at("step_s").get<double>();
      time += step_s;
      waited += m.at("data_wait").get<double>() * step_s;
      samples += int64_t(m.at("samples_per_s").get<double>() * step_s + 0.5);
      ++steps;
    }
  } catch (const json::exception& e) {
    throw std::runtime_error("bench train: " + metrics.string() + ": " + e.what());
  }
  run.samples_per_s = samples / std::max(time, 1e-9);
  run.steps_per_s = steps / std::max(time, 1e-9);
  run.data_wait = waited / std::max(time, 1e-9);
}

}  // namespace

TrainBenchReport run_train_bench(const TrainBenchOptions& o) {
  if (o.pmp.empty()) throw std::invalid_argument("bench train: no pmp executable given");
  for (const int n : o.ranks)
    if (n < 1) throw std::invalid_argument("bench train: rank counts must be >= 1");
  auto progress = [&](const std::string& line) {
    if (o.progress) o.progress(line);
  };
  const fs::path work =
      o.work.empty() ? fs::temp_directory_path() / ("pmp-bench-train-" + std::to_string(::getpid()))
                     : o.work;
  fs::create_directories(work);
  const fs::path captured = work / "bench.stdout";
  fs::path data = o.data;
  if (data.empty()) {
    data = work / "data";
    progress("generating a synthetic dataset in " + data.string());
    run_pmp(o.pmp,
            {"generate", "synthetic", data.string(), "--episodes", std::to_string(o.episodes),
             "--size", "64x64", "--steps", "40"},
            captured);
    run_pmp(o.pmp, {"preprocess", data.string(), "stats"}, captured);
  }
  TrainBenchReport report;
  report.preset = o.preset;
  report.batch_per_rank = o.batch;
  report.steps = o.steps;
  report.hardware_threads = std::thread::hardware_concurrency();
  for (const int n : o.ranks) {
    const fs::path out = work / ("run-" + std::to_string(n));
    fs::remove_all(out);
    std::vector<std::string> args = {"train",       "--data",
                                     data.string(), "--out",
                                     out.string(),  "--json",
                                     "--nproc",     std::to_string(n),
                                     "--set",       "policy=" + o.preset,
                                     "--set",       "steps=" + std::to_string(o.steps),
                                     "--set",       "loader.batch_size=" + std::to_string(o.batch),
                                     "--set",       "loader.workers=" + std::to_string(o.workers),
                                     "--set",       "checkpoint_every=" + std::to_string(o.steps)};
    for (const auto& s : o.sets) args.insert(args.end(), {"--set", s});
    progress(std::to_string(n) + " rank(s), " + std::to_string(o.steps) + " steps of batch " +
             std::to_string(o.batch) + " per rank");
    const json r = parse_or_throw(run_pmp(o.pmp, args, captured), "`pmp train --json` output");
    TrainBenchRun run;
    run.ranks = n;
    read_steady_state(out / "metrics.jsonl", run);
    try {
      run.run_samples_per_s = r.at("samples_per_s").get<double>();
      run.run_data_wait = r.at("data_wait").get<double>();
    } catch (const json::exception& e) {
      throw std::runtime_error("bench train: `pmp train --json` output: " + std::string(e.what()));
    }
    report.runs.push_back(run);
  }
  const double base = report.runs.empty() ? 1 : report.runs[0].samples_per_s;
  for (auto& run : report.runs) run.ratio = run.samples_per_s / base;
  if (o.work.empty()) fs::remove_all(work);
  return report;
}

json TrainBenchReport::to_json() const {
  json rows = json::array();
  for (const auto& r : runs)
    rows.push_back({{"ranks", r.ranks},
                    {"samples_per_s", r.samples_per_s},
                    {"steps_per_s", r.steps_per_s},
                    {"data_wait", r.data_wait},
                    {"run_samples_per_s", r.run_samples_per_s},
                    {"run_data_wait", r.run_data_wait},
                    {"ratio", r.ratio}});
  return {{"preset", preset},
          {"batch_per_rank", batch_per_rank},
          {"steps", steps},
          {"hardware_threads", hardware_threads},
          {"runs", rows}};
}

std::string TrainBenchReport::table() const {
  char line[256];
  std::snprintf(line, sizeof line,
                ", batch %d per rank, %d steps (steady state: steps 2..%d), %u hardware threads\n",
                batch_per_rank, steps, steps, hardware_threads);
  std::string text = "preset " + preset + line;
  std::snprintf(line, sizeof line, "%6s %12s %10s %10s %8s\n", "ranks", "samples/s", "steps/s",
                "data wait", "ratio");
  text += line;
  for (const auto& r : runs) {
    std::snprintf(line, sizeof line, "%6d %12.1f %10.2f %9.1f%% %7.2fx\n", r.ranks, r.samples_per_s,
                  r.steps_per_s, 100 * r.data_wait, r.ratio);
    text += line;
  }
  return text;
}

}  // namespace pmp::bench
