// Deterministic synthetic RGB-D demonstrations, for the demo, tests and benchmarks (nothing
// is downloaded). A ground plane with coloured moving objects seen by pinhole cameras: depth
// is ray-cast analytically, point maps follow from depth, intrinsics and extrinsics, so every
// stream means what it says.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "pmp/formats/dataset.hpp"

namespace pmp::formats {

struct SyntheticOptions {
  int episodes = 4;
  int steps = 40;               ///< steps per episode (episode i has steps + (i % 3) steps)
  int width = 96, height = 96;  ///< pixels, every camera
  std::vector<std::string> cameras = {"static", "gripper"};
  bool pointmaps = true;  ///< also write pointmap/<cam> and pointmap_valid/<cam>
  uint64_t seed = 0;
};

/// Everything one synthetic episode holds. Streams are shaped {T, per-step shape...}.
struct SyntheticEpisode {
  std::string key;  ///< "synthetic-<seed>-<index>"
  nlohmann::json metadata;
  std::map<std::string, Intrinsics> cameras;
  std::vector<LanguageSegment> language;
  std::map<std::string, Array> streams;
};

/// The stream declarations (names, dtypes, shapes, codecs) synthetic episodes use:
/// rgb/<cam> uint8 [H,W,3] png, depth/<cam> float32 [H,W] zstd+shuffle, extrinsics/<cam>
/// float64 [4,4], pointmap/<cam> float32 [H,W,3], pointmap_valid/<cam> uint8 [H,W],
/// actions float32 [8], state float32 [8], timestamp int64 [] (10 Hz, ns).
std::vector<StreamSpec> synthetic_stream_specs(const SyntheticOptions& options);

/// Episode `index` (0-based); a pure function of (options, index).
SyntheticEpisode make_synthetic_episode(const SyntheticOptions& options, int index);

/// Writes the synthetic episodes that `path` does not hold yet (so an interrupted run resumes)
/// and commits. `progress(done, total)` is called after each episode.
Status write_synthetic_dataset(const std::filesystem::path& path, const SyntheticOptions& options,
                               WriterOptions writer_options = {},
                               const std::function<void(int, int)>& progress = {});

}  // namespace pmp::formats
