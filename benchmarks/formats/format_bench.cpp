// The dataset format benchmark (format_bench.hpp).
#include "formats/format_bench.hpp"

#include <fcntl.h>
#include <time.h>
#include <unistd.h>
#include <zstd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <map>
#include <random>
#include <thread>

#include "pmp/core/random.hpp"
#include "pmp/core/time.hpp"
#include "pmp/formats/synthetic.hpp"

namespace pmp::bench {

namespace fs = std::filesystem;
using formats::Codec;
using formats::Filter;

namespace {

using Clock = std::chrono::steady_clock;

/// CPU seconds this process has used (all threads); the writer works on the calling thread.
double cpu_seconds() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return double(ts.tv_sec) + double(ts.tv_nsec) * 1e-9;
}

double mbps(double bytes, double seconds) { return seconds > 0 ? bytes / seconds / 1e6 : 0.0; }

/// Runs `pass` (which returns the bytes it processed, or an error) until at least
/// `min_seconds` have passed, at least once.
struct Timed {
  double seconds = 0;
  uint64_t bytes = 0;
  int passes = 0;
};
template <class Pass>
Result<Timed> repeat_for(double min_seconds, Pass pass) {
  Timed t;
  const auto start = Clock::now();
  do {
    Result<uint64_t> n = pass();
    if (!n.ok()) return n.status();
    t.bytes += *n;
    ++t.passes;
    t.seconds = seconds_between(start);
  } while (t.seconds < min_seconds);
  return t;
}

Status with_context(const Status& s, const std::string& context) {
  return s.ok() ? s : make_error(s.code, context + ": " + s.message);
}

std::string stream_name(DataKind kind) { return std::string(data_kind_name(kind)) + "/bench"; }

double memcpy_MBps(size_t bytes, double min_seconds) {
  std::vector<uint8_t> src(bytes), dst(bytes);
  std::mt19937_64 rng(42);
  for (size_t i = 0; i < bytes; i += 8) {  // non-zero data, every page touched
    const uint64_t v = rng();
    std::memcpy(src.data() + i, &v, std::min<size_t>(8, bytes - i));
  }
  std::memcpy(dst.data(), src.data(), bytes);  // fault in dst before timing
  auto timed = repeat_for(min_seconds, [&]() -> Result<uint64_t> {
    std::memcpy(dst.data(), src.data(), bytes);
    // Reading the result keeps the copy from being optimised away.
    volatile uint8_t sink = dst[bytes / 2];
    (void)sink;
    return uint64_t{bytes};
  });
  return mbps(double(timed->bytes), timed->seconds);
}

void remove_all_quietly(const fs::path& path) {
  std::error_code ec;
  fs::remove_all(path, ec);
}

}  // namespace

std::string_view data_kind_name(DataKind kind) {
  switch (kind) {
    case DataKind::kRgb:
      return "rgb";
    case DataKind::kDepth:
      return "depth";
    case DataKind::kPointmap:
      return "pointmap";
  }
  return "?";
}

std::vector<CodecCase> codec_cases(DataKind kind) {
  std::vector<CodecCase> cases = {
      {"none", Codec::kNone, 0, Filter::kNone},
      {"lz4", Codec::kLz4, 0, Filter::kNone},
      {"zstd-1", Codec::kZstd, 1, Filter::kNone},
  };
  const bool floats = kind != DataKind::kRgb;
  if (floats) cases.push_back({"zstd-1+shuffle", Codec::kZstd, 1, Filter::kShuffle});
  cases.push_back({"zstd-3", Codec::kZstd, 3, Filter::kNone});
  if (floats) cases.push_back({"zstd-3+shuffle", Codec::kZstd, 3, Filter::kShuffle});
  if (kind == DataKind::kRgb) {
    cases.push_back({"png", Codec::kPng, 0, Filter::kNone});
    cases.push_back({"jpeg-q90", Codec::kJpeg, 90, Filter::kNone});
  }
  return cases;
}

