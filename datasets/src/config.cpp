// LoaderConfig: defaults, validation and JSON.
#include "pmp/datasets/config.hpp"

#include <algorithm>
#include <cmath>
#include <set>
#include <stdexcept>

#include "pmp/core/json_reader.hpp"

namespace pmp::datasets {

namespace {

using nlohmann::json;

/// A bad field: "loader config: '<field>' <problem>".
struct ConfigError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

[[noreturn]] void fail(const std::string& field, const std::string& problem) {
  throw ConfigError("loader config: '" + field + "' " + problem);
}

template <class E>
struct EnumNames {
  std::vector<std::pair<E, const char*>> names;
  const char* name(E e) const {
    for (const auto& [v, n] : names)
      if (v == e) return n;
    return "?";
  }
  E parse(const json& j, const std::string& field) const {
    std::string all;
    for (const auto& [v, n] : names) {
      if (j.is_string() && j.get<std::string>() == n) return v;
      all += std::string(all.empty() ? "" : ", ") + n;
    }
    fail(field, "must be one of " + all + ", got " + j.dump());
  }
};

const EnumNames<ShuffleMode> kShuffleNames{{{ShuffleMode::kNone, "none"},
                                            {ShuffleMode::kChunkBuffer, "chunk_buffer"},
                                            {ShuffleMode::kFullRandom, "full_random"}}};
const EnumNames<NormMode> kNormNames{
    {{NormMode::kNone, "none"}, {NormMode::kMinMax, "min_max"}, {NormMode::kMeanStd, "mean_std"}}};
const EnumNames<PointmapSource> kPointmapNames{{{PointmapSource::kAuto, "auto"},
                                                {PointmapSource::kStored, "stored"},
                                                {PointmapSource::kOnTheFly, "on_the_fly"}}};
const EnumNames<SplitPart> kSplitNames{
    {{SplitPart::kAll, "all"}, {SplitPart::kTrain, "train"}, {SplitPart::kVal, "val"}}};

// Typed values through the shared field reader, so the wording matches every other config:
// "loader config: batch_size: expected an integer >= 1, got \"x\"".
template <class T>
T read_value(const json& j, const std::string& field, T min = std::numeric_limits<T>::lowest()) {
  try {
    return fields::get_as<T>(j, field, min);
  } catch (const fields::FieldError& e) {
    throw ConfigError(std::string("loader config: ") + e.what());
  }
}
template <class T>
T read_integer(const json& j, const std::string& field, T min) {
  return read_value<T>(j, field, min);
}
double read_number(const json& j, const std::string& field, double min) {
  return read_value<double>(j, field, min);
}
bool read_bool(const json& j, const std::string& field) { return read_value<bool>(j, field); }
std::string read_string(const json& j, const std::string& field) {
  return read_value<std::string>(j, field);
}

std::vector<int64_t> read_offsets(const json& j, const std::string& field) {
  if (!j.is_array() || j.empty()) fail(field, "must be a non-empty array of integers");
  std::vector<int64_t> out;
  for (const auto& v : j) {
    if (!v.is_number_integer()) fail(field, "must hold integers, got " + v.dump());
    out.push_back(v.get<int64_t>());
  }
  return out;
}

const json& object_field(const json& j, const std::string& field) {
  if (!j.is_object()) fail(field, "must be an object, got " + j.dump());
  return j;
}

void read_augment(const json& j, AugmentConfig& a) {
  for (const auto& [key, v] : object_field(j, "augment").items()) {
    const std::string field = "augment." + key;
    if (key == "shift_pad") {
      a.shift_pad.clear();
      if (v.is_object()) {
        for (const auto& [cam, pad] : v.items())
          a.shift_pad[cam] = read_integer<int>(pad, field + "." + cam, 0);
      } else {
        a.shift_pad["*"] = read_integer<int>(v, field, 0);
      }
    } else if (key == "brightness") {
      a.brightness = float(read_number(v, field, 0));
    } else if (key == "contrast") {
      a.contrast = float(read_number(v, field, 0));
    } else if (key == "saturation") {
      a.saturation = float(read_number(v, field, 0));
    } else if (key == "point_noise_std") {
      a.point_noise_std = float(read_number(v, field, 0));
    } else {
      fail(field, "is not a known field");
    }
  }
}

Box3 read_workspace(const json& j, const std::string& field) {
  Box3 box;
  for (const auto& [key, v] : object_field(j, field).items()) {
    if (key != "min" && key != "max") fail(field + "." + key, "is not a known field (min, max)");
    if (!v.is_array() || v.size() != 3)
      fail(field + "." + key, "must be [x, y, z] in metres, got " + v.dump());
    for (size_t i = 0; i < 3; ++i) {
      if (!v[i].is_number()) fail(field + "." + key, "must hold numbers, got " + v.dump());
      (key == "min" ? box.min : box.max)[i] = v[i].get<double>();
    }
  }
  if (!j.contains("min") || !j.contains("max")) fail(field, "needs both min and max");
  return box;
}

void read_field(const std::string& key, const json& v, LoaderConfig& c) {
  if (key == "observations") {
    if (!v.is_array()) fail(key, "must be an array of stream names, got " + v.dump());
    c.observations.clear();
    for (const auto& s : v) c.observations.push_back(read_string(s, key));
  } else if (key == "history") {
    c.history = read_integer<int>(v, key, 1);
  } else if (key == "action") {
    c.action = v.is_null() ? std::string() : read_string(v, key);
  } else if (key == "action_chunk") {
    c.action_chunk = read_integer<int>(v, key, 1);
  } else if (key == "offsets") {
    c.offsets.clear();
    for (const auto& [stream, o] : object_field(v, key).items())
      c.offsets[stream] = read_offsets(o, key + "." + stream);
  } else if (key == "normalize") {
    c.normalize.clear();
    for (const auto& [stream, mode] : object_field(v, key).items())
      c.normalize[stream] = kNormNames.parse(mode, key + "." + stream);
  } else if (key == "batch_size") {
    c.batch_size = read_integer<int>(v, key, 1);
  } else if (key == "drop_last") {
    c.drop_last = read_bool(v, key);
  } else if (key == "workers") {
    c.workers = read_integer<int>(v, key, 1);
  } else if (key == "prefetch_batches") {
    c.prefetch_batches = read_integer<int>(v, key, 1);
  } else if (key == "cache_bytes") {
    c.cache_bytes = read_integer<int64_t>(v, key, 0);
  } else if (key == "shuffle") {
    c.shuffle = kShuffleNames.parse(v, key);
  } else if (key == "shuffle_chunks") {
    c.shuffle_chunks = read_integer<int>(v, key, 0);
  } else if (key == "seed") {
    c.seed = read_integer<uint64_t>(v, key, 0);
  } else if (key == "epochs") {
    c.epochs = read_integer<int64_t>(v, key, 0);
  } else if (key == "world_size") {
    c.world_size = read_integer<int>(v, key, 1);
  } else if (key == "rank") {
    c.rank = read_integer<int>(v, key, 0);
  } else if (key == "episodes") {
    if (!v.is_array()) fail(key, "must be an array of episode indices or keys, got " + v.dump());
    c.episode_indices.clear();
    c.episode_keys.clear();
    for (const auto& e : v) {
      if (e.is_string())
        c.episode_keys.push_back(e.get<std::string>());
      else
        c.episode_indices.push_back(read_integer<int64_t>(e, key, 0));
    }
  } else if (key == "metadata_filter") {
    c.metadata_filter = object_field(v, key);
  } else if (key == "val_fraction") {
    c.val_fraction = read_number(v, key, 0);
  } else if (key == "split_seed") {
    c.split_seed = read_integer<uint64_t>(v, key, 0);
  } else if (key == "split") {
    c.split = kSplitNames.parse(v, key);
  } else if (key == "relative_actions") {
    c.relative_actions = read_integer<int>(v, key, 0);
  } else if (key == "language_only") {
    c.language_only = read_bool(v, key);
  } else if (key == "language") {
    c.language = read_bool(v, key);
  } else if (key == "pad_windows") {
    c.pad_windows = read_bool(v, key);
  } else if (key == "pointmaps") {
    c.pointmaps = kPointmapNames.parse(v, key);
  } else if (key == "min_depth") {
    c.min_depth = float(read_number(v, key, 0));
  } else if (key == "max_depth") {  // null: no far limit (JSON has no infinity)
    c.max_depth =
        v.is_null() ? std::numeric_limits<float>::infinity() : float(read_number(v, key, 0));
  } else if (key == "workspace") {  // null: point maps as stored (or `normalize`d)
    c.workspace = v.is_null() ? std::nullopt : std::optional(read_workspace(v, key));
  } else if (key == "augment") {
    read_augment(v, c.augment);
  } else if (key == "blank") {
    if (!v.is_array()) fail(key, "must be an array of keys or key prefixes, got " + v.dump());
    c.blank.clear();
    for (const auto& s : v) c.blank.push_back(read_string(s, key));
  } else {
    fail(key, "is not a known field");
  }
}

Status bad(const std::string& field, const std::string& problem) {
  return make_error(StatusCode::kInvalidArgument, "loader config: '" + field + "' " + problem);
}

}  // namespace

int AugmentConfig::pad_for(const std::string& camera) const {
  if (auto it = shift_pad.find(camera); it != shift_pad.end()) return it->second;
  if (auto it = shift_pad.find("*"); it != shift_pad.end()) return it->second;
  return 0;
}

bool AugmentConfig::enabled() const {
  const bool shift =
      std::any_of(shift_pad.begin(), shift_pad.end(), [](const auto& kv) { return kv.second > 0; });
  return shift || brightness > 0 || contrast > 0 || saturation > 0 || point_noise_std > 0;
}

std::vector<KeyConfig> LoaderConfig::keys() const {
  std::vector<KeyConfig> out;
  auto add = [&](const std::string& stream, std::vector<int64_t> defaults) {
    for (const auto& k : out)
      if (k.stream == stream) return;
    auto it = offsets.find(stream);
    KeyConfig k{stream, it != offsets.end() ? it->second : std::move(defaults)};
    std::sort(k.offsets.begin(), k.offsets.end());
    k.offsets.erase(std::unique(k.offsets.begin(), k.offsets.end()), k.offsets.end());
    out.push_back(std::move(k));
  };
  std::vector<int64_t> obs, act;
  for (int i = history - 1; i >= 0; --i) obs.push_back(-i);
  for (int i = 0; i < action_chunk; ++i) act.push_back(i);
  for (const auto& s : observations) add(s, obs);
  if (!action.empty()) add(action, act);
  for (const auto& [s, o] : offsets) add(s, o);
  return out;
}

Status LoaderConfig::validate() const {
  if (history < 1) return bad("history", "must be >= 1");
  if (action_chunk < 1) return bad("action_chunk", "must be >= 1");
  if (batch_size < 1) return bad("batch_size", "must be >= 1");
  if (workers < 1) return bad("workers", "must be >= 1");
  if (prefetch_batches < 1) return bad("prefetch_batches", "must be >= 1");
  if (cache_bytes < 0) return bad("cache_bytes", "must be >= 0");
  if (shuffle_chunks < 0) return bad("shuffle_chunks", "must be >= 0 (0: sized by the loader)");
  if (epochs < 0) return bad("epochs", "must be >= 0");
  if (world_size < 1) return bad("world_size", "must be >= 1");
  if (rank < 0 || rank >= world_size)
    return bad("rank", "must be in [0, world_size = " + std::to_string(world_size) + "), is " +
                           std::to_string(rank));
  if (!(val_fraction >= 0 && val_fraction < 1)) return bad("val_fraction", "must be in [0, 1)");
  if (split == SplitPart::kVal && val_fraction <= 0)
    return bad("split", "is \"val\" but val_fraction is 0");
  if (!metadata_filter.is_object()) return bad("metadata_filter", "must be an object");
  if (!(min_depth >= 0) || !(max_depth > min_depth))
    return bad("max_depth", "needs 0 <= min_depth < max_depth");
  const auto all = keys();
  if (all.empty()) return bad("observations", "and 'action' name no key at all");
  std::set<std::string> names;
  for (const auto& k : all) {
    if (k.stream.empty()) return bad("observations", "holds an empty stream name");
    if (k.stream.size() > 7 && k.stream.compare(k.stream.size() - 7, 7, "_is_pad") == 0)
      return bad(k.stream, "ends in _is_pad, which names pad masks");
    if (k.offsets.empty()) return bad("offsets." + k.stream, "is empty");
  }
  for (const auto& [key, mode] : normalize) {
    if (mode == NormMode::kNone) continue;
    if (std::none_of(all.begin(), all.end(), [&](const KeyConfig& k) { return k.stream == key; }))
      return bad("normalize." + key, "names a key that is not read");
  }
  if (relative_actions > 0) {
    if (action.empty()) return bad("relative_actions", "needs an action key");
    if (std::find(observations.begin(), observations.end(), "state") == observations.end())
      return bad("relative_actions", "needs \"state\" among the observations");
  }
  for (const auto& [cam, pad] : augment.shift_pad)
    if (pad < 0) return bad("augment.shift_pad." + cam, "must be >= 0");
  if (augment.brightness < 0 || augment.contrast < 0 || augment.saturation < 0 ||
      augment.brightness > 1 || augment.contrast > 1 || augment.saturation > 1)
    return bad("augment", "brightness, contrast and saturation must be in [0, 1]");
  if (!(augment.point_noise_std >= 0)) return bad("augment.point_noise_std", "must be >= 0");
  if (workspace) {
    for (size_t i = 0; i < 3; ++i)
      if (!std::isfinite(workspace->min[i]) || !std::isfinite(workspace->max[i]) ||
          !(workspace->max[i] > workspace->min[i]))
        return bad("workspace", "needs finite min < max on every axis");
    for (const auto& [key, mode] : normalize)
      if (mode != NormMode::kNone && is_pointmap_key(key))
        return bad("normalize." + key, "is set, but 'workspace' normalises the point maps");
  }
  return OkStatus();
}

json LoaderConfig::to_json() const {
  json norm = json::object();
  for (const auto& [k, m] : normalize) norm[k] = kNormNames.name(m);
  json offs = json::object();
  for (const auto& [k, o] : offsets) offs[k] = o;
  json episodes = json::array();
  for (int64_t i : episode_indices) episodes.push_back(i);
  for (const auto& k : episode_keys) episodes.push_back(k);
  json shift = json::object();
  for (const auto& [cam, pad] : augment.shift_pad) shift[cam] = pad;
  return {{"observations", observations},
          {"history", history},
          {"action", action},
          {"action_chunk", action_chunk},
          {"offsets", offs},
          {"normalize", norm},
          {"batch_size", batch_size},
          {"drop_last", drop_last},
          {"workers", workers},
          {"prefetch_batches", prefetch_batches},
          {"cache_bytes", cache_bytes},
          {"shuffle", kShuffleNames.name(shuffle)},
          {"shuffle_chunks", shuffle_chunks},
          {"seed", seed},
          {"epochs", epochs},
          {"world_size", world_size},
          {"rank", rank},
          {"episodes", episodes},
          {"metadata_filter", metadata_filter},
          {"val_fraction", val_fraction},
          {"split_seed", split_seed},
          {"split", kSplitNames.name(split)},
          {"relative_actions", relative_actions},
          {"language_only", language_only},
          {"language", language},
          {"pad_windows", pad_windows},
          {"blank", blank},
          {"pointmaps", kPointmapNames.name(pointmaps)},
          {"min_depth", min_depth},
          {"max_depth", std::isfinite(max_depth) ? json(max_depth) : json(nullptr)},
          {"workspace",
           workspace ? json{{"min", workspace->min}, {"max", workspace->max}} : json(nullptr)},
          {"augment",
           {{"shift_pad", shift},
            {"brightness", augment.brightness},
            {"contrast", augment.contrast},
            {"saturation", augment.saturation},
            {"point_noise_std", augment.point_noise_std}}}};
}

pmp::Result<LoaderConfig> LoaderConfig::from_json(const json& j) {
  LoaderConfig c;
  if (!j.is_object())
    return make_error(StatusCode::kInvalidArgument, "loader config: expected a JSON object");
  try {
    for (const auto& [key, v] : j.items()) read_field(key, v, c);
  } catch (const ConfigError& e) {
    return make_error(StatusCode::kInvalidArgument, e.what());
  }
  PMP_RETURN_IF_ERROR(c.validate());
  return c;
}

}  // namespace pmp::datasets
