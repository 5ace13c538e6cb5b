// Reading and writing pmp datasets (formats/SPEC.md). A dataset (format 2) is a directory:
//   log/v<N>.pmpl          one small record per commit: what version N added
//   checkpoints/v<N>.pmpc  the whole state at version N, binary, memory-mapped on open
//   data/*.pmpd            immutable data files holding compressed stream blocks
//   LOCK                   held by the one writer at a time
// Format 1 datasets (versions/v<N>.pmpm, one JSON manifest per version) are read as they are;
// upgrade_dataset() turns them into format 2 without touching data.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "pmp/core/status.hpp"
#include "pmp/formats/episode_table.hpp"
#include "pmp/formats/stats.hpp"
#include "pmp/formats/types.hpp"

namespace pmp::formats {

/// Everything a committed version of a dataset says about itself.
struct Manifest {
  int format_version = kFormatVersion;
  int64_t version = 0;      ///< 1 for the first commit, +1 per commit
  std::string created_utc;  ///< ISO 8601 time of the commit
  std::string writer;       ///< program that committed it, e.g. "pmp ingest teleop"
  nlohmann::json attrs = nlohmann::json::object();  ///< dataset-level metadata
  std::vector<std::string> files;                   ///< data file names, relative to data/
  std::map<std::string, StreamSpec> streams;
  EpisodeTable episodes;                     ///< in dataset order; decoded lazily from a checkpoint
  std::map<std::string, StreamStats> stats;  ///< per stream, over all episodes holding it

  /// Episode by key, or nullptr.
  const EpisodeInfo* find_episode(std::string_view key) const;
};

/// Serialises a manifest in format 1: a one-line header with format version, byte count and
/// CRC32C, then the JSON body of every episode.
std::string serialize_manifest(const Manifest& manifest);
/// Parses and validates a serialised format-1 manifest. `origin` (a file name) prefixes error
/// messages.
Result<Manifest> parse_manifest(std::string_view bytes, std::string_view origin);

/// A typed, densely packed array read from a stream: shape = {steps, per-step shape...}.
struct Array {
  DType dtype = DType::kUInt8;
  std::vector<int64_t> shape;
  std::vector<uint8_t> bytes;

  int64_t elements() const;
  /// The values as float32: float16 and float64 converted, integer types times `scale` (e.g. a
  /// uint16 depth stream's attrs.depth_scale, metres per unit).
  std::vector<float> to_float32(double scale = 1.0) const;
  template <class T>
  std::span<const T> as() const {
    return {reinterpret_cast<const T*>(bytes.data()), bytes.size() / sizeof(T)};
  }
  template <class T>
  std::span<T> as_mutable() {
    return {reinterpret_cast<T*>(bytes.data()), bytes.size() / sizeof(T)};
  }
};

/// Metres per stored unit of a depth stream: attrs.depth_scale for uint16 depth (when a positive
/// number), else 1 (float depth is in metres).
double depth_metres_per_unit(const StreamSpec& spec);

/// The committed version numbers that can be opened, ascending.
std::vector<int64_t> list_versions(const std::filesystem::path& dataset);

/// How a dataset's versions are stored, for `pmp inspect` and `pmp bench scale`.
struct StorageInfo {
  int format_version = 0;  ///< 1 (versions/), 2 (log/ + checkpoints/), 0 if none
  int64_t latest_version = 0;
  int64_t checkpoint_version = 0;  ///< newest checkpoint (format 2); 0 if none
  int64_t tail_records = 0;        ///< log records after it: what an open replays
  uint64_t tail_bytes = 0;
  uint64_t checkpoint_bytes = 0;
  uint64_t index_bytes = 0;  ///< all manifests, log records and checkpoints on disk
};
StorageInfo storage_info(const std::filesystem::path& dataset);
/// Checks every index file on disk (format 1 manifests, log records, checkpoints), including
/// those an open does not read; each problem goes to `problem`. Returns the problem count.
int64_t verify_index(const std::filesystem::path& dataset,
                     const std::function<void(const std::string&)>& problem);

struct OpenOptions {
  int64_t version = -1;            ///< -1: the latest committed version
  size_t cache_bytes = 64u << 20;  ///< decoded-block cache; 0 disables it
};

/// One stored chunk: the blocks of the streams that share a step range of one episode.
struct ChunkView {
  int64_t episode = 0;
  int64_t begin = 0, end = 0;                                   ///< steps
  std::vector<std::pair<std::string, const BlockRef*>> blocks;  ///< (stream, block)
};

/// Read-only view of one committed version. Thread-safe: any number of threads may read at
/// once. Data files are immutable, so a Dataset keeps reading its version while writers
/// commit newer ones.
class Dataset {
 public:
  static Result<std::shared_ptr<Dataset>> open(const std::filesystem::path& path,
                                               OpenOptions options = {});
  ~Dataset();
  Dataset(const Dataset&) = delete;
  Dataset& operator=(const Dataset&) = delete;