namespace {

/// A depth-camera reading of a clean ray-cast depth z (metres): Gaussian noise with
/// sigma = 1.5 mm * z^2, as structured-light and stereo sensors roughly have, rounded to whole
/// millimetres as a sensor reporting uint16 mm does. 0 (invalid) stays 0.
float sensor_depth(float z, uint64_t key) {
  if (z <= 0) return 0;
  const uint64_t h = splitmix64(key);
  // Box-Muller from two 32-bit uniforms in (0, 1].
  const double u1 = (double(h >> 32) + 1.0) / 4294967296.0;
  const double u2 = double(h & 0xFFFFFFFFu) / 4294967296.0;
  const double gauss = std::sqrt(-2.0 * std::log(u1)) * std::cos(2 * 3.14159265358979323846 * u2);
  const double noisy = z + 0.0015 * double(z) * z * gauss;
  return static_cast<float>(std::max(0.001, std::round(noisy * 1000.0) / 1000.0));
}

}  // namespace

std::vector<BenchData> make_bench_data(const std::vector<DataKind>& kinds, uint64_t bytes_per_kind,
                                       int width, int height, int steps_per_episode, uint64_t seed,
                                       bool sensor_noise) {
  formats::SyntheticOptions options;
  options.width = width;
  options.height = height;
  options.steps = std::max(1, steps_per_episode);
  options.seed = seed;
  options.cameras = {"static", "gripper"};
  options.pointmaps = std::find(kinds.begin(), kinds.end(), DataKind::kPointmap) != kinds.end();

  std::vector<BenchData> out;
  for (DataKind kind : kinds) {
    BenchData d;
    d.kind = kind;
    d.width = width;
    d.height = height;
    const int64_t bytes_per_pixel =
        kind == DataKind::kRgb ? 3 : (kind == DataKind::kDepth ? 4 : 12);
    d.frame_bytes = int64_t(width) * height * bytes_per_pixel;
    d.bytes.reserve(bytes_per_kind + static_cast<size_t>(2 * options.steps * d.frame_bytes));
    out.push_back(std::move(d));
  }
  auto full = [&] {
    return std::all_of(out.begin(), out.end(),
                       [&](const BenchData& d) { return d.bytes.size() >= bytes_per_kind; });
  };
  // Each synthetic episode gives one bench episode per camera and kind.
  for (int index = 0; !full(); ++index) {
    auto ep = formats::make_synthetic_episode(options, index);
    for (size_t cam = 0; cam < options.cameras.size() && sensor_noise; ++cam) {
      const std::string& name = options.cameras[cam];
      auto depth = ep.streams.at("depth/" + name).as_mutable<float>();
      const uint64_t key = seed ^ (uint64_t(index) << 40) ^ (uint64_t(cam) << 36);
      std::vector<float> clean;
      if (options.pointmaps) clean.assign(depth.begin(), depth.end());
      for (size_t px = 0; px < depth.size(); ++px) depth[px] = sensor_depth(depth[px], key + px);
      if (!options.pointmaps) continue;
      // A point lies on its pixel's ray from the camera centre, so the noisy point is the
      // clean one scaled about the centre by noisy / clean depth.
      auto points = ep.streams.at("pointmap/" + name).as_mutable<float>();
      const auto extrinsics = ep.streams.at("extrinsics/" + name).as<double>();
      const size_t frame = size_t(width) * size_t(height);
      for (size_t px = 0; px < depth.size(); ++px) {
        if (clean[px] <= 0) continue;
        const double* m = extrinsics.data() + (px / frame) * 16;
        const double scale = double(depth[px]) / double(clean[px]);
        for (int c = 0; c < 3; ++c) {
          const double centre = m[4 * c + 3];
          float& p = points[3 * px + size_t(c)];
          p = static_cast<float>(centre + (double(p) - centre) * scale);
        }
      }
    }
    for (auto& d : out) {
      for (const auto& cam : options.cameras) {
        if (d.bytes.size() >= bytes_per_kind) break;
        const formats::Array& a = ep.streams.at(std::string(data_kind_name(d.kind)) + "/" + cam);
        d.bytes.insert(d.bytes.end(), a.bytes.begin(), a.bytes.end());
        d.episode_steps.push_back(a.shape[0]);
      }
    }
  }
  return out;
}

