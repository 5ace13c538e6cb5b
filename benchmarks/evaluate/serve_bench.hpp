// The policy-server benchmark behind `pmp bench serve`: what serving over loopback adds to a
// policy call, for RGB-D cameras sent as a robot sends them (uint16 depth + intrinsics + pose).
// Torch-free header; the implementation (serve_bench.cpp) is built only with PMP_WITH_TORCH.
#pragma once

#include <cstdint>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>

#include "train/policy_bench.hpp"

namespace pmp::bench {

struct ServeBenchOptions {
  int cameras = 3;                  ///< RGB-D cameras
  int size = 128;                   ///< image height = width, pixels
  int runs = 50;                    ///< timed requests per path (after 3 warm-up requests)
  std::string preset = "tiny-pmp";  ///< encoders and backbone of this preset
  int threads = 1;                  ///< LibTorch intra-op threads
  std::function<void(const std::string&)> progress;
};

struct ServeBenchReport {
  ServeBenchOptions options;
  int64_t request_bytes = 0;  ///< one act request on the wire
  TimingStats in_process;     ///< PolicyRunner::act (point maps + normalisation + model)
  TimingStats round_trip;     ///< PolicyClient::act over loopback (request sent -> chunk)
  TimingStats model;          ///< the served requests' model_ms (the model's own time)
  TimingStats overhead;       ///< per request: round trip - model_ms
  TimingStats ping;           ///< an empty request's round trip (transport alone)
  TimingStats prepare;        ///< served requests' prepare_ms (point maps, normalisation)
  TimingStats transport;      ///< per request: round trip - server_ms (socket, wake-ups)
  /// Median round trip - median in-process call: what serving adds to calling in-process.
  double overhead_vs_in_process_ms() const;
  nlohmann::ordered_json to_json() const;
  std::string table() const;
};

/// Builds the preset's policy with `cameras` cameras of `size` pixels (random weights, PMP
/// Cat), serves it in this process on 127.0.0.1 and times the paths, interleaved (one request
/// of each in turn, so that load on the machine affects them alike). Throws
/// std::invalid_argument for an unknown preset.
ServeBenchReport run_serve_bench(const ServeBenchOptions& options);

}  // namespace pmp::bench
