#include "preprocess/fill_depth_bench.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <functional>
#include <span>

#include "bench_util.hpp"
#include "pmp/formats/synthetic.hpp"
#include "pmp/preprocess/fill_depth.hpp"

namespace pmp::bench {

namespace {

struct Frame {
  std::vector<float> truth, holed;
  std::vector<uint8_t> rgb, mask;
};

using bench::median;

/// Frames of the synthetic scene at one size, with dropout punched into the ground truth.
std::vector<Frame> make_frames(int height, int width, const FillDepthBenchOptions& options) {
  formats::SyntheticOptions synth;
  synth.height = height;
  synth.width = width;
  synth.steps = std::max(1, options.frames);
  synth.cameras = {"static"};
  synth.pointmaps = false;
  synth.seed = options.seed;
  const auto ep = formats::make_synthetic_episode(synth, 0);
  const auto depth = ep.streams.at("depth/static").as<float>();
  const auto& rgb = ep.streams.at("rgb/static").bytes;
  const size_t n = size_t(height) * size_t(width);
  std::vector<Frame> frames;
  // Spread the frames over the episode so that the scene moves between them.
  const int64_t steps = ep.streams.at("depth/static").shape[0];
  for (int i = 0; i < options.frames; ++i) {
    const size_t t = size_t(int64_t(i) * steps / std::max(1, options.frames));
    Frame f;
    f.truth.assign(depth.begin() + long(t * n), depth.begin() + long((t + 1) * n));
    f.rgb.assign(rgb.begin() + long(3 * t * n), rgb.begin() + long(3 * (t + 1) * n));
    f.holed = f.truth;
    f.mask = preprocess::punch_depth_holes(f.holed, height, width, options.hole_fraction,
                                           options.seed * 1000 + uint64_t(i));
    frames.push_back(std::move(f));
  }
  return frames;
}

}  // namespace

pmp::Result<FillDepthBenchReport> run_fill_depth_bench(const FillDepthBenchOptions& options) {
  using Clock = std::chrono::steady_clock;
  using Fill = std::function<pmp::Result<preprocess::FilledDepth>(const Frame&, int, int)>;
  const std::vector<std::pair<std::string, Fill>> methods = {
      {"laplacian-guided",
       [](const Frame& f, int h, int w) { return preprocess::fill_depth(f.holed, h, w, f.rgb); }},
      {"laplacian-unguided",
       [](const Frame& f, int h, int w) {
         return preprocess::fill_depth(f.holed, h, w, {}, {.use_guide = false});
       }},
      {"nearest",
       [](const Frame& f, int h, int w) { return preprocess::fill_depth_nearest(f.holed, h, w); }},
  };
  FillDepthBenchReport report;
  for (const auto& [height, width] : options.sizes) {
    const auto frames = make_frames(height, width, options);
    const double n = double(height) * double(width);
    double punched = 0, invalid = 0;
    for (const auto& f : frames) {
      punched += double(std::count(f.mask.begin(), f.mask.end(), 1));
      invalid +=
          double(std::count_if(f.holed.begin(), f.holed.end(), [](float d) { return !(d > 0); }));
    }
    const double frames_n = double(std::max<size_t>(1, frames.size()));
    for (const auto& [name, fill] : methods) {
      std::vector<double> ms;
      double squared = 0, count = 0;
      for (const auto& f : frames) {
        for (int r = 0; r < std::max(1, options.repeats); ++r) {
          const auto start = Clock::now();
          auto out = fill(f, height, width);
          ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - start).count());
          if (!out.ok()) return out.status();
          if (r > 0) continue;
          const double rmse = preprocess::masked_rmse(out->depth, f.truth, f.mask);
          const double k = double(std::count(f.mask.begin(), f.mask.end(), 1));
          if (k > 0) {
            squared += rmse * rmse * k;
            count += k;
          }
        }
      }
      FillDepthBenchRow row;
      row.method = name;
      row.height = height;
      row.width = width;
      row.hole_percent = 100.0 * punched / (n * frames_n);
      row.invalid_percent = 100.0 * invalid / (n * frames_n);
      row.median_ms = median(ms);
      row.min_ms = ms.empty() ? 0 : *std::min_element(ms.begin(), ms.end());
      row.rmse_m = count > 0 ? std::sqrt(squared / count) : 0;
      if (options.progress) {
        char line[160];
        std::snprintf(line, sizeof line, "fill-depth %s %dx%d: %.2f ms/frame", name.c_str(), height,
                      width, row.median_ms);
        options.progress(line);
      }
      report.rows.push_back(row);
    }
  }
  return report;
}

nlohmann::json FillDepthBenchReport::to_json() const {
  nlohmann::json out = nlohmann::json::array();
  for (const auto& r : rows)
    out.push_back({{"method", r.method},
                   {"height", r.height},
                   {"width", r.width},
                   {"hole_percent", r.hole_percent},
                   {"invalid_percent", r.invalid_percent},
                   {"median_ms_per_frame", r.median_ms},
                   {"min_ms_per_frame", r.min_ms},
                   {"rmse_m", r.rmse_m}});
  return {{"benchmark", "fill-depth"}, {"rows", out}};
}

std::string FillDepthBenchReport::table() const {
  std::string s =
      "method               size      holes  invalid  ms/frame (median)  min ms  "
      "RMSE (mm)\n";
  for (const auto& r : rows) {
    char line[200];
    std::snprintf(line, sizeof line, "%-20s %4dx%-4d %5.1f%% %7.1f%%  %17.2f  %6.2f  %9.2f\n",
                  r.method.c_str(), r.height, r.width, r.hole_percent, r.invalid_percent,
                  r.median_ms, r.min_ms, 1000.0 * r.rmse_m);
    s += line;
  }
  return s;
}

}  // namespace pmp::bench