formats::StreamSpec bench_stream_spec(DataKind kind, const CodecCase& codec, int width,
                                      int height) {
  formats::StreamSpec s;
  s.name = stream_name(kind);
  s.codec = codec.codec;
  s.level = codec.level;
  s.filter = codec.filter;
  switch (kind) {
    case DataKind::kRgb:
      s.dtype = formats::DType::kUInt8;
      s.shape = {height, width, 3};
      break;
    case DataKind::kDepth:
      s.dtype = formats::DType::kFloat32;
      s.shape = {height, width};
      s.attrs = {{"unit", "m"}};
      break;
    case DataKind::kPointmap:
      s.dtype = formats::DType::kFloat32;
      s.shape = {height, width, 3};
      s.attrs = {{"unit", "m"}, {"frame", "world"}};
      break;
  }
  return s;
}

Status write_bench_dataset(const BenchData& data, const CodecCase& codec, const fs::path& path) {
  formats::WriterOptions wo;
  wo.writer = "pmp bench format";
  auto opened = formats::DatasetWriter::open(path, wo);
  if (!opened.ok()) return opened.status();
  formats::DatasetWriter& writer = **opened;
  const auto spec = bench_stream_spec(data.kind, codec, data.width, data.height);
  Status status = writer.declare_stream(spec);
  const auto step = static_cast<size_t>(data.frame_bytes);
  const uint8_t* p = data.bytes.data();
  for (size_t e = 0; e < data.episode_steps.size() && status.ok(); ++e) {
    auto ep = writer.begin_episode("bench-" + std::to_string(e), {spec.name});
    if (!ep.ok()) {
      status = ep.status();
      break;
    }
    for (int64_t t = 0; t < data.episode_steps[e] && status.ok(); ++t, p += step)
      status = (*ep)->append(spec.name, p, step);
    if (status.ok()) status = (*ep)->finish();
  }
  Status closed = writer.close();
  return status.ok() ? closed : status;
}

Result<uint64_t> read_all_episodes(const formats::Dataset& dataset, const std::string& stream,
                                   std::vector<uint8_t>& buffer) {
  const formats::StreamSpec* spec = dataset.stream(stream);
  if (!spec) return make_error(StatusCode::kNotFound, "no stream '" + stream + "'");
  uint64_t total = 0;
  for (const auto& e : dataset.episodes()) {
    const auto bytes = static_cast<size_t>(e.num_steps * spec->step_bytes());
    if (buffer.size() < bytes) buffer.resize(bytes);
    PMP_RETURN_IF_ERROR(dataset.read(e.index, stream, 0, e.num_steps, buffer.data(), bytes));
    total += bytes;
  }
  return total;
}

Result<std::vector<StoredBlock>> read_stored_blocks(const formats::Dataset& dataset,
                                                    const std::string& stream) {
  const auto& m = dataset.manifest();
  std::map<uint32_t, int> fds;
  auto close_all = [&] {
    for (auto& [_, fd] : fds) ::close(fd);
  };
  std::vector<StoredBlock> out;
  for (const auto& e : m.episodes) {
    auto it = e.blocks.find(stream);
    if (it == e.blocks.end()) continue;
    for (const auto& b : it->second) {
      if (b.file >= m.files.size()) {
        close_all();
        return make_error(StatusCode::kCorrupt, "block names data file " + std::to_string(b.file));
      }
      const fs::path file = dataset.path() / "data" / m.files[b.file];
      if (!fds.count(b.file)) {
        const int fd = ::open(file.c_str(), O_RDONLY | O_CLOEXEC);
        if (fd < 0) {
          close_all();
          return make_error(StatusCode::kIoError,
                            "cannot open " + file.string() + ": " + std::strerror(errno));
        }
        fds[b.file] = fd;
      }
      StoredBlock block;
      block.raw_size = b.raw_size;
      block.bytes.resize(b.size);
      size_t done = 0;
      while (done < b.size) {
        const ssize_t n = ::pread(fds[b.file], block.bytes.data() + done, b.size - done,
                                  static_cast<off_t>(b.offset + done));
        if (n <= 0) {
          close_all();
          return make_error(StatusCode::kIoError, "cannot read block of " + file.string());
        }
        done += static_cast<size_t>(n);
      }
      out.push_back(std::move(block));
    }
  }
  close_all();
  return out;
}