  const std::filesystem::path& path() const;
  const Manifest& manifest() const;
  int64_t version() const { return manifest().version; }
  /// Episodes, decoded on first access (key and step count are free).
  const EpisodeTable& episodes() const { return manifest().episodes; }
  int64_t total_steps() const;
  /// Declaration of a stream, or nullptr.
  const StreamSpec* stream(std::string_view name) const;
  /// Camera names: union over episodes' intrinsics and "<kind>/<camera>" stream names.
  std::vector<std::string> cameras() const;

  /// Reads steps [begin, end) of `stream` of episode `episode` into `out`, which must hold
  /// exactly (end - begin) * step_bytes bytes. Touches only the blocks that hold the range.
  Status read(int64_t episode, std::string_view stream, int64_t begin, int64_t end, void* out,
              size_t out_bytes) const;
  /// Same, into a new Array of shape {end - begin, per-step shape...}.
  Result<Array> read_array(int64_t episode, std::string_view stream, int64_t begin,
                           int64_t end) const;
  /// The whole stream of an episode.
  Result<Array> read_array(int64_t episode, std::string_view stream) const;

  /// Stored chunks ordered by (data file, offset): the order to stream the dataset in.
  std::vector<ChunkView> chunks_in_storage_order() const;

  /// Reads, checksums and decodes every block of this version, chunk by chunk in storage
  /// order. Each problem found is passed to `problem` (message naming episode, stream, chunk and
  /// file); `progress(chunks_done, chunks_total)` after each chunk. Returns the problem count.
  int64_t verify(const std::function<void(const std::string&)>& problem,
                 const std::function<void(size_t, size_t)>& progress = {}) const;

