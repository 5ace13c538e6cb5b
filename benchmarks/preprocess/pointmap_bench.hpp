// The point-map benchmark behind `pmp bench pointmap`: unproject + mask + transform of one
// frame set (3 cameras) at 128x128 and at 480x640, against a memcpy of the output bytes
// (points float32 [H,W,3] + valid uint8 [H,W] per camera) measured in the same run.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

namespace pmp::bench {

struct PointmapBenchOptions {
  int cameras = 3;
  std::vector<std::pair<int, int>> sizes = {{128, 128}, {640, 480}};  ///< (width, height)
  int repeats = 0;            ///< timed repetitions per case; 0: enough for ~0.3 s per case
  double target_ratio = 2.0;  ///< pass when pointmap time <= target_ratio * memcpy time
};

struct PointmapBenchCase {
  int width = 0, height = 0, cameras = 0;
  int repeats = 0;
  double output_bytes = 0;  ///< per frame set
  double pointmap_ms = 0;   ///< median per frame set
  double memcpy_ms = 0;     ///< median per frame set
  double valid_fraction = 0;
  double ratio() const { return memcpy_ms > 0 ? pointmap_ms / memcpy_ms : 0; }
};

struct PointmapBenchReport {
  double target_ratio = 2.0;
  std::vector<PointmapBenchCase> cases;
  bool passed() const;
  nlohmann::json to_json() const;
  std::string table() const;
};

PointmapBenchReport run_pointmap_bench(const PointmapBenchOptions& options = {});

}  // namespace pmp::bench