Result<uint64_t> zstd_decompress_all(const std::vector<StoredBlock>& blocks,
                                     std::vector<uint8_t>& buffer) {
  uint64_t total = 0;
  for (const auto& b : blocks) {
    if (buffer.size() < b.raw_size) buffer.resize(b.raw_size);
    const size_t n = ZSTD_decompress(buffer.data(), b.raw_size, b.bytes.data(), b.bytes.size());
    if (ZSTD_isError(n) || n != b.raw_size)
      return make_error(StatusCode::kCorrupt,
                        std::string("ZSTD_decompress: ") +
                            (ZSTD_isError(n) ? ZSTD_getErrorName(n) : "wrong decoded size"));
    total += n;
  }
  return total;
}

double compression_ratio(const formats::Manifest& manifest, const std::string& stream) {
  uint64_t raw = 0, stored = 0;
  for (const auto& e : manifest.episodes) {
    auto it = e.blocks.find(stream);
    if (it == e.blocks.end()) continue;
    for (const auto& b : it->second) {
      raw += b.raw_size;
      stored += b.size;
    }
  }
  return stored ? double(raw) / double(stored) : 0.0;
}

// --- The whole benchmark ---------------------------------------------------------------------

double FormatBenchReport::worst_ratio() const {
  double worst = 0;
  for (size_t i = 0; i < zstd.size(); ++i)
    worst = i == 0 ? zstd[i].ratio : std::min(worst, zstd[i].ratio);
  return worst;
}

bool FormatBenchReport::passed() const {
  return !zstd.empty() &&
         std::all_of(zstd.begin(), zstd.end(), [](const ZstdBaseline& z) { return z.pass; });
}

nlohmann::ordered_json FormatBenchReport::to_json() const {
  nlohmann::ordered_json j;
  j["benchmark"] = "pmp bench format";
  j["units"] = "MB/s of raw bytes, MB = 1e6 bytes; ratio = raw / stored";
  j["hardware_threads"] = std::thread::hardware_concurrency();
  j["frame"] = {{"width", options.width}, {"height", options.height}};
  j["case_bytes"] = case_bytes;
  j["depth_data"] = options.sensor_noise ? "sensor_noise" : "clean";
  j["min_seconds"] = options.min_seconds;
  j["memcpy_MBps"] = memcpy_MBps;
  j["cases"] = nlohmann::ordered_json::array();
  for (const auto& c : cases) {
    j["cases"].push_back({{"kind", data_kind_name(c.kind)},
                          {"codec", c.codec.label},
                          {"codec_name", formats::codec_name(c.codec.codec)},
                          {"level", c.codec.level},
                          {"filter", formats::filter_name(c.codec.filter)},
                          {"episodes", c.episodes},
                          {"steps", c.steps},
                          {"raw_bytes", c.raw_bytes},
                          {"stored_bytes", c.stored_bytes},
                          {"ratio", c.ratio},
                          {"write_seconds", c.write_seconds},
                          {"write_MBps", c.write_MBps},
                          {"write_cpu_seconds", c.write_cpu_seconds},
                          {"write_cpu_MBps", c.write_cpu_MBps},
                          {"read_seconds", c.read_seconds},
                          {"read_passes", c.read_passes},
                          {"read_MBps", c.read_MBps},
                          {"exact", c.exact}});
  }
  j["zstd_baseline"] = nlohmann::ordered_json::array();
  for (const auto& z : zstd) {
    j["zstd_baseline"].push_back({{"kind", "depth"},
                                  {"codec", z.label},
                                  {"zstd_decompress_MBps", z.zstd_MBps},
                                  {"read_MBps", z.read_MBps},
                                  {"read_over_zstd", z.ratio},
                                  {"pass", z.pass}});
  }
  j["target_read_over_zstd"] = options.target_ratio;
  j["worst_read_over_zstd"] = worst_ratio();
  j["pass"] = passed();
  j["total_seconds"] = total_seconds;
  return j;
}

