// Small datasets and helpers for the datasets/ tests.
#pragma once

#include <gtest/gtest.h>

#include <cstdint>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include "pmp/datasets/loader.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/formats/synthetic.hpp"

namespace pmp::datasets::testing {

/// An "id" dataset: per step, stream "id" int64 [2] = (episode, step), "actions" float32 [3]
/// = (episode, step, episode * 1000 + step) and "obs" uint8 [4, 4] filled with step % 251.
/// Episode e has steps[e] steps, metadata {"success": e is even, "task": "task<e % 3>"} and
/// two language segments [0, n/2) "first half" and [n/2 + 1, n) "second half" (step n/2 is
/// uncovered). Chunks hold `steps_per_chunk` steps.
inline void write_id_dataset(const std::filesystem::path& path, const std::vector<int64_t>& steps,
                             int64_t steps_per_chunk = 4) {
  using formats::DType;
  auto spec = [](std::string name, DType dtype, std::vector<int64_t> shape) {
    formats::StreamSpec s;
    s.name = std::move(name);
    s.dtype = dtype;
    s.shape = std::move(shape);
    return s;
  };
  const std::vector<formats::StreamSpec> specs = {spec("id", DType::kInt64, {2}),
                                                  spec("actions", DType::kFloat32, {3}),
                                                  spec("obs", DType::kUInt8, {4, 4})};
  int64_t step_bytes = 0;
  for (const auto& s : specs) step_bytes += s.step_bytes();
  formats::WriterOptions wo;
  wo.chunk_bytes = uint64_t(step_bytes * steps_per_chunk);
  wo.commit_every_episodes = 1000;
  auto writer = formats::DatasetWriter::open(path, wo);
  ASSERT_TRUE(writer.ok()) << writer.status().message;
  std::vector<std::string> names;
  for (const auto& s : specs) {
    ASSERT_TRUE((*writer)->declare_stream(s).ok());
    names.push_back(s.name);
  }
  for (size_t e = 0; e < steps.size(); ++e) {
    auto ep = (*writer)->begin_episode("ep" + std::to_string(e), names);
    ASSERT_TRUE(ep.ok()) << ep.status().message;
    const int64_t n = steps[e];
    for (int64_t t = 0; t < n; ++t) {
      const int64_t id[2] = {int64_t(e), t};
      const float a[3] = {float(e), float(t), float(int64_t(e) * 1000 + t)};
      uint8_t obs[16];
      std::memset(obs, int(t % 251), sizeof obs);
      ASSERT_TRUE((*ep)->append("id", id, sizeof id).ok());
      ASSERT_TRUE((*ep)->append("actions", a, sizeof a).ok());
      ASSERT_TRUE((*ep)->append("obs", obs, sizeof obs).ok());
    }
    (*ep)->set_metadata({{"success", e % 2 == 0}, {"task", "task" + std::to_string(e % 3)}});
    std::vector<formats::LanguageSegment> lang;
    if (n >= 3) {
      lang.push_back({0, n / 2, "first half", "first", {1.0f, float(e)}});
      lang.push_back({n / 2 + 1, n, "second half", "second", {2.0f, float(e)}});
    }
    (*ep)->set_language(lang);
    ASSERT_TRUE((*ep)->finish().ok());
  }
  ASSERT_TRUE((*writer)->close().ok());
}

/// A loader config over the id dataset: "id" at history `history`, "actions" chunk `chunk`.
inline LoaderConfig id_config(int batch, int workers, int history = 2, int chunk = 3) {
  LoaderConfig c;
  c.observations = {"id", "obs"};
  c.history = history;
  c.action = "actions";
  c.action_chunk = chunk;
  c.batch_size = batch;
  c.workers = workers;
  c.prefetch_batches = 3;
  c.cache_bytes = 1 << 20;
  c.epochs = 1;
  return c;
}

/// A small synthetic RGB-D dataset (2 cameras of 16x12 pixels, 3 episodes of 6-8 steps,
/// about 3 steps per chunk).
inline formats::SyntheticOptions small_synthetic(bool pointmaps) {
  formats::SyntheticOptions o;
  o.episodes = 3;
  o.steps = 6;
  o.width = 16;
  o.height = 12;
  o.pointmaps = pointmaps;
  o.seed = 7;
  return o;
}

inline void write_small_synthetic(const std::filesystem::path& path, bool pointmaps) {
  formats::WriterOptions wo;
  wo.chunk_bytes = 3 * 2 * (16 * 12 * (3 + 4 + 12 + 1) + 128) + 100;
  wo.commit_every_episodes = 1000;
  ASSERT_TRUE(formats::write_synthetic_dataset(path, small_synthetic(pointmaps), wo).ok());
}

/// Every batch until the loader ends (or `limit` batches).
inline std::vector<Batch> drain(Loader& loader, size_t limit = 1u << 30) {
  std::vector<Batch> out;
  while (out.size() < limit) {
    auto b = loader.next();
    if (!b) break;
    out.push_back(std::move(*b));
  }
  return out;
}

/// A fingerprint of every byte and sample reference of a batch, to compare sequences.
inline uint64_t fingerprint(const Batch& b) {
  uint64_t h = 0xCBF29CE484222325ull;
  auto eat = [&h](const void* p, size_t n) {
    const auto* c = static_cast<const uint8_t*>(p);
    for (size_t i = 0; i < n; ++i) h = (h ^ c[i]) * 0x100000001B3ull;
  };
  for (const auto& [key, t] : b.tensors) {
    eat(key.data(), key.size());
    eat(t.data, t.bytes);
  }
  for (int64_t f : b.flat_samples) eat(&f, sizeof f);
  eat(&b.epoch, sizeof b.epoch);
  for (const auto& s : b.text) eat(s.data(), s.size());
  return h;
}

}  // namespace pmp::datasets::testing
