#include "datasets/loader_bench.hpp"

#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <random>
#include <set>
#include <thread>

#include "pmp/core/time.hpp"
#include "pmp/datasets/loader.hpp"
#include "pmp/formats/synthetic.hpp"

namespace pmp::bench {

namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

const std::vector<std::string> kObservations = {"rgb/static", "pointmap/static", "rgb/gripper",
                                                "pointmap/gripper", "state"};

/// User + system CPU seconds of the whole process (every thread).
double process_cpu_seconds() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  auto s = [](const timeval& t) { return double(t.tv_sec) + 1e-6 * double(t.tv_usec); };
  return s(u.ru_utime) + s(u.ru_stime);
}

/// A temporary directory removed on destruction (unless the caller named one).
struct WorkDir {
  fs::path path;
  bool owned = false;
  explicit WorkDir(const fs::path& given) {
    if (!given.empty()) {
      path = given;
      return;
    }
    std::random_device rd;
    path = fs::temp_directory_path() / ("pmp-bench-loader-" + std::to_string(rd()));
    owned = true;
  }
  ~WorkDir() {
    std::error_code ec;
    if (owned) fs::remove_all(path, ec);
  }
};

/// CALVIN-shaped episodes: the synthetic scene seen by a static camera and a gripper camera
/// of different sizes (formats' generator gives every camera one size, so the two cameras
/// are rendered as two synthetic episodes of the same scene and merged step by step).
Status write_calvin_like(const fs::path& path, const LoaderBenchOptions& o) {
  formats::SyntheticOptions st;
  st.episodes = o.episodes;
  st.steps = o.episode_steps;
  st.cameras = {"static"};
  st.width = st.height = o.static_size;
  st.pointmaps = true;
  st.seed = 5;
  formats::SyntheticOptions gr = st;
  gr.cameras = {"gripper"};
  gr.width = gr.height = o.gripper_size;
  std::vector<formats::StreamSpec> specs;
  std::set<std::string> names;
  for (const auto* opts : {&st, &gr})
    for (auto& s : formats::synthetic_stream_specs(*opts))
      if (names.insert(s.name).second) specs.push_back(std::move(s));
  const auto codec = formats::codec_from_name(o.rgb_codec);
  if (!codec || (*codec != formats::Codec::kPng && *codec != formats::Codec::kLz4 &&
                 *codec != formats::Codec::kZstd))
    return pmp::make_error(
        pmp::StatusCode::kInvalidArgument,
        "bench loader: rgb codec must be png, lz4 or zstd, not '" + o.rgb_codec + "'");
  for (auto& s : specs)
    if (s.name.rfind("rgb/", 0) == 0) s.codec = *codec;

  formats::WriterOptions wo;
  wo.commit_every_episodes = 1 << 20;  // one commit at close
  wo.writer = "pmp bench loader";
  auto opened = formats::DatasetWriter::open(path, wo);
  if (!opened.ok()) return opened.status();
  formats::DatasetWriter& w = **opened;
  for (const auto& s : specs) PMP_RETURN_IF_ERROR(w.declare_stream(s));
  const std::vector<std::string> stream_names(names.begin(), names.end());
  for (int i = 0; i < o.episodes; ++i) {
    const formats::SyntheticEpisode a = formats::make_synthetic_episode(st, i);
    const formats::SyntheticEpisode b = formats::make_synthetic_episode(gr, i);
    auto begun = w.begin_episode(a.key, stream_names);
    if (!begun.ok()) return begun.status();
    formats::EpisodeWriter& ep = **begun;
    for (const auto* e : {&a, &b})
      for (const auto& [cam, k] : e->cameras) ep.set_camera(cam, k);
    ep.set_language(a.language);
    ep.set_metadata(a.metadata);
    const int64_t steps = a.streams.at("timestamp").shape[0];
    for (int64_t t = 0; t < steps; ++t) {
      for (const auto& s : specs) {
        const auto& src = a.streams.count(s.name) ? a.streams.at(s.name) : b.streams.at(s.name);
        const auto sb = size_t(s.step_bytes());
        PMP_RETURN_IF_ERROR(ep.append(s.name, src.bytes.data() + size_t(t) * sb, sb));
      }
    }
    PMP_RETURN_IF_ERROR(ep.finish());
    if (o.progress)
      o.progress("dataset: episode " + std::to_string(i + 1) + "/" + std::to_string(o.episodes));
  }
  return w.close();
}

