// Scoring closed-loop evaluations: success rates with Wilson score intervals, aggregation of
// episode outcomes per task and per policy variant, and CALVIN-style chain scoring.
// Torch-free.
#pragma once

#include <cstdint>
#include <limits>
#include <map>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

namespace pmp::evaluate {

/// The z value of a two-sided 95 % normal interval.
inline constexpr double kZ95 = 1.959963984540054;

/// A closed interval [lo, hi] of success probabilities (0..1).
struct Interval {
  double lo = 0, hi = 1;
};

/// The Wilson score interval for `successes` out of `trials` Bernoulli trials:
///   centre = (p + z²/2n) / (1 + z²/n),  half = z / (1 + z²/n) * sqrt(p(1-p)/n + z²/4n²)
/// with p = successes / trials. Unlike the normal approximation it stays inside [0, 1] and is
/// not empty at 0 or n successes. `trials == 0` gives [0, 1] (nothing is known). Throws
/// std::invalid_argument if successes < 0, trials < 0 or successes > trials.
Interval wilson_interval(int64_t successes, int64_t trials, double z = kZ95);

/// One closed-loop episode.
struct EpisodeOutcome {
  std::string task;
  uint64_t seed = 0;
  bool success = false;
  int steps = 0;       ///< control steps taken (to success, or max_steps)
  double seconds = 0;  ///< wall time of the episode
  /// Closest approach of the gripper's TCP to the centre of the object the instruction names,
  /// over the episode, metres; negative when the task names no movable object (the drawer
  /// tasks, press_button).
  /// Tells a policy that went for the wrong object from one that hovered above the right one.
  double target_distance_m = -1;
  /// A policy with an object-state probe: the median over the episode's plans of the probe's
  /// absolute error per object-state value (dataset units: metres, radians), in closed loop;
  /// empty otherwise. Compare with the offline `probe.median_abs` of the same run.
  std::vector<double> probe_abs_error;
  /// The same at the episode's first plan only (the initial scene, before the policy moved).
  std::vector<double> probe_abs_error_first;
};

/// Success statistics of a set of episodes.
struct SuccessStats {
  int64_t episodes = 0;
  int64_t successes = 0;
  double rate = 0;                ///< successes / episodes (0 when there are none)
  Interval ci;                    ///< 95 % Wilson interval
  double mean_steps = 0;          ///< over all episodes
  double mean_steps_success = 0;  ///< over successful episodes (0 if none)
};

/// Success statistics of one task.
struct TaskStats {
  std::string task;
  SuccessStats stats;
};

/// Statistics per task, in the order tasks first appear in `episodes`.
std::vector<TaskStats> summarize_by_task(const std::vector<EpisodeOutcome>& episodes);

/// Statistics over all `episodes` pooled (the interval of the pooled count).
SuccessStats summarize(const std::vector<EpisodeOutcome>& episodes);

/// The average over tasks as the paper reports it: the mean of the per-task success rates
/// (tasks weigh the same however many episodes each had). The interval is the Wilson interval
/// of the pooled counts, which is the interval of that mean when tasks had equal episodes.
SuccessStats average_over_tasks(const std::vector<TaskStats>& tasks);

/// CALVIN-style chain scores: each chain is a sequence of up to `length` instructions given
/// in a row; it stops at the first failure.
struct ChainStats {
  int length = 5;
  int64_t chains = 0;
  /// Fraction of chains that completed at least i + 1 instructions in a row, i = 0..length-1
  /// (CALVIN's "tasks completed in a row" curve, non-increasing).
  std::vector<double> success_at;
  /// The mean number of instructions completed in a row (0..length): CALVIN's average length.
  double average_length = 0;
};

/// Number of leading successes of one chain's outcomes (the chain ends at the first failure;
/// entries after it are ignored).
int completed_in_a_row(const std::vector<bool>& outcomes);

/// Scores chains from each chain's per-instruction outcomes. Throws std::invalid_argument if
/// length < 1 or a chain has more than `length` outcomes.
ChainStats score_chains(const std::vector<std::vector<bool>>& chains, int length = 5);

/// Order statistics of a sample (e.g. latencies in milliseconds).
struct Distribution {
  int64_t count = 0;
  double min = 0, median = 0, mean = 0, p90 = 0, p99 = 0, max = 0;
};

/// min / median / mean / p90 / p99 / max of `values` (nearest-rank percentiles); all zero for
/// an empty sample.
Distribution distribution(std::vector<double> values);

/// The median target_distance_m of `task`'s episodes, metres; negative when
/// none of them names a movable target.
double median_target_distance(const std::vector<EpisodeOutcome>& episodes, const std::string& task);

/// ChunkErrors' figures, in the actions' units; NaN where nothing was counted (a chunk index
/// past every episode's end, or no chunk at all).
struct ChunkErrorSummary {
  int64_t actions = 0;  ///< predicted actions counted
  double action_rms = std::numeric_limits<double>::quiet_NaN();
  double along_path_rms = std::numeric_limits<double>::quiet_NaN();
  double across_path_rms = std::numeric_limits<double>::quiet_NaN();
  std::vector<double> rms_per_index;              ///< [H]
  std::vector<double> along_path_rms_per_index;   ///< [H]
  std::vector<double> across_path_rms_per_index;  ///< [H]
  std::vector<double> rms_per_dimension;          ///< [A]
};
/// {"actions", "action_rms", "along_path_rms", "across_path_rms", "rms_per_index" [H],
///  "along_path_rms_per_index" [H], "across_path_rms_per_index" [H], "rms_per_dimension" [A]};
/// NaN as null.
nlohmann::json to_json(const ChunkErrorSummary& summary);
/// The inverse of to_json, into `out`, for the keys present in `json` (an object); null is NaN.
/// Throws std::invalid_argument naming `where` and the field when one has the wrong type.
void read_chunk_error_summary(const nlohmann::json& json, const std::string& where,
                              ChunkErrorSummary& out);

/// Action-chunk errors against demonstrated (or expert) actions, accumulated over samples, in
/// the actions' own units (joints rad, gripper m). Besides the RMS per chunk index k it splits
/// each error into the part across the demonstrated path (the distance from the predicted
/// action to the polyline through the demonstrated chunk: off the path, harmful) and the rest,
/// along it (early or late on the right path: timing, which a closed loop mostly forgives).
class ChunkErrors {
 public:
  ChunkErrors(int64_t horizon, int64_t action_dim);
  /// One chunk: `pred` and `truth` {H, A} row-major, `keep` {H} (false: a padded step past
  /// the episode's end, skipped and not part of the path).
  void add(const float* pred, const float* truth, const bool* keep);
  int64_t horizon() const { return horizon_; }
  int64_t count() const { return int64_t(count_); }
  /// sqrt(mean over predicted actions of |pred - truth|^2).
  double rms() const;
  double across_rms() const;
  double along_rms() const;
  /// The figures so far (NaN where nothing was counted).
  ChunkErrorSummary summary() const;

 private:
  int64_t horizon_, dims_;
  std::vector<double> sq_, along_, across_, n_, per_dim_;
  double count_ = 0;
};

}  // namespace pmp::evaluate
