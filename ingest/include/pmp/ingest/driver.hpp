// The part of `pmp ingest` every source shares: listing episodes, converting them in parallel
// with a deterministic episode order, resuming, sharding, skipping bad episodes, the summary.
//
// A source (CALVIN, robomimic, ALOHA, teleop logs) implements `Source`; run_ingest drives it.
#pragma once

#include <atomic>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "pmp/formats/dataset.hpp"

namespace pmp::ingest {

/// One episode a source can convert.
struct SourceEpisode {
  std::string key;     ///< the dataset's episode key: unique and stable across runs
  std::string origin;  ///< the file or folder it is read from, for messages and the report
  int64_t frames = 0;  ///< expected steps if known cheaply (for progress), else 0
};

/// What converting one episode found, beyond the streams it wrote.
struct EpisodeReport {
  int64_t frames = 0;  ///< steps written
  /// Source-specific facts for the summary, e.g. per-camera alignment errors of a teleop
  /// log: {"alignment": {"<camera>": {"mean_ms": ..., "max_ms": ..., "dropped": n}}}.
  nlohmann::json details = nlohmann::json::object();
  std::vector<std::string> warnings;  ///< things the user should know, kept in the summary
};

/// A source layout. list_episodes and streams are called once, from one thread; convert is
/// called concurrently from several threads, for different episodes.
class Source {
 public:
  virtual ~Source() = default;
  /// Short name recorded in the dataset, e.g. "calvin".
  virtual std::string name() const = 0;
  /// Every episode of the input, in the order they should appear in the dataset.
  virtual pmp::Result<std::vector<SourceEpisode>> list_episodes() = 0;
  /// The streams every episode has (rgb/<cam>, depth/<cam>, extrinsics/<cam>, actions, state,
  /// timestamp, ...). Called after list_episodes (a source may inspect the first episode).
  virtual pmp::Result<std::vector<formats::StreamSpec>> streams() = 0;
  /// Dataset-level attributes: the source, its parameters, the conversion options.
  virtual nlohmann::json attrs() const { return nlohmann::json::object(); }
  /// Reads one episode and appends every stream of streams() to `out` (begun with all of
  /// them), and sets its cameras, language and metadata. Must not call out.finish(): the
  /// driver does, in episode order. Errors name the file, episode, stream and field.
  virtual pmp::Result<EpisodeReport> convert(const SourceEpisode& episode,
                                             formats::EpisodeWriter& out) = 0;
};

struct IngestProgress {
  size_t episodes_done = 0;   ///< written, skipped or already present
  size_t episodes_total = 0;  ///< in this shard
  int64_t frames_done = 0;    ///< written in this run
};

struct IngestOptions {
  int threads = 0;      ///< 0: one per core
  int shard_index = 0;  ///< with shard_count N: converts episodes i, i+N, i+2N, ...
  int shard_count = 1;
  bool skip_bad = false;      ///< a failing episode is skipped and listed, not fatal
  int64_t max_episodes = -1;  ///< -1: all; else only the first n of the shard (for trials)
  formats::WriterOptions writer;
  /// Codec of every rgb/<camera> stream, replacing the source's choice (PNG by default):
  /// lz4 or zstd decode 5-6x faster for training (measured by `pmp bench loader`), PNG and
  /// JPEG are smaller. Unset: the source's codec.
  std::optional<formats::Codec> rgb_codec;
  std::function<void(const IngestProgress&)> progress;  ///< from any thread, serialised
  /// Set to true (e.g. by a SIGINT handler) to stop after the episodes in flight; committed
  /// episodes stay and a rerun resumes.
  const std::atomic<bool>* cancel = nullptr;
};

struct SkippedEpisode {
  std::string key, origin, reason;
};

struct IngestSummary {
  std::string source;
  std::filesystem::path dataset;
  int64_t episodes_listed = 0;  ///< in the input, all shards
  int64_t episodes_in_shard = 0;
  int64_t episodes_written = 0;  ///< converted in this run
  int64_t episodes_present = 0;  ///< already in the dataset (a resumed run skips them)
  int64_t frames_written = 0;
  int64_t frames_skipped = 0;  ///< expected frames of skipped episodes, where known
  std::vector<SkippedEpisode> skipped;
  std::vector<std::string> warnings;  ///< "<episode>: <warning>"
  /// Per episode key: EpisodeReport::details of the episodes written in this run.
  nlohmann::json details = nlohmann::json::object();
  double seconds = 0;
  bool cancelled = false;
  int64_t version = 0;  ///< the dataset's committed version at the end

  nlohmann::json to_json() const;
};

/// Converts the source's episodes of this shard that `out` lacks into the dataset at `out`
/// (created if absent). Episodes convert in parallel; each is finished and committed in list
/// order, so the dataset's episode order does not depend on thread timing. Without skip_bad
/// the first failing episode stops the job with its error (episodes before it stay committed
/// and a rerun resumes after them); with skip_bad it is listed in the summary instead.
pmp::Result<IngestSummary> run_ingest(Source& source, const std::filesystem::path& out,
                                      const IngestOptions& options);

/// Parses "i/N" (0 <= i < N) into (i, N); errors quote the text.
pmp::Result<std::pair<int, int>> parse_shard(const std::string& text);

}  // namespace pmp::ingest
