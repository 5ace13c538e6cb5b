// Point-cloud sampling: farthest point sampling (FPS) and k nearest neighbours (KNN), each
// with pmp's own implementation and a PCL reference behind the same interface.
//
// Points are float xyz triples packed row-major, shape [N,3] (N*3 floats), in any unit (pmp
// point maps are metres, world frame). Indices are into that array, 0-based.
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "pmp/core/geometry.hpp"
#include "pmp/core/status.hpp"
#include "pmp/formats/dataset.hpp"

namespace pmp::preprocess {

enum class Backend {
  kPmp,  ///< pmp's own: SIMD, multi-threaded
  kPcl,  ///< the reference: pcl::FarthestPointSampling, pcl::KdTreeFLANN
};

struct SamplingOptions {
  /// pmp backend worker threads. 0: one per hardware thread for large inputs only (FPS from
  /// 262,144 points on 2 threads; a pass over fewer points is too short to share out).
  int threads = 0;
};

/// Farthest point sampling: selects `start_index` first, then repeatedly the point whose
/// Euclidean distance to the nearest already selected point is largest. Returns the
/// indices in selection order, shape [n_samples].
///
/// Deterministic. Ties (equal float distances, as PCL compares them) are broken by the lowest
/// index, in both backends, so they return the same indices. Duplicate points are selected
/// only once all distinct ones are (a selected point is never selected again).
///
/// Errors (kInvalidArgument): `points` not a multiple of 3, n_samples > N, start_index out of
/// range, non-finite coordinates. n_samples == 0 gives an empty result.
pmp::Result<std::vector<int64_t>> farthest_point_sampling(std::span<const float> points,
                                                          int64_t n_samples,
                                                          int64_t start_index = 0,
                                                          Backend backend = Backend::kPmp,
                                                          const SamplingOptions& options = {});

/// k nearest neighbours of each query among `points` (both [.,3]). Returns indices, shape
/// [Q,k] row-major, each row sorted by squared Euclidean distance, ties by lowest index (in
/// both backends). A query that is itself one of the points
/// finds that point first (distance 0).
///
/// k > N is an error (kInvalidArgument), as is k < 1 or N == 0: a caller wanting fewer
/// neighbours clamps k itself, so the output shape is always what was asked for.
pmp::Result<std::vector<int64_t>> knn(std::span<const float> points, std::span<const float> queries,
                                      int64_t k, Backend backend = Backend::kPmp,
                                      const SamplingOptions& options = {});

// ---------------------------------------------------------------------------------------------
// Fused clouds of dataset steps, and the `pmp preprocess pointcloud|patches` operations.

/// Which points of a step make its cloud.
struct CloudSource {
  /// Cameras whose pointmap/<cam> are fused, in this order; empty = every camera with a
  /// pointmap/<cam> stream, sorted by name.
  std::vector<std::string> cameras;
  /// Keep only points inside the box (world frame, metres; compared in float).
  std::optional<Box3> box;
  bool color = false;  ///< also gather rgb/<cam> of each point's pixel
};

/// One step's fused cloud: the valid pixels of each camera's point map (pointmap_valid/<cam>
/// as the mask where the dataset has it, else every finite point), cameras in order, pixels in
/// row-major order, after the box crop.
struct FusedCloud {
  std::vector<float> xyz;    ///< [M,3], world frame
  std::vector<uint8_t> rgb;  ///< [M,3] when CloudSource::color, else empty
  int64_t size() const { return static_cast<int64_t>(xyz.size() / 3); }
};

/// Reads one episode's point maps (float32 or float16) and fuses each step. Errors name the
/// dataset, episode, camera and stream (a missing pointmap/<cam> says to run `pmp preprocess
/// DATASET pointmaps` first).
pmp::Result<std::vector<FusedCloud>> fuse_episode_clouds(const formats::Dataset& dataset,
                                                         const formats::EpisodeInfo& episode,
                                                         const CloudSource& source);
/// The same for one step.
pmp::Result<FusedCloud> fuse_step_cloud(const formats::Dataset& dataset,
                                        const formats::EpisodeInfo& episode, int64_t step,
                                        const CloudSource& source);

/// `n` FPS indices of a cloud of `m` points from index 0, padded when m < n by repeating the
/// selection from its start (selection[i % m]). An empty cloud is an error.
pmp::Result<std::vector<int64_t>> fps_padded(std::span<const float> xyz, int64_t n);

struct PointCloudOptions {
  CloudSource source;
  int64_t points = 1024;  ///< N
  /// Called after each episode: (episodes done, total).
  std::function<void(size_t, size_t)> progress;
};

/// Adds stream `pointcloud`: float32 [N,3] (xyz, world frame, metres) or [N,6] (xyz, then
/// rgb/255) per step, the FPS of the step's fused cloud from its first point (fps_padded).
/// Returns the episodes written.
pmp::Result<int64_t> add_pointcloud_stream(const std::filesystem::path& dataset,
                                           const PointCloudOptions& options);

struct PatchOptions {
  CloudSource source;     ///< colour is ignored
  int64_t centers = 256;  ///< C
  int64_t k = 32;         ///< K
  std::function<void(size_t, size_t)> progress;
};

/// Adds streams `patch_centers` float32 [C,3] (fps_padded of the fused cloud) and `patches`
/// float32 [C,K,3]: each centre's K nearest neighbours in the fused cloud, nearest first, as
/// offsets from the centre (metres). A cloud of fewer than K points repeats its neighbours
/// cyclically. Returns the episodes written.
pmp::Result<int64_t> add_patch_streams(const std::filesystem::path& dataset,
                                       const PatchOptions& options);

namespace detail {
// The PCL reference (sampling_pcl.cpp); arguments already validated.
std::vector<int64_t> fps_pcl(std::span<const float> points, int64_t n_samples, int64_t start_index);
std::vector<int64_t> knn_pcl(std::span<const float> points, std::span<const float> queries,
                             int64_t k);
}  // namespace detail

}  // namespace pmp::preprocess
