// `pmp serve` (the policy server, evaluate/SERVE_PROTOCOL.md) and `pmp bench serve` (its
// loopback overhead, benchmarks/evaluate/serve_bench.hpp).
#include <ATen/Parallel.h>
#include <signal.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>

#include "cli.hpp"
#include "evaluate/serve_bench.hpp"
#include "pmp/evaluate/inference.hpp"
#include "pmp/evaluate/server.hpp"
#include "pmp/train/checkpoint.hpp"
#include "pmp/train/runtime.hpp"
#include "sampling_options.hpp"

namespace pmp::cli {
namespace {

struct ServeArgs {
  std::string checkpoint;
  evaluate::ServerOptions server;
  evaluate::RunnerOptions runner;
  double max_frame_mb = 64;
  int threads = 0;
  std::string device = "cpu";
  std::string port_file;
  bool any_size = false;
  bool quiet = false;
  bool json = false;
};

// Writes `text` to `path` atomically (temporary file, fsync, rename).
void write_atomic(const std::filesystem::path& path, const std::string& text) {
  const auto tmp = path.string() + ".tmp";
  FILE* f = std::fopen(tmp.c_str(), "wb");
  if (!f) throw UserError("cannot write " + tmp);
  const bool ok = std::fwrite(text.data(), 1, text.size(), f) == text.size() &&
                  std::fflush(f) == 0 && ::fsync(fileno(f)) == 0;
  std::fclose(f);
  std::error_code ec;
  if (!ok || (std::filesystem::rename(tmp, path, ec), ec))
    throw UserError("cannot write " + path.string());
}

std::string camera_summary(const evaluate::PolicyMetadata& m) {
  std::string s;
  for (const auto& c : m.cameras) {
    s += (s.empty() ? "" : ", ") + c.name + " " + std::to_string(c.height) + "x" +
         std::to_string(c.width) + " (";
    s += std::string(c.rgb ? "rgb" : "") + (c.rgb && (c.pointmap || c.depth) ? "+" : "") +
         (c.pointmap ? "pointmap" : "") + (c.depth ? "depth" : "") + ")";
  }
  return s.empty() ? "no cameras" : s;
}

void register_serve_command(CLI::App& app) {
  auto* sub = app.add_subcommand("serve", "Serve a trained policy over TCP (robots, simulators)");
  sub->footer(
      "Loads the newest checkpoint of RUN_DIR (or the given .pt file) and answers requests in "
      "the protocol of evaluate/SERVE_PROTOCOL.md: a client sends raw RGB, depth (float32 "
      "metres or uint16 with a scale) with intrinsics and camera pose, the state and the "
      "instruction; the server computes point maps, normalises and encodes language exactly as "
      "training did and replies with the denormalised action chunk {H, A} and timing. Clients: "
      "evaluate/clients/python/pmp_client.py (standard library + NumPy) and the C++ "
      "pmp::evaluate::PolicyClient. Binds 127.0.0.1 unless --host says otherwise. Stops on "
      "SIGINT/SIGTERM after the requests in flight.");
  auto a = std::make_shared<ServeArgs>();
  a->server.port = 7321;
  sub->add_option("--checkpoint", a->checkpoint, "Run directory or checkpoint file")->required();
  sub->add_option("--host", a->server.host, "Address to bind (default 127.0.0.1)");
  sub->add_option("--port", a->server.port, "TCP port; 0 picks a free one (default 7321)");
  sub->add_option("--port-file", a->port_file, "Write the bound port to this file once listening");
  sub->add_option("--token", a->server.token,
                  "Shared secret every request must carry (default: $PMP_SERVE_TOKEN, or none)");
  sub->add_option("--max-clients", a->server.max_clients, "Connections served at once (16)")
      ->check(CLI::Range(1, 1024));
  sub->add_option("--max-frame-mb", a->max_frame_mb, "Largest request accepted, MiB (64)")
      ->check(CLI::Range(0.01, 4096.0));
  sub->add_option("--frame-timeout", a->server.frame_timeout_s,
                  "Seconds a begun request may take to arrive (10)")
      ->check(CLI::Range(0.01, 3600.0));
  sub->add_option("--idle-timeout", a->server.idle_timeout_s,
                  "Close connections idle this many seconds; 0 never (default 0)")
      ->check(CLI::Range(0.0, 1e7));
  sub->add_option("--seed", a->runner.seed,
                  "First DDIM seed of requests without one (then +1 per such request)");
  sub->add_option("--steps", a->runner.sampling_steps, "DDIM steps (default: the policy's)")
      ->check(CLI::Range(0, 1000));
  add_sampling_options(sub, a->runner);
  sub->add_option("--threads", a->threads, "LibTorch threads (default: every hardware thread)")
      ->check(CLI::Range(0, 256));
  sub->add_option("--device", a->device, "cpu, or cuda[:N] with a CUDA LibTorch (default cpu)");
  sub->add_flag("--any-image-size", a->any_size,
                "Accept images of any size (default: the size the policy was trained at)");
  sub->add_flag("--quiet", a->quiet, "Log only errors, not every connection");
  sub->add_flag(
      "--json", a->json,
      "Print {\"host\", \"port\", \"metadata\"} as one JSON line on stdout when listening");
  set_body(sub, [a] {
    // Signals are taken by sigwait below; block them before any thread (LibTorch's pool,
    // the server's) exists so that none of those threads is killed by them.
    sigset_t signals = block_stop_signals();

    if (a->server.token.empty())
      if (const char* t = std::getenv("PMP_SERVE_TOKEN")) a->server.token = t;
    a->server.max_frame_bytes = uint64_t(a->max_frame_mb * 1024 * 1024);
    a->runner.check_image_size = !a->any_size;
    train::set_num_threads(threads_or_cores(a->threads));
    torch::Device device(torch::kCPU);
    try {
      device = torch::Device(a->device);
    } catch (const std::exception&) {
      throw UsageError("--device: expected cpu or cuda[:N], got \"" + a->device + "\"");
    }
    train::LoadedPolicy policy;
    try {
      policy = train::load_policy(a->checkpoint, device);
    } catch (const std::exception& e) {
      throw UserError(e.what());
    }
    std::unique_ptr<evaluate::PolicyRunner> runner;
    try {
      runner = std::make_unique<evaluate::PolicyRunner>(std::move(policy), a->runner);
    } catch (const std::invalid_argument& e) {
      throw UserError(a->checkpoint + ": " + e.what());
    }
    if (!a->quiet)
      a->server.log = [](const std::string& line) {
        std::fprintf(stderr, "pmp serve: %s\n", line.c_str());
      };
    else
      a->server.log = [](const std::string& line) {
        if (line.find(": open") == std::string::npos &&
            line.find("closed by the client") == std::string::npos)
          std::fprintf(stderr, "pmp serve: %s\n", line.c_str());
      };
    std::unique_ptr<evaluate::PolicyServer> server;
    try {
      server = std::make_unique<evaluate::PolicyServer>(*runner, a->server);
    } catch (const std::exception& e) {
      throw UserError(e.what());
    }
    const auto& m = runner->metadata();
    std::fprintf(stderr,
                 "pmp serve: %s (step %lld): %s policy, %s, chunk %lld x %lld, language %s\n",
                 runner->policy().file.string().c_str(),
                 static_cast<long long>(m.checkpoint.step.value_or(0)), m.variant.c_str(),
                 camera_summary(m).c_str(), static_cast<long long>(m.horizon),
                 static_cast<long long>(m.action_dim), m.language.c_str());
    std::fprintf(stderr, "pmp serve: listening on %s:%u%s (protocol 1, Ctrl-C stops)\n",
                 a->server.host.c_str(), unsigned(server->port()),
                 a->server.token.empty() ? "" : ", token required");
    if (!a->port_file.empty()) write_atomic(a->port_file, std::to_string(server->port()) + "\n");
    if (a->json) {
      std::printf("%s\n", nlohmann::json({{"host", a->server.host},
                                          {"port", server->port()},
                                          {"metadata", m.to_json()}})
                              .dump()
                              .c_str());
      std::fflush(stdout);
    }
    server->start();
    int sig = 0;
    sigwait(&signals, &sig);
    std::fprintf(stderr, "pmp serve: %s, stopping\n", sig == SIGINT ? "SIGINT" : "SIGTERM");
    server->stop();
    const auto s = server->stats();
    std::fprintf(stderr,
                 "pmp serve: %lld connections, %lld requests, %lld chunks, %lld errors, %lld "
                 "refused busy\n",
                 static_cast<long long>(s.connections_total), static_cast<long long>(s.requests),
                 static_cast<long long>(s.actions), static_cast<long long>(s.errors),
                 static_cast<long long>(s.rejected_busy));
    return kExitOk;
  });
}

void register_bench_serve(CLI::App* bench) {
  auto* sub = bench->add_subcommand("serve", "Policy server overhead on loopback");
  sub->footer(
      "Builds a small PMP policy (random weights) for --cameras RGB-D cameras of --size pixels "
      "(default three 128x128), serves it on 127.0.0.1 in this process and times, over --runs "
      "requests each: the in-process call (PolicyRunner::act: point maps, normalisation, "
      "model), the served round trip through the C++ client (uint16 depth + intrinsics + "
      "pose per camera, as a robot sends), the model's own time as the server reports it, and "
      "an empty ping. Overhead = round trip - model time (target < 1 ms), and round trip - "
      "in-process call. Progress goes to stderr.");
  auto o = std::make_shared<bench::ServeBenchOptions>();
  auto json = std::make_shared<bool>(false);
  sub->add_option("--cameras", o->cameras, "RGB-D cameras (default 3)")->check(CLI::Range(1, 16));
  sub->add_option("--size", o->size, "Image height = width, pixels (default 128)")
      ->check(CLI::Range(8, 2048));
  sub->add_option("--runs", o->runs, "Timed requests per measurement (default 100)")
      ->check(CLI::Range(1, 100000));
  sub->add_option("--preset", o->preset,
                  "Policy preset whose encoders and backbone are used (default tiny-pmp)");
  sub->add_option("--threads", o->threads, "LibTorch threads (default 1)")
      ->check(CLI::Range(1, 256));
  sub->add_flag("--json", *json, "Print JSON on stdout instead of the table");
  set_body(sub, [o, json] {
    o->progress = [](const std::string& line) {
      std::fprintf(stderr, "bench: %s\n", line.c_str());
    };
    bench::ServeBenchReport report;
    try {
      report = bench::run_serve_bench(*o);
    } catch (const std::invalid_argument& e) {
      throw UsageError(e.what());
    }
    if (*json)
      std::printf("%s\n", report.to_json().dump(2).c_str());
    else
      std::fputs(report.table().c_str(), stdout);
    std::fflush(stdout);
    return kExitOk;
  });
}

}  // namespace

void register_serve(CLI::App& app) {
  register_serve_command(app);
  register_bench_serve(app.get_subcommand("bench"));
}

}  // namespace pmp::cli
