// `pmp report`: a Markdown and HTML report comparing policy variants, with PNG plots drawn by
// pmp (plot/): training and validation loss curves, success per task per variant as grouped
// bars with 95 % Wilson intervals, a table in the paper's layout (variants as columns, tasks
// as rows, category and overall averages last), chain scores, latency, example rollout frames.
// Torch-free: it reads only RUN_DIR/metrics.jsonl, RUN_DIR/config.json and results.json.
#pragma once

#include <cstdint>
#include <filesystem>
#include <limits>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "pmp/evaluate/results.hpp"

namespace pmp::evaluate {

/// One training step's logged metrics (a line of RUN_DIR/metrics.jsonl). NaN: not logged.
struct MetricsRow {
  int64_t step = 0;
  double loss = std::numeric_limits<double>::quiet_NaN();
  double val_loss = std::numeric_limits<double>::quiet_NaN();
  double val_action_mse = std::numeric_limits<double>::quiet_NaN();
  double step_s = std::numeric_limits<double>::quiet_NaN();  ///< wall time, seconds
  double samples_per_s = std::numeric_limits<double>::quiet_NaN();
};

/// Reads RUN_DIR/metrics.jsonl: one JSON object per line with at least "step"; "loss",
/// "val_loss" and "val_action_mse" when present ("validated": false hides the validation
/// fields). Throws std::runtime_error naming the file, line and field on a bad line, except a
/// final line without its newline (a run still writing), which is skipped and reported in
/// `warning` if given.
std::vector<MetricsRow> read_metrics(const std::filesystem::path& jsonl,
                                     std::string* warning = nullptr);

/// One variant in a report: a run directory and/or an eval directory.
struct ReportVariant {
  std::string label;
  std::filesystem::path run_dir;   ///< has metrics.jsonl; empty if none
  std::filesystem::path eval_dir;  ///< has results.json; empty if none
  std::vector<MetricsRow> metrics;
  std::optional<EvalResults> results;
};

/// Finds what `path` holds: metrics.jsonl (a run directory), results.json (an eval
/// directory), or RUN_DIR/eval/results.json. The label is `label` if not empty, else the
/// results' variant, else the directory's name. Throws std::runtime_error naming the path if
/// it holds neither, or a file is unreadable.
ReportVariant load_variant(const std::filesystem::path& path, const std::string& label = "",
                           std::vector<std::string>* warnings = nullptr);

struct ReportOptions {
  std::vector<std::filesystem::path> inputs;  ///< RUN_DIR or EVAL_DIR, one per variant
  std::vector<std::string> labels;            ///< optional, one per input
  std::filesystem::path out;                  ///< created if missing
  std::string title = "pmp report";
};

struct ReportSummary {
  std::filesystem::path markdown, html;
  std::vector<std::filesystem::path> images;  ///< every PNG written or copied
  std::vector<std::string> variants;
  std::vector<std::string> warnings;  ///< skipped lines, missing rollout files, ...
  /// Per category (and "all"): variant -> mean success rate over that category's tasks.
  std::map<std::string, std::map<std::string, double>> category_rates;
};

/// Writes OUT/report.md, OUT/report.html and OUT/*.png (+ OUT/rollouts/ copies of the
/// rollout pictures). Every file is written atomically. Throws std::runtime_error naming the
/// input on unreadable inputs; std::invalid_argument if there are no inputs or duplicate
/// labels.
ReportSummary write_report(const ReportOptions& options);

}  // namespace pmp::evaluate
