// The format-at-scale benchmark behind `pmp bench scale`: the cost of one commit and of opening
// a dataset as it grows to N episodes (tiny episodes, so the index dominates), for format 2
// (log + checkpoints) and format 1 (one whole manifest per commit) at the sizes it can reach,
// next to the fsync floor measured in the same run: a minimal commit that fsyncs one data file,
// its directory and one small file published by rename.
//
// Times are milliseconds of wall clock.
#pragma once

#include <cstdint>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pmp/core/status.hpp"

namespace pmp::bench {

struct ScaleBenchOptions {
  std::vector<int64_t> sizes = {1000, 10000, 100000};  ///< episodes
  int64_t old_layout_max = 10000;  ///< format 1 is measured up to this many episodes
  int commits = 100;               ///< single-episode commits timed at each size (format 1: /10)
  int opens = 5;                   ///< opens timed at each size (median)
  int merge_shards = 100;          ///< shards merged by the merge measurement (0: skip it)
  int64_t merge_shard_episodes = 1000;
  std::string dir;  ///< scratch directory ("": a temporary one, removed after)
  std::function<void(const std::string&)> progress;
};

struct ScalePoint {
  int format = 2;
  int64_t episodes = 0;
  double commit_ms = 0;  ///< median of `commits` single-episode commits at this size
  double commit_p90_ms = 0;
  double commit_mean_ms = 0;    ///< includes the checkpoints that fell in the window
  double open_ms = 0;           ///< Dataset::open of the latest version, median
  double first_episode_ms = 0;  ///< open plus decoding one episode in the middle
  double sample_index_ms = 0;   ///< open plus the loader's sample index over every episode
  double open_rss_mib = 0;      ///< resident memory an open adds
  uint64_t index_bytes = 0;     ///< manifests / log / checkpoints on disk
};

struct ScaleBenchReport {
  double fsync_floor_ms = 0;  ///< median minimal commit
  std::vector<ScalePoint> points;
  /// merge_datasets of `merge_shards` compacted shards: wall time, and open of the result.
  int merge_shards = 0;
  int64_t merge_episodes = 0;
  double merge_ms = 0, merged_open_ms = 0;

  nlohmann::json to_json() const;
  std::string table() const;
};

pmp::Result<ScaleBenchReport> run_scale_bench(const ScaleBenchOptions& options);

}  // namespace pmp::bench
