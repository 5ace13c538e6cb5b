#include "pmp/preprocess/normalizers.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pmp/formats/codec.hpp"
#include "pmp/formats/stats.hpp"

namespace pmp::preprocess {

using formats::Array;
using formats::DType;

Result<std::vector<float>> read_floats(const formats::Dataset& ds, int64_t e,
                                       const std::string& name) {
  auto a = ds.read_array(e, name);
  if (!a.ok()) return a.status();
  if (a->dtype == DType::kFloat32) {
    auto s = a->as<float>();
    return std::vector<float>(s.begin(), s.end());
  }
  if (a->dtype == DType::kFloat64) {
    auto s = a->as<double>();
    return std::vector<float>(s.begin(), s.end());
  }
  if (a->dtype == DType::kFloat16) {
    auto s = a->as<uint16_t>();
    std::vector<float> out(s.size());
    for (size_t i = 0; i < s.size(); ++i) out[i] = formats::half_to_float(s[i]);
    return out;
  }
  return pmp::make_error(StatusCode::kInvalidArgument,
                         formats::episode_context(ds.path(), e, ds.episodes().key(size_t(e))) +
                             ": stream '" + name + "' is " +
                             std::string(formats::dtype_name(a->dtype)) + ", not float16/32/64");
}

std::vector<std::string> default_stat_streams(const formats::Dataset& dataset) {
  std::vector<std::string> out;
  for (const char* name : {"actions", "state"})
    if (dataset.stream(name)) out.emplace_back(name);
  // Every other float vector stream (privileged object state, pose commands, force/torque).
  for (const auto& [name, spec] : dataset.manifest().streams)
    if (name != "actions" && name != "state" && spec.shape.size() == 1 && spec.shape[0] <= 64 &&
        (spec.dtype == formats::DType::kFloat32 || spec.dtype == formats::DType::kFloat16))
      out.push_back(name);
  for (const auto& [name, spec] : dataset.manifest().streams)
    if (name.rfind("pointmap/", 0) == 0 &&
        dataset.stream("pointmap_valid/" + name.substr(std::string("pointmap/").size())))
      out.push_back(name);
  return out;
}

namespace {

constexpr int64_t kMaxDims = 64;
constexpr int64_t kSketchPerStep = 4096;  // sketch samples per step of a point map

/// One stream's values as float rows of D, with an optional per-row validity mask.
struct Layout {
  bool pointmap = false;
  int64_t dims = 0;
  std::string valid_stream;
};

Result<Layout> layout_of(const formats::Dataset& ds, const std::string& name) {
  const auto* spec = ds.stream(name);
  auto err = [&](const std::string& why) {
    return pmp::make_error(StatusCode::kInvalidArgument,
                           "dataset " + ds.path().string() + ": stream '" + name + "': " + why);
  };
  if (!spec) return err("not in the dataset");
  if (spec->dtype != DType::kFloat32 && spec->dtype != DType::kFloat16)
    return err("statistics need float32 or float16 data");
  Layout l;
  if (name.rfind("pointmap/", 0) == 0) {
    l.pointmap = true;
    l.dims = 3;
    l.valid_stream = "pointmap_valid/" + name.substr(9);
    if (!ds.stream(l.valid_stream)) return err("no '" + l.valid_stream + "'");
    return l;
  }
  l.dims = spec->step_elements();
  if (l.dims > kMaxDims) return err("more than 64 dimensions per step");
  return l;
}

/// Calls f(row values) for every used row of every episode: every step of a vector stream, every
/// valid pixel of a point map. `sample(row)` says whether the row also feeds the sketch.
template <class F>
Status for_each_row(const formats::Dataset& ds, const std::string& name, const Layout& l, F&& f) {
  for (const auto& e : ds.episodes()) {
    if (!e.has_stream(name)) continue;
    auto values = read_floats(ds, e.index, name);
    if (!values.ok()) return values.status();
    const size_t d = size_t(l.dims);
    if (!l.pointmap) {
      for (size_t r = 0; r * d < values->size(); ++r) f(values->data() + r * d, true);
      continue;
    }
    if (!e.has_stream(l.valid_stream))
      return pmp::make_error(
          StatusCode::kInvalidArgument,
          formats::episode_context(ds, e) + " has '" + name + "' but not '" + l.valid_stream + "'");
    auto valid = ds.read_array(e.index, l.valid_stream);
    if (!valid.ok()) return valid.status();
    const size_t pixels = values->size() / 3;
    const size_t per_step = pixels / size_t(std::max<int64_t>(1, e.num_steps));
    const size_t stride = std::max<size_t>(1, (per_step + kSketchPerStep - 1) / kSketchPerStep);
    const uint8_t* v = valid->bytes.data();
    for (size_t p = 0; p < pixels; ++p)
      if (v[p]) f(values->data() + 3 * p, (p % per_step) % stride == 0);
  }
  return OkStatus();
}

}  // namespace

namespace {

/// Two-pass per-dimension statistics: pass 1 (first) gives count, mean, min, max and the
/// quantile sketch, pass 2 (second, over the same rows) the variance from the exact mean, so
/// there is no cancellation as in a sum of squares. Non-finite values are skipped per dimension.
class RowStats {
 public:
  explicit RowStats(size_t dims)
      : count_(dims, 0),
        sum_(dims, 0),
        lo_(dims, std::numeric_limits<double>::infinity()),
        hi_(dims, -std::numeric_limits<double>::infinity()),
        mean_(dims, 0),
        m2_(dims, 0),
        sketch_(dims) {}

