// Listing, loading and pruning a dataset's versions; format 2 log records.
#include "storage.hpp"

#include <algorithm>

#include "checkpoint.hpp"
#include "file_io.hpp"
#include "layout.hpp"
#include "manifest_json.hpp"
#include "pmp/core/json_reader.hpp"

namespace pmp::formats {

namespace fs = std::filesystem;
using fields::FieldError;
using fields::get;
using fields::get_array;
using fields::get_as;
using fields::get_object;
using nlohmann::json;

namespace detail {

namespace {

std::vector<int64_t> list_dir(const fs::path& dir, std::string_view ext) {
  std::vector<int64_t> versions;
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator(dir, ec)) {
    if (auto v = layout::parse_version_file_name(entry.path().filename().string(), ext))
      if (entry.is_regular_file(ec)) versions.push_back(*v);
  }
  std::sort(versions.begin(), versions.end());
  return versions;
}

Status not_found(const fs::path& root, const std::string& why) {
  return make_error(StatusCode::kNotFound, "dataset " + root.string() + ": " + why);
}

}  // namespace

int Listing::format() const {
  if (!log.empty() || !checkpoints.empty()) return 2;
  return manifests.empty() ? 0 : 1;
}

int64_t Listing::latest() const {
  if (format() == 1) return manifests.back();
  int64_t v = 0;
  if (!log.empty()) v = log.back();
  if (!checkpoints.empty()) v = std::max(v, checkpoints.back());
  return v;
}

Listing list_storage(const fs::path& root) {
  Listing l;
  l.manifests = list_dir(root / layout::kVersionsDir, ".pmpm");
  l.log = list_dir(root / layout::kLogDir, ".pmpl");
  l.checkpoints = list_dir(root / layout::kCheckpointsDir, ".pmpc");
  return l;
}

namespace {

/// One attempt of load_version. Sets `vanished` when a file the listing named was gone when
/// read: a writer pruned it meanwhile, after publishing what replaces it.
Result<Manifest> load_listed_version(const fs::path& root, int64_t version, bool& vanished) {
  const Listing listing = list_storage(root);
  const std::string who = "dataset " + root.string();
  if (listing.format() == 0)
    return not_found(root, "no committed version (no log/, checkpoints/ or versions/)");
  const int64_t latest = listing.latest();
  const int64_t want = version < 0 ? latest : version;
  if (want < 1 || want > latest)
    return not_found(root, "version " + std::to_string(want) + " does not exist (latest is " +
                               std::to_string(latest) + ")");

  if (listing.format() == 1) {
    const fs::path path = layout::manifest_path(root, want);
    auto bytes = read_file(path);
    if (!bytes.ok()) vanished = bytes.status().code == StatusCode::kNotFound;
    if (!bytes.ok())
      return make_error(bytes.status().code,
                        who + ": version " + std::to_string(want) + ": " + bytes.status().message);
    auto m = parse_manifest(*bytes, path.string());
    if (!m.ok()) return make_error(m.status().code, who + ": " + m.status().message);
    if (m->version != want)
      return make_error(StatusCode::kCorrupt, who + ": " + path.filename().string() +
                                                  " claims version " + std::to_string(m->version));
    return m;
  }

  // Newest checkpoint at or below the version that opens; an unreadable one falls back to the
  // one before it (the writer keeps it and the log records since).
  Status first_error;
  std::shared_ptr<const CheckpointIndex> base;
  for (auto it = listing.checkpoints.rbegin(); it != listing.checkpoints.rend(); ++it) {
    if (*it > want) continue;
    const fs::path path = layout::checkpoint_path(root, *it);
    auto index = CheckpointIndex::open(path, who + ": checkpoint " + path.filename().string());
    if (index.ok() && (*index)->header().version == *it) {
      base = std::move(index).value();
      break;
    }
    if (!index.ok() && index.status().code == StatusCode::kNotFound) vanished = true;
    if (first_error.ok())
      first_error = index.ok()
                        ? make_error(StatusCode::kCorrupt, who + ": " + path.filename().string() +
                                                               " claims another version")
                        : index.status();
  }
  Manifest m;
  m.format_version = 2;
  if (base) {
    copy_header(base->header(), m);
    m.episodes = EpisodeTable(base);
  }
  std::set<std::string> keys;
  for (int64_t v = m.version + 1; v <= want; ++v) {
    const fs::path path = layout::log_path(root, v);
    auto bytes = read_file(path);
    if (!bytes.ok()) {
      if (bytes.status().code == StatusCode::kNotFound) vanished = true;
      if (!first_error.ok()) return first_error;
      return make_error(
          bytes.status().code == StatusCode::kNotFound ? StatusCode::kCorrupt : bytes.status().code,
          who + ": version " + std::to_string(want) + " needs log record " +
              path.filename().string() + ": " + bytes.status().message);
    }
    Status s = apply_log_record(m, *bytes, who + ": log record " + path.filename().string(), keys);
    if (!s.ok()) return first_error.ok() ? s : first_error;
  }
  return m;
}

}  // namespace

Result<Manifest> load_version(const fs::path& root, int64_t version) {
  // A writer prunes only after publishing what replaces the pruned files, so listing again
  // finds them; a few attempts cover a writer that checkpoints in a tight loop.
  for (int attempt = 0;; ++attempt) {
    bool vanished = false;
    auto m = load_listed_version(root, version, vanished);
    if (m.ok() || !vanished || attempt == 8) return m;
  }
}

// --- Log records ------------------------------------------------------------------------------

std::string serialize_log_record(const Manifest& m, const CommitDelta& d) {
  json body = {{"format", "pmp-dataset-log"},
               {"format_version", kFormatVersion},
               {"version", m.version},
               {"created_utc", m.created_utc},
               {"writer", m.writer},
               {"files_before", d.first_file},
               {"episodes_before", d.first_episode}};
  if (d.attrs) body["attrs"] = m.attrs;
  body["files"] =
      std::vector<std::string>(m.files.begin() + std::ptrdiff_t(d.first_file), m.files.end());
  json streams = json::object();
  for (const auto& name : d.streams) streams[name] = stream_to_json(m.streams.at(name));
  body["streams"] = std::move(streams);
  json episodes = json::array();
  for (size_t i = d.first_episode; i < m.episodes.size(); ++i)
    episodes.push_back(episode_to_json(m.episodes[i]));
  body["episodes"] = std::move(episodes);
  json extends = json::array();
  for (const auto& [index, added] : d.extended) {
    const EpisodeInfo& e = m.episodes[size_t(index)];
    json cameras = json::object();
    for (const auto& [name, c] : e.cameras) cameras[name] = intrinsics_to_json(c);
    json blocks = json::object();
    for (const auto& stream : added) blocks[stream] = blocks_to_json(e.blocks.at(stream));
    extends.push_back(
        {{"index", index}, {"cameras", std::move(cameras)}, {"blocks", std::move(blocks)}});
  }
  body["extends"] = std::move(extends);
  // Statistics of what this commit added, merged into the committed ones on replay (mean/M2
  // by Chan's formula, sketch buckets add), so the record does not grow with the dataset.
  json stats = json::object();
  for (const auto& [name, delta] : d.stats) stats[name] = delta.to_json();
  body["stats"] = std::move(stats);
  std::string text = body.dump();
  text += '\n';
  return frame("PMPL", kFormatVersion, std::move(text));
}

Status apply_log_record(Manifest& m, std::string_view bytes, const std::string& origin,
                        std::set<std::string>& keys) {
  auto body = unframe(bytes, "PMPL", kFormatVersion, origin, nullptr);
  if (!body.ok()) return body.status();
  try {
    const json j = json::parse(*body);
    const std::string p = "log";
    if (get<std::string>(j, "format", p) != "pmp-dataset-log")
      throw FieldError("log.format: not 'pmp-dataset-log'");
    const auto version = get<int64_t>(j, "version", p);
    if (version != m.version + 1)
      throw FieldError("log.version: " + std::to_string(version) + " follows version " +
                       std::to_string(m.version));
    if (get<uint64_t>(j, "files_before", p) != m.files.size() ||
        get<uint64_t>(j, "episodes_before", p) != m.episodes.size())
      throw FieldError("log: written on another state (files or episodes before it differ)");
    m.version = version;
    m.created_utc = get<std::string>(j, "created_utc", p);
    m.writer = get<std::string>(j, "writer", p);
    if (j.contains("attrs")) m.attrs = get_object(j, "attrs", p);
    for (const auto& f : get_array(j, "files", p))
      m.files.push_back(checked_file_name(f, p + ".files[]"));
    for (const auto& [name, s] : get_object(j, "streams", p).items()) {
      StreamSpec spec = stream_from_json(name, s, p + ".streams." + name);
      auto it = m.streams.find(name);
      if (it != m.streams.end() &&
          (it->second.dtype != spec.dtype || it->second.shape != spec.shape))
        throw FieldError(p + ".streams." + name + ": redeclared with another dtype or shape");
      m.streams[name] = std::move(spec);
    }
    for (const auto& e : get_array(j, "episodes", p)) {
      const auto index = int64_t(m.episodes.size());
      auto episode = episode_from_json(e, index, m.streams, m.files.size(),
                                       p + ".episodes[" + std::to_string(index) + "]");
      if (m.episodes.base() && m.episodes.base()->find(episode.key))
        throw FieldError(p + ".episodes: duplicate key '" + episode.key + "'");
      if (!keys.insert(episode.key).second)
        throw FieldError(p + ".episodes: duplicate key '" + episode.key + "'");
      m.episodes.push_back(std::move(episode));
    }
    for (const auto& x : get_array(j, "extends", p)) {
      const auto index = get<int64_t>(x, "index", p + ".extends[]");
      const std::string xp = p + ".extends[" + std::to_string(index) + "]";
      if (index < 0 || index >= int64_t(m.episodes.size()))
        throw FieldError(xp + ": no such episode");
      EpisodeInfo& e = m.episodes.mutable_at(size_t(index));
      for (const auto& [name, c] : get_object(x, "cameras", xp).items())
        e.cameras[name] = intrinsics_from_json(c, xp + ".cameras." + name);
      for (const auto& [stream, list] : get_object(x, "blocks", xp).items()) {
        auto spec = m.streams.find(stream);
        if (spec == m.streams.end())
          throw FieldError(xp + ".blocks." + stream + ": stream is not declared");
        if (e.has_stream(stream))
          throw FieldError(xp + ".blocks." + stream + ": episode has it already");
        e.blocks[stream] = blocks_from_json(list, spec->second, m.files.size(), e.num_steps,
                                            xp + ".blocks." + stream);
      }
    }
    for (const auto& [name, s] : get_object(j, "stats", p).items())
      m.stats[name].merge(stats_from_json(name, s, m.streams, p + ".stats." + name));
  } catch (const std::exception& e) {
    return make_error(StatusCode::kCorrupt, origin + ": " + e.what());
  }
  return OkStatus();
}

// --- Pruning ----------------------------------------------------------------------------------

void prune_storage(const fs::path& root, int keep_versions) {
  const Listing l = list_storage(root);
  if (l.checkpoints.empty()) return;  // the log from version 1 is all there is
  const int64_t oldest_kept = l.latest() - std::max(1, keep_versions) + 1;
  // The checkpoint the oldest kept version opens from, and never the newest one alone: its
  // predecessor stays so that an unreadable newest checkpoint falls back to it.
  int64_t floor_checkpoint = -1;
  for (int64_t c : l.checkpoints)
    if (c <= oldest_kept) floor_checkpoint = c;
  if (l.checkpoints.size() >= 2)
    floor_checkpoint = floor_checkpoint < 0
                           ? l.checkpoints[l.checkpoints.size() - 2]
                           : std::min(floor_checkpoint, l.checkpoints[l.checkpoints.size() - 2]);
  if (floor_checkpoint < 0) return;
  std::error_code ec;
  for (int64_t c : l.checkpoints)
    if (c < floor_checkpoint) fs::remove(layout::checkpoint_path(root, c), ec);
  for (int64_t v : l.log)
    if (v <= floor_checkpoint) fs::remove(layout::log_path(root, v), ec);
}

}  // namespace detail

