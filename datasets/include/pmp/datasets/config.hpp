// Configuration of the streaming training reader (datasets/include/pmp/datasets/loader.hpp).
// A LoaderConfig is a plain struct with defaults; it round-trips through JSON so that the
// trainer's configuration file can carry it ("loader": {...}).
#pragma once

#include <array>
#include <cstdint>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "pmp/core/geometry.hpp"
#include "pmp/core/status.hpp"

namespace pmp::datasets {

/// How the samples of an epoch are ordered before sharding.
enum class ShuffleMode {
  kNone,  ///< storage order: chunk by chunk, steps ascending
  /// Chunks shuffled, then samples shuffled inside windows of at most shuffle_chunks
  /// consecutive chunks (I/O-friendly: a chunk is decoded about once per epoch).
  kChunkBuffer,
  kFullRandom,  ///< a uniformly random permutation of all samples
};

/// Affine normalisation of a float key with the dataset's stored statistics
/// (attrs.normalizers, written by `pmp preprocess stats`). kBox is the point maps' workspace
/// normalisation (LoaderConfig::workspace): min-max to [-1, 1] with given bounds, then clamped;
/// it is not a `normalize` value.
enum class NormMode { kNone, kMinMax, kMeanStd, kBox };

/// True for the point-map keys "pointmap/<cam>" (not "pointmap_valid/<cam>"), the keys
/// LoaderConfig::workspace normalises.
inline bool is_pointmap_key(std::string_view key) { return key.starts_with("pointmap/"); }

/// Where pointmap/<cam> and pointmap_valid/<cam> keys come from.
enum class PointmapSource {
  kAuto,      ///< the stored stream if the dataset declares it, else computed from depth
  kStored,    ///< the stored stream; a dataset without it is an error
  kOnTheFly,  ///< always computed from depth/<cam>, extrinsics/<cam> and the intrinsics
};

/// Which episodes of the selection (after `episodes` and `metadata_filter`) are read.
enum class SplitPart { kAll, kTrain, kVal };

/// Per-sample augmentation. Every random choice derives from (seed, epoch, sample), never
/// from the worker that assembles the sample.
struct AugmentConfig {
  /// Random shift (pad by p pixels with edge replication, crop back to H x W at a random
  /// offset in [0, 2p]^2), by camera name; "*" applies to every camera not listed. 0 or
  /// absent: no shift. The same offset moves every image key of one camera (rgb/<cam>,
  /// pointmap/<cam>, pointmap_valid/<cam>, depth/<cam>) and every history step of a sample,
  /// so RGB and points stay pixel-aligned.
  std::map<std::string, int> shift_pad;
  /// Colour jitter of rgb/<cam>: factors drawn uniformly from [1 - x, 1 + x] per sample and
  /// camera. Brightness scales values, contrast scales around the image's mean grey,
  /// saturation blends each pixel with its grey. 0: off.
  float brightness = 0, contrast = 0, saturation = 0;
  /// Standard deviation of Gaussian noise added to valid points of pointmap/<cam>, metres
  /// (a point is valid unless it is exactly (0, 0, 0), which is how pmp writes invalid
  /// points). 0: off.
  float point_noise_std = 0;

  /// Shift padding for `camera`, pixels (0: none).
  int pad_for(const std::string& camera) const;
  bool enabled() const;
};

/// One key of a sample: a stream read at step offsets relative to the sample's step.
struct KeyConfig {
  std::string stream;            ///< e.g. "rgb/static", "actions"
  std::vector<int64_t> offsets;  ///< steps; e.g. {0} (current), {-1, 0} (history 2), {0..9}
};

/// Everything the reader needs besides the dataset. Defaults follow the paper's CALVIN setup:
/// observation history 1, action chunk 10.
struct LoaderConfig {
  /// Observation streams, read at offsets {-(history - 1), ..., 0}.
  std::vector<std::string> observations = {"rgb/static", "pointmap/static", "rgb/gripper",
                                           "pointmap/gripper", "state"};
  int history = 1;                 ///< observation steps per sample, >= 1
  std::string action = "actions";  ///< action stream; empty: none
  int action_chunk = 10;           ///< future actions per sample, offsets {0, ..., H - 1}
  /// The first N action dimensions are returned relative to the first N dimensions of the
  /// "state" key at the sample's step (offset 0): a[t + k] - s[t], e.g. 7 for joint targets
  /// relative to the measured joints, the gripper (dimension 7) left absolute. A policy adds
  /// the state back at inference. Normalisation of the action then uses the statistics of
  /// these relative values over every episode of the dataset (computed when the reader
  /// starts), not the stored ones. 0: absolute actions.
  int relative_actions = 0;
  /// Per-key step offsets replacing the defaults above (a key listed here only is added).
  std::map<std::string, std::vector<int64_t>> offsets;
  /// Normalisation per key (float keys only); keys not listed are returned as stored.
  std::map<std::string, NormMode> normalize;

