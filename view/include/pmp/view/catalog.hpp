// What `pmp view PATH` shows: the datasets, training runs and evaluation outputs found at or
// below PATH (a `pmp demo` output holds all three kinds).
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "pmp/core/status.hpp"

namespace pmp::view {

enum class SourceKind {
  kDataset,  ///< a pmp dataset directory (formats/SPEC.md)
  kRun,      ///< a training run: metrics.jsonl and/or checkpoints/
  kEval,     ///< an evaluation output: results.json (+ rollouts/)
};
/// "dataset", "run", "eval".
const char* source_kind_name(SourceKind kind);

/// One thing the viewer can show.
struct Source {
  int id = 0;  ///< index in the catalog; the page's handle for it
  SourceKind kind = SourceKind::kDataset;
  std::filesystem::path path;  ///< absolute, canonical
  std::string relative;        ///< below the viewed root ("." for the root itself)
};

struct CatalogOptions {
  int max_depth = 4;            ///< directory levels searched below the root
  int max_directories = 20000;  ///< stop searching after this many (a huge unrelated tree)
};

/// Finds the sources at or below `root`: the root itself if it is one, else every dataset, run
/// and eval directory within max_depth levels (not below a dataset; an eval directory inside a
/// run is listed as its own source). Sorted by relative path. Fails with kNotFound when `root`
/// does not exist or holds none.
Result<std::vector<Source>> discover_sources(const std::filesystem::path& root,
                                             const CatalogOptions& options = {});

}  // namespace pmp::view