std::vector<int64_t> list_versions(const fs::path& dataset) {
  const detail::Listing l = detail::list_storage(dataset);
  if (l.format() == 1) return l.manifests;
  if (l.format() == 0) return {};
  // Openable: a checkpoint, or a log record whose predecessors back to a checkpoint (or to
  // version 1) are all present.
  std::set<int64_t> out(l.checkpoints.begin(), l.checkpoints.end());
  for (int64_t v : l.log) {
    const int64_t prev = v - 1;
    if (prev == 0 || out.count(prev)) out.insert(v);
  }
  return {out.begin(), out.end()};
}

StorageInfo storage_info(const fs::path& dataset) {
  const detail::Listing l = detail::list_storage(dataset);
  StorageInfo info;
  info.format_version = l.format();
  if (info.format_version == 0) return info;
  info.latest_version = l.latest();
  std::error_code ec;
  auto size = [&](const fs::path& p) {
    const auto s = fs::file_size(p, ec);
    return ec ? uint64_t(0) : uint64_t(s);
  };
  for (int64_t v : l.manifests) info.index_bytes += size(layout::manifest_path(dataset, v));
  for (int64_t v : l.checkpoints) info.index_bytes += size(layout::checkpoint_path(dataset, v));
  if (!l.checkpoints.empty()) {
    info.checkpoint_version = l.checkpoints.back();
    info.checkpoint_bytes = size(layout::checkpoint_path(dataset, info.checkpoint_version));
  }
  for (int64_t v : l.log) {
    const uint64_t s = size(layout::log_path(dataset, v));
    info.index_bytes += s;
    if (v > info.checkpoint_version) {
      ++info.tail_records;
      info.tail_bytes += s;
    }
  }
  return info;
}