datasets::LoaderConfig case_config(const LoaderBenchOptions& o, int workers, bool on_the_fly) {
  datasets::LoaderConfig c;
  c.observations = kObservations;
  c.action = "actions";
  c.action_chunk = o.action_chunk;
  c.batch_size = o.batch;
  c.workers = workers;
  c.prefetch_batches = std::max(2, 2 * workers);
  c.cache_bytes = o.cache_bytes;
  c.shuffle = datasets::ShuffleMode::kChunkBuffer;
  c.epochs = 0;
  c.pointmaps =
      on_the_fly ? datasets::PointmapSource::kOnTheFly : datasets::PointmapSource::kStored;
  return c;
}

pmp::Result<LoaderBenchCase> run_case(const fs::path& path, const LoaderBenchOptions& o,
                                      int workers, bool on_the_fly) {
  auto loader = datasets::Loader::open(path, case_config(o, workers, on_the_fly));
  if (!loader.ok()) return loader.status();
  datasets::Loader& l = **loader;
  LoaderBenchCase bc;
  bc.pointmaps = on_the_fly ? "on_the_fly" : "stored";
  bc.workers = workers;
  try {
    // Warm-up until every batch buffer the loader recycles (the prefetch queue, one per
    // worker, the one held here) has been allocated once: training runs for hours, so the
    // steady state is what matters, not the first few page-faulting batches.
    const auto& cfg = l.config();
    for (int i = 0; i < cfg.prefetch_batches + cfg.workers + 2; ++i) (void)l.next();
    const datasets::LoaderStats before = l.stats();
    const auto t0 = Clock::now();
    const double cpu0 = process_cpu_seconds();
    for (int i = 0; i < o.batches; ++i) {
      auto b = l.next();
      bc.samples += b->size;
      for (const auto& [key, t] : b->tensors) bc.batch_bytes += double(t.bytes);
    }
    bc.seconds = seconds_between(t0);
    bc.cpu_seconds = process_cpu_seconds() - cpu0;
    const datasets::LoaderStats after = l.stats();
    bc.decoded_bytes = double(after.decoded_bytes - before.decoded_bytes);
    const double lookups =
        double(after.cache_hits + after.cache_misses - before.cache_hits - before.cache_misses);
    bc.cache_hit_rate = lookups > 0 ? double(after.cache_hits - before.cache_hits) / lookups : 0;
  } catch (const datasets::LoaderError& e) {
    return pmp::make_error(e.code(), e.what());
  }
  return bc;
}

/// The baseline: every sample read on its own, in random order, through Dataset::read_array
/// (the Dataset's default 64 MiB block cache, one thread), copied into a batch buffer.
pmp::Result<double> run_baseline(const fs::path& path, const LoaderBenchOptions& o,
                                 double& sample_bytes) {
  auto opened = formats::Dataset::open(path);
  if (!opened.ok()) return opened.status();
  const formats::Dataset& ds = **opened;
  std::vector<std::pair<int64_t, int64_t>> samples;
  for (const auto& e : ds.episodes())
    for (int64_t t = 0; t < e.num_steps; ++t) samples.emplace_back(e.index, t);
  std::mt19937_64 rng(1);
  std::shuffle(samples.begin(), samples.end(), rng);
  std::vector<uint8_t> batch;
  const auto t0 = Clock::now();
  int n = 0;
  for (; n < o.baseline_samples; ++n) {
    const auto [e, t] = samples[size_t(n) % samples.size()];
    const int64_t steps = ds.episodes()[size_t(e)].num_steps;
    size_t at = 0;
    auto put = [&](const formats::Array& a) {
      if (batch.size() < at + a.bytes.size()) batch.resize(at + a.bytes.size());
      std::memcpy(batch.data() + at, a.bytes.data(), a.bytes.size());
      at += a.bytes.size();
    };
    for (const auto& key : kObservations) {
      auto a = ds.read_array(e, key, t, t + 1);
      if (!a.ok()) return a.status();
      put(*a);
    }
    auto act = ds.read_array(e, "actions", t, std::min(steps, t + o.action_chunk));
    if (!act.ok()) return act.status();
    put(*act);
    sample_bytes = double(at);
  }
  return double(n) / seconds_between(t0);
}