  int batch_size = 128;               ///< samples per batch (the last batch may be smaller)
  bool drop_last = false;             ///< drop the last, partial batch of each epoch
  int workers = 2;                    ///< worker threads assembling batches, >= 1
  int prefetch_batches = 4;           ///< batches assembled ahead of the consumer, >= 1
  int64_t cache_bytes = 256ll << 20;  ///< bound on decoded chunk data held by the cache, bytes

  ShuffleMode shuffle = ShuffleMode::kChunkBuffer;
  /// Chunks per shuffle window (kChunkBuffer). 0: sized by the loader, as many as hold
  /// 2 x batch_size chunks within half of cache_bytes (at least 4), so that a batch of 64
  /// draws from ~50 distinct chunks (episodes, for episodes of one chunk) instead of ~5.
  int shuffle_chunks = 4;
  uint64_t seed = 0;   ///< order and augmentation seed
  int64_t epochs = 0;  ///< next() ends after this many epochs; 0: never ends

  int world_size = 1, rank = 0;  ///< data-parallel shard: rank in [0, world_size)

  /// Episode subset: indices and/or keys; both empty: every episode.
  std::vector<int64_t> episode_indices;
  std::vector<std::string> episode_keys;
  /// Metadata filter: {field: value} keeps episodes whose metadata[field] equals value, or
  /// is one of the values when value is an array (e.g. {"success": true}).
  nlohmann::json metadata_filter = nlohmann::json::object();
  /// Train/validation split by episode: a seeded shuffle of the selected episodes puts
  /// max(1, round(val_fraction * n)) of them (when val_fraction > 0) in "val".
  double val_fraction = 0;
  uint64_t split_seed = 0;
  SplitPart split = SplitPart::kAll;

  /// Sample only steps that a language segment covers (as CALVIN's language training does).
  bool language_only = false;
  /// Attach each sample's instruction (text, task, embedding if stored) to the batch.
  bool language = true;
  /// If false, only steps whose every window fits inside the episode are samples (no pads).
  bool pad_windows = true;

  PointmapSource pointmaps = PointmapSource::kAuto;
  float min_depth = 0;  ///< metres; on-the-fly point maps mask z < min_depth
  float max_depth = std::numeric_limits<float>::infinity();  ///< metres; and z > max_depth
  /// If set, every pointmap/<cam> key is mapped from this box to [-1, 1] per axis and clamped
  /// there (points outside land on its faces): the table-top region the policy acts in gets the
  /// network's input range instead of the far floor and walls. Replaces `normalize` for them.
  std::optional<Box3> workspace;

  AugmentConfig augment;

  /// Keys delivered as zeros (after normalisation): an entry is a key ("rgb/front") or, ending
  /// in '/', every key it begins ("rgb/"). A policy trained so has seen no information in
  /// them: the control for `pmp eval --ablate`, and sensor-dropout baselines. Each entry must
  /// match a key the loader reads.
  std::vector<std::string> blank;

  /// The keys of a sample, in a fixed order: observations, then the action, then keys only
  /// named in `offsets`. Offsets are sorted ascending.
  std::vector<KeyConfig> keys() const;
  /// Checks ranges and consistency that do not depend on a dataset. Errors name the key.
  pmp::Status validate() const;

  /// Every field, under the names from_json reads.
  nlohmann::json to_json() const;
  /// Reads the fields present (others keep their defaults) and validates. Unknown fields and
  /// fields of the wrong type are errors naming the field, e.g. "loader config: 'batch_size'
  /// must be an integer >= 1, got "x"".
  static pmp::Result<LoaderConfig> from_json(const nlohmann::json& json);
};

}  // namespace pmp::datasets