int64_t verify_index(const fs::path& dataset,
                     const std::function<void(const std::string&)>& problem) {
  const detail::Listing l = detail::list_storage(dataset);
  int64_t problems = 0;
  auto report = [&](const Status& s) {
    if (s.ok()) return;
    ++problems;
    problem(s.message);
  };
  for (int64_t v : l.manifests) {
    const fs::path file = layout::manifest_path(dataset, v);
    auto bytes = pmp::read_file(file);
    report(bytes.ok() ? parse_manifest(*bytes, file.string()).status() : bytes.status());
  }
  for (int64_t v : l.log) {
    const fs::path file = layout::log_path(dataset, v);
    auto bytes = pmp::read_file(file);
    if (!bytes.ok()) {
      report(bytes.status());
      continue;
    }
    auto body =
        detail::unframe(*bytes, "PMPL", kFormatVersion, "log record " + file.string(), nullptr);
    if (!body.ok()) {
      report(body.status());
      continue;
    }
    if (!json::accept(*body))
      report(make_error(StatusCode::kCorrupt, "log record " + file.string() + ": not JSON"));
  }
  for (int64_t v : l.checkpoints) {
    const fs::path file = layout::checkpoint_path(dataset, v);
    report(detail::CheckpointIndex::open(file, "checkpoint " + file.string()).status());
  }
  return problems;
}

}  // namespace pmp::formats
