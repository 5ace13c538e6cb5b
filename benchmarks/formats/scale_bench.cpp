// `pmp bench scale`: commit and open cost against dataset size (scale_bench.hpp).
#include "formats/scale_bench.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>

#include "bench_util.hpp"
#include "pmp/core/file.hpp"
#include "pmp/core/time.hpp"
#include "pmp/datasets/sampler.hpp"
#include "pmp/formats/dataset.hpp"

namespace pmp::bench {

namespace fs = std::filesystem;

namespace {

using Clock = std::chrono::steady_clock;

/// Four small streams, as a tiny real episode has: actions, state, 8x8 RGB and depth.
std::vector<formats::StreamSpec> tiny_specs() {
  auto make = [](std::string name, formats::DType dtype, std::vector<int64_t> shape,
                 formats::Codec codec) {
    formats::StreamSpec s;
    s.name = std::move(name);
    s.dtype = dtype;
    s.shape = std::move(shape);
    s.codec = codec;
    return s;
  };
  return {make("actions", formats::DType::kFloat32, {7}, formats::Codec::kZstd),
          make("state", formats::DType::kFloat32, {8}, formats::Codec::kZstd),
          make("rgb/static", formats::DType::kUInt8, {8, 8, 3}, formats::Codec::kLz4),
          make("depth/static", formats::DType::kFloat32, {8, 8}, formats::Codec::kLz4)};
}

/// Appends episodes [first, last) of two steps each, with metadata, language and intrinsics.
Status write_tiny(formats::DatasetWriter& w, int64_t first, int64_t last) {
  const auto specs = tiny_specs();
  std::vector<std::string> names;
  for (const auto& s : specs) names.push_back(s.name);
  std::mt19937 rng{uint32_t(first)};
  for (int64_t i = first; i < last; ++i) {
    auto ep = w.begin_episode("episode_" + std::to_string(i), names);
    if (!ep.ok()) return ep.status();
    for (const auto& s : specs) {
      std::vector<uint8_t> bytes(size_t(s.step_bytes() * 2));
      for (auto& b : bytes) b = uint8_t(rng() & 0x0f);
      PMP_RETURN_IF_ERROR((*ep)->append(s.name, bytes.data(), bytes.size()));
    }
    (*ep)->set_metadata({{"source", "bench"}, {"success", i % 3 != 0}});
    (*ep)->set_language({{0, 2, "pick up the red block", "pick_color", {}}});
    (*ep)->set_camera("static", {60, 60, 4, 4, 8, 8, "none", {}, "opencv"});
    PMP_RETURN_IF_ERROR((*ep)->finish());
  }
  return OkStatus();
}

double rss_mib() {
  std::ifstream statm("/proc/self/statm");
  long pages = 0, resident = 0;
  statm >> pages >> resident;
  return double(resident) * double(sysconf(_SC_PAGESIZE)) / (1 << 20);
}

/// A minimal commit: fsync of a data file and its directory, then one small file published
/// atomically (write, fsync, rename, fsync of the directory).
pmp::Result<double> fsync_floor(const fs::path& dir, int runs) {
  fs::create_directories(dir / "data");
  const fs::path data = dir / "data" / "blocks";
  const int fd = ::open(data.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
  if (fd < 0) return pmp::make_error(pmp::StatusCode::kIoError, "cannot create " + data.string());
  const int dir_fd = ::open((dir / "data").c_str(), O_RDONLY | O_DIRECTORY);
  const std::string record(1500, 'x');  // about one episode's log record
  std::vector<double> ms;
  for (int r = 0; r < runs; ++r) {
    const auto t0 = Clock::now();
    if (::write(fd, record.data(), 256) != 256 || ::fsync(fd) != 0 || ::fsync(dir_fd) != 0) break;
    if (!pmp::write_file_atomic(dir / ("record" + std::to_string(r)), record).ok()) break;
    ms.push_back(ms_between(t0));
  }
  ::close(dir_fd);
  ::close(fd);
  return median(ms);
}

pmp::Result<ScalePoint> measure(const fs::path& path, int format, int64_t episodes, int64_t already,
                                const ScaleBenchOptions& o) {
  formats::WriterOptions options;
  options.format_version = format;
  options.writer = "pmp bench scale";
  options.commit_every_episodes = 1 << 30;
  {  // Grow to `episodes - commits` in batches (their cost is not what is measured).
    auto w = formats::DatasetWriter::open(path, options);
    if (!w.ok()) return w.status();
    for (const auto& s : tiny_specs()) PMP_RETURN_IF_ERROR((*w)->declare_stream(s));
    const int64_t target = std::max<int64_t>(already, episodes - o.commits);
    for (int64_t i = already; i < target; i += 2000) {
      PMP_RETURN_IF_ERROR(write_tiny(**w, i, std::min(target, i + 2000)));
      PMP_RETURN_IF_ERROR((*w)->commit());
    }
    PMP_RETURN_IF_ERROR((*w)->close());
  }
  ScalePoint p;
  p.format = format;
  p.episodes = episodes;
  {  // Then single-episode commits, each timed.
    options.commit_every_episodes = 1;
    auto w = formats::DatasetWriter::open(path, options);
    if (!w.ok()) return w.status();
    const int64_t have = int64_t((*w)->manifest().episodes.size());
    std::vector<double> ms;
    for (int64_t i = have; i < episodes; ++i) {
      const auto t0 = Clock::now();
      PMP_RETURN_IF_ERROR(write_tiny(**w, i, i + 1));
      ms.push_back(ms_between(t0));
    }
    PMP_RETURN_IF_ERROR((*w)->close());
    p.commit_ms = median(ms);
    std::sort(ms.begin(), ms.end());
    p.commit_p90_ms = ms.empty() ? 0 : ms[std::min(ms.size() - 1, ms.size() * 9 / 10)];
    double sum = 0;
    for (double v : ms) sum += v;
    p.commit_mean_ms = ms.empty() ? 0 : sum / double(ms.size());
  }
  const double rss_before = rss_mib();
  p.open_ms = median_ms(o.opens, [&] { (void)formats::Dataset::open(path, {.cache_bytes = 0}); });
  {
    auto d = formats::Dataset::open(path, {.cache_bytes = 0});
    if (!d.ok()) return d.status();
    p.open_rss_mib = std::max(0.0, rss_mib() - rss_before);
  }
  p.first_episode_ms = median_ms(o.opens, [&] {
    auto d = formats::Dataset::open(path, {.cache_bytes = 0});
    if (d.ok()) (void)(*d)->episodes()[(*d)->episodes().size() / 2].blocks.size();
  });
  p.sample_index_ms = median_ms(std::max(1, o.opens / 2), [&] {
    auto d = formats::Dataset::open(path, {.cache_bytes = 0});
    if (!d.ok()) return;
    datasets::IndexOptions index;
    index.unit_stream = "actions";
    index.episodes.resize((*d)->episodes().size());
    for (size_t i = 0; i < index.episodes.size(); ++i) index.episodes[i] = int64_t(i);
    (void)datasets::SampleIndex::build(**d, index);
  });
  p.index_bytes = formats::storage_info(path).index_bytes;
  return p;
}

}  // namespace

pmp::Result<ScaleBenchReport> run_scale_bench(const ScaleBenchOptions& o) {
  const bool temporary = o.dir.empty();
  const fs::path root =
      temporary ? fs::temp_directory_path() / ("pmp-bench-scale-" + std::to_string(::getpid()))
                : fs::path(o.dir);
  std::error_code ec;
  fs::remove_all(root, ec);
  fs::create_directories(root, ec);
  ScaleBenchReport report;
  auto say = [&](const std::string& line) {
    if (o.progress) o.progress(line);
  };
  auto floor = fsync_floor(root / "floor", 100);
  if (!floor.ok()) return floor.status();
  report.fsync_floor_ms = *floor;
  say("fsync floor " + std::to_string(report.fsync_floor_ms) + " ms");
  for (int format : {2, 1}) {
    const fs::path path = root / ("format" + std::to_string(format));
    int64_t have = 0;
    ScaleBenchOptions run = o;
    if (format == 1) run.commits = std::max(2, o.commits / 10);  // each rewrites everything
    for (int64_t n : o.sizes) {
      if (format == 1 && n > o.old_layout_max) break;
      say("format " + std::to_string(format) + ": " + std::to_string(n) + " episodes");
      auto p = measure(path, format, n, have, run);
      if (!p.ok()) return p.status();
      report.points.push_back(*p);
      have = n;
    }
  }
  if (o.merge_shards > 0) {
    say("merge: writing " + std::to_string(o.merge_shards) + " shards of " +
        std::to_string(o.merge_shard_episodes) + " episodes");
    std::vector<fs::path> shards;
    for (int k = 0; k < o.merge_shards; ++k) {
      shards.push_back(root / "shards" / ("shard" + std::to_string(k)));
      formats::WriterOptions options;
      options.commit_every_episodes = 1 << 30;
      auto w = formats::DatasetWriter::open(shards.back(), options);
      if (!w.ok()) return w.status();
      for (const auto& s : tiny_specs()) PMP_RETURN_IF_ERROR((*w)->declare_stream(s));
      // Distinct keys across shards: episode numbers continue from shard to shard.
      PMP_RETURN_IF_ERROR(
          write_tiny(**w, k * o.merge_shard_episodes, (k + 1) * o.merge_shard_episodes));
      PMP_RETURN_IF_ERROR((*w)->close());
      auto compacted = formats::compact_dataset(shards.back());
      if (!compacted.ok()) return compacted.status();
    }
    say("merge: merging");
    const auto t0 = Clock::now();
    auto merged = formats::merge_datasets(root / "merged", shards, "pmp bench scale");
    if (!merged.ok()) return merged.status();
    report.merge_ms = ms_between(t0);
    report.merge_shards = o.merge_shards;
    report.merge_episodes = merged->episodes;
    report.merged_open_ms = median_ms(
        o.opens, [&] { (void)formats::Dataset::open(root / "merged", {.cache_bytes = 0}); });
  }
  if (temporary) fs::remove_all(root, ec);
  return report;
}

nlohmann::json ScaleBenchReport::to_json() const {
  nlohmann::json points = nlohmann::json::array();
  for (const auto& p : this->points)
    points.push_back(
        {{"format", p.format},
         {"episodes", p.episodes},
         {"commit_ms", p.commit_ms},
         {"commit_p90_ms", p.commit_p90_ms},
         {"commit_mean_ms", p.commit_mean_ms},
         {"commit_vs_fsync_floor", fsync_floor_ms > 0 ? p.commit_ms / fsync_floor_ms : 0},
         {"open_ms", p.open_ms},
         {"first_episode_ms", p.first_episode_ms},
         {"sample_index_ms", p.sample_index_ms},
         {"open_rss_mib", p.open_rss_mib},
         {"index_bytes", p.index_bytes}});
  return {{"fsync_floor_ms", fsync_floor_ms},
          {"points", points},
          {"merge",
           {{"shards", merge_shards},
            {"episodes", merge_episodes},
            {"merge_ms", merge_ms},
            {"merged_open_ms", merged_open_ms}}}};
}

std::string ScaleBenchReport::table() const {
  std::string out;
  char line[256];
  std::snprintf(line, sizeof line, "fsync floor (minimal commit): %.2f ms\n\n", fsync_floor_ms);
  out += line;
  std::snprintf(line, sizeof line, "%-6s %9s %10s %8s %9s %9s %9s %10s %11s %9s %10s\n", "format",
                "episodes", "commit ms", "p90", "mean", "x floor", "open ms", "+1 ep ms",
                "+index ms", "open MiB", "index MB");
  out += line;
  for (const auto& p : points) {
    std::snprintf(
        line, sizeof line, "%-6d %9lld %10.2f %8.2f %9.2f %9.2f %9.1f %10.1f %11.1f %9.1f %10.1f\n",
        p.format, static_cast<long long>(p.episodes), p.commit_ms, p.commit_p90_ms,
        p.commit_mean_ms, fsync_floor_ms > 0 ? p.commit_ms / fsync_floor_ms : 0, p.open_ms,
        p.first_episode_ms, p.sample_index_ms, p.open_rss_mib, double(p.index_bytes) / 1e6);
    out += line;
  }
  if (merge_shards > 0) {
    std::snprintf(line, sizeof line,
                  "\nmerge of %d shards (%lld episodes): %.0f ms; open of the result %.1f ms\n",
                  merge_shards, static_cast<long long>(merge_episodes), merge_ms, merged_open_ms);
    out += line;
  }
  return out;
}

}  // namespace pmp::bench
