#include "preprocess/pointmap_bench.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <vector>

#include "bench_util.hpp"
#include "pmp/preprocess/pointmap.hpp"

namespace pmp::bench {

namespace {

using Clock = std::chrono::steady_clock;

using bench::median;

/// A tilted plane seen from ~1 m with a sphere-like bump and ~10 % holes (zeros and NaNs), as
/// a depth camera reports it.
std::vector<float> make_depth(int w, int h, int cam) {
  std::vector<float> d(size_t(w) * size_t(h));
  uint64_t s = 0x9E3779B97F4A7C15ull * uint64_t(cam + 1);
  for (int v = 0; v < h; ++v)
    for (int u = 0; u < w; ++u) {
      s = s * 6364136223846793005ull + 1442695040888963407ull;
      const double x = (u - w / 2.0) / w, y = (v - h / 2.0) / h;
      float z = float(0.8 + 0.3 * y + 0.2 * std::exp(-20 * (x * x + y * y)));
      const unsigned r = unsigned(s >> 58);  // 0..63
      if (r < 5) z = 0;
      if (r == 5) z = NAN;
      d[size_t(v) * size_t(w) + size_t(u)] = z;
    }
  return d;
}

}  // namespace

bool PointmapBenchReport::passed() const {
  for (const auto& c : cases)
    if (c.ratio() > target_ratio) return false;
  return true;
}

nlohmann::json PointmapBenchReport::to_json() const {
  char target[96];
  std::snprintf(target, sizeof target, "pointmap time within %.1fx of memcpy of the output bytes",
                target_ratio);
  nlohmann::json j = {{"target", target}, {"target_ratio", target_ratio}, {"passed", passed()}};
  nlohmann::json cs = nlohmann::json::array();
  for (const auto& c : cases)
    cs.push_back({{"width", c.width},
                  {"height", c.height},
                  {"cameras", c.cameras},
                  {"repeats", c.repeats},
                  {"output_bytes", c.output_bytes},
                  {"pointmap_ms", c.pointmap_ms},
                  {"memcpy_ms", c.memcpy_ms},
                  {"ratio", c.ratio()},
                  {"valid_fraction", c.valid_fraction}});
  j["cases"] = cs;
  return j;
}

std::string PointmapBenchReport::table() const {
  std::string out;
  char line[256];
  std::snprintf(line, sizeof line,
                "point maps (unproject + mask + transform), per frame set, median; target: "
                "within %.1fx of memcpy of the output bytes\n",
                target_ratio);
  out += line;
  std::snprintf(line, sizeof line, "  %-18s %10s %12s %12s %8s %8s\n", "case (W x H)", "MiB out",
                "pointmap ms", "memcpy ms", "ratio", "result");
  out += line;
  for (const auto& c : cases) {
    char name[64];
    std::snprintf(name, sizeof name, "%d cams %dx%d", c.cameras, c.width, c.height);
    std::snprintf(line, sizeof line, "  %-18s %10.2f %12.4f %12.4f %7.2fx %8s\n", name,
                  c.output_bytes / (1 << 20), c.pointmap_ms, c.memcpy_ms, c.ratio(),
                  c.ratio() <= target_ratio ? "ok" : "SLOW");
    out += line;
  }
  return out;
}

PointmapBenchReport run_pointmap_bench(const PointmapBenchOptions& options) {
  PointmapBenchReport report;
  report.target_ratio = options.target_ratio;
  for (const auto& [w, h] : options.sizes) {
    const size_t px = size_t(w) * size_t(h);
    std::vector<std::vector<float>> depth;
    std::vector<std::vector<float>> points(size_t(options.cameras), std::vector<float>(3 * px));
    std::vector<std::vector<uint8_t>> valid(size_t(options.cameras), std::vector<uint8_t>(px));
    std::vector<Pose> poses;
    formats::Intrinsics k;
    k.width = w;
    k.height = h;
    k.fx = k.fy = 0.5 * h / std::tan(0.5);
    k.cx = w / 2.0;
    k.cy = h / 2.0;
    preprocess::UnprojectOptions o;
    o.min_depth = 0.1f;
    o.max_depth = 1.5f;
    o.box = Box3{{-1, -1, -1}, {1, 1, 2}};
    for (int c = 0; c < options.cameras; ++c) {
      depth.push_back(make_depth(w, h, c));
      const double a = 0.7 * c;  // a rotation about z and an offset per camera
      poses.push_back({std::cos(a), -std::sin(a), 0, 0.1 * c, std::sin(a), std::cos(a), 0, 0.2, 0,
                       0, 1, 0.5, 0, 0, 0, 1});
    }
    const size_t out_bytes = size_t(options.cameras) * px * (3 * sizeof(float) + 1);
    // memcpy source and destination of the same size, faulted in before timing.
    std::vector<uint8_t> src(out_bytes, 1), dst(out_bytes, 0);

    int64_t valid_count = 0;
    auto run_pointmaps = [&] {
      valid_count = 0;
      for (size_t c = 0; c < size_t(options.cameras); ++c)
        valid_count += preprocess::unproject_depth(depth[c].data(), k, poses[c], o,
                                                   points[c].data(), valid[c].data());
    };
    auto run_memcpy = [&] { std::memcpy(dst.data(), src.data(), out_bytes); };
    auto time_ms = [](auto&& f) {
      const auto t0 = Clock::now();
      f();
      return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
    };
    run_pointmaps();  // warm-up
    run_memcpy();
    int repeats = options.repeats;
    if (repeats <= 0) {
      const double once = std::max(1e-3, time_ms(run_pointmaps));
      repeats = std::clamp(int(300.0 / once), 11, 2001);
    }
    std::vector<double> tp, tm;
    // Interleaved, so both see the same machine state (frequency, other load).
    for (int r = 0; r < repeats; ++r) {
      tp.push_back(time_ms(run_pointmaps));
      tm.push_back(time_ms(run_memcpy));
    }
    PointmapBenchCase bc;
    bc.width = w;
    bc.height = h;
    bc.cameras = options.cameras;
    bc.repeats = repeats;
    bc.output_bytes = double(out_bytes);
    bc.pointmap_ms = median(tp);
    bc.memcpy_ms = median(tm);
    bc.valid_fraction = double(valid_count) / double(px * size_t(options.cameras));
    report.cases.push_back(bc);
  }
  return report;
}

}  // namespace pmp::bench
