// `pmp view PATH`: serves the browser viewer over a dataset, a training run, an evaluation
// output or a folder holding them (view/README.md), until Ctrl-C.
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>

#include <cstdio>
#include <ctime>
#include <nlohmann/json.hpp>
#include <thread>

#include "cli.hpp"
#include "pmp/view/server.hpp"

extern char** environ;

namespace pmp::cli {

namespace {

struct ViewArgs {
  std::string path;
  std::string host = "127.0.0.1";
  int port = 8765;
  std::string token;
  bool open = false;
  bool json = false;
  int threads = 32;
  int max_points = 250000;
  int cache_mb = 64;
};

/// Starts the desktop's browser on `url` (xdg-open); a missing one is a warning, not an error.
void open_browser(const std::string& url) {
  pid_t pid = 0;
  const char* argv[] = {"xdg-open", url.c_str(), nullptr};
  if (posix_spawnp(&pid, "xdg-open", nullptr, nullptr, const_cast<char**>(argv), environ) != 0) {
    std::fprintf(stderr, "pmp view: --open: no xdg-open here; open %s yourself\n", url.c_str());
    return;
  }
  // Reaped in the background: a browser that xdg-open runs in the foreground must not hold
  // up the server.
  std::thread([pid] {
    int status = 0;
    waitpid(pid, &status, 0);
  }).detach();
}

}  // namespace

void register_view(CLI::App& app) {
  auto a = std::make_shared<ViewArgs>();
  auto* sub = app.add_subcommand(
      "view", "Look at a dataset, a training run or an evaluation in the browser");
  sub->add_option("PATH", a->path,
                  "A dataset, a run directory, an eval directory, or a folder holding them "
                  "(e.g. a pmp demo output)")
      ->required();
  sub->add_option("--port", a->port, "TCP port (0: any free port)")
      ->capture_default_str()
      ->check(CLI::Range(0, 65535));
  sub->add_option("--host", a->host, "Address to listen on; anything but loopback needs --token")
      ->capture_default_str();
  sub->add_option("--token", a->token,
                  "Secret every request must carry (printed in the URL); required off loopback");
  sub->add_flag("--open", a->open, "Open the page in the desktop's browser (xdg-open)");
  sub->add_flag("--json", a->json,
                "Print one JSON line {url, port, sources} on stdout once serving");
  sub->add_option("--threads", a->threads, "Connection threads")
      ->capture_default_str()
      ->check(CLI::Range(2, 1024));
  sub->add_option("--max-points", a->max_points, "Most points one 3D cloud request returns")
      ->capture_default_str()
      ->check(CLI::Range(1, 10000000));
  sub->add_option("--cache-mb", a->cache_mb, "Encoded frames kept for repeated requests, MiB")
      ->capture_default_str()
      ->check(CLI::Range(0, 65536));
  sub->footer(
      "Serves a read-only local web page (embedded in pmp; nothing is fetched from the "
      "internet): the episode list with filters, a timeline with language segments, every "
      "camera's RGB, depth, point map and validity mask, the fused point cloud in 3D with "
      "camera frusta, action and state plots, stream facts and verification; loss curves of "
      "runs and success per task and rollout pictures of evaluations. Stop it with Ctrl-C.");
  set_body(sub, [a] {
    // Signals are taken by sigwait below, so every thread the server starts must block them.
    sigset_t signals = block_stop_signals();

    view::ViewOptions options;
    options.root = a->path;
    options.host = a->host;
    options.port = a->port;
    options.token = a->token;
    options.threads = a->threads;
    options.max_points = a->max_points;
    options.cache_bytes = size_t(a->cache_mb) << 20;
    auto server = view::ViewServer::start(options);
    if (!server.ok()) {
      if (server.status().code == StatusCode::kInvalidArgument)
        throw UsageError(server.status().message);
      check(server.status());
    }
    const auto& sources = (*server)->sources();
    if (a->json) {
      nlohmann::json list = nlohmann::json::array();
      for (const auto& s : sources)
        list.push_back(
            {{"id", s.id}, {"kind", view::source_kind_name(s.kind)}, {"path", s.relative}});
      std::printf(
          "%s\n",
          nlohmann::json{{"url", (*server)->url()}, {"port", (*server)->port()}, {"sources", list}}
              .dump()
              .c_str());
    } else {
      std::printf("pmp view: %s\n", (*server)->url().c_str());
      for (const auto& s : sources)
        std::printf("  %-8s %s\n", view::source_kind_name(s.kind), s.relative.c_str());
      std::printf("Serving %zu source%s; Ctrl-C stops.\n", sources.size(),
                  sources.size() == 1 ? "" : "s");
    }
    std::fflush(stdout);
    if (a->open) open_browser((*server)->url());
    // Wait for Ctrl-C / SIGTERM, checking now and then that the server still runs.
    std::thread stopper([&] {
      (*server)->wait();
      kill(getpid(), SIGTERM);  // the listener ended on its own: wake the sigwait below
    });
    int sig = 0;
    sigwait(&signals, &sig);
    (*server)->stop();
    stopper.join();
    std::fprintf(stderr, "pmp view: stopped\n");
    return kExitOk;
  });
}

}  // namespace pmp::cli
