// Where a dataset's versions live and how one is loaded: format 1 manifests, format 2 log
// records and checkpoints (formats/SPEC.md). Private to pmp_formats.
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <set>
#include <string>
#include <string_view>
#include <vector>

#include "pmp/formats/dataset.hpp"

namespace pmp::formats::detail {

/// The committed files of a dataset directory, by kind, versions ascending.
struct Listing {
  std::vector<int64_t> manifests;    ///< versions/v<N>.pmpm (format 1)
  std::vector<int64_t> log;          ///< log/v<N>.pmpl
  std::vector<int64_t> checkpoints;  ///< checkpoints/v<N>.pmpc
  /// 2 once any log record or checkpoint exists (a crash during an upgrade leaves both).
  int format() const;
  int64_t latest() const;
};
Listing list_storage(const std::filesystem::path& root);

/// Loads a committed version (-1: the latest): format 1 by parsing its manifest; format 2 by
/// mapping the newest readable checkpoint at or below it and replaying the log records after.
/// Errors start with "dataset <root>: ".
Result<Manifest> load_version(const std::filesystem::path& root, int64_t version);

/// What a commit adds to the committed state; the writer keeps it between commits.
struct CommitDelta {
  size_t first_file = 0;          ///< files [first_file, size) are new
  size_t first_episode = 0;       ///< episodes [first_episode, size) are new
  std::set<std::string> streams;  ///< declared since the last commit
  /// Statistics of what was added since the last commit, per stream (merged into the
  /// committed ones on replay).
  std::map<std::string, StreamStats> stats;
  /// Committed episodes given new streams: index -> the streams added.
  std::map<int64_t, std::set<std::string>> extended;
  bool attrs = false;
};

/// The log record of version `m.version`: `delta` of `m` (the state after the commit).
std::string serialize_log_record(const Manifest& m, const CommitDelta& delta);
/// Applies a record to the state of the version before it; `keys` holds the episode keys
/// added since the checkpoint (for the uniqueness check). Errors start with `origin`.
Status apply_log_record(Manifest& m, std::string_view bytes, const std::string& origin,
                        std::set<std::string>& keys);

/// Format 2: removes checkpoints and log records no longer needed to open the newest
/// `keep_versions` versions, keeping the previous checkpoint as a fallback.
void prune_storage(const std::filesystem::path& root, int keep_versions);

}  // namespace pmp::formats::detail