std::string FormatBenchReport::table() const {
  std::string s;
  char line[256];
  auto add = [&](const char* fmt, auto... args) {
    std::snprintf(line, sizeof line, fmt, args...);
    s += line;
  };
  add("pmp format benchmark: %dx%d frames, %.1f MiB raw per case (MB = 10^6 bytes)\n",
      options.width, options.height, double(case_bytes) / (1 << 20));
  add("depth and point maps: %s\n", options.sensor_noise
                                        ? "ray-cast + depth-camera noise (1.5 mm * z^2, whole mm)"
                                        : "clean ray-cast (no sensor noise)");
  add("memcpy baseline (%.1f MiB buffer): %.0f MB/s\n\n", double(case_bytes) / (1 << 20),
      memcpy_MBps);
  add("write = wall time of DatasetWriter open..close with a commit and fsync per episode;\n"
      "write cpu = the same bytes over CPU time (encoding without waiting for the disk);\n"
      "read = Dataset::read of whole episodes, page cache warm\n\n");
  add("%-9s %-15s %12s %12s %12s %7s %9s\n", "kind", "codec", "write MB/s", "wr cpu MB/s",
      "read MB/s", "ratio", "stored");
  for (const auto& c : cases) {
    add("%-9s %-15s %12.1f %12.1f %12.1f %7.2f %8.1fM%s\n",
        std::string(data_kind_name(c.kind)).c_str(), c.codec.label.c_str(), c.write_MBps,
        c.write_cpu_MBps, c.read_MBps, c.ratio, double(c.stored_bytes) / 1e6,
        c.exact ? "" : (c.codec.codec == Codec::kJpeg ? "  (lossy)" : "  MISMATCH"));
  }
  add("\nzstd baseline: single-thread ZSTD_decompress of the same stored depth bytes\n");
  add("%-15s %11s %14s %10s\n", "codec", "zstd MB/s", "pmp read MB/s", "read/zstd");
  for (const auto& z : zstd) {
    add("%-15s %11.1f %14.1f %10.2f  ratio %.2f (target >= %.1f) %s\n", z.label.c_str(),
        z.zstd_MBps, z.read_MBps, z.ratio, z.ratio, options.target_ratio, z.pass ? "PASS" : "FAIL");
  }
  add("\ndepth read vs zstd: worst ratio %.2f (target >= %.1f): %s\n", worst_ratio(),
      options.target_ratio, passed() ? "PASS" : "FAIL");
  add("total %.1f s\n", total_seconds);
  return s;
}

