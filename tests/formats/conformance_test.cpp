// The format conformance corpus (tests/data/conformance, formats/SPEC.md "Compatibility"):
// small datasets written once by the writer of the current format and checked in, each with
// the contents a reader must find in it (<name>.expected.json). A change to the reader that
// stops one of them from opening, verifying or decoding to the same bytes fails here.
//
// Regenerate (only with a format-version bump or a conscious decision, see SPEC.md), from the
// repository root (PMP_CONFORMANCE_ONLY=<names> and PMP_CONFORMANCE_REPLACE=1: see the writer):
//   PMP_CONFORMANCE_OUT=$PWD/tests/data/conformance build/tests/formats/formats_conformance_test
//     --gtest_also_run_disabled_tests --gtest_filter='*DISABLED_WriteTheCorpus'
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <set>
#include <string>
#include <vector>

#include "pmp/core/random.hpp"
#include "pmp/formats/codec.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/formats/identity.hpp"
#include "test_support.hpp"

namespace pmp::formats {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using pmp::testing::TempDir;

const fs::path& corpus_dir() {
  static const fs::path dir = fs::path(PMP_SOURCE_DIR) / "tests" / "data" / "conformance";
  return dir;
}

// The datasets of the corpus; the tests require each one, so none is dropped by accident.
const std::vector<std::string>& corpus_names() {
  static const std::vector<std::string> names = {"everything", "multiversion", "merged"};
  return names;
}

// ---------------------------------------------------------------------------------------------
// What a reader observes, as JSON: the same function writes the expected files and checks them.

/// 64-bit FNV-1a of `size` bytes at `data` (pmp::hash_text over them).
uint64_t fnv1a64(const void* data, size_t size) {
  return hash_text(std::string_view(static_cast<const char*>(data), size));
}

std::string hex64(uint64_t v) {
  char text[19];
  std::snprintf(text, sizeof text, "%016llx", static_cast<unsigned long long>(v));
  return text;
}

// %.12g of a double: mean and M2 of merged statistics may differ in their last bits with the
// grouping of commits (SPEC.md "Log records"), so they are pinned to 12 digits.
std::string digits12(double v) {
  char text[40];
  std::snprintf(text, sizeof text, "%.12g", v);
  return text;
}

// A float as JSON, with non-finite values as strings (JSON has no NaN).
json float_json(double v) {
  if (std::isnan(v)) return "nan";
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  return v;
}

// Element `i` of a decoded array, exactly: integers as integers, floats (float16 widened) as
// doubles, which JSON round-trips.
json element_json(const Array& a, size_t i) {
  const uint8_t* p = a.bytes.data() + i * dtype_size(a.dtype);
  auto get = [p](auto zero) {
    decltype(zero) v;
    std::memcpy(&v, p, sizeof v);
    return v;
  };
  switch (a.dtype) {
    case DType::kUInt8:
      return get(uint8_t{});
    case DType::kUInt16:
      return get(uint16_t{});
    case DType::kInt16:
      return get(int16_t{});
    case DType::kInt32:
      return get(int32_t{});
    case DType::kInt64:
      return get(int64_t{});
    case DType::kFloat16:
      return float_json(double(half_to_float(get(uint16_t{}))));
    case DType::kFloat32:
      return float_json(double(get(float{})));
    case DType::kFloat64:
      return float_json(get(double{}));
  }
  return nullptr;
}

json intrinsics_json(const Intrinsics& c) {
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

// Everything one version says: declarations, statistics, attrs, and per episode its metadata,
// cameras, language and, per stream, a hash of the decoded bytes and a few literal values.
json describe_version(const Dataset& d) {
  const Manifest& m = d.manifest();
  json out = {{"version", m.version},
              {"format_version", m.format_version},
              {"created_utc", m.created_utc},
              {"writer", m.writer},
              {"attrs", m.attrs},
              {"data_files", m.files.size()}};
  json& streams = out["streams"] = json::object();
  for (const auto& [name, s] : m.streams)
    streams[name] = {{"dtype", std::string(dtype_name(s.dtype))},    {"shape", s.shape},
                     {"codec", std::string(codec_name(s.codec))},    {"level", s.level},
                     {"filter", std::string(filter_name(s.filter))}, {"attrs", s.attrs}};
  json& stats = out["stats"] = json::object();
  for (const auto& [name, s] : m.stats) {
    json& channels = stats[name] = json::array();
    for (const auto& c : s.channels)
      channels.push_back({{"count", c.count},
                          {"nonfinite", c.nonfinite},
                          {"min", float_json(c.min)},
                          {"max", float_json(c.max)},
                          {"mean", digits12(c.mean)},
                          {"m2", digits12(c.m2)},
                          {"sketch_count", c.sketch.count()},
                          {"p50", digits12(c.sketch.quantile(0.5))}});
  }
  json& episodes = out["episodes"] = json::array();
  for (const auto& e : d.episodes()) {
    json ep = {
        {"index", e.index}, {"key", e.key}, {"steps", e.num_steps}, {"metadata", e.metadata}};
    json& cameras = ep["cameras"] = json::object();
    for (const auto& [name, c] : e.cameras) cameras[name] = intrinsics_json(c);
    json& language = ep["language"] = json::array();
    for (const auto& l : e.language) {
      json embedding = json::array();
      for (float v : l.embedding) embedding.push_back(float_json(double(v)));
      language.push_back({{"start", l.start},
                          {"end", l.end},
                          {"text", l.text},
                          {"task", l.task},
                          {"embedding", embedding}});
    }
    json& data = ep["streams"] = json::object();
    for (const auto& [name, blocks] : e.blocks) {
      auto a = d.read_array(e.index, name);
      if (!a.ok()) {
        data[name] = {{"error", a.status().message}};
        continue;
      }
      json s = {{"blocks", blocks.size()},
                {"bytes", a->bytes.size()},
                {"fnv1a64", hex64(fnv1a64(a->bytes.data(), a->bytes.size()))}};
      const auto n = static_cast<size_t>(a->elements());
      if (n > 0) {
        s["first"] = element_json(*a, 0);
        s["middle"] = element_json(*a, n / 2);
        s["last"] = element_json(*a, n - 1);
      }
      data[name] = std::move(s);
    }
    episodes.push_back(std::move(ep));
  }
  return out;
}

json storage_json(const fs::path& path) {
  const StorageInfo info = storage_info(path);
  return {{"format_version", info.format_version},
          {"latest_version", info.latest_version},
          {"checkpoint_version", info.checkpoint_version},
          {"tail_records", info.tail_records},
          {"versions", list_versions(path)}};
}

Result<json> describe_at(const fs::path& path, int64_t version) {
  auto d = Dataset::open(path, {.version = version, .cache_bytes = 0});
  if (!d.ok()) return d.status();
  return describe_version(**d);
}

// Where two descriptions differ, as JSON-pointer paths (at most 20): a readable failure where
// printing both whole descriptions would not be.
std::string differences(const json& expected, const json& actual) {
  std::string out;
  int shown = 0;
  for (const auto& op : json::diff(expected, actual)) {
    if (++shown > 20) {
      out += "  ...\n";
      break;
    }
    out += "  " + op.value("op", "") + " " + op.value("path", "");
    if (op.contains("value")) out += ": now " + op["value"].dump();
    out += "\n";
  }
  return out;
}

Result<json> load_expected(const std::string& name) {
  const fs::path file = corpus_dir() / (name + ".expected.json");
  std::ifstream in(file);
  if (!in) return make_error(StatusCode::kNotFound, file.string() + ": missing");
  json j = json::parse(in, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded() || !j.contains("versions") || j["versions"].empty())
    return make_error(StatusCode::kCorrupt, file.string() + ": not an expected-contents file");
  return j;
}

// Every regular file under `dir` with a hash of its bytes, to prove reading changed nothing.
std::map<std::string, std::string> snapshot(const fs::path& dir) {
  std::map<std::string, std::string> out;
  for (const auto& f : fs::recursive_directory_iterator(dir)) {
    if (!f.is_regular_file()) continue;
    const std::string bytes = pmp::testing::read_all(f.path());
    out[fs::relative(f.path(), dir).string()] = hex64(fnv1a64(bytes.data(), bytes.size()));
  }
  return out;
}

// The checked-in dataset copied to a temporary directory, so that nothing a reader might
// write (today it writes nothing) can reach the source tree.
struct CorpusCopy {
  TempDir dir;
  fs::path path;
  explicit CorpusCopy(const std::string& name) : path(dir / name) {
    fs::copy(corpus_dir() / name, path, fs::copy_options::recursive);
  }
};

// ---------------------------------------------------------------------------------------------
// The tests.

TEST(ConformanceTest, EveryCheckedInDatasetHasItsExpectedContentsAndNoneIsMissing) {
  ASSERT_TRUE(fs::is_directory(corpus_dir())) << corpus_dir();
  std::set<std::string> datasets, expected;
  for (const auto& f : fs::directory_iterator(corpus_dir())) {
    const std::string file = f.path().filename().string();
    if (f.is_directory()) datasets.insert(file);
    const std::string suffix = ".expected.json";
    if (file.size() > suffix.size() && file.ends_with(suffix))
      expected.insert(file.substr(0, file.size() - suffix.size()));
  }
  EXPECT_EQ(datasets, expected);
  for (const auto& name : corpus_names()) EXPECT_TRUE(datasets.count(name)) << name;
}

TEST(ConformanceTest, EveryCheckedInDatasetOpensVerifiesAndReadsItsExpectedContents) {
  for (const auto& name : corpus_names()) {
    SCOPED_TRACE("dataset " + name);
    auto expected = load_expected(name);
    ASSERT_TRUE(expected.ok()) << expected.status().message;
    CorpusCopy copy(name);

    EXPECT_TRUE(storage_json(copy.path) == (*expected)["storage"])
        << differences((*expected)["storage"], storage_json(copy.path));
    EXPECT_EQ(verify_index(copy.path, [](const std::string& p) { ADD_FAILURE() << p; }), 0);
    EXPECT_TRUE(uncommitted_files(copy.path).empty());

    auto d = Dataset::open(copy.path, {.version = -1, .cache_bytes = 0});
    ASSERT_TRUE(d.ok()) << d.status().message;
    size_t chunks = 0;
    EXPECT_EQ((*d)->verify([](const std::string& p) { ADD_FAILURE() << p; },
                           [&](size_t done, size_t) { chunks = done; }),
              0);
    EXPECT_GT(chunks, 0u);
    const json& latest = (*expected)["versions"].back();
    const json actual = describe_version(**d);
    EXPECT_TRUE(actual == latest) << "differences from " << name << ".expected.json:\n"
                                  << differences(latest, actual);

    // Step by step through the block cache must give the bytes of the whole-stream read.
    auto cached = Dataset::open(copy.path);
    ASSERT_TRUE(cached.ok()) << cached.status().message;
    for (const auto& e : (*d)->episodes()) {
      for (const auto& [stream, _] : e.blocks) {
        auto whole = (*d)->read_array(e.index, stream);
        ASSERT_TRUE(whole.ok()) << whole.status().message;
        const auto step_bytes = size_t((*d)->stream(stream)->step_bytes());
        for (int64_t t = 0; t < e.num_steps; ++t) {
          auto step = (*cached)->read_array(e.index, stream, t, t + 1);
          ASSERT_TRUE(step.ok()) << step.status().message;
          ASSERT_EQ(step->bytes.size(), step_bytes);
          EXPECT_EQ(0, std::memcmp(step->bytes.data(), whole->bytes.data() + size_t(t) * step_bytes,
                                   step_bytes))
              << e.key << " " << stream << " step " << t;
        }
      }
    }
    EXPECT_EQ(snapshot(copy.path), snapshot(corpus_dir() / name)) << "reading wrote to it";
  }
}

// Checkpoints store this fingerprint and refuse to resume on a dataset whose fingerprint
// differs: a change to how it is computed would orphan every existing run.
TEST(ConformanceTest, TheDatasetIdentityOfEveryCorpusDatasetIsStable) {
  const std::map<std::string, std::string> fingerprints = {{"everything", "cd5a025d4bb58175"},
                                                           {"merged", "ab4e73a72034eebb"},
                                                           {"multiversion", "4d91e195a9921f23"}};
  for (const auto& name : corpus_names()) {
    SCOPED_TRACE("dataset " + name);
    CorpusCopy copy(name);
    auto d = Dataset::open(copy.path, {.version = -1, .cache_bytes = 0});
    ASSERT_TRUE(d.ok()) << d.status().message;
    const DatasetIdentity id = dataset_identity(**d);
    ASSERT_TRUE(fingerprints.count(name)) << name << " " << id.fingerprint;
    EXPECT_EQ(id.fingerprint, fingerprints.at(name));
    EXPECT_EQ(id.version, (*d)->version());
    EXPECT_EQ(id.episodes, int64_t((*d)->episodes().size()));
    EXPECT_EQ(id.path, fs::absolute(copy.path).lexically_normal().string());
    // The record round-trips, free-form attributes included.
    const DatasetIdentity back = dataset_identity_from_json(to_json(id));
    EXPECT_EQ(to_json(back), to_json(id));
    EXPECT_EQ(back.source_json, id.source_json);
    EXPECT_TRUE(dataset_mismatch(id, back).empty());
  }
  DatasetIdentity a, b;
  a.fingerprint = "0000000000000001";
  b.fingerprint = "0000000000000002";
  EXPECT_NE(dataset_mismatch(a, b).find("fingerprint 0000000000000002, run: 0000000000000001"),
            std::string::npos);
  a.uuid = "u1";
  b.uuid = "u2";
  EXPECT_EQ(dataset_mismatch(a, b), "dataset uuid u2 is not the run's u1");
  EXPECT_THROW(dataset_identity_from_json({{"version", "one"}}), std::invalid_argument);
  EXPECT_TRUE(dataset_identity_from_json(nullptr).fingerprint.empty());
}

TEST(ConformanceTest, EveryOlderVersionOfTheMultiVersionDatasetStillOpens) {
  auto expected = load_expected("multiversion");
  ASSERT_TRUE(expected.ok()) << expected.status().message;
  // It must hold what it is there for: older versions from the log alone, a checkpoint, and
  // versions replayed on top of it.
  const json& storage = (*expected)["storage"];
  ASSERT_GE((*expected)["versions"].size(), 4u);
  EXPECT_GT(storage["checkpoint_version"].get<int64_t>(), 1);
  EXPECT_GT(storage["tail_records"].get<int64_t>(), 0);
  for (const auto& name : corpus_names()) {
    SCOPED_TRACE("dataset " + name);
    auto want = load_expected(name);
    ASSERT_TRUE(want.ok()) << want.status().message;
    CorpusCopy copy(name);
    for (const json& version : (*want)["versions"]) {
      const int64_t v = version["version"].get<int64_t>();
      auto actual = describe_at(copy.path, v);
      ASSERT_TRUE(actual.ok()) << "version " << v << ": " << actual.status().message;
      EXPECT_TRUE(*actual == version) << "version " << v << " differs:\n"
                                      << differences(version, *actual);
    }
  }
}

// Adding a codec, filter or dtype without a corpus entry that uses it fails here.
TEST(ConformanceTest, TheCorpusCoversEveryCodecEveryFilterWithEveryDtypeAndEveryDtype) {
  std::set<std::string> codecs, filters, dtypes, dtype_filters;
  for (const auto& name : corpus_names()) {
    auto want = load_expected(name);
    ASSERT_TRUE(want.ok()) << want.status().message;
    for (const auto& [stream, s] : (*want)["versions"].back()["streams"].items()) {
      // Only streams some episode holds count.
      bool held = false;
      for (const auto& e : (*want)["versions"].back()["episodes"])
        held = held || e["streams"].contains(stream);
      if (!held) continue;
      codecs.insert(s["codec"].get<std::string>());
      filters.insert(s["filter"].get<std::string>());
      dtypes.insert(s["dtype"].get<std::string>());
      dtype_filters.insert(s["dtype"].get<std::string>() + " " + s["filter"].get<std::string>());
    }
  }
  // Every value of each enum that has a name (the one-byte enums have at most 256).
  for (int v = 0; v < 256; ++v) {
    const auto codec = codec_name(Codec(v));
    if (codec != "?") {
      EXPECT_TRUE(codecs.count(std::string(codec))) << "codec " << codec;
    }
    const auto filter = filter_name(Filter(v));
    if (filter != "?") {
      EXPECT_TRUE(filters.count(std::string(filter))) << "filter " << filter;
    }
    const auto dtype = dtype_name(DType(v));
    if (dtype == "?") continue;
    EXPECT_TRUE(dtypes.count(std::string(dtype))) << "dtype " << dtype;
    for (int f = 0; f < 256; ++f) {
      const auto fname = filter_name(Filter(f));
      if (fname == "?") continue;
      const std::string pair = std::string(dtype) + " " + std::string(fname);
      EXPECT_TRUE(dtype_filters.count(pair)) << "dtype and filter " << pair;
    }
  }
}

TEST(ConformanceTest, TheCorpusHoldsEveryKindOfRecordTheFormatHas) {
  bool language = false, embedding = false, distortion = false, extrinsics = false,
       metadata = false, attrs = false, stats = false, nonfinite = false, merged = false,
       extended = false, partial = false, many_blocks = false;
  for (const auto& name : corpus_names()) {
    auto want = load_expected(name);
    ASSERT_TRUE(want.ok()) << want.status().message;
    std::map<std::string, size_t> streams_of_key;  // in the previous version
    for (const json& v : (*want)["versions"]) {
      attrs = attrs || !v["attrs"].empty();
      merged = merged || v["attrs"].contains("merged_from");
      for (const auto& [stream, channels] : v["stats"].items()) {
        stats = stats || !channels.empty();
        for (const auto& c : channels) nonfinite = nonfinite || c["nonfinite"].get<int64_t>() > 0;
      }
      for (const auto& [stream, _] : v["streams"].items())
        extrinsics = extrinsics || stream.starts_with("extrinsics/");
      std::map<std::string, size_t> now;
      for (const json& e : v["episodes"]) {
        const std::string key = e["key"];
        now[key] = e["streams"].size();
        if (streams_of_key.count(key) && streams_of_key[key] < now[key]) extended = true;
        partial = partial || e["streams"].size() < v["streams"].size();
        metadata = metadata || !e["metadata"].empty();
        for (const auto& l : e["language"]) {
          language = true;
          embedding = embedding || !l["embedding"].empty();
        }
        for (const auto& [_, c] : e["cameras"].items())
          distortion = distortion || !c["distortion"].empty();
        for (const auto& [_, s] : e["streams"].items())
          many_blocks = many_blocks || s["blocks"].get<int64_t>() > 1;
      }
      streams_of_key = std::move(now);
    }
  }
  EXPECT_TRUE(language) << "language segments";
  EXPECT_TRUE(embedding) << "a language embedding";
  EXPECT_TRUE(distortion) << "camera intrinsics with distortion";
  EXPECT_TRUE(extrinsics) << "per-step extrinsics";
  EXPECT_TRUE(metadata) << "episode metadata";
  EXPECT_TRUE(attrs) << "dataset attrs";
  EXPECT_TRUE(stats) << "stream statistics";
  EXPECT_TRUE(nonfinite) << "statistics counting non-finite values";
  EXPECT_TRUE(merged) << "a merged dataset";
  EXPECT_TRUE(extended) << "an episode given new streams in a later commit";
  EXPECT_TRUE(partial) << "an episode without some declared stream";
  EXPECT_TRUE(many_blocks) << "a stream cut into several chunks";
}

// ---------------------------------------------------------------------------------------------
// The writer of the corpus. Content is computed from integers only (no libm), so a rewrite
// decodes to the same bytes on any machine; only creation times, data file names and the
// merge's input paths change.

uint64_t splitmix(uint64_t x) { return splitmix64(x); }

uint64_t seed_of(const std::string& key, const std::string& stream) {
  const std::string text = key + "|" + stream;
  return fnv1a64(text.data(), text.size());
}

// 3-4-5 style Pythagorean triples: rotations whose entries are exact ratios.
constexpr int kTriples[4][3] = {{3, 4, 5}, {5, 12, 13}, {8, 15, 17}, {7, 24, 25}};

// Steps [0, steps) of a stream: images are smooth gradients with a little noise, poses are
// rigid transforms, timestamps increase, the rest is a per-dtype wave spanning its range.
std::vector<uint8_t> content(const StreamSpec& spec, uint64_t seed, int64_t steps) {
  const size_t elem = dtype_size(spec.dtype);
  const int64_t per_step = spec.step_elements();
  std::vector<uint8_t> out(size_t(per_step * steps) * elem);
  auto put = [&](int64_t i, auto v) {
    std::memcpy(out.data() + size_t(i) * sizeof v, &v, sizeof v);
  };
  const bool image = spec.codec == Codec::kPng || spec.codec == Codec::kJpeg;
  const int64_t width = spec.shape.size() >= 2 ? spec.shape[1] : 1;
  const int64_t channels = spec.shape.size() == 3 ? spec.shape[2] : 1;
  for (int64_t t = 0; t < steps; ++t) {
    for (int64_t k = 0; k < per_step; ++k) {
      const int64_t i = t * per_step + k;
      const auto noise = int64_t(splitmix(seed + uint64_t(i)) % 4);
      if (image) {
        const int64_t c = k % channels, x = (k / channels) % width, y = k / channels / width;
        if (spec.dtype == DType::kUInt16)
          put(i, uint16_t(1000 + 37 * x + 51 * y + 3 * t + noise));
        else
          put(i, uint8_t(20 + 12 * x + 8 * y + 30 * c + 3 * t + noise));  // at most 228
        continue;
      }
      if (spec.name.starts_with("extrinsics/")) {
        const int* p = kTriples[(uint64_t(t) + seed) % 4];
        const double c = double(p[0]) / p[2], s = double(p[1]) / p[2];
        const double pose[16] = {c, -s, 0, 0.25 * double(t),      s, c, 0, -0.5,
                                 0, 0,  1, 1 + 0.125 * double(t), 0, 0, 0, 1};
        if (spec.dtype == DType::kFloat64)
          put(i, pose[k]);
        else
          put(i, float(pose[k]));
        continue;
      }
      if (spec.name == "timestamp") {
        put(i, int64_t(1'700'000'000'000'000'000) + int64_t(seed % 1000) * 1'000'000'000 +
                   t * 33'333'333 + noise);
        continue;
      }
      if (spec.name.starts_with("pointmap_valid/")) {
        put(i, uint8_t((k + t) % 5 != 0));
        continue;
      }
      // A triangle wave in [-100, 100] plus noise, scaled to each dtype.
      const int64_t phase = (i * 7 + int64_t(seed % 97)) % 400;
      const int64_t wave = (phase < 200 ? phase : 400 - phase) - 100 + noise;
      switch (spec.dtype) {
        case DType::kUInt8:
          put(i, uint8_t(wave + 128));
          break;
        case DType::kUInt16:
          put(i, uint16_t(30000 + wave * 300));
          break;
        case DType::kInt16:
          put(i, int16_t(wave * 317));
          break;
        case DType::kInt32:
          put(i, int32_t(wave * 21'000'017));
          break;
        case DType::kInt64:
          put(i, wave * 91'000'000'000'000'003ll + i * 1'000'000'007ll);
          break;
        case DType::kFloat16:
          put(i, float_to_half(float(wave) / 4.0f));
          break;
        case DType::kFloat32:
          put(i, float(wave) / 8.0f + float(i) / 1024.0f);
          break;
        case DType::kFloat64: {
          double v = double(wave) / 3.0 + double(i) * 0x1p-30;
          // Non-finite values in the middle of a stream, for the statistics' nonfinite count.
          if (spec.name == "nonfinite" && steps >= 3 && t == 1) v = k == 0 ? NAN : -INFINITY;
          put(i, v);
          break;
        }
      }
    }
  }
  return out;
}

StreamSpec make_spec(std::string name, DType dtype, std::vector<int64_t> shape, Codec codec,
                     Filter filter = Filter::kNone, int level = 3, json attrs = json::object()) {
  StreamSpec s;
  s.name = std::move(name);
  s.dtype = dtype;
  s.shape = std::move(shape);
  s.codec = codec;
  s.filter = filter;
  s.level = level;
  s.attrs = std::move(attrs);
  return s;
}

constexpr int kH = 6, kW = 8;  // small images: 8 wide, 6 high

const Intrinsics kStatic{100.5,   101.25, 3.75,        2.5,
                         kW,      kH,     "plumb_bob", {0.125, -0.0625, 0.001, -0.002, 0.0005},
                         "opencv"};
const Intrinsics kWrist{60, 60, 4, 3, kW, kH, "none", {}, "opencv"};

struct Episode {
  std::string key;
  int64_t steps = 0;
  std::vector<std::string> streams;  ///< empty: every declared stream
  json metadata = json::object();
  std::vector<LanguageSegment> language;
  std::map<std::string, Intrinsics> cameras;
};

// Appends the episode's streams interleaved two steps at a time, as a recorder would, and
// remembers what was written so the generator can check it reads back.
using Written = std::map<std::pair<std::string, std::string>, std::vector<uint8_t>>;

void write_episode(DatasetWriter& w, const Episode& plan, Written& written, bool extend = false) {
  std::vector<std::string> names = plan.streams;
  if (names.empty())
    for (const auto& [name, _] : w.manifest().streams) names.push_back(name);
  std::unique_ptr<EpisodeWriter> ep;
  if (extend) {
    const EpisodeInfo* e = w.manifest().find_episode(plan.key);
    ASSERT_NE(e, nullptr) << plan.key;
    auto made = w.extend_episode(e->index, names);
    ASSERT_TRUE(made.ok()) << made.status().message;
    ep = std::move(made).value();
  } else {
    auto made = w.begin_episode(plan.key, names);
    ASSERT_TRUE(made.ok()) << made.status().message;
    ep = std::move(made).value();
  }
  std::vector<std::pair<const StreamSpec*, std::vector<uint8_t>>> data;
  for (const auto& name : names) {
    const StreamSpec& s = w.manifest().streams.at(name);
    data.emplace_back(&s, content(s, seed_of(plan.key, name), plan.steps));
  }
  for (int64_t t = 0; t < plan.steps; t += 2) {
    const int64_t n = std::min<int64_t>(2, plan.steps - t);
    for (const auto& [s, bytes] : data) {
      const auto sb = size_t(s->step_bytes());
      Status st = ep->append(s->name, bytes.data() + size_t(t) * sb, size_t(n) * sb);
      ASSERT_TRUE(st.ok()) << st.message;
    }
  }
  if (!extend) {
    ep->set_metadata(plan.metadata);
    ep->set_language(plan.language);
  }
  for (const auto& [name, c] : plan.cameras) ep->set_camera(name, c);
  Status st = ep->finish();
  ASSERT_TRUE(st.ok()) << st.message;
  for (auto& [s, bytes] : data) written[{plan.key, s->name}] = std::move(bytes);
}

// Lossless streams must read back exactly as written; JPEG only close, since the corpus pins
// what this decoder makes of it.
void check_reads_back(const fs::path& path, const Written& written) {
  auto d = Dataset::open(path, {.version = -1, .cache_bytes = 0});
  ASSERT_TRUE(d.ok()) << d.status().message;
  for (const auto& [where, bytes] : written) {
    const EpisodeInfo* e = (*d)->manifest().find_episode(where.first);
    ASSERT_NE(e, nullptr) << where.first;
    auto a = (*d)->read_array(e->index, where.second);
    ASSERT_TRUE(a.ok()) << a.status().message;
    ASSERT_EQ(a->bytes.size(), bytes.size());
    if ((*d)->stream(where.second)->codec != Codec::kJpeg) {
      EXPECT_EQ(a->bytes, bytes) << where.first << " " << where.second;
      continue;
    }
    int64_t error = 0;
    for (size_t i = 0; i < bytes.size(); ++i) error += std::abs(int(a->bytes[i]) - int(bytes[i]));
    EXPECT_LE(double(error) / double(bytes.size()), 8.0) << where.first << " " << where.second;
  }
}

std::vector<StreamSpec> everything_specs() {
  std::vector<StreamSpec> s = {
      // Every shape each image codec takes (SPEC.md "Codecs and filters").
      make_spec("rgb/static", DType::kUInt8, {kH, kW, 3}, Codec::kPng),
      make_spec("rgb/wrist", DType::kUInt8, {kH, kW, 3}, Codec::kJpeg, Filter::kNone, 90),
      make_spec("rgba/static", DType::kUInt8, {kH, kW, 4}, Codec::kPng),
      make_spec("gray/static", DType::kUInt8, {kH, kW}, Codec::kPng),
      make_spec("gray1/static", DType::kUInt8, {kH, kW, 1}, Codec::kPng),
      make_spec("gray/wrist", DType::kUInt8, {kH, kW}, Codec::kJpeg, Filter::kNone, 75),
      make_spec("gray1/wrist", DType::kUInt8, {kH, kW, 1}, Codec::kJpeg, Filter::kNone, 5),
      make_spec("depth/static", DType::kUInt16, {kH, kW}, Codec::kPng, Filter::kNone, 3,
                {{"depth_scale", 0.001}, {"unit", "m"}}),
      make_spec("depth16_1/static", DType::kUInt16, {kH, kW, 1}, Codec::kPng),
      make_spec("depth/wrist", DType::kFloat32, {kH, kW}, Codec::kZstd, Filter::kShuffle, 19),
      make_spec("pointmap/static", DType::kFloat16, {kH, kW, 3}, Codec::kLz4, Filter::kShuffle, 3,
                {{"frame", "world"}}),
      make_spec("pointmap_valid/static", DType::kUInt8, {kH, kW}, Codec::kZstd),
      make_spec("extrinsics/static", DType::kFloat64, {4, 4}, Codec::kZstd),
      make_spec("extrinsics/wrist", DType::kFloat32, {4, 4}, Codec::kLz4, Filter::kShuffle),
      make_spec("actions", DType::kFloat32, {7}, Codec::kZstd, Filter::kShuffle, 1),
      make_spec("state", DType::kFloat32, {9}, Codec::kNone),
      make_spec("timestamp", DType::kInt64, {}, Codec::kZstd, Filter::kDelta),
      make_spec("nonfinite", DType::kFloat64, {2}, Codec::kZstd),
  };
  // Every filter on every dtype, under the general-purpose codecs in turn.
  const DType dtypes[] = {DType::kUInt8, DType::kUInt16,  DType::kInt16,   DType::kInt32,
                          DType::kInt64, DType::kFloat16, DType::kFloat32, DType::kFloat64};
  const Filter filters[] = {Filter::kNone, Filter::kShuffle, Filter::kDelta, Filter::kDeltaShuffle};
  const Codec codecs[] = {Codec::kNone, Codec::kZstd, Codec::kLz4};
  int n = 0;
  for (DType dtype : dtypes) {
    for (Filter filter : filters) {
      std::string fname(filter_name(filter));
      std::replace(fname.begin(), fname.end(), '+', '_');  // '+' is not allowed in names
      const std::vector<int64_t> shape =
          n % 2 ? std::vector<int64_t>{2, 2} : std::vector<int64_t>{3};
      s.push_back(make_spec("m/" + std::string(dtype_name(dtype)) + "/" + fname, dtype, shape,
                            codecs[n % 3], filter));
      ++n;
    }
  }
  return s;
}

void declare(DatasetWriter& w, const std::vector<StreamSpec>& specs) {
  for (const auto& s : specs) {
    ASSERT_EQ(validate_stream_spec(s), "") << s.name;
    Status st = w.declare_stream(s);
    ASSERT_TRUE(st.ok()) << st.message;
  }
}

void remove_lock(const fs::path& path) { fs::remove(path / "LOCK"); }

// Three episodes (5, 1 and 7 steps) holding every stream shape, codec, filter and dtype, cut
// into several chunks and data files; language, cameras, metadata and attrs. Two commits, the
// second checkpointed, so the same declarations are read from a log record (version 1) and
// from a checkpoint (version 2).
void write_everything(const fs::path& path) {
  WriterOptions options;
  options.chunk_bytes = 5000;       // about two steps per chunk
  options.data_file_bytes = 16384;  // and several data files
  options.commit_every_episodes = 1000;
  options.checkpoint_every_commits = 2;
  options.writer = "pmp conformance corpus";
  Written written;
  {
    auto w = DatasetWriter::open(path, options);
    ASSERT_TRUE(w.ok()) << w.status().message;
    declare(**w, everything_specs());
    if (::testing::Test::HasFatalFailure()) return;
    (*w)->set_attrs({{"robot", "conformance-arm"},
                     {"fps", 10},
                     {"description", "every codec, filter and dtype"},
                     {"nested", {{"list", {1, 2.5, "three"}}, {"flag", true}}}});
    std::vector<std::string> without_wrist;
    for (const auto& s : everything_specs())
      if (s.name.find("wrist") == std::string::npos) without_wrist.push_back(s.name);
    const std::vector<Episode> episodes = {
        {"everything/ep0",
         5,
         {},
         {{"source", "conformance/ep0.raw"}, {"success", true}, {"operator", "ünïcödé ✓"}},
         {{0, 3, "pick up the red block", "pick", {0.5f, -1.25f, 3.0f}},
          {3, 5, "put it in the bowl", "place", {}}},
         {{"static", kStatic}, {"wrist", kWrist}}},
        {"everything/ep1",
         1,
         {},
         {{"source", "conformance/ep1.raw"}, {"success", false}},
         {{0, 1, "wave", "", {}}},
         {{"static", kStatic}}},
        {"everything/ep2 without wrist streams",
         7,
         without_wrist,
         {{"source", "conformance/ep2.raw"}, {"success", true}, {"scores", {0.25, 0.75}}},
         {{0, 7, "open the drawer", "open_drawer", {0.125f}}},
         {{"static", kStatic}}},
    };
    for (size_t i = 0; i < episodes.size(); ++i) {
      write_episode(**w, episodes[i], written);
      if (::testing::Test::HasFatalFailure()) return;
      if (i == 1) {
        ASSERT_TRUE((*w)->commit().ok());
      }
    }
    Status st = (*w)->close();
    ASSERT_TRUE(st.ok()) << st.message;
  }
  remove_lock(path);
  check_reads_back(path, written);
}

const std::vector<StreamSpec>& multiversion_specs() {
  static const std::vector<StreamSpec> specs = {
      make_spec("actions", DType::kFloat32, {4}, Codec::kZstd, Filter::kShuffle),
      make_spec("rgb/static", DType::kUInt8, {kH, kW, 3}, Codec::kPng),
      make_spec("timestamp", DType::kInt64, {}, Codec::kLz4, Filter::kDeltaShuffle)};
  return specs;
}

// Five commits over three writer sessions: versions 1-2 (log only), 3 (an earlier episode
// given a new stream and a camera; checkpoint), 4-5 (new attrs, episodes; log on top of it).
void write_multiversion(const fs::path& path) {
  WriterOptions options;
  options.chunk_bytes = 600;  // a few steps per chunk
  options.checkpoint_every_commits = 3;
  options.writer = "pmp conformance corpus";
  Written written;
  auto session = [&](const std::function<void(DatasetWriter&)>& body) {
    auto w = DatasetWriter::open(path, options);
    ASSERT_TRUE(w.ok()) << w.status().message;
    declare(**w, multiversion_specs());
    if (::testing::Test::HasFatalFailure()) return;
    body(**w);
    if (::testing::Test::HasFatalFailure()) return;
    Status st = (*w)->close();
    ASSERT_TRUE(st.ok()) << st.message;
  };
  const std::vector<std::string> first = {"actions", "rgb/static", "timestamp"};
  session([&](DatasetWriter& w) {
    w.set_attrs({{"robot", "arm-a"}});
    write_episode(
        w,
        {"a0", 4, first, {{"session", 1}}, {{0, 4, "stack", "stack", {}}}, {{"static", kStatic}}},
        written);
    write_episode(w, {"a1", 3, first, {{"session", 1}}, {}, {{"static", kStatic}}}, written);
  });
  if (::testing::Test::HasFatalFailure()) return;
  session([&](DatasetWriter& w) {
    declare(w, {make_spec("state", DType::kFloat32, {3}, Codec::kLz4)});
    if (::testing::Test::HasFatalFailure()) return;
    write_episode(w, {"a0", 4, {"state"}, {}, {}, {{"wrist", kWrist}}}, written, /*extend=*/true);
  });
  if (::testing::Test::HasFatalFailure()) return;
  session([&](DatasetWriter& w) {
    w.set_attrs({{"robot", "arm-a"}, {"calibrated", true}});
    write_episode(w,
                  {"b0",
                   5,
                   {},
                   {{"session", 3}},
                   {{1, 5, "unstack", "unstack", {1.5f}}},
                   {{"static", kStatic}, {"wrist", kWrist}}},
                  written);
    write_episode(w, {"b1", 2, {}, {{"session", 3}}, {}, {}}, written);
  });
  if (::testing::Test::HasFatalFailure()) return;
  remove_lock(path);
  check_reads_back(path, written);
}

// Two shards merged: one compacted to a checkpoint (with normalisers the merge drops), one
// with only its log and a stream the other lacks.
void write_merged(const fs::path& path, const fs::path& scratch) {
  const std::vector<StreamSpec> common = {
      make_spec("actions", DType::kFloat32, {4}, Codec::kZstd, Filter::kShuffle),
      make_spec("depth/static", DType::kFloat32, {kH, kW}, Codec::kZstd, Filter::kShuffle),
      make_spec("extrinsics/static", DType::kFloat64, {4, 4}, Codec::kNone)};
  WriterOptions options;
  options.chunk_bytes = 1000;
  options.writer = "pmp conformance corpus";
  Written written;
  const fs::path shard0 = scratch / "shard0", shard1 = scratch / "shard1";
  {
    auto w = DatasetWriter::open(shard0, options);
    ASSERT_TRUE(w.ok()) << w.status().message;
    declare(**w, common);
    if (::testing::Test::HasFatalFailure()) return;
    (*w)->set_attrs({{"robot", "arm-b"}, {"normalizers", {{"actions", "stale"}}}});
    write_episode(
        **w,
        {"shard0/ep0", 3, {}, {{"shard", 0}}, {{0, 3, "push", "push", {}}}, {{"static", kStatic}}},
        written);
    write_episode(**w, {"shard0/ep1", 4, {}, {{"shard", 0}}, {}, {{"static", kStatic}}}, written);
    ASSERT_TRUE((*w)->close().ok());
    auto compacted = compact_dataset(shard0);
    ASSERT_TRUE(compacted.ok()) << compacted.status().message;
  }
  {
    auto w = DatasetWriter::open(shard1, options);
    ASSERT_TRUE(w.ok()) << w.status().message;
    declare(**w, common);
    declare(**w, {make_spec("counters", DType::kInt32, {2}, Codec::kLz4, Filter::kDelta)});
    if (::testing::Test::HasFatalFailure()) return;
    write_episode(**w,
                  {"shard1/ep0",
                   5,
                   {},
                   {{"shard", 1}},
                   {{2, 4, "pull", "pull", {2.0f}}},
                   {{"static", kStatic}}},
                  written);
    ASSERT_TRUE((*w)->close().ok());
  }
  auto report = merge_datasets(path, {shard0, shard1}, "pmp conformance corpus (merge)");
  ASSERT_TRUE(report.ok()) << report.status().message;
  EXPECT_EQ(report->episodes, 3);
  remove_lock(path);
  check_reads_back(path, written);
}

// JSON with one line per small value (a stream's hash and values, a channel's statistics), so
// the expected files stay short and a changed value shows as a changed line in a diff.
std::string readable(const json& j, int indent) {
  const std::string flat = j.dump();
  if (flat.size() + size_t(indent) <= 160 || !j.is_structured() || j.empty()) return flat;
  const std::string pad(size_t(indent) + 1, ' ');
  std::string out = j.is_object() ? "{\n" : "[\n";
  bool first = true;
  for (auto it = j.begin(); it != j.end(); ++it) {
    if (!first) out += ",\n";
    first = false;
    out += pad;
    if (j.is_object()) out += json(it.key()).dump() + ": ";
    out += readable(*it, indent + 1);
  }
  return out + "\n" + std::string(size_t(indent), ' ') + (j.is_object() ? "}" : "]");
}

void write_expected(const fs::path& out, const std::string& name, const std::string& covers) {
  const fs::path path = out / name;
  json expected = {{"format", "pmp-conformance-expected"},
                   {"covers", covers},
                   {"storage", storage_json(path)},
                   {"versions", json::array()}};
  for (int64_t v : list_versions(path)) {
    auto version = describe_at(path, v);
    ASSERT_TRUE(version.ok()) << version.status().message;
    expected["versions"].push_back(*version);
  }
  std::ofstream(out / (name + ".expected.json")) << readable(expected, 0) << "\n";
}

// Writes the corpus above (run by hand, see the top of this file). PMP_CONFORMANCE_OUT names
// the directory (usually tests/data/conformance); PMP_CONFORMANCE_ONLY (comma-separated names)
// writes only those datasets. An existing dataset is never replaced unless
// PMP_CONFORMANCE_REPLACE=1: after a format-version bump the old datasets must stay as they
// are, and new ones are added beside them.
TEST(ConformanceTest, DISABLED_WriteTheCorpus) {
  const char* out_env = std::getenv("PMP_CONFORMANCE_OUT");
  ASSERT_NE(out_env, nullptr) << "set PMP_CONFORMANCE_OUT to the corpus directory";
  const fs::path out = out_env;
  const char* only_env = std::getenv("PMP_CONFORMANCE_ONLY");
  const std::string only = only_env ? "," + std::string(only_env) + "," : "";
  const char* replace_env = std::getenv("PMP_CONFORMANCE_REPLACE");
  const bool replace = replace_env && std::string(replace_env) == "1";
  TempDir scratch;
  struct Entry {
    std::string name;
    std::function<void(const fs::path&)> write;
    std::string covers;
  };
  const std::vector<Entry> entries = {
      {"everything", write_everything,
       "two commits, v1 read from its log record and v2 from a checkpoint: every image codec in "
       "every shape it takes, every filter on every dtype under none/zstd/lz4, uint16 depth, "
       "float16 point maps, float32 and float64 extrinsics, int64 timestamps, non-finite values; "
       "episodes of 5, 1 and 7 steps (one without the wrist streams) in several chunks and data "
       "files; language with and without embeddings, intrinsics with and without distortion, "
       "metadata, attrs, statistics"},
      {"multiversion", write_multiversion,
       "five commits from three writer sessions: v1-v2 from the log alone, v3 extends episode a0 "
       "with a new stream and camera and is checkpointed, v4-v5 replace the attrs and add "
       "episodes on top of the checkpoint; every version opens"},
      {"merged", [&](const fs::path& path) { write_merged(path, scratch.path()); },
       "merge_datasets of a compacted shard (checkpoint only, normalisers dropped) and a "
       "log-only shard with a stream the other lacks: one checkpoint, hard-linked data files "
       "renumbered, merged statistics"},
  };
  ASSERT_EQ(entries.size(), corpus_names().size());
  fs::create_directories(out);
  for (const auto& e : entries) {
    if (!only.empty() && only.find("," + e.name + ",") == std::string::npos) continue;
    if (fs::exists(out / e.name)) {
      ASSERT_TRUE(replace) << out / e.name << " exists; PMP_CONFORMANCE_REPLACE=1 replaces it";
      fs::remove_all(out / e.name);
    }
    e.write(out / e.name);
    ASSERT_FALSE(HasFailure()) << e.name;
    write_expected(out, e.name, e.covers);
    std::printf("wrote %s\n", (out / e.name).c_str());
  }
}

}  // namespace
}  // namespace pmp::formats
