// `pmp inspect`, `pmp verify`, `pmp export`, `pmp render`: looking into datasets.
// `pmp compact`, `pmp upgrade`: maintaining their index.
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cinttypes>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <vector>

#include "cli.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/formats/npy.hpp"
#include "pmp/formats/render.hpp"
#include "pmp/core/text.hpp"

namespace pmp::cli {

namespace {

namespace fs = std::filesystem;
using formats::Dataset;
using formats::EpisodeInfo;
using formats::StreamSpec;
using Json = nlohmann::ordered_json;  // keeps fields in the order they are documented

std::shared_ptr<Dataset> open_dataset(const std::string& path, int64_t version = -1) {
  return check(Dataset::open(path, {.version = version}));
}

/// Compact number for tables: 4 significant digits.
std::string num(double v) { return number_text(v, 4); }

/// A JSON number, or null for NaN/inf (which JSON cannot hold).
Json json_number(double v) { return std::isfinite(v) ? Json(v) : Json(nullptr); }

/// Left-aligned columns sized to their widest cell.
class Table {
 public:
  explicit Table(std::vector<std::string> header) { rows_.push_back(std::move(header)); }
  void add(std::vector<std::string> row) { rows_.push_back(std::move(row)); }
  void print(const char* indent = "  ") const {
    std::vector<size_t> width;
    for (const auto& r : rows_)
      for (size_t i = 0; i < r.size(); ++i) {
        if (width.size() <= i) width.push_back(0);
        width[i] = std::max(width[i], r[i].size());
      }
    for (const auto& r : rows_) {
      std::string line = indent;
      for (size_t i = 0; i < r.size(); ++i) {
        line += r[i];
        if (i + 1 < r.size()) line += std::string(width[i] - r[i].size() + 2, ' ');
      }
      std::printf("%s\n", line.c_str());
    }
  }

