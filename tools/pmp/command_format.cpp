// `pmp inspect`, `pmp verify`, `pmp export`, `pmp render`: looking into datasets.
// `pmp compact`, `pmp upgrade`: maintaining their index.
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cinttypes>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cli.hpp"
#include "pmp/core/text.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/formats/npy.hpp"
#include "pmp/formats/render.hpp"
#include "pmp/formats/summary.hpp"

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

Json storage_json(const fs::path& path) {
  const formats::StorageInfo s = formats::storage_info(path);
  return {{"format_version", s.format_version},
          {"latest_version", s.latest_version},
          {"checkpoint_version", s.checkpoint_version},
          {"tail_records", s.tail_records},
          {"tail_bytes", s.tail_bytes},
          {"checkpoint_bytes", s.checkpoint_bytes},
          {"index_bytes", s.index_bytes}};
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

/// A statistic for the table: "-" where it is not a finite number.
std::string num_or_dash(double v) { return std::isfinite(v) ? num(v) : "-"; }

void print_inspect(const formats::DatasetSummary& info) {
  std::string versions;  // runs of consecutive versions as "a..b"
  const auto& list_of_versions = info.versions;
  for (size_t i = 0; i < list_of_versions.size();) {
    size_t j = i;
    while (j + 1 < list_of_versions.size() && list_of_versions[j + 1] == list_of_versions[j] + 1)
      ++j;
    versions += (versions.empty() ? "" : ", ") + std::to_string(list_of_versions[i]);
    if (j > i) versions += (j == i + 1 ? ", " : "..") + std::to_string(list_of_versions[j]);
    i = j + 1;
  }
  std::printf("dataset   %s\n", info.path.c_str());
  std::printf("version   %" PRId64 " (format %d; versions present: %s)\n", info.version,
              info.format_version, versions.c_str());
  std::printf("created   %s by %s\n", info.created_utc.c_str(), info.writer.c_str());
  std::printf("episodes  %" PRId64 ", %" PRId64 " steps\n", info.episode_count, info.total_steps);
  std::printf("on disk   %s (%" PRIu64 " bytes)\n", human_bytes(info.on_disk_bytes).c_str(),
              info.on_disk_bytes);
  const auto& storage = info.storage;
  if (storage.format_version == 2)
    std::printf("index     %s: checkpoint at version %" PRId64 ", %" PRId64
                " log record(s) after it (%s); `pmp compact` folds them\n",
                human_bytes(storage.index_bytes).c_str(), storage.checkpoint_version,
                storage.tail_records, human_bytes(storage.tail_bytes).c_str());
  else
    std::printf("index     %s of format-1 manifests (`pmp upgrade` converts them)\n",
                human_bytes(storage.index_bytes).c_str());
  if (!Json::parse(info.attrs_json).empty()) std::printf("attrs     %s\n", info.attrs_json.c_str());
  const auto& uncommitted = info.uncommitted_files;
  if (!uncommitted.empty()) {
    std::string list;
    for (const auto& f : uncommitted) list += (list.empty() ? "" : ", ") + f;
    std::printf(
        "warning: %zu uncommitted file(s) not in any version (left by an interrupted or "
        "running writer; `pmp verify --repair` removes them): %s\n",
        uncommitted.size(), list.c_str());
  }

  std::printf("\nstreams\n");
  Table streams({"name", "dtype", "shape", "codec", "stored", "raw", "ratio", "episodes"});
  for (const auto& s : info.streams) {
    std::string codec = s.codec;
    if (codec == "zstd" || codec == "jpeg") codec += " " + std::to_string(s.level);
    if (s.filter != "none") codec += " +" + s.filter;
    streams.add({s.name, s.dtype, shape_text(s.shape), codec, human_bytes(s.stored_bytes),
                 human_bytes(s.raw_bytes), s.ratio ? num(*s.ratio) + "x" : "-",
                 std::to_string(s.episodes)});
  }
  streams.print();

  if (!info.cameras.empty()) {
    std::printf("\ncameras\n");
    Table cameras({"name", "fx", "fy", "cx", "cy", "size", "distortion", "episodes"});
    for (const auto& c : info.cameras) {
      const auto& list = c.intrinsics;
      if (list.empty()) {
        cameras.add({c.name, "-", "-", "-", "-", "-", "-", "no intrinsics"});
        continue;
      }
      bool first = true;
      for (const auto& v : list) {
        const auto& k = v.intrinsics;
        std::string note = std::to_string(v.episodes);
        if (first && c.intrinsics_differ)
          note += " (intrinsics differ: " + std::to_string(list.size()) + " variants)";
        cameras.add({first ? c.name : "", num(k.fx), num(k.fy), num(k.cx), num(k.cy),
                     std::to_string(k.width) + "x" + std::to_string(k.height), k.distortion_model,
                     note});
        first = false;
      }
    }
    cameras.print();
  }

  const auto& language = info.language;
  std::string sample;
  if (info.summary_episodes != info.episode_count)
    sample = " (cameras and language over an even sample of " +
             std::to_string(info.summary_episodes) + " episodes; --summary-episodes 0 for all)";
  std::printf("\nlanguage  %" PRId64 " segments, %zu tasks%s\n", language.segments,
              language.tasks.size(), sample.c_str());
  for (const auto& [task, count] : language.tasks)
    std::printf("  %-32s %" PRId64 "\n", task.empty() ? "(no task)" : task.c_str(), count);

  std::printf("\nepisodes\n");
  Table episodes({"#", "key", "steps", "language", "metadata"});
  const auto& list = info.episode_page.episodes;
  for (const auto& e : list)
    episodes.add({std::to_string(e.index), e.key, std::to_string(e.num_steps),
                  std::to_string(e.language.size()),
                  metadata_summary(Json::parse(e.metadata_json))});
  episodes.print();
  const int64_t first = info.episode_page.offset;
  const int64_t after = info.episode_count - first - int64_t(list.size());
  if (first > 0 || after > 0)
    std::printf("  episodes %" PRId64 "..%" PRId64 " of %" PRId64 " shown; %" PRId64
                " more after (--offset N pages, --max-episodes 0 lists all)\n",
                first, first + int64_t(list.size()) - 1, info.episode_count, after);

  if (!info.statistics.empty()) {
    std::printf("\nstatistics\n");
    Table stats({"stream", "ch", "count", "mean", "std", "min", "max", "p01", "p50", "p99"});
    for (const auto& s : info.statistics) {
      for (const auto& c : s.channels) {
        std::string count = std::to_string(c.count);
        if (c.nonfinite > 0) count += " (+" + std::to_string(c.nonfinite) + " nan/inf)";
        auto value = [&](double v) { return c.count == 0 ? "-" : num_or_dash(v); };
        stats.add({c.channel == 0 ? s.stream : "", std::to_string(c.channel), count, value(c.mean),
                   value(c.std), value(c.min), value(c.max), value(c.p01), value(c.p50),
                   value(c.p99)});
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
    const formats::DatasetSummary summary = check(formats::summarize(
        *ds, {.offset = opt->offset, .limit = limit, .summary_episodes = opt->summary_episodes}));
    if (opt->json)
      std::printf("%s\n", formats::to_json(summary).dump(2).c_str());
    else
      print_inspect(summary);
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
          if (!opened.ok()) note(problems, "problem", "after repair: " + opened.status().message);
        }
      }
    } else if (opt->repair) {
      repaired = true;
      repair();
    }
    formats::verify_index(path,
                          [&](const std::string& message) { note(problems, "problem", message); });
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
  std::printf(
      "index: format %s, version %s, checkpoint at %s, %s log record(s) after it, "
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
      std::printf(
          "%s\n",
          Json{
              {"dataset", opt->dataset}, {"before", before}, {"after", after}, {"seconds", seconds}}
              .dump(2)
              .c_str());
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
