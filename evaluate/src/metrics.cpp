// Wilson intervals, per-task aggregation, chain scores, order statistics.
#include "pmp/evaluate/metrics.hpp"

#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>
#include <numeric>
#include <stdexcept>

#include "number_fields.hpp"

namespace pmp::evaluate {

Interval wilson_interval(int64_t successes, int64_t trials, double z) {
  if (successes < 0 || trials < 0 || successes > trials)
    throw std::invalid_argument("wilson_interval: " + std::to_string(successes) +
                                " successes out of " + std::to_string(trials) + " trials");
  if (trials == 0) return {0, 1};
  const double n = double(trials), p = double(successes) / n, z2 = z * z;
  const double denom = 1 + z2 / n;
  const double centre = (p + z2 / (2 * n)) / denom;
  const double half = z / denom * std::sqrt(p * (1 - p) / n + z2 / (4 * n * n));
  // Exact at the ends (rounding would otherwise leave 1e-17 gaps).
  return {successes == 0 ? 0.0 : std::max(0.0, centre - half),
          successes == trials ? 1.0 : std::min(1.0, centre + half)};
}

namespace {

SuccessStats stats_of(int64_t successes, int64_t episodes, double steps_all, double steps_success) {
  SuccessStats s;
  s.episodes = episodes;
  s.successes = successes;
  s.rate = episodes ? double(successes) / double(episodes) : 0.0;
  s.ci = wilson_interval(successes, episodes);
  s.mean_steps = episodes ? steps_all / double(episodes) : 0.0;
  s.mean_steps_success = successes ? steps_success / double(successes) : 0.0;
  return s;
}

}  // namespace

SuccessStats summarize(const std::vector<EpisodeOutcome>& episodes) {
  int64_t successes = 0;
  double steps = 0, steps_success = 0;
  for (const auto& e : episodes) {
    successes += e.success;
    steps += e.steps;
    if (e.success) steps_success += e.steps;
  }
  return stats_of(successes, int64_t(episodes.size()), steps, steps_success);
}

std::vector<TaskStats> summarize_by_task(const std::vector<EpisodeOutcome>& episodes) {
  std::vector<std::string> order;
  std::map<std::string, std::vector<EpisodeOutcome>> by_task;
  for (const auto& e : episodes) {
    auto [it, added] = by_task.try_emplace(e.task);
    if (added) order.push_back(e.task);
    it->second.push_back(e);
  }
  std::vector<TaskStats> out;
  for (const auto& task : order) out.push_back({task, summarize(by_task[task])});
  return out;
}

SuccessStats average_over_tasks(const std::vector<TaskStats>& tasks) {
  int64_t successes = 0, episodes = 0;
  double rate = 0, steps = 0, steps_success = 0;
  for (const auto& t : tasks) {
    successes += t.stats.successes;
    episodes += t.stats.episodes;
    rate += t.stats.rate;
    steps += t.stats.mean_steps * double(t.stats.episodes);
    steps_success += t.stats.mean_steps_success * double(t.stats.successes);
  }
  SuccessStats s = stats_of(successes, episodes, steps, steps_success);
  s.rate = tasks.empty() ? 0.0 : rate / double(tasks.size());
  return s;
}

int completed_in_a_row(const std::vector<bool>& outcomes) {
  int k = 0;
  while (k < int(outcomes.size()) && outcomes[size_t(k)]) ++k;
  return k;
}

ChainStats score_chains(const std::vector<std::vector<bool>>& chains, int length) {
  if (length < 1)
    throw std::invalid_argument("score_chains: length " + std::to_string(length) + " < 1");
  ChainStats s;
  s.length = length;
  s.chains = int64_t(chains.size());
  s.success_at.assign(size_t(length), 0.0);
  for (size_t c = 0; c < chains.size(); ++c) {
    if (int(chains[c].size()) > length)
      throw std::invalid_argument("score_chains: chain " + std::to_string(c) + " has " +
                                  std::to_string(chains[c].size()) + " outcomes, more than " +
                                  std::to_string(length));
    const int k = completed_in_a_row(chains[c]);
    s.average_length += k;
    for (int i = 0; i < k; ++i) s.success_at[size_t(i)] += 1;
  }
  if (!chains.empty()) {
    s.average_length /= double(chains.size());
    for (double& v : s.success_at) v /= double(chains.size());
  }
  return s;
}

Distribution distribution(std::vector<double> values) {
  Distribution d;
  if (values.empty()) return d;
  std::sort(values.begin(), values.end());
  const size_t n = values.size();
  auto rank = [&](double q) {  // nearest rank: the smallest value with at least q of the mass
    const size_t r = size_t(std::ceil(q * double(n)));
    return values[std::clamp<size_t>(r, 1, n) - 1];
  };
  d.count = int64_t(n);
  d.min = values.front();
  d.max = values.back();
  d.median = n % 2 ? values[n / 2] : (values[n / 2 - 1] + values[n / 2]) / 2;
  d.mean = std::accumulate(values.begin(), values.end(), 0.0) / double(n);
  d.p90 = rank(0.90);
  d.p99 = rank(0.99);
  return d;
}

double median_target_distance(const std::vector<EpisodeOutcome>& episodes,
                              const std::string& task) {
  std::vector<double> d;
  for (const auto& e : episodes)
    if (e.task == task && e.target_distance_m >= 0) d.push_back(e.target_distance_m);
  return d.empty() ? -1.0 : distribution(std::move(d)).median;
}

ChunkErrors::ChunkErrors(int64_t horizon, int64_t action_dim)
    : horizon_(horizon),
      dims_(action_dim),
      sq_(size_t(horizon)),
      along_(size_t(horizon)),
      across_(size_t(horizon)),
      n_(size_t(horizon)),
      per_dim_(size_t(action_dim)) {
  if (horizon < 1 || action_dim < 1)
    throw std::invalid_argument("ChunkErrors: horizon and action_dim must be >= 1");
}

void ChunkErrors::add(const float* pred, const float* truth, const bool* keep) {
  const int64_t H = horizon_, A = dims_;
  auto P = [&](int64_t k, int64_t d) { return double(pred[k * A + d]); };
  auto T = [&](int64_t k, int64_t d) { return double(truth[k * A + d]); };
  for (int64_t k = 0; k < H; ++k) {
    if (!keep[k]) continue;
    double sq = 0;
    for (int64_t d = 0; d < A; ++d) {
      const double e = P(k, d) - T(k, d);
      sq += e * e;
      per_dim_[size_t(d)] += e * e;
    }
    double across = sq;  // the distance to the path's first point at least
    for (int64_t j = 0; j + 1 < H && keep[j + 1]; ++j) {
      double seg = 0, dot = 0;
      for (int64_t d = 0; d < A; ++d) {
        const double s = T(j + 1, d) - T(j, d);
        seg += s * s;
        dot += (P(k, d) - T(j, d)) * s;
      }
      const double u = seg > 0 ? std::clamp(dot / seg, 0.0, 1.0) : 0.0;
      double dist = 0;
      for (int64_t d = 0; d < A; ++d) {
        const double q = T(j, d) + u * (T(j + 1, d) - T(j, d)) - P(k, d);
        dist += q * q;
      }
      across = std::min(across, dist);
    }
    sq_[size_t(k)] += sq;
    across_[size_t(k)] += across;
    along_[size_t(k)] += std::max(0.0, sq - across);
    n_[size_t(k)] += 1;
    count_ += 1;
  }
}

namespace {
double total(const std::vector<double>& v) {
  double s = 0;
  for (double x : v) s += x;
  return s;
}
}  // namespace

double ChunkErrors::rms() const {
  return count_ > 0 ? std::sqrt(total(sq_) / count_) : std::nan("");
}
double ChunkErrors::across_rms() const {
  return count_ > 0 ? std::sqrt(total(across_) / count_) : std::nan("");
}
double ChunkErrors::along_rms() const {
  return count_ > 0 ? std::sqrt(total(along_) / count_) : std::nan("");
}

ChunkErrorSummary ChunkErrors::summary() const {
  auto per = [&](const std::vector<double>& v, const std::vector<double>* n) {
    std::vector<double> out;
    for (size_t k = 0; k < v.size(); ++k) {
      const double c = n ? (*n)[k] : count_;
      out.push_back(c > 0 ? std::sqrt(v[k] / c) : std::numeric_limits<double>::quiet_NaN());
    }
    return out;
  };
  ChunkErrorSummary s;
  s.actions = int64_t(count_);
  s.action_rms = rms();
  s.along_path_rms = along_rms();
  s.across_path_rms = across_rms();
  s.rms_per_index = per(sq_, &n_);
  s.along_path_rms_per_index = per(along_, &n_);
  s.across_path_rms_per_index = per(across_, &n_);
  s.rms_per_dimension = per(per_dim_, nullptr);
  return s;
}

namespace {
nlohmann::json number_or_null(double x) {
  return std::isfinite(x) ? nlohmann::json(x) : nlohmann::json(nullptr);
}
nlohmann::json numbers_or_null(const std::vector<double>& v) {
  nlohmann::json out = nlohmann::json::array();
  for (const double x : v) out.push_back(number_or_null(x));
  return out;
}
}  // namespace

nlohmann::json to_json(const ChunkErrorSummary& s) {
  return {{"actions", s.actions},
          {"action_rms", number_or_null(s.action_rms)},
          {"along_path_rms", number_or_null(s.along_path_rms)},
          {"across_path_rms", number_or_null(s.across_path_rms)},
          {"rms_per_index", numbers_or_null(s.rms_per_index)},
          {"along_path_rms_per_index", numbers_or_null(s.along_path_rms_per_index)},
          {"across_path_rms_per_index", numbers_or_null(s.across_path_rms_per_index)},
          {"rms_per_dimension", numbers_or_null(s.rms_per_dimension)}};
}

void read_chunk_error_summary(const nlohmann::json& j, const std::string& where,
                              ChunkErrorSummary& s) {
  try {
    fields::ObjectReader r(j, where);  // absent or null figures keep their NaN default
    r.read("actions", s.actions);
    r.read("action_rms", s.action_rms);
    r.read("along_path_rms", s.along_path_rms);
    r.read("across_path_rms", s.across_path_rms);
    read_numbers(r, "rms_per_index", s.rms_per_index);
    read_numbers(r, "along_path_rms_per_index", s.along_path_rms_per_index);
    read_numbers(r, "across_path_rms_per_index", s.across_path_rms_per_index);
    read_numbers(r, "rms_per_dimension", s.rms_per_dimension);
  } catch (const fields::FieldError& e) {
    throw std::invalid_argument(e.what());
  }
}

}  // namespace pmp::evaluate
