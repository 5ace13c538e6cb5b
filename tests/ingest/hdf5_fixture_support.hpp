// Helpers of the HDF5 ingest tests (robomimic, ALOHA): running the fixture scripts, reading
// their expected .npy arrays, comparing ingested streams and whole datasets.
#pragma once

#include <gtest/gtest.h>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "pmp/formats/dataset.hpp"
#include "pmp/formats/npy.hpp"
#include "tools/pmp_runner.hpp"

namespace pmp::testing {

/// Runs tests/ingest/fixtures/<script> with /usr/bin/python3 (which has NumPy and h5py).
inline void run_fixture(const std::string& script, const std::string& args) {
  const std::string command =
      "/usr/bin/python3 " +
      quote(std::string(PMP_SOURCE_DIR) + "/tests/ingest/fixtures/" + script) + " " + args;
  ASSERT_EQ(std::system(command.c_str()), 0) << command;
}

inline formats::Array load_npy(const std::filesystem::path& path) {
  auto a = formats::read_npy(path);
  EXPECT_TRUE(a.ok()) << path << ": " << a.status().message;
  return a.ok() ? std::move(*a) : formats::Array{};
}

/// Reads a whole stream of an episode.
inline formats::Array read_stream(const formats::Dataset& ds, int64_t episode,
                                  const std::string& stream) {
  auto a = ds.read_array(episode, stream);
  EXPECT_TRUE(a.ok()) << stream << ": " << a.status().message;
  return a.ok() ? std::move(*a) : formats::Array{};
}

/// A copy of an array's elements (a span of a temporary Array would dangle).
template <class T>
std::vector<T> values(const formats::Array& a) {
  const auto span = a.as<T>();
  return {span.begin(), span.end()};
}

/// Index of the episode with `key`, or -1.
inline int64_t episode_index(const formats::Dataset& ds, const std::string& key) {
  const auto* e = ds.manifest().find_episode(key);
  return e ? e->index : -1;
}

/// True when the bytes are the same (a bit-exact comparison that prints the first
/// difference).
inline ::testing::AssertionResult same_bytes(const formats::Array& got,
                                             const std::vector<uint8_t>& want) {
  if (got.bytes.size() != want.size())
    return ::testing::AssertionFailure()
           << "size " << got.bytes.size() << " != expected " << want.size();
  for (size_t i = 0; i < want.size(); ++i)
    if (got.bytes[i] != want[i])
      return ::testing::AssertionFailure() << "first difference at byte " << i << ": "
                                           << int(got.bytes[i]) << " != " << int(want[i]);
  return ::testing::AssertionSuccess();
}

/// Every episode of `a` and `b` (matched by key) holds the same streams with the same bytes,
/// cameras, language and metadata.
inline void expect_same_content(const std::filesystem::path& a, const std::filesystem::path& b) {
  auto da = formats::Dataset::open(a), db = formats::Dataset::open(b);
  ASSERT_TRUE(da.ok() && db.ok());
  ASSERT_EQ((*da)->episodes().size(), (*db)->episodes().size());
  for (const auto& ea : (*da)->episodes()) {
    const auto* eb = (*db)->manifest().find_episode(ea.key);
    ASSERT_NE(eb, nullptr) << ea.key;
    EXPECT_EQ(ea.num_steps, eb->num_steps);
    EXPECT_EQ(ea.metadata, eb->metadata);
    EXPECT_EQ(ea.cameras, eb->cameras);
    EXPECT_EQ(ea.language, eb->language);
    ASSERT_EQ(ea.blocks.size(), eb->blocks.size()) << ea.key;
    for (const auto& [stream, blocks] : ea.blocks) {
      auto x = (*da)->read_array(ea.index, stream), y = (*db)->read_array(eb->index, stream);
      ASSERT_TRUE(x.ok() && y.ok()) << ea.key << " " << stream;
      EXPECT_EQ(x->bytes, y->bytes) << ea.key << " " << stream;
    }
  }
}

}  // namespace pmp::testing
