// Helpers of the ingest tests: running a source into a dataset and reading its streams back.
#pragma once

#include <gtest/gtest.h>

#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "pmp/formats/dataset.hpp"
#include "pmp/ingest/driver.hpp"

namespace pmp::testing {

/// Ingests with `threads` workers (skipping bad episodes if asked) a source made by a
/// make_<source>_source call, passing its error through.
template <class SourcePtr>
pmp::Result<ingest::IngestSummary> run_source(pmp::Result<SourcePtr> source,
                                              const std::filesystem::path& out, int threads = 2,
                                              bool skip_bad = false) {
  if (!source.ok()) return source.status();
  ingest::IngestOptions io;
  io.threads = threads;
  io.skip_bad = skip_bad;
  return ingest::run_ingest(**source, out, io);
}

/// The values of one stream of an episode (a failed read fails the test and gives {}).
template <class T>
std::vector<T> read_stream(const formats::Dataset& ds, int64_t episode, const std::string& stream) {
  auto a = ds.read_array(episode, stream);
  EXPECT_TRUE(a.ok()) << stream << ": " << a.status().message;
  if (!a.ok()) return {};
  auto s = a->as<T>();
  return {s.begin(), s.end()};
}

}  // namespace pmp::testing
