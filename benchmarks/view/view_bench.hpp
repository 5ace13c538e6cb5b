// The viewer benchmark behind `pmp bench view`: what scrubbing costs through the `pmp view`
// server (HTTP on loopback, decoding, colour-mapping, PNG encoding, point-map computation)
// against decoding the same stream steps in-process, in the same run.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pmp/core/status.hpp"

namespace pmp::bench {

struct ViewBenchOptions {
  std::filesystem::path dir;  ///< the synthetic dataset; reused when it already holds it
  int episodes = 200;
  int steps = 20;               ///< per episode
  int width = 96, height = 96;  ///< pixels, both cameras
  int requests = 300;           ///< per case and client count
  int clients = 8;              ///< concurrent connections in the "concurrent" column
  uint64_t seed = 1;            ///< which random (episode, step) each request asks for
  std::function<void(const std::string&)> progress;
};

/// One kind of request.
struct ViewBenchCase {
  std::string name;      ///< e.g. "rgb frame (PNG)"
  double direct_ms = 0;  ///< median in-process decode of the same stream step(s)
  double served_ms = 0;  ///< median latency, one client, cache off
  double served_p99_ms = 0;
  double served_per_s = 0;      ///< one client, sequential
  double concurrent_per_s = 0;  ///< `clients` connections at once
  double cached_ms = 0;         ///< median latency of a repeated request (cache on)
  int64_t bytes = 0;            ///< mean response size
  int failures = 0;             ///< non-200 answers (must be 0)
};

struct ViewBenchReport {
  ViewBenchOptions options;
  int hardware_threads = 0;
  std::vector<ViewBenchCase> cases;
  bool passed() const;  ///< no failures
  nlohmann::ordered_json to_json() const;
  std::string table() const;
};

Result<ViewBenchReport> run_view_bench(const ViewBenchOptions& options);

}  // namespace pmp::bench
