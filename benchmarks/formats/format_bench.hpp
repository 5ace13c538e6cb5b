// The dataset format benchmark behind `pmp bench format` and pmp_format_gbench: write and read
// throughput and compression ratio of each codec on synthetic RGB, depth and point-map frames,
// against two baselines measured in the same run: memcpy, and zstd's own decompressor on the
// very bytes pmp stored.
//
// Throughputs are in MB/s with MB = 10^6 bytes, always of raw (uncompressed) bytes.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <string_view>
#include <vector>

#include "pmp/core/status.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/formats/types.hpp"

namespace pmp::bench {

/// What the frames of a case hold.
enum class DataKind {
  kRgb,       ///< uint8 [H,W,3]
  kDepth,     ///< float32 [H,W], metres
  kPointmap,  ///< float32 [H,W,3], metres, world frame
};
std::string_view data_kind_name(DataKind kind);
inline constexpr DataKind kAllDataKinds[] = {DataKind::kRgb, DataKind::kDepth, DataKind::kPointmap};

/// One codec configuration under test.
struct CodecCase {
  std::string label;  ///< e.g. "zstd-3+shuffle", "jpeg-q90"
  formats::Codec codec = formats::Codec::kNone;
  int level = 3;  ///< zstd level or JPEG quality
  formats::Filter filter = formats::Filter::kNone;
};

/// The configurations benchmarked for a kind: none, lz4, zstd levels 1 and 3 with and without
/// the shuffle filter (float kinds only: shuffling 1-byte elements is the identity), and png
/// and jpeg for RGB.
std::vector<CodecCase> codec_cases(DataKind kind);

/// Raw frames of one kind, grouped into episodes, cut from synthetic episodes
/// (formats/synthetic.hpp) so that they compress like real camera data.
struct BenchData {
  DataKind kind = DataKind::kRgb;
  int width = 0, height = 0;           ///< pixels
  int64_t frame_bytes = 0;             ///< raw bytes per step
  std::vector<int64_t> episode_steps;  ///< steps of each episode, in order
  std::vector<uint8_t> bytes;          ///< every frame, back to back

  int64_t frames() const { return frame_bytes ? int64_t(bytes.size()) / frame_bytes : 0; }
};

/// One BenchData per entry of `kinds`, each of at least `bytes_per_kind` raw bytes (whole
/// episodes). The synthetic scenes are rendered once and shared between kinds.
///
/// With `sensor_noise`, depth (and the point maps derived from it) is what a depth camera would
/// report: noise of sigma = 1.5 mm * z^2 (z in m), rounded to whole millimetres. Clean ray-cast
/// depth repeats exactly from frame to frame wherever nothing moves, which makes it compress
/// 50-100x and would flatter every codec; real sensor depth does not.
std::vector<BenchData> make_bench_data(const std::vector<DataKind>& kinds, uint64_t bytes_per_kind,
                                       int width, int height, int steps_per_episode, uint64_t seed,
                                       bool sensor_noise = true);

/// The one stream a case writes: "<kind>/bench" with the case's codec.
formats::StreamSpec bench_stream_spec(DataKind kind, const CodecCase& codec, int width, int height);

// --- Building blocks, shared with the Google Benchmark program ---------------------------------

/// Writes `data` as a new dataset at `path` (which must not hold one) through DatasetWriter,
/// one step per append as a recorder does, committing (with fsync) after every episode.
pmp::Status write_bench_dataset(const BenchData& data, const CodecCase& codec,
                                const std::filesystem::path& path);

/// Reads every episode of `stream` whole through Dataset::read into `buffer` (resized as
/// needed). Returns the raw bytes read.
pmp::Result<uint64_t> read_all_episodes(const formats::Dataset& dataset, const std::string& stream,
                                        std::vector<uint8_t>& buffer);

/// A block exactly as stored in a data file.
struct StoredBlock {
  std::vector<uint8_t> bytes;
  uint64_t raw_size = 0;
};

/// The stored bytes of every block of `stream`, read straight from the data files at the
/// offsets the manifest gives (no checksum or decoding).
pmp::Result<std::vector<StoredBlock>> read_stored_blocks(const formats::Dataset& dataset,
                                                         const std::string& stream);

/// Plain single-threaded ZSTD_decompress of every block into `buffer`. Returns raw bytes.
pmp::Result<uint64_t> zstd_decompress_all(const std::vector<StoredBlock>& blocks,
                                          std::vector<uint8_t>& buffer);

/// Raw bytes over stored bytes of `stream`, from the manifest's block sizes.
double compression_ratio(const formats::Manifest& manifest, const std::string& stream);

// --- The whole benchmark ---------------------------------------------------------------------

struct FormatBenchOptions {
  double mib = 64;           ///< raw MiB per case (and the memcpy buffer size)
  double min_seconds = 0.3;  ///< read and baseline timings repeat until at least this long
  int width = 96, height = 96;
  int steps_per_episode = 100;
  uint64_t seed = 1;
  bool sensor_noise = true;        ///< depth and point maps as a depth camera reports them
  double target_ratio = 0.5;       ///< required pmp-read / zstd-decompress speed for depth
  std::filesystem::path work_dir;  ///< datasets go here; empty: a fresh temp directory
  std::function<void(const std::string&)> progress;  ///< one line per stage, if set
};

struct CaseResult {
  DataKind kind = DataKind::kRgb;
  CodecCase codec;
  int64_t episodes = 0, steps = 0;
  uint64_t raw_bytes = 0, stored_bytes = 0;
  double ratio = 0;              ///< raw / stored
  double write_seconds = 0;      ///< DatasetWriter::open .. close, fsyncs included
  double write_MBps = 0;         ///< raw bytes / write_seconds
  double write_cpu_seconds = 0;  ///< CPU time of the same
  double write_cpu_MBps = 0;  ///< raw bytes / write_cpu_seconds: encoding cost without disk waits
  double read_seconds = 0;    ///< timed passes only (one untimed warm-up pass before)
  int read_passes = 0;
  double read_MBps = 0;  ///< raw bytes read / read_seconds
  bool exact = true;     ///< read-back equals the input (always checked; jpeg is lossy)
};

/// zstd's own decompressor on the stored bytes of a zstd depth case.
struct ZstdBaseline {
  std::string label;  ///< the case's codec label
  double zstd_MBps = 0;
  double read_MBps = 0;  ///< pmp's Dataset::read of the same case
  double ratio = 0;      ///< read_MBps / zstd_MBps
  bool pass = false;     ///< ratio >= target
};

struct FormatBenchReport {
  FormatBenchOptions options;
  uint64_t case_bytes = 0;  ///< requested raw bytes per case
  double memcpy_MBps = 0;
  std::vector<CaseResult> cases;
  std::vector<ZstdBaseline> zstd;
  double total_seconds = 0;

  /// Lowest read/zstd ratio over the zstd depth cases.
  double worst_ratio() const;
  bool passed() const;
  nlohmann::ordered_json to_json() const;
  /// The human-readable table printed by `pmp bench format`.
  std::string table() const;
};

/// Runs every case of every kind. Fails with the first error, naming the case.
pmp::Result<FormatBenchReport> run_format_bench(const FormatBenchOptions& options);

}  // namespace pmp::bench
