// The /api/run/<id> and /api/eval/<id> requests: a training run's curves, configuration and
// checkpoints; an evaluation's success per task and episode and its rollout pictures.
#pragma once

#include <filesystem>
#include <string>

#include "reply.hpp"

namespace pmp::view {

/// RUN_DIR/config.json, every numeric column of RUN_DIR/metrics.jsonl (thinned to at most
/// `max_rows` rows, the last row always kept) and the checkpoints (file, step, bytes).
Reply run_page(const std::filesystem::path& run_dir, size_t max_rows = 2000);

/// EVAL_DIR/results.json as pmp eval wrote it (read and checked by evaluate::read_results),
/// with the rollout pictures that exist.
Reply eval_page(const std::filesystem::path& eval_dir);

/// A picture below `root` (png, gif, jpeg, svg) named by a relative path; 403 for a path that
/// leaves `root` (also through a symbolic link), 404 when absent, 415 for another file type.
Reply file_under(const std::filesystem::path& root, const std::string& relative);

}  // namespace pmp::view