 private:
  std::vector<std::vector<std::string>> rows_;
};

// ---------------------------------------------------------------------------------------------
// inspect

uint64_t tree_bytes(const fs::path& dir) {
  uint64_t total = 0;
  std::error_code ec;
  for (auto it = fs::recursive_directory_iterator(dir, ec); !ec && it != fs::end(it);
       it.increment(ec)) {
    std::error_code size_ec;  // a file removed meanwhile is skipped, not counted as -1
    if (it->is_regular_file(size_ec)) {
      const auto n = it->file_size(size_ec);
      if (!size_ec) total += n;
    }
  }
  return total;
}

Json intrinsics_json(const formats::Intrinsics& c) {
  return {{"fx", c.fx},
          {"fy", c.fy},
          {"cx", c.cx},
          {"cy", c.cy},
          {"width", c.width},
          {"height", c.height},
          {"distortion_model", c.distortion_model},
          {"distortion", c.distortion},
          {"convention", c.convention}};
}

Json storage_json(const fs::path& path) {
  const formats::StorageInfo s = formats::storage_info(path);
  return {{"format_version", s.format_version},   {"latest_version", s.latest_version},
          {"checkpoint_version", s.checkpoint_version}, {"tail_records", s.tail_records},
          {"tail_bytes", s.tail_bytes},           {"checkpoint_bytes", s.checkpoint_bytes},
          {"index_bytes", s.index_bytes}};
}

/// Everything `inspect` shows, as one JSON object; the text form is printed from it. The
/// episode list holds episodes [offset, offset + limit) (limit 0: to the end); cameras and
/// language summarise at most `summary_episodes` of them (0: all).
Json describe(const Dataset& ds, int64_t offset, int64_t limit, int64_t summary_episodes) {
  const auto& m = ds.manifest();
  Json out;
  out["dataset"] = ds.path().string();
  out["version"] = m.version;
  out["format_version"] = m.format_version;
  out["created_utc"] = m.created_utc;
  out["writer"] = m.writer;
  out["versions"] = formats::list_versions(ds.path());
  Json uncommitted = Json::array();
  for (const auto& f : formats::uncommitted_files(ds.path()))
    uncommitted.push_back(f.lexically_relative(ds.path()).string());
  out["uncommitted_files"] = uncommitted;
  out["episodes"] = m.episodes.size();
  out["total_steps"] = ds.total_steps();
  out["on_disk_bytes"] = tree_bytes(ds.path());
  out["storage"] = storage_json(ds.path());
  out["attrs"] = m.attrs;

  // Streams, with storage summed over every block of every episode (read from the index rows,
  // so no episode is decoded for it).
  struct Storage {
    uint64_t stored = 0, raw = 0, blocks = 0, episodes = 0;
    int64_t last_episode = -1;
  };
  std::map<std::string, Storage, std::less<>> storage;
  for (size_t i = 0; i < m.episodes.size(); ++i)
    m.episodes.for_each_block(i, [&](std::string_view stream, const formats::BlockRef& b) {
      auto it = storage.find(stream);
      if (it == storage.end()) it = storage.emplace(std::string(stream), Storage{}).first;
      Storage& st = it->second;
      if (st.last_episode != int64_t(i)) {
        ++st.episodes;
        st.last_episode = int64_t(i);
      }
      st.stored += b.size;
      st.raw += b.raw_size;
      ++st.blocks;
    });
  Json streams = Json::array();
  for (const auto& [name, spec] : m.streams) {
    const Storage st = storage.count(name) ? storage.find(name)->second : Storage{};
    streams.push_back({{"name", name},
                       {"dtype", formats::dtype_name(spec.dtype)},
                       {"shape", spec.shape},
                       {"codec", formats::codec_name(spec.codec)},
                       {"level", spec.level},
                       {"filter", formats::filter_name(spec.filter)},
                       {"attrs", spec.attrs},
                       {"episodes", st.episodes},
                       {"blocks", st.blocks},
                       {"stored_bytes", st.stored},
                       {"raw_bytes", st.raw},
                       {"ratio", st.stored ? json_number(double(st.raw) / double(st.stored)) : Json()}});
  }
  out["streams"] = streams;

  // Cameras and language need each episode decoded: over a large dataset they summarise an
  // even sample of `summary_episodes` (0: all), so that inspect answers at once.
  std::vector<size_t> summarised;
  const size_t n = m.episodes.size();
  if (summary_episodes <= 0 || n <= size_t(summary_episodes)) {
    for (size_t i = 0; i < n; ++i) summarised.push_back(i);
  } else {
    for (int64_t k = 0; k < summary_episodes; ++k)
      summarised.push_back(size_t(double(k) * double(n) / double(summary_episodes)));
  }
  out["summary_episodes"] = summarised.size();
  std::set<std::string> camera_names;
  for (size_t i : summarised)
    for (const auto& [name, _] : m.episodes[i].cameras) camera_names.insert(name);
  for (const auto& [name, _] : m.streams) {
    const auto slash = name.find('/');
    if (slash == std::string::npos) continue;
    const auto kind = name.substr(0, slash);
    if (kind == "rgb" || kind == "depth" || kind == "pointmap" || kind == "extrinsics")
      camera_names.insert(name.substr(slash + 1));
  }

  // Cameras: intrinsics usually agree across episodes, so each distinct set is listed once.
  Json cameras = Json::array();
  for (const auto& name : camera_names) {
    std::vector<std::pair<formats::Intrinsics, int64_t>> variants;
    for (size_t i : summarised) {
      const EpisodeInfo& e = m.episodes[i];
      auto it = e.cameras.find(name);
      if (it == e.cameras.end()) continue;
      auto v = std::find_if(variants.begin(), variants.end(),
                            [&](const auto& p) { return p.first == it->second; });
      if (v == variants.end())
        variants.emplace_back(it->second, 1);
      else
        ++v->second;
    }
    Json cam;
    cam["name"] = name;
    Json camera_streams = Json::array();
    for (const auto& [stream, _] : m.streams) {
      const auto slash = stream.find('/');
      if (slash != std::string::npos && stream.substr(slash + 1) == name)
        camera_streams.push_back(stream);
    }
    cam["streams"] = camera_streams;
    int64_t with = 0;
    Json list = Json::array();
    for (const auto& [intr, count] : variants) {
      with += count;
      list.push_back({{"episodes", count}, {"intrinsics", intrinsics_json(intr)}});
    }
    cam["episodes_with_intrinsics"] = with;
    cam["intrinsics_differ"] = variants.size() > 1;
    cam["intrinsics"] = list;
    cameras.push_back(cam);
  }
  out["cameras"] = cameras;

  // Language: totals here, every segment under its episode.
  int64_t segments = 0;
  std::map<std::string, int64_t> tasks;
  for (size_t i : summarised) {
    const EpisodeInfo& e = m.episodes[i];
    segments += int64_t(e.language.size());
    for (const auto& l : e.language) ++tasks[l.task];
  }
  out["language"] = {{"segments", segments}, {"tasks", tasks}};

  Json episodes = Json::array();
  const auto first = size_t(std::min<int64_t>(offset, int64_t(m.episodes.size())));
  const size_t last = limit > 0 ? std::min(m.episodes.size(), first + size_t(limit)) : m.episodes.size();
  for (size_t i = first; i < last; ++i) {
    const EpisodeInfo& e = m.episodes[i];
    Json language = Json::array();
    for (const auto& l : e.language)
      language.push_back({{"start", l.start},
                          {"end", l.end},
                          {"text", l.text},
                          {"task", l.task},
                          {"embedding_dims", l.embedding.size()}});
    Json cams = Json::array();
    for (const auto& [name, _] : e.cameras) cams.push_back(name);
    Json names = Json::array();
    for (const auto& [name, _] : e.blocks) names.push_back(name);
    episodes.push_back({{"index", e.index},
                        {"key", e.key},
                        {"num_steps", e.num_steps},
                        {"metadata", e.metadata},
                        {"cameras", cams},
                        {"streams", names},
                        {"language", language}});
  }
  out["episode_list_offset"] = first;
  out["episode_list"] = episodes;

  Json stats = Json::object();
  for (const auto& [name, s] : m.stats) {
    Json channels = Json::array();
    for (size_t c = 0; c < s.channels.size(); ++c) {
      const auto& ch = s.channels[c];
      // Sketch quantiles are bucket midpoints, which can fall just outside the exact range.
      auto quantile = [&](double q) {
        return ch.count ? std::clamp(ch.sketch.quantile(q), ch.min, ch.max) : 0.0;
      };
      channels.push_back({{"channel", c},
                          {"count", ch.count},
                          {"nonfinite", ch.nonfinite},
                          {"mean", json_number(ch.mean)},
                          {"std", json_number(ch.std())},
                          {"min", json_number(ch.min)},
                          {"max", json_number(ch.max)},
                          {"p01", json_number(quantile(0.01))},
                          {"p50", json_number(quantile(0.50))},
                          {"p99", json_number(quantile(0.99))}});
    }
    stats[name] = channels;
  }
  out["statistics"] = stats;
  return out;
}

/// "robot=sim, success=true, source=[3]": scalars as values, containers by size.
std::string metadata_summary(const Json& metadata, size_t max_chars = 72) {
  std::string s;
  for (const auto& [key, value] : metadata.items()) {
    std::string v;
    if (value.is_string())
      v = value.get<std::string>();
    else if (value.is_object())
      v = "{" + std::to_string(value.size()) + " keys}";
    else if (value.is_array())
      v = "[" + std::to_string(value.size()) + "]";
    else
      v = value.dump();
    s += (s.empty() ? "" : ", ") + key + "=" + v;
    if (s.size() > max_chars) return s.substr(0, max_chars - 3) + "...";
  }
  return s.empty() ? "-" : s;
}

std::string str(const Json& j) { return j.is_string() ? j.get<std::string>() : j.dump(); }
std::string num_or_dash(const Json& j) { return j.is_number() ? num(j.get<double>()) : "-"; }

void print_inspect(const Json& info) {
  std::string versions;  // runs of consecutive versions as "a..b"
  const auto& list_of_versions = info["versions"];
  for (size_t i = 0; i < list_of_versions.size();) {
    size_t j = i;
    while (j + 1 < list_of_versions.size() &&
           list_of_versions[j + 1].get<int64_t>() == list_of_versions[j].get<int64_t>() + 1)
      ++j;
    versions += (versions.empty() ? "" : ", ") + list_of_versions[i].dump();
    if (j > i) versions += (j == i + 1 ? ", " : "..") + list_of_versions[j].dump();
    i = j + 1;
  }
  std::printf("dataset   %s\n", str(info["dataset"]).c_str());
  std::printf("version   %s (format %s; versions present: %s)\n", info["version"].dump().c_str(),
              info["format_version"].dump().c_str(), versions.c_str());
  std::printf("created   %s by %s\n", str(info["created_utc"]).c_str(),
              str(info["writer"]).c_str());
  std::printf("episodes  %s, %s steps\n", info["episodes"].dump().c_str(),
              info["total_steps"].dump().c_str());
  const auto disk = info["on_disk_bytes"].get<uint64_t>();
  std::printf("on disk   %s (%" PRIu64 " bytes)\n", human_bytes(disk).c_str(), disk);
  const auto& storage = info["storage"];
  if (storage["format_version"] == 2)
    std::printf("index     %s: checkpoint at version %s, %s log record(s) after it (%s); "
                "`pmp compact` folds them\n",
                human_bytes(storage["index_bytes"].get<uint64_t>()).c_str(),
                storage["checkpoint_version"].dump().c_str(),
                storage["tail_records"].dump().c_str(),
                human_bytes(storage["tail_bytes"].get<uint64_t>()).c_str());
  else
    std::printf("index     %s of format-1 manifests (`pmp upgrade` converts them)\n",
                human_bytes(storage["index_bytes"].get<uint64_t>()).c_str());
  if (!info["attrs"].empty()) std::printf("attrs     %s\n", info["attrs"].dump().c_str());
  const auto& uncommitted = info["uncommitted_files"];
  if (!uncommitted.empty()) {
    std::string list;
    for (const auto& f : uncommitted) list += (list.empty() ? "" : ", ") + str(f);
    std::printf(
        "warning: %zu uncommitted file(s) not in any version (left by an interrupted or "
        "running writer; `pmp verify --repair` removes them): %s\n",
        uncommitted.size(), list.c_str());
  }

  std::printf("\nstreams\n");
  Table streams({"name", "dtype", "shape", "codec", "stored", "raw", "ratio", "episodes"});
  for (const auto& s : info["streams"]) {
    std::string codec = str(s["codec"]);
    if (codec == "zstd" || codec == "jpeg") codec += " " + s["level"].dump();
    if (str(s["filter"]) != "none") codec += " +" + str(s["filter"]);
    std::vector<int64_t> shape = s["shape"].get<std::vector<int64_t>>();
    streams.add({str(s["name"]), str(s["dtype"]), shape_text(shape), codec,
                 human_bytes(s["stored_bytes"].get<uint64_t>()),
                 human_bytes(s["raw_bytes"].get<uint64_t>()),
                 s["ratio"].is_number() ? num(s["ratio"].get<double>()) + "x" : "-",
                 s["episodes"].dump()});
  }
  streams.print();

  if (!info["cameras"].empty()) {
    std::printf("\ncameras\n");
    Table cameras({"name", "fx", "fy", "cx", "cy", "size", "distortion", "episodes"});
    for (const auto& c : info["cameras"]) {
      const auto& list = c["intrinsics"];
      if (list.empty()) {
        cameras.add({str(c["name"]), "-", "-", "-", "-", "-", "-", "no intrinsics"});
        continue;
      }
      bool first = true;
      for (const auto& v : list) {
        const auto& k = v["intrinsics"];
        std::string note = v["episodes"].dump();
        if (first && c["intrinsics_differ"].get<bool>())
          note += " (intrinsics differ: " + std::to_string(list.size()) + " variants)";
        cameras.add({first ? str(c["name"]) : "", num(k["fx"].get<double>()),
                     num(k["fy"].get<double>()), num(k["cx"].get<double>()),
                     num(k["cy"].get<double>()), k["width"].dump() + "x" + k["height"].dump(),
                     str(k["distortion_model"]), note});
        first = false;
      }
    }
    cameras.print();
  }

  const auto& language = info["language"];
  std::string sample;
  if (info["summary_episodes"] != info["episodes"])
    sample = " (cameras and language over an even sample of " + info["summary_episodes"].dump() +
             " episodes; --summary-episodes 0 for all)";
  std::printf("\nlanguage  %s segments, %zu tasks%s\n", language["segments"].dump().c_str(),
              language["tasks"].size(), sample.c_str());
  for (const auto& [task, count] : language["tasks"].items())
    std::printf("  %-32s %s\n", task.empty() ? "(no task)" : task.c_str(), count.dump().c_str());

  std::printf("\nepisodes\n");
  Table episodes({"#", "key", "steps", "language", "metadata"});
  const auto& list = info["episode_list"];
  for (const auto& e : list)
    episodes.add({e["index"].dump(), str(e["key"]), e["num_steps"].dump(),
                  std::to_string(e["language"].size()), metadata_summary(e["metadata"])});
  episodes.print();
  const auto first = info["episode_list_offset"].get<int64_t>();
  const int64_t after = info["episodes"].get<int64_t>() - first - int64_t(list.size());
  if (first > 0 || after > 0)
    std::printf("  episodes %" PRId64 "..%" PRId64 " of %s shown; %" PRId64
                " more after (--offset N pages, --max-episodes 0 lists all)\n",
                first, first + int64_t(list.size()) - 1, info["episodes"].dump().c_str(), after);

  if (!info["statistics"].empty()) {
    std::printf("\nstatistics\n");
    Table stats({"stream", "ch", "count", "mean", "std", "min", "max", "p01", "p50", "p99"});
    for (const auto& [name, channels] : info["statistics"].items()) {
      for (const auto& c : channels) {
        std::string count = c["count"].dump();
        if (c["nonfinite"].get<uint64_t>() > 0)
          count += " (+" + c["nonfinite"].dump() + " nan/inf)";
        const bool empty = c["count"].get<uint64_t>() == 0;
        auto value = [&](const char* field) { return empty ? "-" : num_or_dash(c[field]); };
        stats.add({c["channel"].get<int>() == 0 ? name : "", c["channel"].dump(), count,
                   value("mean"), value("std"), value("min"), value("max"), value("p01"),
                   value("p50"), value("p99")});
      }
    }
    stats.print();
  }
}

void register_inspect(CLI::App& app) {
  struct Options {
    std::string dataset;
    bool json = false;
    int64_t version = -1;
    int64_t max_episodes = 50;
    int64_t offset = 0;
    int64_t summary_episodes = 10000;
  };
  auto opt = std::make_shared<Options>();
  auto* sub = app.add_subcommand("inspect", "Show what a dataset holds");
  sub->footer(
      "Prints the dataset's versions, streams (dtype, shape, codec, stored and raw bytes), "
      "cameras and intrinsics, language annotations, episodes and per-channel statistics "
      "(count, mean, std, min, max, p01/p50/p99), and warns about uncommitted files.");
  sub->add_option("DATASET", opt->dataset, "Dataset directory")->required();
  sub->add_flag("--json", opt->json, "Print one JSON object instead of text (all episodes)");
  sub->add_option("--version", opt->version, "Committed version to show (default: the latest)")
      ->check(CLI::NonNegativeNumber);
  auto* max_episodes =
      sub->add_option("--max-episodes", opt->max_episodes,
                      "Episodes listed (text default 50, --json default all); 0 lists all")
          ->check(CLI::NonNegativeNumber);
  sub->add_option("--offset", opt->offset, "First episode listed (pages through large datasets)")
      ->check(CLI::NonNegativeNumber);
  sub->add_option("--summary-episodes", opt->summary_episodes,
                  "Cameras and language summarise an even sample of this many episodes of a "
                  "larger dataset (0: every episode)")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  set_body(sub, [opt, max_episodes] {
    const auto ds = open_dataset(opt->dataset, opt->version);
    const int64_t limit = opt->json && max_episodes->count() == 0 ? 0 : opt->max_episodes;
    const Json info = describe(*ds, opt->offset, limit, opt->summary_episodes);
    if (opt->json)
      std::printf("%s\n", info.dump(2).c_str());
    else
      print_inspect(info);
    return kExitOk;
  });
}

// ---------------------------------------------------------------------------------------------
// verify

void register_verify(CLI::App& app) {
  struct Options {
    std::string dataset;
    bool repair = false;
    bool json = false;
  };
  auto opt = std::make_shared<Options>();
  auto* sub = app.add_subcommand("verify", "Check every block of a dataset; optionally repair");
  sub->footer(
      "Opens the latest version, checks every index file (manifests, log records, "
      "checkpoints), reads, checksums and decodes every block and lists every "
      "problem; exits 1 if there is any. Files no version references are warnings. --repair "
      "first sets unreadable newest manifests aside and removes files an interrupted writer "
      "left, listing each action.");
  sub->add_option("DATASET", opt->dataset, "Dataset directory")->required();
  sub->add_flag("--repair", opt->repair,
                "Repair what an interrupted writer left before verifying (takes the writer lock)");
  sub->add_flag("--json", opt->json, "Print one JSON report object instead of text");
  set_body(sub, [opt] {
    const fs::path path = opt->dataset;
    std::vector<std::string> problems, warnings, actions;
    ProgressBar* bar = nullptr;
    // Text mode prints as it goes, so that a long run shows its findings early.
    auto note = [&](std::vector<std::string>& list, const char* prefix, const std::string& msg) {
      list.push_back(msg);
      if (opt->json) return;
      if (bar) bar->clear();
      std::printf("%s: %s\n", prefix, msg.c_str());
      std::fflush(stdout);
    };
    auto repair = [&] {
      pmp::Status s = formats::repair_dataset(
          path, [&](const std::string& action) { note(actions, "repair", action); });
      if (!s.ok()) note(problems, "problem", "repair failed: " + s.message);
      return s.ok();
    };

    bool repaired = false;
    auto opened = Dataset::open(path, {.cache_bytes = 0});
    if (!opened.ok()) {
      note(problems, "problem", opened.status().message);
      if (opt->repair && opened.status().code != pmp::StatusCode::kNotFound) {
        repaired = true;
        if (repair()) {
          opened = Dataset::open(path, {.cache_bytes = 0});
          if (!opened.ok())
            note(problems, "problem", "after repair: " + opened.status().message);
        }
      }
    } else if (opt->repair) {
      repaired = true;
      repair();
    }
    formats::verify_index(path, [&](const std::string& message) {
      note(problems, "problem", message);
    });
    for (const auto& f : formats::uncommitted_files(path))
      note(warnings, "warning",
           "uncommitted file " + f.string() +
               " (no version references it: left by an interrupted or running writer; "
               "`pmp verify --repair` removes it)");

    int64_t episodes = 0, blocks = 0;
    uint64_t bytes = 0;
    if (opened.ok()) {
      const Dataset& ds = **opened;
      episodes = int64_t(ds.episodes().size());
      const auto chunks = ds.chunks_in_storage_order();
      for (const auto& c : chunks)
        for (const auto& [_, b] : c.blocks) {
          ++blocks;
          bytes += b->size;
        }
      ProgressBar progress("verifying chunks", chunks.size());
      bar = &progress;
      ds.verify([&](const std::string& message) { note(problems, "problem", message); },
                [&](size_t done, size_t) { progress.update(done); });
      bar = nullptr;
    }

    const std::string summary = std::to_string(problems.size()) +
                                (problems.size() == 1 ? " problem" : " problems") + " in " +
                                path.string();
    if (opt->json) {
      Json report;
      report["dataset"] = path.string();
      report["version"] = opened.ok() ? Json((*opened)->version()) : Json();
      report["ok"] = problems.empty();
      report["episodes"] = episodes;
      report["blocks"] = blocks;
      report["bytes"] = bytes;
      report["problems"] = problems;
      report["warnings"] = warnings;
      if (repaired) report["repairs"] = actions;
      std::printf("%s\n", report.dump(2).c_str());
    } else if (problems.empty()) {
      const std::string extra =
          warnings.empty() ? "" : " (" + std::to_string(warnings.size()) + " warnings)";
      std::printf("ok: %" PRId64 " episodes, %" PRId64 " blocks, %" PRIu64 " bytes verified%s\n",
                  episodes, blocks, bytes, extra.c_str());
    }
    if (!problems.empty()) throw UserError(summary);
    return kExitOk;
  });
}

// ---------------------------------------------------------------------------------------------
// export, render

void register_export(CLI::App& app) {
  struct Options {
    std::string dataset, episode, stream, out;
    int64_t frame = -1;
  };
  auto opt = std::make_shared<Options>();
  auto* sub = app.add_subcommand("export", "Write one stream of one episode as a .npy file");
  sub->footer(
      "Writes all steps of the stream, shaped [T, ...], or with --frame one step shaped like "
      "the stream's per-step shape. NumPy reads the file with numpy.load.");
  sub->add_option("DATASET", opt->dataset, "Dataset directory")->required();
  sub->add_option("--episode,-e", opt->episode, "Episode index or key")->required();
  sub->add_option("--stream,-s", opt->stream, "Stream name, e.g. rgb/static or actions")
      ->required();
  auto* frame = sub->add_option("--frame,-t", opt->frame, "Only this step (0-based)")
                    ->check(CLI::NonNegativeNumber);
  sub->add_option("--out,-o", opt->out, "Output .npy file (written atomically)")->required();
  set_body(sub, [opt, frame] {
    const auto ds = open_dataset(opt->dataset);
    const EpisodeInfo& e = resolve_episode(*ds, opt->episode);
    if (!e.has_stream(opt->stream)) {
      std::string names;
      for (const auto& [name, _] : e.blocks) names += (names.empty() ? "" : ", ") + name;
      throw UserError(formats::episode_context(*ds, e) + " has no stream '" + opt->stream +
                      "' (it has: " + (names.empty() ? "none" : names) + ")");
    }
    formats::Array array;
    std::string what = formats::episode_context(*ds, e) + ", stream '" + opt->stream + "'";
    if (frame->count() > 0) {
      if (opt->frame >= e.num_steps)
        throw UserError(what + ": frame " + std::to_string(opt->frame) + " outside [0, " +
                        std::to_string(e.num_steps) + ")");
      array = check(ds->read_array(e.index, opt->stream, opt->frame, opt->frame + 1));
      array.shape.erase(array.shape.begin());  // one step: the per-step shape
      what += ", frame " + std::to_string(opt->frame);
    } else {
      array = check(ds->read_array(e.index, opt->stream));
    }
    check(formats::write_npy(opt->out, array));
    std::printf("wrote %s: %s %s (%s)\n", opt->out.c_str(),
                std::string(formats::dtype_name(array.dtype)).c_str(),
                shape_text(array.shape).c_str(), what.c_str());
    return kExitOk;
  });
}

void register_render(CLI::App& app) {
  struct Options {
    std::string dataset, episode, out;
    int64_t frame = 0;
  };
  auto opt = std::make_shared<Options>();
  auto* sub = app.add_subcommand("render", "Draw one step of an episode as a PNG");
  sub->footer(
      "One column per camera; rows RGB, depth (colour map over the valid range, printed in "
      "metres) and point map (X, Y, Z scaled over the valid points, shown as R, G, B). Small "
      "images are enlarged; streams a camera lacks are grey tiles.");
  sub->add_option("DATASET", opt->dataset, "Dataset directory")->required();
  sub->add_option("--episode,-e", opt->episode, "Episode index or key")->required();
  sub->add_option("--frame,-t", opt->frame, "Step to draw (0-based)")
      ->required()
      ->check(CLI::NonNegativeNumber);
  sub->add_option("--out,-o", opt->out, "Output .png file (written atomically)")->required();
  set_body(sub, [opt] {
    const auto ds = open_dataset(opt->dataset);
    const EpisodeInfo& e = resolve_episode(*ds, opt->episode);
    check(formats::render_step_png(*ds, e.index, opt->frame, opt->out));
    std::printf("wrote %s (%s, frame %" PRId64 ")\n", opt->out.c_str(),
                formats::episode_context(*ds, e).c_str(), opt->frame);
    return kExitOk;
  });
}

// ---------------------------------------------------------------------------------------------
// compact, upgrade

void print_storage(const Json& storage) {
  std::printf("index: format %s, version %s, checkpoint at %s, %s log record(s) after it, "
              "%s on disk\n",
              storage["format_version"].dump().c_str(), storage["latest_version"].dump().c_str(),
              storage["checkpoint_version"].dump().c_str(), storage["tail_records"].dump().c_str(),
              human_bytes(storage["index_bytes"].get<uint64_t>()).c_str());
}

void register_compact(CLI::App& app) {
  struct Options {
    std::string dataset;
    bool json = false;
  };
  auto opt = std::make_shared<Options>();
  auto* sub = app.add_subcommand("compact", "Fold a dataset's commit log into one checkpoint");
  sub->footer(
      "Writes a binary checkpoint of the latest version (when it has none) and removes the log "
      "records and checkpoints older versions no longer need (the newest 16 versions stay "
      "openable), so that opening maps one file and replays nothing. Writers checkpoint on "
      "their own every 512 commits or 4 MiB of log; compact after a long job or before "
      "sharing. Data files are not touched. Takes the writer lock; format-1 datasets are "
      "upgraded first.");
  sub->add_option("DATASET", opt->dataset, "Dataset directory")->required();
  sub->add_flag("--json", opt->json, "Print the index summary as JSON");
  set_body(sub, [opt] {
    const Json before = storage_json(opt->dataset);
    const auto start = std::chrono::steady_clock::now();
    check(formats::compact_dataset(opt->dataset));
    const double seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    const Json after = storage_json(opt->dataset);
    if (opt->json) {
      std::printf("%s\n", Json{{"dataset", opt->dataset}, {"before", before}, {"after", after},
                              {"seconds", seconds}}.dump(2).c_str());
    } else {
      std::printf("compacted %s in %.2f s (%s log record(s) folded)\n", opt->dataset.c_str(),
                  seconds, before["tail_records"].dump().c_str());
      print_storage(after);
    }
    return kExitOk;
  });
}

void register_upgrade(CLI::App& app) {
  struct Options {
    std::string dataset;
    bool json = false;
  };
  auto opt = std::make_shared<Options>();
  auto* sub = app.add_subcommand("upgrade", "Rewrite a format-1 dataset's index as format 2");
  sub->footer(
      "Format 1 keeps one JSON manifest of every episode per version; format 2 keeps a small "
      "log record per commit and binary checkpoints (formats/SPEC.md). Upgrade writes a "
      "checkpoint of the latest version, then removes the old manifests (older versions are "
      "no longer openable). Data files are not touched, and a crash at any moment leaves a "
      "dataset that opens at the same version. Format-2 datasets are left as they are. Any "
      "pmp writer upgrades a format-1 dataset it opens.");
  sub->add_option("DATASET", opt->dataset, "Dataset directory")->required();
  sub->add_flag("--json", opt->json, "Print the report as JSON");
  set_body(sub, [opt] {
    const auto report = check(formats::upgrade_dataset(opt->dataset));
    const Json out = {{"dataset", opt->dataset},
                      {"from_format", report.from_format},
                      {"to_format", report.to_format},
                      {"version", report.version},
                      {"episodes", report.episodes},
                      {"manifests_removed", report.manifests_removed},
                      {"storage", storage_json(opt->dataset)}};
    if (opt->json) {
      std::printf("%s\n", out.dump(2).c_str());
    } else if (report.from_format == report.to_format) {
      std::printf("%s is format %d already; nothing to do\n", opt->dataset.c_str(),
                  report.to_format);
    } else {
      std::printf("upgraded %s from format %d to %d at version %" PRId64 " (%" PRId64
                  " episodes; %" PRId64 " manifest(s) removed, data untouched)\n",
                  opt->dataset.c_str(), report.from_format, report.to_format, report.version,
                  report.episodes, report.manifests_removed);
      print_storage(out["storage"]);
    }
    return kExitOk;
  });
}

}  // namespace

void register_format_commands(CLI::App& app) {
  register_inspect(app);
  register_verify(app);
  register_compact(app);
  register_upgrade(app);
  register_export(app);
  register_render(app);
}

}  // namespace pmp::cli
