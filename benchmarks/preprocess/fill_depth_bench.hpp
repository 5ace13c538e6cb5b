// The depth repair benchmark behind `pmp bench fill-depth`: milliseconds per frame and RMSE
// against ground truth of the colour-guided Laplacian fill (CHOLMOD) and the nearest-valid-pixel
// baseline, on synthetic RGB-D frames with simulated sensor dropout (3-8 % of the pixels, at
// depth edges and in blobs).
#pragma once

#include <cstdint>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

#include "pmp/core/status.hpp"

namespace pmp::bench {

struct FillDepthBenchOptions {
  /// Frame sizes (height, width), pixels.
  std::vector<std::pair<int, int>> sizes = {{200, 200}, {480, 640}};
  int frames = 4;               ///< distinct synthetic frames per size
  int repeats = 3;              ///< timed runs per frame; the median over all runs is reported
  double hole_fraction = 0.05;  ///< target fraction of pixels punched out
  uint64_t seed = 1;
  std::function<void(const std::string&)> progress;  ///< one line per finished case
};

struct FillDepthBenchRow {
  std::string method;  ///< "laplacian-guided" (CHOLMOD, RGB weights) or "nearest"
  int height = 0, width = 0;
  double hole_percent = 0;     ///< punched pixels (the ones scored), % of the frame
  double invalid_percent = 0;  ///< every invalid input pixel (punched plus e.g. out of range), %
  double median_ms = 0;        ///< per frame
  double min_ms = 0;
  double rmse_m = 0;  ///< over the punched pixels, metres
};

struct FillDepthBenchReport {
  std::vector<FillDepthBenchRow> rows;
  nlohmann::json to_json() const;
  std::string table() const;
};

pmp::Result<FillDepthBenchReport> run_fill_depth_bench(const FillDepthBenchOptions& options);

}  // namespace pmp::bench
