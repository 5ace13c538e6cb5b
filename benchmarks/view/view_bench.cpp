#include "view/view_bench.hpp"

#include <httplib.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <thread>

#include "bench_util.hpp"
#include "pmp/core/random.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/formats/synthetic.hpp"
#include "pmp/view/server.hpp"

namespace pmp::bench {

namespace {

using Clock = std::chrono::steady_clock;

double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, size_t(q * double(v.size() - 1) + 0.5))];
}

/// A request kind: its URL for a random (episode, step), and the in-process decode of the
/// same stream steps, the floor any viewer pays.
struct Kind {
  std::string name;
  std::function<std::string(int64_t episode, int64_t step)> url;
  std::function<void(const formats::Dataset&, int64_t episode, int64_t step)> direct;
};

void must(const formats::Dataset& ds, int64_t e, const std::string& stream, int64_t b,
          int64_t end) {
  auto a = ds.read_array(e, stream, b, end);
  if (!a.ok()) throw std::runtime_error(a.status().message);
}

}  // namespace

bool ViewBenchReport::passed() const {
  for (const auto& c : cases)
    if (c.failures > 0) return false;
  return !cases.empty();
}

nlohmann::ordered_json ViewBenchReport::to_json() const {
  nlohmann::ordered_json j;
  j["dataset"] = options.dir.string();
  j["episodes"] = options.episodes;
  j["steps"] = options.steps;
  j["image"] = std::to_string(options.width) + "x" + std::to_string(options.height);
  j["requests"] = options.requests;
  j["clients"] = options.clients;
  j["hardware_threads"] = hardware_threads;
  for (const auto& c : cases)
    j["cases"].push_back({{"name", c.name},
                          {"direct_ms", c.direct_ms},
                          {"served_ms", c.served_ms},
                          {"served_p99_ms", c.served_p99_ms},
                          {"served_per_s", c.served_per_s},
                          {"concurrent_per_s", c.concurrent_per_s},
                          {"cached_ms", c.cached_ms},
                          {"served_over_direct", c.direct_ms > 0 ? c.served_ms / c.direct_ms : 0},
                          {"bytes", c.bytes},
                          {"failures", c.failures}});
  j["passed"] = passed();
  return j;
}

std::string ViewBenchReport::table() const {
  std::string out;
  char line[256];
  std::snprintf(line, sizeof line,
                "pmp view: %d episodes x %d steps, 2 cameras %dx%d, %d requests per case, "
                "%d hardware threads\n",
                options.episodes, options.steps, options.width, options.height, options.requests,
                hardware_threads);
  out += line;
  std::snprintf(line, sizeof line, "%-30s %9s %9s %9s %8s %10s %9s %9s %8s\n", "request", "direct",
                "served", "p99", "ratio", "req/s", "x clients", "cached", "bytes");
  out += line;
  for (const auto& c : cases) {
    std::snprintf(
        line, sizeof line, "%-30s %7.3fms %7.3fms %7.3fms %7.1fx %10.0f %9.0f %7.3fms %8lld%s\n",
        c.name.c_str(), c.direct_ms, c.served_ms, c.served_p99_ms,
        c.direct_ms > 0 ? c.served_ms / c.direct_ms : 0.0, c.served_per_s, c.concurrent_per_s,
        c.cached_ms, static_cast<long long>(c.bytes), c.failures ? "  FAILURES" : "");
    out += line;
  }
  std::snprintf(line, sizeof line,
                "direct: in-process decode of the same stream steps; served: the HTTP answer "
                "(one client, cache off); x clients: %d connections at once; ratio = served / "
                "direct\n",
                options.clients);
  out += line;
  return out;
}

