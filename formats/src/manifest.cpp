// JSON forms of the format's records, framing, and the v1 manifest: a header line
// "PMPM <format_version> <body bytes> <crc32c hex>\n" followed by the JSON body
// (formats/SPEC.md, "Format version 1").
#include <cinttypes>
#include <cstdio>
#include <set>

#include "manifest_json.hpp"
#include "pmp/core/json_reader.hpp"
#include "pmp/formats/codec.hpp"
#include "pmp/formats/dataset.hpp"

namespace pmp::formats {

using fields::FieldError;
using fields::get;
using fields::get_array;
using fields::get_object;
using nlohmann::json;

const EpisodeInfo* Manifest::find_episode(std::string_view key) const { return episodes.find(key); }

json intrinsics_to_json(const Intrinsics& c) {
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

namespace detail {

std::string frame(std::string_view magic, int format_version, std::string body) {
  char header[96];
  std::snprintf(header, sizeof header, "%.*s %d %zu %08" PRIx32 "\n", int(magic.size()),
                magic.data(), format_version, body.size(), crc32c(body.data(), body.size()));
  return header + body;
}

Result<std::string_view> unframe(std::string_view bytes, std::string_view magic, int newest_version,
                                 const std::string& where, int* format_version_out) {
  auto corrupt = [&](const std::string& why) {
    return make_error(StatusCode::kCorrupt, where + ": " + why);
  };
  const std::string prefix = std::string(magic) + " ";
  const size_t eol = bytes.find('\n');
  if (bytes.substr(0, prefix.size()) != prefix || eol == std::string_view::npos || eol > 80)
    return corrupt("not a pmp " + std::string(magic == "PMPM" ? "manifest" : "log record") +
                   " (bad header line)");
  const std::string header(bytes.substr(0, eol));
  int format_version = 0;
  size_t body_bytes = 0;
  unsigned crc = 0;
  char extra = 0;
  if (std::sscanf(header.c_str() + prefix.size(), "%d %zu %8x%c", &format_version, &body_bytes,
                  &crc, &extra) != 3)
    return corrupt("bad header line '" + header + "'");
  if (format_version > newest_version)
    return make_error(StatusCode::kUnsupported,
                      where + ": written by a newer pmp (format version " +
                          std::to_string(format_version) + "; this pmp reads up to " +
                          std::to_string(kFormatVersion) + ")");
  if (format_version < 1) return corrupt("format version " + std::to_string(format_version));
  {  // The header must be exactly what the writer prints (sscanf alone accepts 'A' for 'a').
    char canonical[96];
    std::snprintf(canonical, sizeof canonical, "%s%d %zu %08x", prefix.c_str(), format_version,
                  body_bytes, crc);
    if (header != canonical) return corrupt("bad header line '" + header + "'");
  }
  const std::string_view body = bytes.substr(eol + 1);
  if (body.size() != body_bytes)
    return corrupt("body is " + std::to_string(body.size()) + " bytes, header says " +
                   std::to_string(body_bytes) + " (truncated or appended to)");
  if (crc32c(body.data(), body.size()) != crc) return corrupt("checksum mismatch");
  if (format_version_out) *format_version_out = format_version;
  return body;
}

json stream_to_json(const StreamSpec& s) {
  return {{"dtype", dtype_name(s.dtype)},    {"shape", s.shape},
          {"codec", codec_name(s.codec)},    {"level", s.level},
          {"filter", filter_name(s.filter)}, {"attrs", s.attrs}};
}

StreamSpec stream_from_json(const std::string& name, const json& j, const std::string& path) {
  StreamSpec s;
  s.name = name;
  const auto dtype = dtype_from_name(get<std::string>(j, "dtype", path));
  if (!dtype) throw FieldError(path + ".dtype: unknown dtype");
  s.dtype = *dtype;
  for (const auto& d : get_array(j, "shape", path))
    s.shape.push_back(fields::get_as<int64_t>(d, path + ".shape[]"));
  const auto codec = codec_from_name(get<std::string>(j, "codec", path));
  if (!codec) throw FieldError(path + ".codec: unknown codec");
  s.codec = *codec;
  s.level = get<int>(j, "level", path);
  const auto filter = filter_from_name(get<std::string>(j, "filter", path));
  if (!filter) throw FieldError(path + ".filter: unknown filter");
  s.filter = *filter;
  s.attrs = get_object(j, "attrs", path);
  if (auto why = validate_stream_spec(s); !why.empty()) throw FieldError(path + ": " + why);
  return s;
}

Intrinsics intrinsics_from_json(const json& j, const std::string& path) {
  Intrinsics c;
  c.fx = get<double>(j, "fx", path);
  c.fy = get<double>(j, "fy", path);
  c.cx = get<double>(j, "cx", path);
  c.cy = get<double>(j, "cy", path);
  c.width = get<int>(j, "width", path);
  c.height = get<int>(j, "height", path);
  c.distortion_model = get<std::string>(j, "distortion_model", path);
  for (const auto& d : get_array(j, "distortion", path))
    c.distortion.push_back(fields::get_as<double>(d, path + ".distortion[]"));
  c.convention = get<std::string>(j, "convention", path);
  if (c.width <= 0 || c.height <= 0) throw FieldError(path + ": width and height must be > 0");
  return c;
}

json episode_aux_to_json(const EpisodeInfo& e) {
  json cameras = json::object();
  for (const auto& [name, c] : e.cameras) cameras[name] = intrinsics_to_json(c);
  json language = json::array();
  for (const auto& l : e.language) {
    json seg = {{"start", l.start}, {"end", l.end}, {"text", l.text}, {"task", l.task}};
    if (!l.embedding.empty()) seg["embedding"] = l.embedding;
    language.push_back(std::move(seg));
  }
  return {
      {"metadata", e.metadata}, {"cameras", std::move(cameras)}, {"language", std::move(language)}};
}

void episode_aux_from_json(const json& j, EpisodeInfo& e, const std::string& path) {
  e.metadata = get_object(j, "metadata", path);
  for (const auto& [name, c] : get_object(j, "cameras", path).items())
    e.cameras[name] = intrinsics_from_json(c, path + ".cameras." + name);
  int64_t li = 0;
  for (const auto& l : get_array(j, "language", path)) {
    const std::string lp = path + ".language[" + std::to_string(li++) + "]";
    LanguageSegment seg;
    seg.start = get<int64_t>(l, "start", lp);
    seg.end = get<int64_t>(l, "end", lp);
    seg.text = get<std::string>(l, "text", lp);
    seg.task = get<std::string>(l, "task", lp);
    if (l.contains("embedding"))
      for (const auto& v : get_array(l, "embedding", lp))
        seg.embedding.push_back(fields::get_as<float>(v, lp + ".embedding[]"));
    if (seg.start < 0 || seg.end < seg.start || seg.end > e.num_steps)
      throw FieldError(lp + ": range [" + std::to_string(seg.start) + ", " +
                       std::to_string(seg.end) + ") outside the episode's " +
                       std::to_string(e.num_steps) + " steps");
    e.language.push_back(std::move(seg));
  }
}

json blocks_to_json(const std::vector<BlockRef>& refs) {
  json list = json::array();
  for (const auto& b : refs)
    list.push_back({b.file, b.offset, b.size, b.raw_size, b.begin, b.end, b.crc32c});
  return list;
}

std::vector<BlockRef> blocks_from_json(const json& list, const StreamSpec& spec, size_t file_count,
                                       int64_t num_steps, const std::string& bp) {
  if (!list.is_array()) throw FieldError(bp + ": expected an array");
  std::vector<BlockRef> refs;
  refs.reserve(list.size());
  int64_t next = 0;
  for (const auto& b : list) {
    if (!b.is_array() || b.size() != 7) throw FieldError(bp + ": a block is 7 integers");
    BlockRef r;
    r.file = fields::get_as<uint32_t>(b[0], bp + "[].file");
    r.offset = fields::get_as<uint64_t>(b[1], bp + "[].offset");
    r.size = fields::get_as<uint64_t>(b[2], bp + "[].size");
    r.raw_size = fields::get_as<uint64_t>(b[3], bp + "[].raw_size");
    r.begin = fields::get_as<int64_t>(b[4], bp + "[].begin");
    r.end = fields::get_as<int64_t>(b[5], bp + "[].end");
    r.crc32c = fields::get_as<uint32_t>(b[6], bp + "[].crc32c");
    const std::string where =
        bp + " steps [" + std::to_string(r.begin) + ", " + std::to_string(r.end) + ")";
    if (r.file >= file_count) throw FieldError(where + ": file index out of range");
    if (r.begin != next || r.end <= r.begin)
      throw FieldError(where + ": blocks must cover the steps in order without gaps");
    const uint64_t expected = uint64_t(r.end - r.begin) * uint64_t(spec.step_bytes());
    if (r.raw_size != expected)
      throw FieldError(where + ": raw size " + std::to_string(r.raw_size) +
                       " != " + std::to_string(expected) + " for the declared shape");
    if (r.offset > (uint64_t(1) << 50) || r.size > (uint64_t(1) << 40))
      throw FieldError(where + ": offset or size out of range");
    next = r.end;
    refs.push_back(r);
  }
  if (next != num_steps)
    throw FieldError(bp + ": blocks cover " + std::to_string(next) + " of " +
                     std::to_string(num_steps) + " steps");
  return refs;
}

json episode_to_json(const EpisodeInfo& e) {
  json j = episode_aux_to_json(e);
  j["key"] = e.key;
  j["num_steps"] = e.num_steps;
  json blocks = json::object();
  for (const auto& [stream, refs] : e.blocks) blocks[stream] = blocks_to_json(refs);
  j["blocks"] = std::move(blocks);
  return j;
}

EpisodeInfo episode_from_json(const json& j, int64_t index,
                              const std::map<std::string, StreamSpec>& streams, size_t file_count,
                              const std::string& path) {
  EpisodeInfo e;
  e.index = index;
  e.key = get<std::string>(j, "key", path);
  e.num_steps = get<int64_t>(j, "num_steps", path);
  if (e.num_steps < 0) throw FieldError(path + ".num_steps: negative");
  episode_aux_from_json(j, e, path);
  for (const auto& [stream, list] : get_object(j, "blocks", path).items()) {
    const std::string bp = path + ".blocks." + stream;
    auto spec_it = streams.find(stream);
    if (spec_it == streams.end()) throw FieldError(bp + ": stream is not declared");
    e.blocks[stream] = blocks_from_json(list, spec_it->second, file_count, e.num_steps, bp);
  }
  return e;
}

StreamStats stats_from_json(const std::string& name, const json& j,
                            const std::map<std::string, StreamSpec>& streams,
                            const std::string& path) {
  auto it = streams.find(name);
  if (it == streams.end()) throw FieldError(path + ": stream not declared");
  auto stats = StreamStats::from_json(j);
  if (!stats.channels.empty() && int64_t(stats.channels.size()) != stats_channel_count(it->second))
    throw FieldError(path + ": wrong number of channels");
  return stats;
}

void copy_header(const Manifest& from, Manifest& to) {
  to.version = from.version;
  to.created_utc = from.created_utc;
  to.writer = from.writer;
  to.attrs = from.attrs;
  to.files = from.files;
  to.streams = from.streams;
  to.stats = from.stats;
}

std::string checked_file_name(const json& f, const std::string& path) {
  auto name = fields::get_as<std::string>(f, path);
  if (name.empty() || name.find('/') != std::string::npos || name[0] == '.')
    throw FieldError(path + ": bad data file name '" + name + "'");
  return name;
}

}  // namespace detail

std::string serialize_manifest(const Manifest& m) {
  json streams = json::object();
  for (const auto& [name, s] : m.streams) streams[name] = detail::stream_to_json(s);
  json episodes = json::array();
  for (const auto& e : m.episodes) episodes.push_back(detail::episode_to_json(e));
  json stats = json::object();
  for (const auto& [name, s] : m.stats) stats[name] = s.to_json();
  json body = {{"format", "pmp-dataset"}, {"format_version", 1},
               {"version", m.version},    {"created_utc", m.created_utc},
               {"writer", m.writer},      {"attrs", m.attrs},
               {"files", m.files},        {"streams", streams},
               {"episodes", episodes},    {"stats", stats}};
  std::string text = body.dump();
  text += '\n';
  return detail::frame("PMPM", 1, std::move(text));
}

Result<Manifest> parse_manifest(std::string_view bytes, std::string_view origin) {
  const std::string where = "manifest " + std::string(origin);
  int format_version = 0;
  auto body = detail::unframe(bytes, "PMPM", kFormatVersion, where, &format_version);
  if (!body.ok()) return body.status();
  if (format_version != 1)  // later formats keep their index in log/ and checkpoints/
    return make_error(StatusCode::kCorrupt,
                      where + ": a versions/ manifest is format 1, this one says " +
                          std::to_string(format_version));
  Manifest m;
  try {
    const json j = json::parse(*body);
    const std::string p = "manifest";
    if (get<std::string>(j, "format", p) != "pmp-dataset")
      throw FieldError("manifest.format: not 'pmp-dataset'");
    m.format_version = get<int>(j, "format_version", p);
    if (m.format_version != format_version)
      throw FieldError("manifest.format_version: differs from the header");
    m.version = get<int64_t>(j, "version", p);
    m.created_utc = get<std::string>(j, "created_utc", p);
    m.writer = get<std::string>(j, "writer", p);
    m.attrs = get_object(j, "attrs", p);
    for (const auto& f : get_array(j, "files", p))
      m.files.push_back(detail::checked_file_name(f, p + ".files[]"));
    for (const auto& [name, s] : get_object(j, "streams", p).items())
      m.streams[name] = detail::stream_from_json(name, s, p + ".streams." + name);
    int64_t index = 0;
    std::set<std::string> keys;
    for (const auto& e : get_array(j, "episodes", p)) {
      auto episode = detail::episode_from_json(e, index, m.streams, m.files.size(),
                                               p + ".episodes[" + std::to_string(index) + "]");
      if (!keys.insert(episode.key).second)
        throw FieldError(p + ".episodes: duplicate key '" + episode.key + "'");
      m.episodes.push_back(std::move(episode));
      ++index;
    }
    for (const auto& [name, s] : get_object(j, "stats", p).items())
      m.stats[name] = detail::stats_from_json(name, s, m.streams, p + ".stats." + name);
  } catch (const std::exception& e) {  // FieldError, json errors, stats validation
    return make_error(StatusCode::kCorrupt, where + ": " + e.what());
  }
  return m;
}

}  // namespace pmp::formats