  void first(const float* row, bool sample) {
    for (size_t c = 0; c < count_.size(); ++c) {
      const double x = row[c];
      if (!std::isfinite(x)) continue;
      ++count_[c];
      sum_[c] += x;
      lo_[c] = std::min(lo_[c], x);
      hi_[c] = std::max(hi_[c], x);
      if (sample) sketch_[c].add(x);
    }
  }
  /// Between the passes.
  void end_first() {
    for (size_t c = 0; c < count_.size(); ++c)
      mean_[c] = count_[c] ? sum_[c] / double(count_[c]) : 0.0;
  }
  void second(const float* row) {
    for (size_t c = 0; c < count_.size(); ++c) {
      const double x = row[c];
      if (std::isfinite(x)) m2_[c] += (x - mean_[c]) * (x - mean_[c]);
    }
  }
  StreamNormalizer normalizer() {
    StreamNormalizer n;
    for (size_t c = 0; c < count_.size(); ++c) {
      DimStats s;
      s.count = count_[c];
      if (s.count) {
        s.mean = mean_[c];
        s.std = std::sqrt(m2_[c] / double(s.count));
        s.min = lo_[c];
        s.max = hi_[c];
        // Bucket midpoints can fall just outside the exact range.
        s.q01 = std::clamp(sketch_[c].quantile(0.01), s.min, s.max);
        s.q99 = std::clamp(sketch_[c].quantile(0.99), s.min, s.max);
      }
      n.dims.push_back(s);
      const double range = s.max - s.min;
      n.scale.push_back(range > 0 ? 2.0 / range : 1.0);
      n.offset.push_back(range > 0 ? -1.0 - s.min * n.scale.back() : -s.min);
      n.mean.push_back(s.mean);
      n.std.push_back(s.std > 0 ? s.std : 1.0);
    }
    return n;
  }