Result<ViewBenchReport> run_view_bench(const ViewBenchOptions& options) {
  ViewBenchReport report;
  report.options = options;
  report.hardware_threads = static_cast<int>(std::thread::hardware_concurrency());
  auto say = [&](const std::string& s) {
    if (options.progress) options.progress(s);
  };
  // Depth without stored point maps: the viewer unprojects them per request, the costliest
  // thing it does.
  formats::SyntheticOptions so;
  so.episodes = options.episodes;
  so.steps = options.steps;
  so.width = options.width;
  so.height = options.height;
  so.pointmaps = false;
  say("dataset " + options.dir.string());
  if (Status s = formats::write_synthetic_dataset(options.dir, so); !s.ok()) return s;
  auto opened = formats::Dataset::open(options.dir, {.cache_bytes = 0});
  if (!opened.ok()) return opened.status();
  const formats::Dataset& ds = **opened;

  view::ViewOptions vo;
  vo.root = options.dir;
  vo.port = 0;
  vo.cache_bytes = 0;
  auto uncached = view::ViewServer::start(vo);
  if (!uncached.ok()) return uncached.status();
  vo.cache_bytes = 64u << 20;
  auto cached = view::ViewServer::start(vo);
  if (!cached.ok()) return cached.status();

  const std::string base = "/api/ds/0/episode/";
  auto at = [&](int64_t e, const std::string& what) {
    return base + std::to_string(e) + "/" + what;
  };
  const std::vector<Kind> kinds = {
      {"episode list (page of 100)",
       [&](int64_t e, int64_t) {
         return "/api/ds/0/episodes?limit=100&offset=" + std::to_string(e / 100 * 100);
       },
       [](const formats::Dataset& d, int64_t e, int64_t) {
         for (int64_t i = e / 100 * 100;
              i < std::min<int64_t>(e / 100 * 100 + 100, int64_t(d.episodes().size())); ++i)
           (void)d.episodes()[size_t(i)].metadata.size();
       }},
      {"rgb frame (PNG)",
       [&](int64_t e, int64_t s) {
         return at(e, "image?camera=static&kind=rgb&step=" + std::to_string(s));
       },
       [](const formats::Dataset& d, int64_t e, int64_t s) { must(d, e, "rgb/static", s, s + 1); }},
      {"depth frame (turbo PNG)",
       [&](int64_t e, int64_t s) {
         return at(e, "image?camera=static&kind=depth&step=" + std::to_string(s));
       },
       [](const formats::Dataset& d, int64_t e, int64_t s) {
         must(d, e, "depth/static", s, s + 1);
       }},
      {"point map (from depth, PNG)",
       [&](int64_t e, int64_t s) {
         return at(e, "image?camera=static&kind=pointmap&step=" + std::to_string(s));
       },
       [](const formats::Dataset& d, int64_t e, int64_t s) {
         must(d, e, "depth/static", s, s + 1);
         must(d, e, "extrinsics/static", s, s + 1);
       }},
      {"fused cloud (2 cameras)",
       [&](int64_t e, int64_t s) { return at(e, "cloud?step=" + std::to_string(s)); },
       [](const formats::Dataset& d, int64_t e, int64_t s) {
         for (const char* c : {"gripper", "static"}) {
           must(d, e, std::string("depth/") + c, s, s + 1);
           must(d, e, std::string("rgb/") + c, s, s + 1);
           must(d, e, std::string("extrinsics/") + c, s, s + 1);
         }
       }},
      {"plots (actions, state)",
       [&](int64_t e, int64_t) { return at(e, "series?streams=actions,state"); },
       [](const formats::Dataset& d, int64_t e, int64_t) {
         const int64_t n = d.episodes().num_steps(size_t(e));
         must(d, e, "actions", 0, n);
         must(d, e, "state", 0, n);
       }},
  };

  const int64_t episodes = static_cast<int64_t>(ds.episodes().size());
  auto draw = [&](pmp::Rng& rng) {
    const int64_t e = int64_t(rng.next() % uint64_t(episodes));
    const int64_t s = int64_t(rng.next() % uint64_t(ds.episodes().num_steps(size_t(e))));
    return std::pair{e, s};
  };
  for (const Kind& kind : kinds) {
    say(kind.name);
    ViewBenchCase c;
    c.name = kind.name;
    // Direct: the same draws, in-process.
    {
      pmp::Rng rng(options.seed);
      std::vector<double> ms;
      for (int i = 0; i < options.requests; ++i) {
        const auto [e, s] = draw(rng);
        const auto t0 = Clock::now();
        kind.direct(ds, e, s);
        ms.push_back(ms_since(t0));
      }
      c.direct_ms = median(ms);
    }
    // Served, one client.
    {
      pmp::Rng rng(options.seed);
      httplib::Client client("127.0.0.1", (*uncached)->port());
      client.set_keep_alive(true);
      std::vector<double> ms;
      int64_t bytes = 0;
      const auto start = Clock::now();
      for (int i = 0; i < options.requests; ++i) {
        const auto [e, s] = draw(rng);
        const auto t0 = Clock::now();
        auto r = client.Get(kind.url(e, s).c_str());
        ms.push_back(ms_since(t0));
        if (!r || r->status != 200) {
          ++c.failures;
          continue;
        }
        bytes += int64_t(r->body.size());
      }
      const double total = ms_since(start);
      c.served_ms = median(ms);
      c.served_p99_ms = percentile(ms, 0.99);
      c.served_per_s = total > 0 ? 1000.0 * options.requests / total : 0;
      c.bytes = options.requests > 0 ? bytes / options.requests : 0;
    }
    // Served, `clients` connections at once (a tab's parallel fetches, several tabs).
    {
      std::atomic<int> next{0}, failures{0};
      const auto start = Clock::now();
      std::vector<std::thread> threads;
      for (int t = 0; t < options.clients; ++t)
        threads.emplace_back([&, t] {
          httplib::Client client("127.0.0.1", (*uncached)->port());
          client.set_keep_alive(true);  // as browsers do
          pmp::Rng rng(options.seed + 1000 + uint64_t(t));
          while (next.fetch_add(1) < options.requests) {
            const auto [e, s] = draw(rng);
            auto r = client.Get(kind.url(e, s).c_str());
            if (!r || r->status != 200) ++failures;
          }
        });
      for (auto& t : threads) t.join();
      const double total = ms_since(start);
      c.concurrent_per_s = total > 0 ? 1000.0 * options.requests / total : 0;
      c.failures += failures.load();
    }
    // Cached: one URL asked again and again (stepping back and forth over the same frames).
    {
      httplib::Client client("127.0.0.1", (*cached)->port());
      client.set_keep_alive(true);
      const std::string url = kind.url(0, 0);
      (void)client.Get(url.c_str());
      std::vector<double> ms;
      for (int i = 0; i < std::min(options.requests, 100); ++i) {
        const auto t0 = Clock::now();
        auto r = client.Get(url.c_str());
        ms.push_back(ms_since(t0));
        if (!r || r->status != 200) ++c.failures;
      }
      c.cached_ms = median(ms);
    }
    report.cases.push_back(c);
  }
  return report;
}

}  // namespace pmp::bench