Result<FormatBenchReport> run_format_bench(const FormatBenchOptions& options) {
  if (!(options.mib > 0) || options.mib > 1 << 16)
    return make_error(StatusCode::kInvalidArgument, "--mib must be in (0, 65536]");
  const auto start = Clock::now();
  auto say = [&](const std::string& line) {
    if (options.progress) options.progress(line);
  };
  FormatBenchReport report;
  report.options = options;
  report.case_bytes = static_cast<uint64_t>(options.mib * (1 << 20));

  fs::path work = options.work_dir;
  const bool own_work = work.empty();
  if (own_work) {
    std::random_device rd;
    work = fs::temp_directory_path() /
           ("pmp-bench-format-" + std::to_string(::getpid()) + "-" + std::to_string(rd()));
  }
  std::error_code ec;
  fs::create_directories(work, ec);
  if (ec)
    return make_error(StatusCode::kIoError, "cannot create " + work.string() + ": " + ec.message());
  // Removes what this run created on every return path.
  struct Cleanup {
    fs::path path;
    bool whole;
    ~Cleanup() {
      if (whole) remove_all_quietly(path);
    }
  } cleanup{work, own_work};

  say("memcpy baseline on " + std::to_string(report.case_bytes) + " bytes");
  report.memcpy_MBps = memcpy_MBps(static_cast<size_t>(report.case_bytes), options.min_seconds);

  say(std::string("rendering synthetic frames") +
      (options.sensor_noise ? " (depth with sensor noise)" : " (clean ray-cast depth)"));
  const std::vector<DataKind> kinds(std::begin(kAllDataKinds), std::end(kAllDataKinds));
  const auto data = make_bench_data(kinds, report.case_bytes, options.width, options.height,
                                    options.steps_per_episode, options.seed, options.sensor_noise);

  std::vector<uint8_t> buffer;
  for (const BenchData& d : data) {
    const std::string stream = stream_name(d.kind);
    for (const CodecCase& codec : codec_cases(d.kind)) {
      const std::string name = std::string(data_kind_name(d.kind)) + " " + codec.label;
      const fs::path path = work / (std::string(data_kind_name(d.kind)) + "-" + codec.label);
      remove_all_quietly(path);
      CaseResult r;
      r.kind = d.kind;
      r.codec = codec;
      r.episodes = static_cast<int64_t>(d.episode_steps.size());
      r.steps = d.frames();
      r.raw_bytes = d.bytes.size();

      const auto w0 = Clock::now();
      const double c0 = cpu_seconds();
      PMP_RETURN_IF_ERROR(with_context(write_bench_dataset(d, codec, path), name + ": write"));
      r.write_seconds = seconds_between(w0);
      r.write_cpu_seconds = cpu_seconds() - c0;
      r.write_MBps = mbps(double(r.raw_bytes), r.write_seconds);
      r.write_cpu_MBps = mbps(double(r.raw_bytes), r.write_cpu_seconds);

      auto opened = formats::Dataset::open(path);
      if (!opened.ok()) return with_context(opened.status(), name + ": open");
      const formats::Dataset& ds = **opened;
      for (const auto& e : ds.episodes())
        for (const auto& b : e.blocks.at(stream)) r.stored_bytes += b.size;
      r.ratio = compression_ratio(ds.manifest(), stream);

      // Warm-up pass (page cache, allocations), which also checks the data round-trips.
      const uint8_t* expected = d.bytes.data();
      for (const auto& e : ds.episodes()) {
        const auto bytes = static_cast<size_t>(e.num_steps * d.frame_bytes);
        if (buffer.size() < bytes) buffer.resize(bytes);
        PMP_RETURN_IF_ERROR(with_context(
            ds.read(e.index, stream, 0, e.num_steps, buffer.data(), bytes), name + ": read"));
        if (std::memcmp(buffer.data(), expected, bytes) != 0) r.exact = false;
        expected += bytes;
      }
      if (!r.exact && codec.codec != Codec::kJpeg)
        return make_error(StatusCode::kCorrupt, name + ": data read back differs from written");
      auto timed =
          repeat_for(options.min_seconds, [&] { return read_all_episodes(ds, stream, buffer); });
      if (!timed.ok()) return with_context(timed.status(), name + ": read");
      r.read_seconds = timed->seconds;
      r.read_passes = timed->passes;
      r.read_MBps = mbps(double(timed->bytes), timed->seconds);

      if (d.kind == DataKind::kDepth && codec.codec == Codec::kZstd) {
        auto blocks = read_stored_blocks(ds, stream);
        if (!blocks.ok()) return with_context(blocks.status(), name + ": stored blocks");
        auto z =
            repeat_for(options.min_seconds, [&] { return zstd_decompress_all(*blocks, buffer); });
        if (!z.ok()) return with_context(z.status(), name + ": zstd baseline");
        ZstdBaseline b;
        b.label = codec.label;
        b.zstd_MBps = mbps(double(z->bytes), z->seconds);
        b.read_MBps = r.read_MBps;
        b.ratio = b.zstd_MBps > 0 ? r.read_MBps / b.zstd_MBps : 0.0;
        b.pass = b.ratio >= options.target_ratio;
        report.zstd.push_back(b);
      }
      char msg[200];
      std::snprintf(msg, sizeof msg, "%-9s %-15s write %8.1f MB/s  read %8.1f MB/s  ratio %.2f",
                    std::string(data_kind_name(d.kind)).c_str(), codec.label.c_str(), r.write_MBps,
                    r.read_MBps, r.ratio);
      say(msg);
      report.cases.push_back(r);
      remove_all_quietly(path);  // keeps disk use to one case at a time
    }
  }
  report.total_seconds = seconds_between(start);
  return report;
}

}  // namespace pmp::bench