 private:
  struct Impl;
  explicit Dataset(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

/// "episode <index> ('<key>')": how messages name an episode.
std::string episode_label(int64_t index, std::string_view key);
std::string episode_label(const EpisodeInfo& episode);
/// "dataset <path>: episode <index> ('<key>')", the context that starts a message about one
/// episode of a dataset. The path form serves code that holds a path, not an open Dataset.
std::string episode_context(const std::filesystem::path& dataset, int64_t index,
                            std::string_view key);
std::string episode_context(const Dataset& dataset, const EpisodeInfo& episode);

struct WriterOptions {
  uint64_t chunk_bytes = 8u << 20;        ///< target raw bytes per chunk (all streams)
  uint64_t data_file_bytes = 1ull << 30;  ///< a new data file starts past this size
  int commit_every_episodes = 1;          ///< auto-commit after this many finished episodes
  /// Also auto-commit once this many seconds passed since the last commit (0: off).
  double commit_every_seconds = 0;
  /// At least this many newest versions stay openable; older manifests, log records and
  /// checkpoints are pruned.
  int keep_versions = 16;
  /// Format 2: a checkpoint folds the log once this many commits or this many log bytes
  /// accumulated since the last one, so an open replays a bounded tail.
  int checkpoint_every_commits = 512;
  uint64_t checkpoint_every_bytes = 4u << 20;
  /// 2 (log + checkpoints), or 1 to write the old layout (one whole manifest per commit;
  /// only for datasets that are format 1, benchmarks and compatibility fixtures). Opening a
  /// format-1 dataset with 2 upgrades it first.
  int format_version = kFormatVersion;
  std::string writer = "pmp";  ///< recorded in each commit
};

class DatasetWriter;

/// Writes the streams of one episode (new, or new streams of an existing one). Data is
/// appended per stream in step order; any number of steps per call. Chunks are flushed once
/// every stream has reached the chunk's end, so memory stays bounded by about one chunk when
/// streams are appended in step lockstep. Any number of episode writers may be open at once,
/// each used by one thread at a time: blocks are compressed in the calling thread and only
/// appended to the data file under the dataset writer's lock, so converters can run in
/// parallel. Episode indices are assigned in the order finish() is called.
class EpisodeWriter {
 public:
  ~EpisodeWriter();  ///< without finish(), the episode is abandoned (its blocks are orphans)

  /// Appends whole steps: `bytes` must be a multiple of the stream's step bytes.
  Status append(std::string_view stream, const void* data, size_t bytes);
  template <class T>
  Status append(std::string_view stream, std::span<const T> values) {
    return append(stream, values.data(), values.size_bytes());
  }
  /// Language segments and metadata may be set until finish() (new episodes only).
  void set_language(std::vector<LanguageSegment> segments);
  void set_metadata(nlohmann::json metadata);
  void set_camera(const std::string& name, const Intrinsics& intrinsics);
  /// Flushes what is buffered and hands the episode to the writer for the next commit. Fails
  /// if streams have different step counts or language segments leave [0, num_steps).
  Status finish();

  struct Impl;  ///< opaque; defined in writer.cpp

 private:
  friend class DatasetWriter;
  explicit EpisodeWriter(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

/// The one writer of a dataset directory (holds LOCK). Creates the dataset if absent. Commits
/// are atomic: data files are fsynced, then the manifest is written to a temporary name,
/// fsynced and renamed, then the directory is fsynced.
class DatasetWriter {
 public:
  static Result<std::unique_ptr<DatasetWriter>> open(const std::filesystem::path& path,
                                                     WriterOptions options = {});
  ~DatasetWriter();  ///< commits pending episodes; errors are lost, so call close() instead

  /// The manifest as it will be committed next (committed state plus finished episodes).
  /// Not synchronised: call it only while no episode writer of this dataset is in use.
  /// References into its episodes are valid until the next commit.
  const Manifest& manifest() const;
  /// True if an episode with this key is committed or finished (a resumed job skips it).
  bool has_episode(std::string_view key) const;

  /// Declares a stream, or checks an existing declaration matches in dtype and shape.
  Status declare_stream(const StreamSpec& spec);
  /// Starts a new episode holding the given (declared) streams. Fails if the key is committed,
  /// finished or open in another episode writer.
  Result<std::unique_ptr<EpisodeWriter>> begin_episode(const std::string& key,
                                                       const std::vector<std::string>& streams);
  /// Adds new (declared) streams to an existing episode; their step count must match it.
  Result<std::unique_ptr<EpisodeWriter>> extend_episode(int64_t episode,
                                                        const std::vector<std::string>& streams);
  void set_attrs(nlohmann::json attrs);

  /// Commits everything finished since the last commit as a new version. No-op if nothing
  /// changed.
  Status commit();
  /// Commits and releases the lock.
  Status close();

  struct Impl;  ///< opaque; defined in writer.cpp

 private:
  friend class EpisodeWriter;
  explicit DatasetWriter(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

/// Removes what an interrupted writer left (temporary manifests, data files no manifest
/// references) and moves an unreadable newest manifest aside so the previous version opens.
/// Each action taken is passed to `action`. Takes the writer lock.
Status repair_dataset(const std::filesystem::path& path,
                      const std::function<void(const std::string&)>& action);

struct MergeReport {
  int64_t episodes = 0;
  int64_t files_linked = 0;  ///< data files hard-linked (no bytes copied)
  int64_t files_copied = 0;  ///< data files copied (inputs on another file system)
  uint64_t bytes = 0;        ///< size of all data files of the merged dataset
  /// Things the user should know, e.g. stored normalisers dropped (recompute with
  /// `pmp preprocess DATASET stats`).
  std::vector<std::string> notes;
};

/// Joins datasets (e.g. the shards of one `pmp ingest --shard i/N` job) into a new dataset at
/// `out`, without decoding or re-encoding any block: the inputs' data files are hard-linked
/// into out/data (copied where a link is impossible) and block references renumbered. Episodes
/// keep the order of the inputs and of their episodes within each input; stream statistics are
/// merged exactly. Stream declarations must agree in dtype, shape, codec and filter, and
/// episode keys must be unique across inputs. `out` must not exist or be an empty directory.
/// On failure the directory holds no committed version. `progress(files done, files total)`.
Result<MergeReport> merge_datasets(const std::filesystem::path& out,
                                   const std::vector<std::filesystem::path>& inputs,
                                   const std::string& writer = "pmp merge",
                                   const std::function<void(size_t, size_t)>& progress = {});

/// Writes a checkpoint of the latest version (if it has none) and prunes log records and
/// checkpoints no longer needed, so the next open maps one file and replays nothing. Takes the
/// writer lock. Format 1 datasets are upgraded first.
Result<StorageInfo> compact_dataset(const std::filesystem::path& path);

struct UpgradeReport {
  int from_format = 0, to_format = 0;  ///< equal if there was nothing to do
  int64_t version = 0;                 ///< the version now current
  int64_t episodes = 0;
  int64_t manifests_removed = 0;  ///< format-1 manifests replaced by the checkpoint
};
/// Rewrites a format-1 dataset's index into format 2 in place: a checkpoint of its latest
/// version, then the old manifests are removed. Data files are not touched. Takes the writer
/// lock; a crash at any moment leaves a dataset that opens at the same version.
Result<UpgradeReport> upgrade_dataset(const std::filesystem::path& path);

/// Files in the dataset directory that no committed manifest references (left by an
/// interrupted writer). Readers ignore them.
std::vector<std::filesystem::path> uncommitted_files(const std::filesystem::path& path);

}  // namespace pmp::formats
