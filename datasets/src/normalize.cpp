// Normalization: stored statistics -> affine maps per key.
#include "pmp/datasets/normalize.hpp"

namespace pmp::datasets {

namespace {

using formats::make_error;
using formats::StatusCode;
using nlohmann::json;

preprocess::NormKind kind_of(NormMode m) {
  return m == NormMode::kMeanStd ? preprocess::NormKind::kMeanStd : preprocess::NormKind::kMinMax;
}

}  // namespace

formats::Result<Normalization> Normalization::from_dataset(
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
  if (!parsed.is_ok()) return make_error(parsed.status().code, who + parsed.status().message);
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

json Normalization::to_json() const {
  json j = json::object();
  for (const auto& [key, e] : entries_) {
    preprocess::Normalizers one;
    one.streams[key] = e.normalizer;
    j[key] = {{"mode", e.mode == NormMode::kMeanStd ? "mean_std" : "min_max"},
              {"normalizer", preprocess::to_json(one)[key]}};
  }
  return j;
}

formats::Result<Normalization> Normalization::from_json(const json& j) {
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
    if (m == NormMode::kNone) return bad("'" + key + "' mode must be min_max or mean_std");
    auto n = preprocess::normalizers_from_json(json{{key, v["normalizer"]}});
    if (!n.is_ok()) return bad("'" + key + "': " + n.status().message);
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
  if (it != entries_.end())
    preprocess::apply_normalizer(it->second.normalizer, kind_of(it->second.mode), data);
}

void Normalization::invert(std::string_view key, std::span<float> data) const {
  auto it = entries_.find(key);
  if (it != entries_.end())
    preprocess::invert_normalizer(it->second.normalizer, kind_of(it->second.mode), data);
}

}  // namespace pmp::datasets
