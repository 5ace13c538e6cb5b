// Normalization: stored statistics -> affine maps per key.
#include "pmp/datasets/normalize.hpp"

#include <algorithm>
#include <nlohmann/json.hpp>

namespace pmp::datasets {

namespace {

using nlohmann::json;

preprocess::NormKind kind_of(NormMode m) {
  return m == NormMode::kMeanStd ? preprocess::NormKind::kMeanStd : preprocess::NormKind::kMinMax;
}

/// The min-max normaliser of rows [x, y, z] that maps `box` to [-1, 1] per axis.
preprocess::StreamNormalizer box_normalizer(const Box3& box) {
  preprocess::StreamNormalizer n;
  for (size_t i = 0; i < 3; ++i) {
    preprocess::DimStats d;
    d.min = box.min[i];
    d.max = box.max[i];
    n.dims.push_back(d);
    n.scale.push_back(2.0 / (box.max[i] - box.min[i]));
    n.offset.push_back(-1.0 - box.min[i] * n.scale.back());
    n.mean.push_back(0.5 * (box.min[i] + box.max[i]));
    n.std.push_back(1.0);
  }
  return n;
}

const char* mode_name(NormMode m) {
  return m == NormMode::kMeanStd ? "mean_std" : m == NormMode::kBox ? "box" : "min_max";
}

}  // namespace

pmp::Result<Normalization> Normalization::from_dataset(
    const formats::Dataset& ds, const std::map<std::string, NormMode>& modes) {
  Normalization out;
  const std::string who = "dataset " + ds.path().string() + ": ";
  const json& attrs = ds.manifest().attrs;
  bool any = false;
  for (const auto& [key, mode] : modes) any = any || mode != NormMode::kNone;
  if (!any) return out;
  if (!attrs.is_object() || !attrs.contains("normalizers"))
    return make_error(StatusCode::kNotFound,
                      who + "key '" + modes.begin()->first +
                          "' is to be normalised but the dataset stores no normalizers "
                          "(run `pmp preprocess DATASET stats`)");
  auto parsed = preprocess::normalizers_from_json(attrs["normalizers"]);
  if (!parsed.ok()) return make_error(parsed.status().code, who + parsed.status().message);
  const preprocess::Normalizers stored = std::move(parsed).value();
  for (const auto& [key, mode] : modes) {
    if (mode == NormMode::kNone) continue;
    auto it = stored.streams.find(key);
    if (it == stored.streams.end())
      return make_error(StatusCode::kNotFound, who + "key '" + key +
                                                   "' is to be normalised but attrs.normalizers "
                                                   "holds no statistics for it");
    out.entries_[key] = {it->second, mode};
  }
  return out;
}

pmp::Result<Normalization> Normalization::for_reader(const formats::Dataset& ds,
                                                     const LoaderConfig& config) {
  auto loaded = from_dataset(ds, config.normalize);
  if (loaded.ok() && config.workspace)
    for (const KeyConfig& k : config.keys())
      if (is_pointmap_key(k.stream))
        loaded->set(k.stream, box_normalizer(*config.workspace), NormMode::kBox);
  if (!loaded.ok() || config.relative_actions == 0 || !loaded->has(config.action)) return loaded;
  Normalization out = std::move(loaded).value();
  const auto n = size_t(config.relative_actions);
  const std::string who = "dataset " + ds.path().string() +
                          ": loader config 'relative_actions' = " + std::to_string(n) + ": ";
  const auto* action = ds.stream(config.action);
  const auto* state = ds.stream("state");
  if (!action || !state || action->shape.size() != 1 || state->shape.size() != 1 ||
      size_t(action->shape[0]) < n || size_t(state->shape[0]) < n)
    return make_error(StatusCode::kInvalidArgument, who + "needs vector streams '" + config.action +
                                                        "' and 'state' of at least " +
                                                        std::to_string(n) + " values each");
  std::vector<int64_t> offsets;
  for (const KeyConfig& k : config.keys())
    if (k.stream == config.action) offsets = k.offsets;
  const auto a_dims = size_t(action->shape[0]), s_dims = size_t(state->shape[0]);
  std::vector<float> rows;
  for (const formats::EpisodeInfo& e : ds.episodes()) {
    if (!e.has_stream(config.action) || !e.has_stream("state") || e.num_steps == 0) continue;
    auto a = preprocess::read_floats(ds, e.index, config.action);
    if (!a.ok()) return a.status();
    auto s = preprocess::read_floats(ds, e.index, "state");
    if (!s.ok()) return s.status();
    if (a->size() != a_dims * size_t(e.num_steps) || s->size() != s_dims * size_t(e.num_steps))
      return make_error(
          StatusCode::kInvalidArgument,
          who + formats::episode_label(e) + " holds fewer action or state values than its steps");
    // The sample at step t, action offset k: a[t + k] - s[t], clamped as the reader pads.
    for (int64_t t = 0; t < e.num_steps; ++t)
      for (int64_t k : offsets) {
        const auto at = size_t(std::clamp<int64_t>(t + k, 0, e.num_steps - 1));
        for (size_t d = 0; d < a_dims; ++d)
          rows.push_back((*a)[at * a_dims + d] - (d < n ? (*s)[size_t(t) * s_dims + d] : 0.0f));
      }
  }
  if (rows.empty())
    return make_error(StatusCode::kInvalidArgument,
                      who + "no episode holds both '" + config.action + "' and 'state'");
  out.set(config.action, preprocess::normalizer_of_rows(rows, a_dims), out.mode(config.action));
  return out;
}

json Normalization::to_json() const {
  json j = json::object();
  for (const auto& [key, e] : entries_) {
    preprocess::Normalizers one;
    one.streams[key] = e.normalizer;
    j[key] = {{"mode", mode_name(e.mode)}, {"normalizer", preprocess::to_json(one)[key]}};
  }
  return j;
}

pmp::Result<Normalization> Normalization::from_json(const json& j) {
  auto bad = [](const std::string& why) {
    return make_error(StatusCode::kInvalidArgument, "normalization: " + why);
  };
  if (!j.is_object()) return bad("expected an object");
  Normalization out;
  for (const auto& [key, v] : j.items()) {
    if (!v.is_object() || !v.contains("mode") || !v.contains("normalizer"))
      return bad("'" + key + "' needs \"mode\" and \"normalizer\"");
    const json& mode = v["mode"];
    NormMode m = NormMode::kNone;
    if (mode == "min_max") m = NormMode::kMinMax;
    if (mode == "mean_std") m = NormMode::kMeanStd;
    if (mode == "box") m = NormMode::kBox;
    if (m == NormMode::kNone) return bad("'" + key + "' mode must be min_max, mean_std or box");
    auto n = preprocess::normalizers_from_json(json{{key, v["normalizer"]}});
    if (!n.ok()) return bad("'" + key + "': " + n.status().message);
    out.entries_[key] = {n->streams.at(key), m};
  }
  return out;
}

size_t Normalization::dims(std::string_view key) const {
  auto it = entries_.find(key);
  return it == entries_.end() ? 0 : it->second.normalizer.dims.size();
}

NormMode Normalization::mode(std::string_view key) const {
  auto it = entries_.find(key);
  return it == entries_.end() ? NormMode::kNone : it->second.mode;
}

void Normalization::apply(std::string_view key, std::span<float> data) const {
  auto it = entries_.find(key);
  if (it == entries_.end()) return;
  preprocess::apply_normalizer(it->second.normalizer, kind_of(it->second.mode), data);
  if (it->second.mode == NormMode::kBox)
    for (float& v : data) v = std::clamp(v, -1.0f, 1.0f);
}

void Normalization::invert(std::string_view key, std::span<float> data) const {
  auto it = entries_.find(key);
  if (it != entries_.end())
    preprocess::invert_normalizer(it->second.normalizer, kind_of(it->second.mode), data);
}

}  // namespace pmp::datasets
