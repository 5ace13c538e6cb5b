// The sampling benchmark behind `pmp bench sampling`: pmp's farthest point sampling and KNN
// against the PCL reference (preprocess/sampling.hpp) on the same real-looking cloud, in the
// same run, with a check that both select the same points.
#pragma once

#include <cstdint>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pmp/core/status.hpp"

namespace pmp::bench {

struct SamplingBenchOptions {
  int views = 3;                 ///< synthetic cameras fused into the cloud
  int size = 128;                ///< pixels per side of each view: 3 x 128 x 128 = 49,152 points
  int64_t samples = 1024;        ///< FPS output size
  int64_t centers = 256;         ///< KNN queries (FPS centres)
  int64_t k = 32;                ///< neighbours per query
  int runs = 5;                  ///< timings are the median of this many runs
  int threads = 0;               ///< pmp worker threads; 0 = every hardware thread
  double target_fps_ratio = 10;  ///< pmp must be this many times faster than PCL at FPS
  double target_knn_ratio = 1;   ///< and faster than PCL's k-d tree at KNN
  std::function<void(const std::string&)> progress;
};

struct SamplingBenchReport {
  SamplingBenchOptions options;
  int64_t points = 0;  ///< cloud size
  int threads = 0;     ///< hardware threads seen
  double fps_pmp_ms = 0, fps_pcl_ms = 0;
  double knn_pmp_ms = 0, knn_pcl_ms = 0;  ///< build + all queries
  bool fps_identical = false;             ///< same indices in the same order
  bool knn_identical = false;  ///< same neighbour sets for every query (k-th distance ties aside)

  double fps_ratio() const { return fps_pmp_ms > 0 ? fps_pcl_ms / fps_pmp_ms : 0; }
  double knn_ratio() const { return knn_pmp_ms > 0 ? knn_pcl_ms / knn_pmp_ms : 0; }
  /// Both selections identical and both ratios on target.
  bool passed() const;
  nlohmann::ordered_json to_json() const;
  std::string table() const;
};

/// The cloud: every valid point-map point of step 0 of a synthetic episode seen by `views`
/// cameras of size x size pixels, topped up from later steps to views*size*size points.
std::vector<float> make_sampling_cloud(int views, int size);

pmp::Result<SamplingBenchReport> run_sampling_bench(const SamplingBenchOptions& options);

}  // namespace pmp::bench
