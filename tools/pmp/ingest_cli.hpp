// Flags and the run loop every `pmp ingest <source>` subcommand shares (ingest/driver.hpp).
// A source's command file adds its own flags, builds its ingest::Source and calls
// run_ingest_command.
#pragma once

#include <CLI/CLI.hpp>
#include <map>
#include <memory>
#include <optional>
#include <string>

#include "pmp/ingest/driver.hpp"
#include "pmp/ingest/teleop.hpp"

namespace pmp::cli {

struct IngestCommonArgs {
  int threads = 0;
  std::string shard = "0/1";
  bool skip_bad = false;
  int64_t max_episodes = -1;
  double chunk_mib = 8;
  std::string report;              ///< write the JSON summary to this file too
  bool json = false;               ///< print the JSON summary on stdout instead of text
  std::string rgb_codec;           ///< "": the source's (PNG); png, zstd, lz4 or jpeg
  std::string commit_every = "1";  ///< "N" episodes or "Ts" seconds between commits
};

/// Flags of the sources aligned to control steps (teleop, rosbag2, gello); unset values leave
/// the source's own default (or its map file's setting).
struct AlignArgs {
  std::optional<double> rate;          ///< Hz
  std::string reference;               ///< camera
  std::string frame_match;             ///< "", nearest or latest
  std::optional<double> tolerance_ms;  ///< ms
  bool keep_violations = false;
  std::string latency;  ///< "cam=0.125,leader=30ms"
  std::string cameras;  ///< camera file
};

/// Adds --rate, --reference, --frame-match, --tolerance-ms, --keep-violations, --latency and
/// --cameras; `rate_default` and `tolerance_default` say what unset values mean, for the help.
void add_alignment_options(CLI::App* sub, AlignArgs& args, const std::string& rate_default,
                           const std::string& tolerance_default);

/// Adds --threads, --shard, --skip-bad, --max-episodes, --chunk-mib, --rgb-codec,
/// --commit-every, --report, --json.
void add_ingest_common_options(CLI::App* sub, IngestCommonArgs& args);

/// Runs the ingest with a progress bar (episodes, frames/s, ETA), stops cleanly on Ctrl-C
/// (committed episodes stay; a rerun resumes), prints the summary and returns the exit code:
/// 0 when every episode of the shard is in the dataset or was skipped by --skip-bad, 1 on an
/// error (the message names file, episode and field) or when interrupted.
int run_ingest_command(ingest::Source& source, const std::string& out,
                       const IngestCommonArgs& args);

/// Prints per-camera alignment totals (teleop-style sources) below the summary, text mode.
void print_alignment(const std::map<std::string, ingest::TeleopCameraTotals>& totals);

/// run_ingest_command for a source aligned to control steps (teleop, rosbag2, gello): then
/// its per-camera alignment totals, in text mode.
template <class AlignedSource>
int run_aligned_ingest_command(AlignedSource& source, const std::string& out,
                               const IngestCommonArgs& args) {
  const int rc = run_ingest_command(source, out, args);
  if (!args.json) print_alignment(source.totals());
  return rc;
}

// Each source's command file registers its subcommand under `pmp ingest`.
void register_ingest_calvin(CLI::App* ingest);
void register_ingest_robomimic(CLI::App* ingest);
void register_ingest_aloha(CLI::App* ingest);
void register_ingest_teleop(CLI::App* ingest);
void register_ingest_rosbag2(CLI::App* ingest);
void register_ingest_gello(CLI::App* ingest);

}  // namespace pmp::cli
