// Plain records of the pmp dataset format. formats/SPEC.md describes each on disk.
#pragma once

#include <cstddef>
#include <cstdint>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace pmp::formats {

/// Format version this build writes and the newest it reads. Bumped on incompatible change.
inline constexpr int kFormatVersion = 2;
/// Version byte of data files (their layout is unchanged since format 1).
inline constexpr int kDataFormatVersion = 1;

/// Element type of a stream.
enum class DType : uint8_t {
  kUInt8,
  kUInt16,
  kInt16,
  kInt32,
  kInt64,
  kFloat16,  ///< IEEE binary16, stored as its 16-bit pattern
  kFloat32,
  kFloat64,
};

/// Bytes per element (1, 2, 4 or 8; 0 for a value outside the enum).
size_t dtype_size(DType dtype);
/// Name as written in the manifest and in NumPy terms: "uint8", "float32", ...
std::string_view dtype_name(DType dtype);
std::optional<DType> dtype_from_name(std::string_view name);
bool dtype_is_float(DType dtype);

/// Compression of one stream column inside a chunk.
enum class Codec : uint8_t {
  kNone,
  kZstd,
  kLz4,
  kPng,   ///< lossless, per step; uint8 [H,W], [H,W,3], [H,W,4] or uint16 [H,W]
  kJpeg,  ///< lossy, per step; uint8 [H,W] or [H,W,3]; opt-in only
};
std::string_view codec_name(Codec codec);
std::optional<Codec> codec_from_name(std::string_view name);

/// Reversible transform applied before the codec, to make numeric data compress better.
enum class Filter : uint8_t {
  kNone,
  kShuffle,       ///< byte k of every element stored together (helps float data)
  kDelta,         ///< element-wise difference along the flattened column, integer wrap-around
  kDeltaShuffle,  ///< delta, then shuffle
};
std::string_view filter_name(Filter filter);
std::optional<Filter> filter_from_name(std::string_view name);

/// Declaration of a stream: a typed array per step. The name is a path such as "rgb/static",
/// "depth/gripper", "actions". All episodes that hold a stream share its declaration.
struct StreamSpec {
  std::string name;
  DType dtype = DType::kFloat32;
  std::vector<int64_t> shape;  ///< per step, e.g. {H, W, 3}; empty for a scalar per step
  Codec codec = Codec::kZstd;
  int level = 3;  ///< zstd level (1..19), JPEG quality (1..100); ignored otherwise
  Filter filter = Filter::kNone;
  nlohmann::json attrs = nlohmann::json::object();  ///< e.g. {"depth_scale": 0.001, "unit": "m"}

  /// Elements per step (product of shape; 1 for a scalar).
  int64_t step_elements() const;
  /// Bytes per step, uncompressed.
  int64_t step_bytes() const;
};

/// Checks the naming and shape rules of SPEC.md for a declaration ("rgb/<cam>" is uint8
/// [H,W,3], ...). Returns an empty string when the declaration is valid, else the reason.
std::string validate_stream_spec(const StreamSpec& spec);

/// Pinhole camera intrinsics, pixels. `convention` names the camera axes the intrinsics and
/// extrinsics use; pmp stores "opencv" (x right, y down, z forward) after ingest.
struct Intrinsics {
  double fx = 0, fy = 0, cx = 0, cy = 0;  ///< pixels
  int width = 0, height = 0;              ///< pixels
  std::string distortion_model = "none";  ///< "none", "plumb_bob" (OpenCV k1 k2 p1 p2 k3 ...)
  std::vector<double> distortion;         ///< coefficients in OpenCV order
  std::string convention = "opencv";

  bool operator==(const Intrinsics&) const = default;
};

/// The intrinsics as manifests store them: {fx, fy, cx, cy, width, height, distortion_model,
/// distortion, convention}.
nlohmann::json intrinsics_to_json(const Intrinsics& intrinsics);

/// A language annotation over the steps [start, end) of an episode.
struct LanguageSegment {
  int64_t start = 0;             ///< first step, inclusive
  int64_t end = 0;               ///< exclusive
  std::string text;              ///< the instruction, e.g. "open the drawer"
  std::string task;              ///< task name, e.g. "open_drawer"
  std::vector<float> embedding;  ///< optional sentence embedding; empty if none

  bool operator==(const LanguageSegment&) const = default;
};

/// Where one stream's steps [begin, end) of one episode are stored.
struct BlockRef {
  uint32_t file = 0;      ///< index into Manifest::files
  uint64_t offset = 0;    ///< bytes from the start of the data file
  uint64_t size = 0;      ///< stored (compressed) bytes
  uint64_t raw_size = 0;  ///< decoded bytes = (end - begin) * step_bytes
  int64_t begin = 0;      ///< first step, inclusive
  int64_t end = 0;        ///< exclusive
  uint32_t crc32c = 0;    ///< CRC32C of the stored bytes
};

/// One episode as recorded in a manifest.
struct EpisodeInfo {
  int64_t index = 0;  ///< position in the dataset, 0-based
  std::string key;    ///< unique, stable id chosen by the writer (e.g. the source file)
  int64_t num_steps = 0;
  nlohmann::json metadata = nlohmann::json::object();  ///< source, robot, success, ...
  std::map<std::string, Intrinsics> cameras;
  std::vector<LanguageSegment> language;
  /// stream name -> blocks in step order (transparent compare: lookups by string_view)
  std::map<std::string, std::vector<BlockRef>, std::less<>> blocks;

  bool has_stream(std::string_view name) const { return blocks.find(name) != blocks.end(); }
};

}  // namespace pmp::formats