/// Runs calvin_npz_baseline.py for one window size; its JSON, or an error saying why not.
pmp::Result<nlohmann::json> run_calvin_script(const fs::path& frames_dir,
                                              const LoaderBenchOptions& o, int window,
                                              int samples) {
  const fs::path script = PMP_CALVIN_BASELINE_SCRIPT;
  if (!fs::exists(script))
    return pmp::make_error(pmp::StatusCode::kNotFound, script.string() + " not found");
  const std::string cmd = "/usr/bin/python3 '" + script.string() + "' --dir '" +
                          frames_dir.string() + "' --frames 200 --samples " +
                          std::to_string(samples) + " --window " + std::to_string(window) +
                          " --static-size " + std::to_string(o.static_size) + " --gripper-size " +
                          std::to_string(o.gripper_size) + " 2>&1";
  FILE* pipe = ::popen(cmd.c_str(), "r");
  if (!pipe) return pmp::make_error(pmp::StatusCode::kIoError, "cannot run " + cmd);
  std::string out;
  char buf[4096];
  while (size_t n = std::fread(buf, 1, sizeof buf, pipe)) out.append(buf, n);
  const int rc = ::pclose(pipe);
  const auto brace = out.rfind('{');
  if (rc != 0 || brace == std::string::npos)
    return pmp::make_error(pmp::StatusCode::kIoError,
                           "calvin_npz_baseline.py failed (needs /usr/bin/python3 with "
                           "NumPy): " +
                               out.substr(0, 300));
  return nlohmann::json::parse(out.substr(brace), nullptr, false);
}

}  // namespace

const LoaderBenchCase* LoaderBenchReport::best() const {
  const LoaderBenchCase* b = nullptr;
  for (const auto& c : cases)
    if (!b || c.samples_per_s() > b->samples_per_s()) b = &c;
  return b;
}

bool LoaderBenchReport::passed() const {
  const auto* b = best();
  return b && b->samples_per_s() >= target_samples_per_s;
}

nlohmann::json LoaderBenchReport::to_json() const {
  nlohmann::json cs = nlohmann::json::array();
  for (const auto& c : cases)
    cs.push_back({{"pointmaps", c.pointmaps},
                  {"workers", c.workers},
                  {"samples", c.samples},
                  {"seconds", c.seconds},
                  {"samples_per_s", c.samples_per_s()},
                  {"mb_per_s", c.mb_per_s()},
                  {"training_steps_per_s", c.samples_per_s() / batch},
                  {"vs_baseline",
                   baseline_samples_per_s > 0 ? c.samples_per_s() / baseline_samples_per_s : 0},
                  {"decoded_mb", c.decoded_bytes / 1e6},
                  {"cpu_ms_per_sample", c.cpu_ms_per_sample()},
                  {"cache_hit_rate", c.cache_hit_rate}});
  return {{"batch", batch},
          {"rgb_codec", rgb_codec},
          {"episodes", episodes},
          {"samples_per_epoch", samples_per_epoch},
          {"dataset_raw_mb", dataset_raw_bytes / 1e6},
          {"dataset_stored_mb", dataset_stored_bytes / 1e6},
          {"sample_mb", sample_bytes / 1e6},
          {"cache_mb", cache_bytes / 1e6},
          {"baseline",
           {{"what", "map-style: per-sample Dataset::read_array in random order, 1 thread"},
            {"samples_per_s", baseline_samples_per_s},
            {"training_steps_per_s", baseline_samples_per_s / batch}}},
          {"calvin_npz",
           {{"what",
             "CALVIN's loading: one .npz per frame, np.load per frame of the window "
             "(/usr/bin/python3, 1 process)"},
            {"frame_only_samples_per_s", calvin_frame_samples_per_s},
            {"window", calvin_window},
            {"window_samples_per_s", calvin_window_samples_per_s},
            {"note", calvin_note}}},
          {"target_samples_per_s", target_samples_per_s},
          {"cores", cores},
          {"passed", passed()},
          {"cases", cs}};
}

