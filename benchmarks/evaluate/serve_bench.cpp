// `pmp bench serve` (serve_bench.hpp): in-process call vs served round trip on loopback.
#include "evaluate/serve_bench.hpp"

#include <ATen/Parallel.h>

#include <chrono>
#include <cstdio>
#include <random>

#include "pmp/core/time.hpp"
#include "pmp/evaluate/client.hpp"
#include "pmp/evaluate/inference.hpp"
#include "pmp/evaluate/server.hpp"
#include "pmp/train/checkpoint.hpp"
#include "pmp/train/runtime.hpp"

namespace pmp::bench {
namespace {

using Clock = std::chrono::steady_clock;

// Sensor data of `cameras` cameras looking at a bumpy floor, as a robot sends it.
struct Scene {
  std::vector<std::vector<uint8_t>> rgb;
  std::vector<std::vector<uint16_t>> depth;
  std::vector<float> state, embedding;
  evaluate::RawObservation obs;
};

Scene make_scene(const evaluate::PolicyMetadata& m, int size) {
  Scene s;
  std::mt19937 rng(1);
  s.rgb.resize(m.cameras.size());
  s.depth.resize(m.cameras.size());
  for (size_t c = 0; c < m.cameras.size(); ++c) {
    const size_t pixels = size_t(size) * size_t(size);
    s.rgb[c].resize(3 * pixels);
    for (auto& v : s.rgb[c]) v = uint8_t(rng());
    s.depth[c].resize(pixels);
    for (auto& v : s.depth[c]) v = uint16_t(800 + rng() % 400);  // 0.8-1.2 m in millimetres
    auto& cam = s.obs.cameras[m.cameras[c].name];
    cam.rgb = evaluate::ArrayView::of(s.rgb[c].data(), {size, size, 3});
    cam.depth = evaluate::ArrayView::of(s.depth[c].data(), {size, size});
    cam.depth_scale = 0.001f;
    formats::Intrinsics k;
    k.fx = k.fy = size;
    k.cx = k.cy = (size - 1) / 2.0;
    cam.intrinsics = k;
    cam.camera_to_world =
        std::array<double, 16>{1, 0, 0, 0.1 * double(c), 0, -1, 0, 0, 0, 0, -1, 1.2, 0, 0, 0, 1};
  }
  s.state.assign(size_t(m.state_dim), 0.1f);
  if (m.state_dim > 0) s.obs.state = evaluate::ArrayView::of(s.state.data(), {m.state_dim});
  if (m.language == "stored") {
    s.embedding.assign(size_t(m.language_dim), 0.0f);
    s.obs.language_embedding = evaluate::ArrayView::of(s.embedding.data(), {m.language_dim});
  } else if (!m.vocabulary.empty()) {
    s.obs.instruction = m.vocabulary.front();
  } else {
    s.obs.instruction = "pick up the block";
  }
  return s;
}

}  // namespace

double ServeBenchReport::overhead_vs_in_process_ms() const {
  return round_trip.median_ms - in_process.median_ms;
}

nlohmann::ordered_json ServeBenchReport::to_json() const {
  nlohmann::ordered_json j;
  j["cameras"] = options.cameras;
  j["size"] = options.size;
  j["preset"] = options.preset;
  j["threads"] = options.threads;
  j["request_bytes"] = request_bytes;
  j["in_process"] = in_process.to_json();
  j["round_trip"] = round_trip.to_json();
  j["model"] = model.to_json();
  j["overhead"] = overhead.to_json();
  j["ping"] = ping.to_json();
  j["prepare"] = prepare.to_json();
  j["transport"] = transport.to_json();
  j["overhead_vs_in_process_ms"] = overhead_vs_in_process_ms();
  j["target_overhead_ms"] = 1.0;
  j["meets_target"] = overhead.median_ms < 1.0;
  return j;
}

std::string ServeBenchReport::table() const {
  std::string out;
  char line[256];
  std::snprintf(line, sizeof line,
                "pmp serve on loopback: %d RGB-D cameras %dx%d (uint16 depth + K + pose), %s, "
                "%d thread(s), request %.1f KB\n",
                options.cameras, options.size, options.size, options.preset.c_str(),
                options.threads, double(request_bytes) / 1024);
  out += line;
  std::snprintf(line, sizeof line, "%-34s %9s %9s %9s %6s\n", "", "min ms", "median ms", "p99 ms",
                "runs");
  out += line;
  const auto row = [&](const char* name, const TimingStats& t) {
    std::snprintf(line, sizeof line, "%-34s %9.3f %9.3f %9.3f %6d\n", name, t.min_ms, t.median_ms,
                  t.p99_ms, t.runs);
    out += line;
  };
  row("in-process act (baseline)", in_process);
  row("served round trip", round_trip);
  row("  model's own time (server)", model);
  row("  overhead = round trip - model", overhead);
  row("    of which point maps etc. (server)", prepare);
  row("    of which transport (rtt - server)", transport);
  row("ping (empty request)", ping);
  std::snprintf(line, sizeof line,
                "overhead vs in-process call: %+.3f ms median (%.3fx the in-process time); "
                "target < 1 ms overhead: %s\n",
                overhead_vs_in_process_ms(),
                in_process.median_ms > 0 ? round_trip.median_ms / in_process.median_ms : 0.0,
                overhead.median_ms < 1.0 ? "met" : "NOT met");
  out += line;
  return out;
}

ServeBenchReport run_serve_bench(const ServeBenchOptions& o) {
  ServeBenchReport r;
  r.options = o;
  train::set_num_threads(o.threads);
  train::PolicyConfig cfg = train::preset(o.preset);
  if (cfg.variant == train::Variant::kPointNetXyz ||
      cfg.variant == train::Variant::kPointNetColor || cfg.variant == train::Variant::kPointPatch)
    throw std::invalid_argument("bench serve: preset " + o.preset +
                                " is a point-cloud policy; choose an image preset");
  cfg.cameras.clear();
  const std::vector<std::string> names = {"left", "right", "wrist"};
  for (int c = 0; c < o.cameras; ++c)
    cfg.cameras.push_back({c < 3 ? names[size_t(c)] : "cam" + std::to_string(c), o.size, o.size});
  cfg.state_dim = 8;
  if (o.progress)
    o.progress("building " + o.preset + " for " + std::to_string(o.cameras) + " cameras of " +
               std::to_string(o.size) + "x" + std::to_string(o.size));
  torch::manual_seed(0);
  train::LoadedPolicy policy;
  policy.policy = train::Policy(cfg);
  policy.policy->eval();
  policy.loader.observations.clear();
  for (const auto& c : cfg.cameras) {
    policy.loader.observations.push_back("rgb/" + c.name);
    policy.loader.observations.push_back("pointmap/" + c.name);
  }
  policy.loader.observations.push_back("state");
  policy.loader.action_chunk = cfg.horizon;
  policy.loader.max_depth = 2.0f;
  policy.file = "random weights";

  evaluate::PolicyRunner runner(std::move(policy));
  evaluate::PolicyServer server(runner, {});
  server.start();
  evaluate::PolicyClient client({"127.0.0.1", server.port(), "", 120});
  Scene scene = make_scene(runner.metadata(), o.size);
  {
    const auto f = evaluate::wire::encode_act_request(scene.obs, 0, "");
    r.request_bytes = int64_t(evaluate::wire::kPrefixBytes + f.header.size() + f.payload_bytes);
  }
  for (int w = 0; w < 3; ++w) {  // warm-up: allocator, LibTorch kernels, socket buffers
    runner.act(scene.obs, uint64_t(w));
    client.act(scene.obs, uint64_t(w));
    client.ping();
  }
  std::vector<double> local, rtt, model, overhead, ping, prepare, transport;
  for (int i = 0; i < o.runs; ++i) {
    const auto t0 = Clock::now();
    runner.act(scene.obs, uint64_t(i));
    local.push_back(ms_between(t0));
    const auto chunk = client.act(scene.obs, uint64_t(i));
    rtt.push_back(chunk.timing.round_trip_ms);
    model.push_back(chunk.timing.model_ms);
    overhead.push_back(chunk.timing.round_trip_ms - chunk.timing.model_ms);
    prepare.push_back(chunk.timing.prepare_ms);
    transport.push_back(chunk.timing.round_trip_ms - chunk.timing.server_ms);
    ping.push_back(client.ping());
    if (o.progress && (i + 1) % std::max(1, o.runs / 5) == 0)
      o.progress(std::to_string(i + 1) + "/" + std::to_string(o.runs) + " requests");
  }
  server.stop();
  r.in_process = TimingStats::of(local);
  r.round_trip = TimingStats::of(rtt);
  r.model = TimingStats::of(model);
  r.overhead = TimingStats::of(overhead);
  r.ping = TimingStats::of(ping);
  r.prepare = TimingStats::of(prepare);
  r.transport = TimingStats::of(transport);
  return r;
}

}  // namespace pmp::bench
