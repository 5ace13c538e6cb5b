// Depth repair: fills the holes of a depth image (0, NaN, inf or out-of-range pixels) from its
// valid neighbours, guided by the RGB image of the same camera, and the `pmp preprocess
// fill-depth` operation that writes depth_filled/<camera> streams.
//
// Method (colorization-style inpainting, after Levin, Lischinski and Weiss 2004, as used for
// NYU Depth v2): with the valid pixels K fixed, the holes U get the depth d that minimises
//
//     E(d) = sum over 4-neighbour pairs (p, q) of w_pq * (d_p - d_q)^2,
//     w_pq = max(min_weight, exp(-|I_p - I_q|^2 / (2 sigma^2)))   (1 without a guide),
//
// with I the RGB guide in 8-bit levels (|.| the Euclidean norm over the 3 channels). Setting
// dE/dd_u = 0 gives, for every hole u, sum_q w_uq (d_u - d_q) = 0: d_u is the weighted mean of
// its neighbours, a discrete harmonic function. In matrix form L_UU d_U = -L_UK d_K, where L is
// the weighted graph Laplacian of the pixel grid; L_UU is symmetric positive definite for every
// connected component of holes that touches a valid pixel, and is solved by a sparse Cholesky
// factorisation (CHOLMOD). Holes that touch no valid pixel at all (e.g. an image with no valid
// depth) stay 0 and are left out of the system. Only holes are variables, so an image with 5 %
// holes is a small system. Colour edges (weak w) stop depth from bleeding across object
// borders, which is where nearest-neighbour filling goes wrong.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <limits>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "pmp/formats/dataset.hpp"
#include "pmp/preprocess/pipeline.hpp"

namespace pmp::preprocess {

struct FillDepthOptions {
  /// A pixel is valid iff it is finite, > 0 and within [min_depth, max_depth] (metres).
  float min_depth = 0.0f;
  float max_depth = std::numeric_limits<float>::infinity();
  /// Scale of the colour weights, in 8-bit levels: neighbours whose RGB differs by about
  /// sigma get weight exp(-1/2). The default sits above sensor noise (a few levels).
  float sigma = 10.0f;
  /// Floor of w_pq: keeps the system well conditioned where a hole is surrounded by strong
  /// colour edges (the depth there still comes from somewhere, only weakly).
  float min_weight = 1e-3f;
  /// Use the RGB guide when one is given; false gives the unweighted Laplacian (w = 1).
  bool use_guide = true;
};

/// A filled depth image and what was done to it.
struct FilledDepth {
  std::vector<float> depth;  ///< [H,W] row-major, metres; valid input pixels copied unchanged
  int64_t holes = 0;         ///< invalid input pixels
  int64_t filled = 0;        ///< holes given a value (the rest, unreachable, are 0)
};

/// True if `d` (metres) is a valid depth under `options`.
inline bool is_valid_depth(float d, const FillDepthOptions& options) {
  return d > 0.0f && d >= options.min_depth && d <= options.max_depth &&
         d < std::numeric_limits<float>::infinity();  // NaN fails every comparison above
}

/// Fills the holes of `depth` ([height, width] float32 metres, row-major) by the colour-guided
/// Laplacian above. `rgb` is the guide, [height, width, 3] uint8 RGB, or empty for none.
/// Errors: sizes that do not match, bad options, or a CHOLMOD failure (out of memory).
pmp::Result<FilledDepth> fill_depth(std::span<const float> depth, int height, int width,
                                    std::span<const uint8_t> rgb = {},
                                    const FillDepthOptions& options = {});

/// Baseline: every hole takes the depth of its nearest valid pixel (Euclidean distance, 5x5
/// chamfer approximation). An image with no valid pixel stays 0. Uses min/max_depth only.
pmp::Result<FilledDepth> fill_depth_nearest(std::span<const float> depth, int height, int width,
                                            const FillDepthOptions& options = {});

/// Simulated sensor dropout, for tests and benchmarks: sets to 0 the valid pixels (> 0, finite)
/// on the far side of depth discontinuities (relative jump > 5 %, as structured-light and
/// stereo sensors lose them), then random elliptical blobs until about `fraction` of all
/// pixels are newly invalid. Deterministic in `seed`. Returns the mask of punched pixels
/// ([H,W], 1 = punched), whose original values are the ground truth.
std::vector<uint8_t> punch_depth_holes(std::span<float> depth, int height, int width,
                                       double fraction, uint64_t seed);

/// Root mean square of (a - b) over the pixels where mask != 0 (NaN if there are none).
double masked_rmse(std::span<const float> a, std::span<const float> b,
                   std::span<const uint8_t> mask);

// ---------------------------------------------------------------------------------------------
// The dataset operation behind `pmp preprocess fill-depth`.

struct FillDepthStreamOptions {
  std::vector<std::string> cameras;  ///< empty: every camera with a depth/<camera> stream
  FillDepthOptions fill;             ///< fill.use_guide = false ignores rgb/<camera>
};

/// Totals over the frames computed, for the summary line.
struct FillDepthTally {
  std::vector<std::string> cameras;  ///< the cameras processed
  int64_t episodes = 0, frames = 0, pixels = 0, holes = 0, filled = 0;
};

/// "depth_filled/<camera>".
std::string filled_depth_stream(const std::string& camera);

/// Checks the dataset's declarations and episodes (no data is read) and returns the output
/// declarations: depth_filled/<camera> float32 [H,W] with attrs {"source": "depth/<camera>",
/// "method": "colour-guided laplacian", "unit": "m"}. Resolves options.cameras when empty.
/// Errors name the dataset, episode, camera and stream: no depth/<camera>; depth that is not
/// float32 or uint16 [H,W]; uint16 without a positive numeric attrs.depth_scale; an
/// rgb/<camera> guide that is not uint8 [H,W,3] of the depth's size; bad options.
pmp::Result<std::vector<formats::StreamSpec>> plan_fill_depth(const formats::Dataset& dataset,
                                                              FillDepthStreamOptions& options);

/// The per-episode computation for add_streams: reads depth/<camera> (uint16 converted to
/// metres by depth_scale) and the guide, fills every frame, and adds the counts to `tally`.
/// Expects options as resolved by plan_fill_depth.
EpisodeFunction make_fill_depth_function(const FillDepthStreamOptions& options,
                                         std::shared_ptr<FillDepthTally> tally);

/// plan_fill_depth, then add_streams (episodes are committed one by one, so an interrupted
/// run resumes; on bad input nothing is written). `progress(done, total)` per episode.
pmp::Result<FillDepthTally> fill_depth_dataset(
    const std::filesystem::path& dataset_path, FillDepthStreamOptions options,
    const std::function<void(size_t, size_t)>& progress = {});

}  // namespace pmp::preprocess
