// What a dataset version holds, as one typed record: versions, how its index is stored, streams
// with their stored and raw bytes, cameras and their intrinsics, language, a page of episodes
// and per-channel statistics. `pmp inspect` prints it; to_json() is `pmp inspect --json`.
//
// The record holds only standard types (strings, numbers, vectors, maps, optionals), so it binds
// to other languages as it is. Free-form JSON of the manifest (dataset attrs, stream attrs,
// episode metadata) is kept as compact JSON text.
//
//   auto summary = pmp::formats::summarize(*dataset, {.limit = 0});
//   if (!summary.ok()) return summary.status();
//   for (const auto& s : summary->streams) use(s.name, s.stored_bytes, s.ratio);
#pragma once

#include <cstdint>
#include <map>
#include <nlohmann/json_fwd.hpp>
#include <optional>
#include <string>
#include <vector>

#include "pmp/core/status.hpp"

namespace pmp::formats {

class Dataset;

/// What summarize() lists and how much of the dataset it decodes. The defaults are those of
/// `pmp inspect` (text); `pmp inspect --json` lists every episode (limit 0).
struct SummaryOptions {
  int64_t offset = 0;  ///< first episode of the episode page (0-based index); past the end: empty
  int64_t limit = 50;  ///< episodes in the page; 0: every episode from `offset` on
  /// Cameras and language need each episode decoded, so over a larger dataset they cover an even
  /// sample of this many episodes; 0: every episode.
  int64_t summary_episodes = 10000;
};

/// How the dataset's versions are stored on disk (formats::StorageInfo).
struct StorageSummary {
  int format_version = 0;          ///< 1 (versions/), 2 (log/ + checkpoints/), 0 if none
  int64_t latest_version = 0;      ///< newest committed version on disk
  int64_t checkpoint_version = 0;  ///< newest checkpoint (format 2); 0 if none
  int64_t tail_records = 0;        ///< log records after that checkpoint: what an open replays
  uint64_t tail_bytes = 0;         ///< bytes of those log records
  uint64_t checkpoint_bytes = 0;   ///< bytes of the newest checkpoint
  uint64_t index_bytes = 0;        ///< bytes of all manifests, log records and checkpoints
};

/// One declared stream and the storage of all its blocks in this version (read from the index,
/// no block decoded).
struct StreamSummary {
  std::string name;               ///< e.g. "rgb/static"
  std::string dtype;              ///< element type as dtype_name() writes it, e.g. "float32"
  std::vector<int64_t> shape;     ///< per step (elements per axis); empty for a scalar per step
  std::string codec;              ///< as codec_name() writes it, e.g. "zstd", "png"
  int level = 0;                  ///< zstd level or JPEG quality; meaningless for other codecs
  std::string filter;             ///< as filter_name() writes it, e.g. "none", "shuffle"
  std::string attrs_json = "{}";  ///< the declaration's attrs, compact JSON text
  int64_t episodes = 0;           ///< episodes holding at least one block of the stream
  int64_t blocks = 0;             ///< blocks over all episodes
  uint64_t stored_bytes = 0;      ///< bytes on disk (compressed), summed over its blocks
  uint64_t raw_bytes = 0;         ///< bytes decoded, summed over its blocks
  std::optional<double> ratio;    ///< raw_bytes / stored_bytes; none when nothing is stored
};

/// Pinhole intrinsics of a camera (formats::Intrinsics).
struct IntrinsicsSummary {
  double fx = 0, fy = 0;           ///< focal lengths, pixels
  double cx = 0, cy = 0;           ///< principal point, pixels
  int width = 0, height = 0;       ///< image size, pixels
  std::string distortion_model;    ///< "none", "plumb_bob", ...
  std::vector<double> distortion;  ///< coefficients in OpenCV order
  std::string convention;          ///< camera axes, e.g. "opencv"
};

/// One distinct set of intrinsics and how many of the summarised episodes record it.
struct IntrinsicsVariant {
  int64_t episodes = 0;  ///< summarised episodes with exactly these intrinsics
  IntrinsicsSummary intrinsics;
};

/// A camera: named by an episode's intrinsics or by a "<kind>/<camera>" stream (rgb, depth,
/// pointmap, extrinsics).
struct CameraSummary {
  std::string name;                      ///< e.g. "static"
  std::vector<std::string> streams;      ///< declared streams "<anything>/<name>", in name order
  int64_t episodes_with_intrinsics = 0;  ///< summarised episodes recording intrinsics for it
  bool intrinsics_differ = false;        ///< more than one variant below
  /// Distinct intrinsics in the order first met over the summarised episodes.
  std::vector<IntrinsicsVariant> intrinsics;
};

/// Language annotations totalled over the summarised episodes.
struct LanguageSummary {
  int64_t segments = 0;                  ///< language segments
  std::map<std::string, int64_t> tasks;  ///< task name ("" for none) -> segments
};

/// One language segment of a listed episode (its embedding only by size).
struct SegmentSummary {
  int64_t start = 0;           ///< first step, inclusive
  int64_t end = 0;             ///< exclusive
  std::string text;            ///< the instruction
  std::string task;            ///< task name; "" if none
  int64_t embedding_dims = 0;  ///< floats in its sentence embedding; 0 if none
};

/// One listed episode.
struct EpisodeSummary {
  int64_t index = 0;                 ///< position in the dataset, 0-based
  std::string key;                   ///< the writer's unique id
  int64_t num_steps = 0;             ///< steps
  std::string metadata_json = "{}";  ///< its metadata, compact JSON text
  std::vector<std::string> cameras;  ///< cameras with intrinsics, in name order
  std::vector<std::string> streams;  ///< streams it holds, in name order
  std::vector<SegmentSummary> language;
};

/// Episodes [offset, offset + episodes.size()) of the dataset.
struct EpisodePage {
  int64_t offset = 0;  ///< index of the first listed episode (clamped to the episode count)
  std::vector<EpisodeSummary> episodes;
};

/// Statistics of one channel of a stream over every episode holding it, in the stream's units.
/// With no finite value seen (count 0) the moments are whatever the stored statistics hold.
struct ChannelSummary {
  /// 0-based: the element of a small vector (actions [A]), the last axis of an image or point
  /// map ([H,W,3]), else 0 (StreamStats).
  int64_t channel = 0;
  uint64_t count = 0;        ///< finite values seen
  uint64_t nonfinite = 0;    ///< NaN and inf values, left out of everything else
  double mean = 0, std = 0;  ///< mean and population standard deviation
  double min = 0, max = 0;   ///< exact extremes
  /// Quantiles from the stored sketch (relative error about 1%), clamped to [min, max];
  /// 0 when count is 0.
  double p01 = 0, p50 = 0, p99 = 0;
};

/// The statistics of one stream.
struct StreamStatistics {
  std::string stream;  ///< stream name
  std::vector<ChannelSummary> channels;
};

/// Everything `pmp inspect` shows about one committed version of a dataset.
struct DatasetSummary {
  std::string path;               ///< dataset directory as it was opened
  int64_t version = 0;            ///< the version summarised
  int format_version = 0;         ///< format of its index (1 or 2)
  std::string created_utc;        ///< ISO 8601 time of its commit
  std::string writer;             ///< program that committed it
  std::vector<int64_t> versions;  ///< committed versions that can be opened, ascending
  /// Files no committed version references (left by an interrupted or running writer),
  /// relative to the dataset directory.
  std::vector<std::string> uncommitted_files;
  int64_t episode_count = 0;   ///< episodes in this version
  int64_t total_steps = 0;     ///< steps over all episodes
  uint64_t on_disk_bytes = 0;  ///< bytes of every file under the dataset directory
  StorageSummary storage;
  std::string attrs_json = "{}";       ///< dataset-level attrs, compact JSON text
  std::vector<StreamSummary> streams;  ///< every declared stream, in name order
  /// Episodes the cameras and language below cover: all of them, or an even sample
  /// (SummaryOptions::summary_episodes).
  int64_t summary_episodes = 0;
  std::vector<CameraSummary> cameras;  ///< in name order
  LanguageSummary language;
  EpisodePage episode_page;
  std::vector<StreamStatistics> statistics;  ///< streams with stored statistics, in name order
};

/// Summarises the version `ds` has open. Reads the index and decodes the listed and sampled
/// episodes; no data block is read. Fails with kInvalidArgument for a negative option, or with
/// the error of an episode that cannot be decoded.
Result<DatasetSummary> summarize(const Dataset& ds, const SummaryOptions& options = {});

/// The summary as the JSON object `pmp inspect --json` prints (fields in the order above, byte
/// counts as integers, NaN and inf as null). Ordered, so that the keys keep that order.
nlohmann::ordered_json to_json(const DatasetSummary& summary);

}  // namespace pmp::formats