std::string LoaderBenchReport::table() const {
  std::string out;
  char line[256];
  std::snprintf(line, sizeof line,
                "loader: batches of %d CALVIN-shaped samples (RGB (%s) + point maps of 2 "
                "cameras, state, action chunk), %.2f MB per sample\n",
                batch, rgb_codec.c_str(), sample_bytes / 1e6);
  out += line;
  std::snprintf(line, sizeof line,
                "dataset: %d episodes, %lld samples/epoch, %.0f MB raw, %.0f MB stored; loader "
                "cache %.0f MB\n",
                episodes, static_cast<long long>(samples_per_epoch), dataset_raw_bytes / 1e6,
                dataset_stored_bytes / 1e6, cache_bytes / 1e6);
  out += line;
  std::snprintf(line, sizeof line, "  %-33s %10s %8s %13s %11s %10s %11s\n", "case", "samples/s",
                "MB/s", "train steps/s", "vs baseline", "cache hits", "CPU ms/smp");
  out += line;
  std::snprintf(line, sizeof line, "  %-33s %10.0f %8s %13.2f %10.2fx %10s %11s\n",
                "baseline: per-sample reads", baseline_samples_per_s, "-",
                baseline_samples_per_s / batch, 1.0, "-", "-");
  out += line;
  auto calvin_row = [&](const char* name, double rate) {
    std::snprintf(line, sizeof line, "  %-33s %10.0f %8s %13.2f %10.2fx %10s %11s\n", name, rate,
                  "-", rate / batch, baseline_samples_per_s > 0 ? rate / baseline_samples_per_s : 0,
                  "-", "-");
    out += line;
  };
  if (calvin_frame_samples_per_s > 0) {
    calvin_row("CALVIN npz: observation frame", calvin_frame_samples_per_s);
    char name[64];
    std::snprintf(name, sizeof name, "CALVIN npz: window of %d frames", calvin_window);
    calvin_row(name, calvin_window_samples_per_s);
  } else if (!calvin_note.empty()) {
    out += "  (CALVIN npz baseline not run: " + calvin_note + ")\n";
  }
  for (const auto& c : cases) {
    char name[64];
    std::snprintf(name, sizeof name, "%s, %d worker%s",
                  c.pointmaps == "stored" ? "stored point maps" : "on-the-fly point maps",
                  c.workers, c.workers == 1 ? "" : "s");
    std::snprintf(line, sizeof line, "  %-33s %10.0f %8.0f %13.2f %10.2fx %9.0f%% %11.3f\n", name,
                  c.samples_per_s(), c.mb_per_s(), c.samples_per_s() / batch,
                  baseline_samples_per_s > 0 ? c.samples_per_s() / baseline_samples_per_s : 0,
                  100 * c.cache_hit_rate, c.cpu_ms_per_sample());
    out += line;
  }
  if (const auto* b = best()) {
    std::snprintf(line, sizeof line,
                  "target: >= %.0f samples/s; best %.0f samples/s (%s point maps, %d worker%s, "
                  "%d cores) feeds %.1f training steps/s at batch %d: %s\n",
                  target_samples_per_s, b->samples_per_s(), b->pointmaps.c_str(), b->workers,
                  b->workers == 1 ? "" : "s", cores, b->samples_per_s() / batch, batch,
                  passed() ? "ok" : "SLOW");
    out += line;
  }
  return out;
}

pmp::Result<LoaderBenchReport> run_loader_bench(const LoaderBenchOptions& o) {
  WorkDir dir(o.dir);
  const fs::path path = dir.path / ("calvin-like-" + o.rgb_codec);
  // Reused when a previous run (--dir) committed it (format 2 keeps log/, not versions/).
  if (formats::list_versions(path).empty()) PMP_RETURN_IF_ERROR(write_calvin_like(path, o));
  LoaderBenchReport r;
  r.batch = o.batch;
  r.rgb_codec = o.rgb_codec;
  r.target_samples_per_s = o.target_samples_per_s;
  r.cache_bytes = double(o.cache_bytes);
  r.cores = int(std::thread::hardware_concurrency());
  {
    auto ds = formats::Dataset::open(path);
    if (!ds.ok()) return ds.status();
    r.episodes = int((*ds)->episodes().size());
    r.samples_per_epoch = (*ds)->total_steps();
    for (const auto& e : (*ds)->episodes())
      for (const auto& [name, blocks] : e.blocks)
        for (const auto& b : blocks) {
          r.dataset_raw_bytes += double(b.raw_size);
          r.dataset_stored_bytes += double(b.size);
        }
  }
  if (o.progress) o.progress("baseline");
  auto baseline = run_baseline(path, o, r.sample_bytes);
  if (!baseline.ok()) return baseline.status();
  r.baseline_samples_per_s = *baseline;
  if (o.calvin_baseline) {
    if (o.progress) o.progress("CALVIN npz baseline (python3)");
    const fs::path frames = dir.path / "calvin-npz-frames";
    const int window = o.action_chunk;
    auto frame = run_calvin_script(frames, o, 1, 300);
    auto win = frame.ok() ? run_calvin_script(frames, o, window, 60) : frame;
    if (win.ok() && frame->is_object() && win->is_object()) {
      r.calvin_frame_samples_per_s = frame->value("samples_per_s", 0.0);
      r.calvin_window_samples_per_s = win->value("samples_per_s", 0.0);
      r.calvin_window = window;
    } else {
      r.calvin_note = win.ok() ? "unreadable output" : win.status().message;
    }
  }
  for (bool on_the_fly : {false, true}) {
    if (on_the_fly ? !o.on_the_fly : !o.stored) continue;
    for (int workers : o.workers) {
      if (o.progress)
        o.progress(std::string(on_the_fly ? "on-the-fly" : "stored") + " point maps, " +
                   std::to_string(workers) + (workers == 1 ? " worker" : " workers"));
      auto c = run_case(path, o, workers, on_the_fly);
      if (!c.ok()) return c.status();
      r.cases.push_back(*c);
    }
  }
  return r;
}

}  // namespace pmp::bench