 private:
  std::vector<uint64_t> count_;
  std::vector<double> sum_, lo_, hi_, mean_, m2_;
  std::vector<formats::QuantileSketch> sketch_;
};

}  // namespace

Result<Normalizers> compute_normalizers(const formats::Dataset& ds,
                                        const std::vector<std::string>& streams) {
  Normalizers out;
  for (const auto& name : streams) {
    auto layout = layout_of(ds, name);
    if (!layout.ok()) return layout.status();
    RowStats stats(size_t(layout->dims));
    PMP_RETURN_IF_ERROR(for_each_row(
        ds, name, *layout, [&](const float* row, bool sample) { stats.first(row, sample); }));
    stats.end_first();
    PMP_RETURN_IF_ERROR(
        for_each_row(ds, name, *layout, [&](const float* row, bool) { stats.second(row); }));
    out.streams[name] = stats.normalizer();
  }
  return out;
}

StreamNormalizer normalizer_of_rows(std::span<const float> rows, size_t dims) {
  RowStats stats(dims);
  const size_t n = dims ? rows.size() / dims : 0;
  for (size_t r = 0; r < n; ++r) stats.first(rows.data() + r * dims, true);
  stats.end_first();
  for (size_t r = 0; r < n; ++r) stats.second(rows.data() + r * dims);
  return stats.normalizer();
}

nlohmann::json to_json(const Normalizers& normalizers) {
  nlohmann::json j = nlohmann::json::object();
  for (const auto& [name, n] : normalizers.streams) {
    nlohmann::json dims = nlohmann::json::array();
    for (const auto& s : n.dims)
      dims.push_back({{"count", s.count},
                      {"mean", s.mean},
                      {"std", s.std},
                      {"min", s.min},
                      {"max", s.max},
                      {"q01", s.q01},
                      {"q99", s.q99}});
    j[name] = {{"stats", dims},
               {"minmax", {{"scale", n.scale}, {"offset", n.offset}, {"range", {-1, 1}}}},
               {"meanstd", {{"mean", n.mean}, {"std", n.std}}}};
  }
  return j;
}

Result<Normalizers> normalizers_from_json(const nlohmann::json& j) {
  Normalizers out;
  try {
    if (!j.is_object()) throw std::runtime_error("expected an object");
    for (const auto& [name, v] : j.items()) {
      StreamNormalizer n;
      for (const auto& s : v.at("stats"))
        n.dims.push_back({s.at("count").get<uint64_t>(), s.at("mean").get<double>(),
                          s.at("std").get<double>(), s.at("min").get<double>(),
                          s.at("max").get<double>(), s.at("q01").get<double>(),
                          s.at("q99").get<double>()});
      n.scale = v.at("minmax").at("scale").get<std::vector<double>>();
      n.offset = v.at("minmax").at("offset").get<std::vector<double>>();
      n.mean = v.at("meanstd").at("mean").get<std::vector<double>>();
      n.std = v.at("meanstd").at("std").get<std::vector<double>>();
      const size_t d = n.dims.size();
      if (n.scale.size() != d || n.offset.size() != d || n.mean.size() != d || n.std.size() != d)
        throw std::runtime_error("stream '" + name + "': vectors of different lengths");
      out.streams[name] = std::move(n);
    }
  } catch (const std::exception& e) {
    return pmp::make_error(StatusCode::kCorrupt,
                           std::string("normalizers: cannot parse: ") + e.what());
  }
  return out;
}

void apply_normalizer(const StreamNormalizer& n, NormKind kind, std::span<float> data) {
  const size_t d = n.dims.size();
  if (d == 0) return;
  for (size_t i = 0; i < data.size(); ++i) {
    const size_t c = i % d;
    data[i] = kind == NormKind::kMinMax ? float(data[i] * n.scale[c] + n.offset[c])
                                        : float((data[i] - n.mean[c]) / n.std[c]);
  }
}

void invert_normalizer(const StreamNormalizer& n, NormKind kind, std::span<float> data) {
  const size_t d = n.dims.size();
  if (d == 0) return;
  for (size_t i = 0; i < data.size(); ++i) {
    const size_t c = i % d;
    data[i] = kind == NormKind::kMinMax ? float((data[i] - n.offset[c]) / n.scale[c])
                                        : float(data[i] * n.std[c] + n.mean[c]);
  }
}

Result<int64_t> store_normalizers(const std::filesystem::path& path, const Normalizers& normalizers,
                                  const std::string& writer) {
  formats::WriterOptions options;
  options.writer = writer;
  auto w = formats::DatasetWriter::open(path, options);
  if (!w.ok()) return w.status();
  nlohmann::json attrs = (*w)->manifest().attrs;
  if (!attrs.is_object()) attrs = nlohmann::json::object();
  attrs["normalizers"] = to_json(normalizers);
  (*w)->set_attrs(attrs);
  PMP_RETURN_IF_ERROR((*w)->close());
  return (*w)->manifest().version;
}

}  // namespace pmp::preprocess
