// Shared plumbing of the pmp subcommands: registration, exit codes, errors, output.
#pragma once

#include <signal.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <functional>
#include <memory>
#include <mutex>
#include <stdexcept>
#include <string>
#include <vector>

#include "pmp/core/geometry.hpp"
#include "pmp/core/status.hpp"
#include "pmp/core/text.hpp"

namespace pmp::formats {
class Dataset;
struct EpisodeInfo;
}  // namespace pmp::formats

namespace pmp::cli {

/// Exit codes of every pmp command.
inline constexpr int kExitOk = 0;
inline constexpr int kExitBadInput = 1;  ///< bad data or a failed check; one line on stderr
inline constexpr int kExitUsage = 2;     ///< bad flags or arguments

/// A failure the user caused (bad file, failed verification): printed as one line, exit 1.
struct UserError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// A usage mistake found after parsing (a missing argument): printed as one line, exit 2.
struct UsageError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// The DATASET of a `pmp preprocess` operation `op`: its own positional `own` if given, else
/// the one given before the operation (`pmp preprocess DATASET <op>`). Throws UsageError if
/// neither was given.
std::string preprocess_dataset(const CLI::App* preprocess, const std::string& own, const char* op);

/// Throws UserError with the status message if `status` failed.
void check(const pmp::Status& status);
template <class T>
T check(pmp::Result<T> result) {
  if (!result.ok()) check(result.status());
  return std::move(result).value();
}

/// An episode of `dataset` given as an index ("3") or, failing that, as a key. Throws
/// UserError naming the dataset and what it holds.
const formats::EpisodeInfo& resolve_episode(const formats::Dataset& dataset,
                                            const std::string& text);

/// Parses "WIDTHxHEIGHT" (pixels, each in [min_side, max_side]); false if malformed.
bool parse_size(const std::string& text, int& width, int& height, int min_side, int max_side);

/// `count` numbers separated by commas and/or spaces; UserError naming `what` otherwise.
std::vector<double> parse_numbers(const std::string& text, const char* what, size_t count);

/// A box from "xmin,ymin,zmin,xmax,ymax,zmax" (metres); UserError naming `option` if the text
/// is not six finite numbers or a min exceeds its max.
Box3 parse_box(const std::string& text, const std::string& option);

/// `requested` threads if > 0, else one per core (at least 1).
int threads_or_cores(int requested);

/// A subcommand's body, run after parsing; returns the exit code.
using CommandBody = std::function<int()>;

/// Registers `app`'s subcommand body; main() runs the one the user chose.
void set_body(CLI::App* sub, CommandBody body);

/// True when stdout is a terminal.
bool stdout_is_terminal();

/// Blocks SIGINT and SIGTERM in the calling thread (and so in every thread it starts from now
/// on) and returns them as a set for sigwait(): a server command calls it before any thread
/// exists, then waits for Ctrl-C with sigwait instead of being killed mid-answer.
sigset_t block_stop_signals();

/// Progress of a long job on stderr: a bar redrawn at most 10 times a second on a terminal,
/// else a plain "what: done/total" line every 10 %, both with the time left (ETA) estimated
/// from the rate so far and an optional detail (e.g. "1200 frames/s"). Destroying it ends the
/// bar's line.
class ProgressBar {
 public:
  ProgressBar(std::string what, size_t total);
  ~ProgressBar();
  ProgressBar(const ProgressBar&) = delete;
  ProgressBar& operator=(const ProgressBar&) = delete;
  void update(size_t done);
  /// Text shown after the counts from the next update on.
  void set_detail(std::string detail) { detail_ = std::move(detail); }
  /// Seconds since the bar was created.
  double elapsed_seconds() const;
  /// Ends the bar's line so that a message can be printed below it.
  void clear();

 private:
  std::string what_;
  size_t total_;
  bool terminal_;
  bool drawn_ = false;
  size_t last_line_percent_ = 0;
  std::string detail_;
  std::chrono::steady_clock::time_point start_ = std::chrono::steady_clock::now();
  std::chrono::steady_clock::time_point last_draw_{};

  std::string suffix(size_t done) const;
};

/// A ProgressBar for work that reports from worker threads (the rollout suites): started at the
/// first report, when the total is known; the reports are serialised.
class WorkerProgress {
 public:
  explicit WorkerProgress(std::string what) : what_(std::move(what)) {}
  /// The callback to hand to the workers; valid while this object lives.
  std::function<void(size_t done, size_t total)> callback() {
    return [this](size_t done, size_t total) {
      std::lock_guard lock(mutex_);
      if (!bar_) bar_ = std::make_unique<ProgressBar>(what_, total);
      bar_->update(done);
    };
  }
  /// Ends the bar (before printing results).
  void finish() { bar_.reset(); }

 private:
  std::string what_;
  std::mutex mutex_;
  std::unique_ptr<ProgressBar> bar_;
};

// Each command file registers its subcommands here.
void register_info(CLI::App& app);
void register_format_commands(CLI::App& app);  // inspect, verify, export, render
void register_bench(CLI::App& app);
void register_demo(CLI::App& app);
void register_eval(CLI::App& app);  // eval, report
void register_generate(CLI::App& app);
void register_ingest(CLI::App& app);                        // ingest <source> ..., merge
void register_preprocess(CLI::App& app);                    // calls the two hooks below
void register_preprocess_fill_depth(CLI::App* preprocess);  // fill-depth
void register_preprocess_clouds(CLI::App* preprocess);      // pointcloud, patches
void register_export_ply(CLI::App& app);                    // export-ply
void register_sim(CLI::App& app);                           // sim tasks|render|demos
void register_view(CLI::App& app);                          // view (the browser viewer)
#if PMP_WITH_TORCH
void register_policy(CLI::App& app);   // policy presets|config; bench policy
void register_train(CLI::App& app);    // train
void register_serve(CLI::App& app);    // serve; bench serve
void register_explain(CLI::App& app);  // explain
#endif
// Sub-benchmarks of `pmp bench`, registered by register_bench.
void register_bench_pointmap(CLI::App* bench);
void register_bench_fill_depth(CLI::App* bench);
void register_bench_sampling(CLI::App* bench);
void register_bench_loader(CLI::App* bench);
void register_bench_sim(CLI::App* bench);
void register_bench_view(CLI::App* bench);
void register_bench_train(CLI::App* bench);  // registered in LibTorch builds (runs `pmp train`)

}  // namespace pmp::cli
