// summarize(): the record `pmp inspect` prints, built from a version's index plus the episodes
// it lists or samples; to_json(): that record as `pmp inspect --json` prints it.
#include "pmp/formats/summary.hpp"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <set>
#include <string_view>
#include <utility>

#include "pmp/core/error.hpp"
#include "pmp/formats/dataset.hpp"

namespace pmp::formats {

namespace {

using SummaryJson = nlohmann::ordered_json;  // keeps fields in the order they are documented

/// Bytes of every regular file under `dir`.
uint64_t summary_tree_bytes(const std::filesystem::path& dir) {
  uint64_t total = 0;
  std::error_code ec;
  for (auto it = std::filesystem::recursive_directory_iterator(dir, ec);
       !ec && it != std::filesystem::end(it); it.increment(ec)) {
    std::error_code size_ec;  // a file removed meanwhile is skipped, not counted as -1
    if (it->is_regular_file(size_ec)) {
      const auto n = it->file_size(size_ec);
      if (!size_ec) total += n;
    }
  }
  return total;
}

IntrinsicsSummary summarize_intrinsics(const Intrinsics& c) {
  return {.fx = c.fx,
          .fy = c.fy,
          .cx = c.cx,
          .cy = c.cy,
          .width = c.width,
          .height = c.height,
          .distortion_model = c.distortion_model,
          .distortion = c.distortion,
          .convention = c.convention};
}

/// Streams with storage summed over every block of every episode, read from the index rows so
/// that no episode is decoded for it.
std::vector<StreamSummary> summarize_streams(const Manifest& m) {
  struct Totals {
    int64_t episodes = 0, blocks = 0;
    uint64_t stored = 0, raw = 0;
    int64_t last_episode = -1;
  };
  std::map<std::string, Totals, std::less<>> totals;
  for (size_t i = 0; i < m.episodes.size(); ++i)
    m.episodes.for_each_block(i, [&](std::string_view stream, const BlockRef& b) {
      auto it = totals.find(stream);
      if (it == totals.end()) it = totals.emplace(std::string(stream), Totals{}).first;
      Totals& t = it->second;
      if (t.last_episode != int64_t(i)) {
        ++t.episodes;
        t.last_episode = int64_t(i);
      }
      t.stored += b.size;
      t.raw += b.raw_size;
      ++t.blocks;
    });
  std::vector<StreamSummary> out;
  for (const auto& [name, spec] : m.streams) {
    const auto it = totals.find(name);
    const Totals t = it == totals.end() ? Totals{} : it->second;
    out.push_back(
        {.name = name,
         .dtype = std::string(dtype_name(spec.dtype)),
         .shape = spec.shape,
         .codec = std::string(codec_name(spec.codec)),
         .level = spec.level,
         .filter = std::string(filter_name(spec.filter)),
         .attrs_json = spec.attrs.dump(),
         .episodes = t.episodes,
         .blocks = t.blocks,
         .stored_bytes = t.stored,
         .raw_bytes = t.raw,
         .ratio = t.stored ? std::optional(double(t.raw) / double(t.stored)) : std::nullopt});
  }
  return out;
}

/// The episodes cameras and language cover: all `n`, or `wanted` of them spread evenly, so
/// that a summary of a large dataset stays quick.
std::vector<size_t> summary_sample(size_t n, int64_t wanted) {
  std::vector<size_t> out;
  if (wanted <= 0 || n <= size_t(wanted)) {
    for (size_t i = 0; i < n; ++i) out.push_back(i);
  } else {
    for (int64_t k = 0; k < wanted; ++k)
      out.push_back(size_t(double(k) * double(n) / double(wanted)));
  }
  return out;
}

/// Cameras named by the sampled episodes' intrinsics or by "<kind>/<camera>" streams. The
/// intrinsics usually agree across episodes, so each distinct set is listed once.
std::vector<CameraSummary> summarize_cameras(const Manifest& m, const std::vector<size_t>& sample) {
  std::set<std::string> names;
  for (size_t i : sample)
    for (const auto& [name, _] : m.episodes[i].cameras) names.insert(name);
  for (const auto& [name, _] : m.streams) {
    const auto slash = name.find('/');
    if (slash == std::string::npos) continue;
    const auto kind = name.substr(0, slash);
    if (kind == "rgb" || kind == "depth" || kind == "pointmap" || kind == "extrinsics")
      names.insert(name.substr(slash + 1));
  }
  std::vector<CameraSummary> out;
  for (const auto& name : names) {
    std::vector<std::pair<Intrinsics, int64_t>> variants;
    for (size_t i : sample) {
      const EpisodeInfo& e = m.episodes[i];
      const auto it = e.cameras.find(name);
      if (it == e.cameras.end()) continue;
      auto v = std::find_if(variants.begin(), variants.end(),
                            [&](const auto& p) { return p.first == it->second; });
      if (v == variants.end())
        variants.emplace_back(it->second, 1);
      else
        ++v->second;
    }
    CameraSummary cam{.name = name};
    // Every "<anything>/<camera>" stream, pointmap_valid/<camera> included.
    for (const auto& [stream, _] : m.streams) {
      const auto slash = stream.find('/');
      if (slash != std::string::npos && stream.substr(slash + 1) == name)
        cam.streams.push_back(stream);
    }
    for (const auto& [intrinsics, count] : variants) {
      cam.episodes_with_intrinsics += count;
      cam.intrinsics.push_back({.episodes = count, .intrinsics = summarize_intrinsics(intrinsics)});
    }
    cam.intrinsics_differ = variants.size() > 1;
    out.push_back(std::move(cam));
  }
  return out;
}

EpisodeSummary summarize_episode(const EpisodeInfo& e) {
  EpisodeSummary out{
      .index = e.index, .key = e.key, .num_steps = e.num_steps, .metadata_json = e.metadata.dump()};
  for (const auto& [name, _] : e.cameras) out.cameras.push_back(name);
  for (const auto& [name, _] : e.blocks) out.streams.push_back(name);
  for (const auto& l : e.language)
    out.language.push_back({.start = l.start,
                            .end = l.end,
                            .text = l.text,
                            .task = l.task,
                            .embedding_dims = int64_t(l.embedding.size())});
  return out;
}

std::vector<StreamStatistics> summarize_statistics(const Manifest& m) {
  std::vector<StreamStatistics> out;
  for (const auto& [name, s] : m.stats) {
    StreamStatistics stream{.stream = name};
    for (size_t c = 0; c < s.channels.size(); ++c) {
      const ChannelStats& ch = s.channels[c];
      // Sketch quantiles are bucket midpoints, which can fall just outside the exact range.
      auto quantile = [&](double q) {
        return ch.count ? std::clamp(ch.sketch.quantile(q), ch.min, ch.max) : 0.0;
      };
      stream.channels.push_back({.channel = int64_t(c),
                                 .count = ch.count,
                                 .nonfinite = ch.nonfinite,
                                 .mean = ch.mean,
                                 .std = ch.std(),
                                 .min = ch.min,
                                 .max = ch.max,
                                 .p01 = quantile(0.01),
                                 .p50 = quantile(0.50),
                                 .p99 = quantile(0.99)});
    }
    out.push_back(std::move(stream));
  }
  return out;
}

/// summarize() once its options are checked; decoding an episode may throw.
DatasetSummary summarize_checked(const Dataset& ds, const SummaryOptions& options) {
  const Manifest& m = ds.manifest();
  const size_t n = m.episodes.size();
  DatasetSummary out;
  out.path = ds.path().string();
  out.version = m.version;
  out.format_version = m.format_version;
  out.created_utc = m.created_utc;
  out.writer = m.writer;
  out.versions = list_versions(ds.path());
  for (const auto& f : uncommitted_files(ds.path()))
    out.uncommitted_files.push_back(f.lexically_relative(ds.path()).string());
  out.episode_count = int64_t(n);
  out.total_steps = ds.total_steps();
  out.on_disk_bytes = summary_tree_bytes(ds.path());
  const StorageInfo s = storage_info(ds.path());
  out.storage = {.format_version = s.format_version,
                 .latest_version = s.latest_version,
                 .checkpoint_version = s.checkpoint_version,
                 .tail_records = s.tail_records,
                 .tail_bytes = s.tail_bytes,
                 .checkpoint_bytes = s.checkpoint_bytes,
                 .index_bytes = s.index_bytes};
  out.attrs_json = m.attrs.dump();
  out.streams = summarize_streams(m);

  const std::vector<size_t> sample = summary_sample(n, options.summary_episodes);
  out.summary_episodes = int64_t(sample.size());
  out.cameras = summarize_cameras(m, sample);
  for (size_t i : sample)
    for (const auto& l : m.episodes[i].language) {
      ++out.language.segments;
      ++out.language.tasks[l.task];
    }

  const auto first = size_t(std::min<int64_t>(options.offset, int64_t(n)));
  const size_t last = options.limit > 0 ? std::min(n, first + size_t(options.limit)) : n;
  out.episode_page.offset = int64_t(first);
  for (size_t i = first; i < last; ++i)
    out.episode_page.episodes.push_back(summarize_episode(m.episodes[i]));

  out.statistics = summarize_statistics(m);
  return out;
}

/// A JSON number, or null for NaN/inf (which JSON cannot hold).
SummaryJson summary_json_number(double v) {
  return std::isfinite(v) ? SummaryJson(v) : SummaryJson(nullptr);
}

/// JSON text of the record back as JSON; "" (a record not made by summarize()) is null.
SummaryJson summary_parsed_json(const std::string& text) {
  return text.empty() ? SummaryJson() : SummaryJson::parse(text);
}

SummaryJson summary_intrinsics_json(const IntrinsicsSummary& c) {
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

}  // namespace

Result<DatasetSummary> summarize(const Dataset& ds, const SummaryOptions& options) {
  if (options.offset < 0 || options.limit < 0 || options.summary_episodes < 0)
    return make_error(StatusCode::kInvalidArgument,
                      "summary of dataset " + ds.path().string() +
                          ": offset, limit and summary_episodes must be >= 0, got " +
                          std::to_string(options.offset) + ", " + std::to_string(options.limit) +
                          ", " + std::to_string(options.summary_episodes));
  // Episodes of a checkpoint are decoded on first access and throw if their bytes do not parse.
  try {
    return summarize_checked(ds, options);
  } catch (...) {
    return status_of_current_exception();
  }
}

SummaryJson to_json(const DatasetSummary& s) {
  SummaryJson out;
  out["dataset"] = s.path;
  out["version"] = s.version;
  out["format_version"] = s.format_version;
  out["created_utc"] = s.created_utc;
  out["writer"] = s.writer;
  out["versions"] = s.versions;
  out["uncommitted_files"] = s.uncommitted_files;
  out["episodes"] = s.episode_count;
  out["total_steps"] = s.total_steps;
  out["on_disk_bytes"] = s.on_disk_bytes;
  const StorageSummary& st = s.storage;
  out["storage"] = {{"format_version", st.format_version},
                    {"latest_version", st.latest_version},
                    {"checkpoint_version", st.checkpoint_version},
                    {"tail_records", st.tail_records},
                    {"tail_bytes", st.tail_bytes},
                    {"checkpoint_bytes", st.checkpoint_bytes},
                    {"index_bytes", st.index_bytes}};
  out["attrs"] = summary_parsed_json(s.attrs_json);

  SummaryJson streams = SummaryJson::array();
  for (const StreamSummary& x : s.streams)
    streams.push_back({{"name", x.name},
                       {"dtype", x.dtype},
                       {"shape", x.shape},
                       {"codec", x.codec},
                       {"level", x.level},
                       {"filter", x.filter},
                       {"attrs", summary_parsed_json(x.attrs_json)},
                       {"episodes", x.episodes},
                       {"blocks", x.blocks},
                       {"stored_bytes", x.stored_bytes},
                       {"raw_bytes", x.raw_bytes},
                       {"ratio", x.ratio ? summary_json_number(*x.ratio) : SummaryJson()}});
  out["streams"] = streams;
  out["summary_episodes"] = s.summary_episodes;

  SummaryJson cameras = SummaryJson::array();
  for (const CameraSummary& c : s.cameras) {
    SummaryJson cam;
    cam["name"] = c.name;
    cam["streams"] = c.streams;
    cam["episodes_with_intrinsics"] = c.episodes_with_intrinsics;
    cam["intrinsics_differ"] = c.intrinsics_differ;
    SummaryJson list = SummaryJson::array();
    for (const IntrinsicsVariant& v : c.intrinsics)
      list.push_back(
          {{"episodes", v.episodes}, {"intrinsics", summary_intrinsics_json(v.intrinsics)}});
    cam["intrinsics"] = list;
    cameras.push_back(cam);
  }
  out["cameras"] = cameras;
  out["language"] = {{"segments", s.language.segments}, {"tasks", s.language.tasks}};

  SummaryJson episodes = SummaryJson::array();
  for (const EpisodeSummary& e : s.episode_page.episodes) {
    SummaryJson language = SummaryJson::array();
    for (const SegmentSummary& l : e.language)
      language.push_back({{"start", l.start},
                          {"end", l.end},
                          {"text", l.text},
                          {"task", l.task},
                          {"embedding_dims", l.embedding_dims}});
    episodes.push_back({{"index", e.index},
                        {"key", e.key},
                        {"num_steps", e.num_steps},
                        {"metadata", summary_parsed_json(e.metadata_json)},
                        {"cameras", e.cameras},
                        {"streams", e.streams},
                        {"language", language}});
  }
  out["episode_list_offset"] = s.episode_page.offset;
  out["episode_list"] = episodes;

  SummaryJson stats = SummaryJson::object();
  for (const StreamStatistics& x : s.statistics) {
    SummaryJson channels = SummaryJson::array();
    for (const ChannelSummary& c : x.channels)
      channels.push_back({{"channel", c.channel},
                          {"count", c.count},
                          {"nonfinite", c.nonfinite},
                          {"mean", summary_json_number(c.mean)},
                          {"std", summary_json_number(c.std)},
                          {"min", summary_json_number(c.min)},
                          {"max", summary_json_number(c.max)},
                          {"p01", summary_json_number(c.p01)},
                          {"p50", summary_json_number(c.p50)},
                          {"p99", summary_json_number(c.p99)}});
    stats[x.stream] = channels;
  }
  out["statistics"] = stats;
  return out;
}

}  // namespace pmp::formats
