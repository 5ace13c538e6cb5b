// results.json: writing, reading and checking pmp eval results.
#include "pmp/evaluate/results.hpp"

#include <fstream>
#include <set>
#include <sstream>
#include <stdexcept>

#include "pmp/core/file.hpp"
#include "pmp/plot/plot.hpp"

namespace pmp::evaluate {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

constexpr const char* kFormat = "pmp-eval-results";
constexpr int kVersion = 1;

/// `json[key]` as T; throws std::invalid_argument "<where>: field '<path>': ..." when it is
/// missing or of the wrong type.
template <class T>
T field(const json& j, const char* key, const std::string& where) {
  if (!j.is_object() || !j.contains(key))
    throw std::invalid_argument(where + ": missing field '" + key + "'");
  try {
    return j.at(key).get<T>();
  } catch (const json::exception& e) {
    throw std::invalid_argument(where + ": field '" + key + "': " + e.what());
  }
}

template <class T>
T field_or(const json& j, const char* key, T fallback, const std::string& where) {
  if (!j.is_object() || !j.contains(key) || j.at(key).is_null()) return fallback;
  return field<T>(j, key, where);
}

SuccessStats stats_from_json(const json& j, const std::string& where) {
  SuccessStats s;
  s.episodes = field<int64_t>(j, "episodes", where);
  s.successes = field<int64_t>(j, "successes", where);
  s.rate = field<double>(j, "success_rate", where);
  s.ci.lo = field<double>(j, "ci_low", where);
  s.ci.hi = field<double>(j, "ci_high", where);
  s.mean_steps = field_or<double>(j, "mean_steps", 0, where);
  s.mean_steps_success = field_or<double>(j, "mean_steps_success", 0, where);
  if (s.episodes < 0 || s.successes < 0 || s.successes > s.episodes || s.rate < 0 || s.rate > 1 ||
      s.ci.lo > s.ci.hi)
    throw std::invalid_argument(where + ": inconsistent counts (" + std::to_string(s.successes) +
                                " successes of " + std::to_string(s.episodes) + ", rate " +
                                std::to_string(s.rate) + ")");
  return s;
}

Distribution distribution_from_json(const json& j, const std::string& where) {
  Distribution d;
  if (j.is_null()) return d;
  d.count = field<int64_t>(j, "count", where);
  d.min = field<double>(j, "min", where);
  d.median = field<double>(j, "median", where);
  d.mean = field<double>(j, "mean", where);
  d.p90 = field<double>(j, "p90", where);
  d.p99 = field<double>(j, "p99", where);
  d.max = field<double>(j, "max", where);
  return d;
}

}  // namespace

json to_json(const SuccessStats& s) {
  return {{"episodes", s.episodes},
          {"successes", s.successes},
          {"success_rate", s.rate},
          {"ci_low", s.ci.lo},
          {"ci_high", s.ci.hi},
          {"mean_steps", s.mean_steps},
          {"mean_steps_success", s.mean_steps_success}};
}

json to_json(const Distribution& d) {
  return {{"count", d.count}, {"min", d.min}, {"median", d.median}, {"mean", d.mean},
          {"p90", d.p90},     {"p99", d.p99}, {"max", d.max}};
}

json to_json(const EvalSettings& s) {
  json j = {{"tasks", s.tasks},
            {"episodes", s.episodes},
            {"seed", s.seed},
            {"threads", s.threads},
            {"image_size", {s.image_width, s.image_height}},
            {"stop_on_success", s.stop_on_success},
            {"chains", s.chains},
            {"chain_length", s.chain_length}};
  if (s.execute) j["execute"] = *s.execute;
  if (s.ensemble) {
    j["ensemble"] = *s.ensemble;
    j["ensemble_window"] = s.ensemble_window;
    j["ensemble_tolerance"] = s.ensemble_tolerance;
  }
  if (s.temperature != 1.0) j["temperature"] = s.temperature;
  if (s.samples > 1) {
    j["samples"] = s.samples;
    j["sample_reduce"] = s.sample_reduce;
    if (s.sample_reduce == "medoid") j["medoid_neighbours"] = s.medoid_neighbours;
  }
  if (s.binary_gripper) j["binary_gripper"] = true;
  if (s.sampling_steps) j["sampling_steps"] = *s.sampling_steps;
  if (s.object_state_error_m > 0) j["object_state_error_m"] = s.object_state_error_m;
  if (s.expert_noise) j["noise"] = *s.expert_noise;
  if (s.joint_error_rad) j["joint_error_rad"] = *s.joint_error_rad;
  return j;
}

EvalSettings eval_settings_from_json(const json& j, const std::string& where) {
  EvalSettings s;
  if (j.is_null()) return s;
  if (!j.is_object()) throw std::invalid_argument(where + ": expected an object");
  s.tasks = field_or<std::vector<std::string>>(j, "tasks", {}, where);
  s.episodes = field_or<int>(j, "episodes", 0, where);
  s.seed = field_or<uint64_t>(j, "seed", 0, where);
  s.threads = field_or<int>(j, "threads", 0, where);
  if (const auto size = field_or<std::vector<int>>(j, "image_size", {}, where); size.size() == 2) {
    s.image_width = size[0];
    s.image_height = size[1];
  }
  s.stop_on_success = field_or<bool>(j, "stop_on_success", true, where);
  s.chains = field_or<int>(j, "chains", 0, where);
  s.chain_length = field_or<int>(j, "chain_length", 0, where);
  if (j.contains("execute")) s.execute = field<int>(j, "execute", where);
  if (j.contains("ensemble")) s.ensemble = field<double>(j, "ensemble", where);
  s.ensemble_window = field_or<int>(j, "ensemble_window", 0, where);
  s.ensemble_tolerance = field_or<double>(j, "ensemble_tolerance", 0, where);
  s.temperature = field_or<double>(j, "temperature", 1.0, where);
  s.samples = field_or<int>(j, "samples", 1, where);
  s.sample_reduce = field_or<std::string>(j, "sample_reduce", "", where);
  s.medoid_neighbours = field_or<int>(j, "medoid_neighbours", 0, where);
  s.binary_gripper = field_or<bool>(j, "binary_gripper", false, where);
  if (j.contains("sampling_steps")) s.sampling_steps = field<int>(j, "sampling_steps", where);
  s.object_state_error_m = field_or<double>(j, "object_state_error_m", 0, where);
  if (j.contains("noise")) s.expert_noise = field<double>(j, "noise", where);
  if (j.contains("joint_error_rad")) s.joint_error_rad = field<double>(j, "joint_error_rad", where);
  return s;
}

void finalize(EvalResults& r, const std::vector<std::string>& task_order,
              const std::map<std::string, TaskMeta>& task_meta) {
  std::vector<EpisodeOutcome> ordered;
  std::set<std::string> placed;
  for (const auto& t : task_order) {
    if (!placed.insert(t).second) continue;
    for (const auto& e : r.episodes)
      if (e.task == t) ordered.push_back(e);
  }
  for (const auto& e : r.episodes)
    if (!placed.count(e.task)) ordered.push_back(e);
  std::map<std::string, TaskMeta> known = task_meta;
  for (const auto& t : r.tasks) known.try_emplace(t.task, TaskMeta{t.category, t.max_steps});
  r.tasks.clear();
  std::vector<TaskStats> stats = summarize_by_task(ordered);
  for (auto& s : stats) {
    const auto it = known.find(s.task);
    r.tasks.push_back({s.task, it != known.end() ? it->second.category : "",
                       it != known.end() ? it->second.max_steps : 0, s.stats});
  }
  r.average = average_over_tasks(stats);
  r.chain.reset();
  if (!r.chains.empty()) {
    std::vector<std::vector<bool>> outcomes;
    int length = 1;
    for (const auto& c : r.chains) {
      outcomes.push_back(c.outcomes);
      length = std::max(length, int(c.tasks.size()));
    }
    r.chain = score_chains(outcomes, length);
  }
}

json to_json(const EvalResults& r) {
  json tasks = json::array();
  for (const auto& t : r.tasks) {
    json j = to_json(t.stats);
    j["task"] = t.task;
    j["category"] = t.category;
    j["max_steps"] = t.max_steps;
    tasks.push_back(std::move(j));
  }
  json episodes = json::array();
  for (const auto& e : r.episodes) {
    episodes.push_back({{"task", e.task},
                        {"seed", e.seed},
                        {"success", e.success},
                        {"steps", e.steps},
                        {"seconds", e.seconds},
                        {"target_distance_m",
                         e.target_distance_m >= 0 ? json(e.target_distance_m) : json(nullptr)}});
    if (!e.probe_abs_error.empty()) {
      episodes.back()["probe_abs_error"] = e.probe_abs_error;
      episodes.back()["probe_abs_error_first"] = e.probe_abs_error_first;
    }
  }
  json chain = nullptr;
  if (r.chain) {
    json sequences = json::array();
    for (const auto& c : r.chains)
      sequences.push_back({{"seed", c.seed},
                           {"tasks", c.tasks},
                           {"outcomes", c.outcomes},
                           {"completed", completed_in_a_row(c.outcomes)}});
    chain = {{"length", r.chain->length},
             {"chains", r.chain->chains},
             {"average_length", r.chain->average_length},
             {"success_at", r.chain->success_at},
             {"sequences", std::move(sequences)}};
  }
  json rollouts = json::array();
  for (const auto& m : r.rollouts)
    rollouts.push_back(
        {{"task", m.task}, {"seed", m.seed}, {"success", m.success}, {"files", m.files}});
  return {{"format", kFormat},
          {"version", kVersion},
          {"variant", r.variant},
          {"policy", r.policy},
          {"checkpoint", r.checkpoint ? to_json(*r.checkpoint) : json(nullptr)},
          {"settings", to_json(r.settings)},
          {"tasks", std::move(tasks)},
          {"average", to_json(r.average)},
          {"episodes", std::move(episodes)},
          {"latency_ms", {{"act", to_json(r.act_ms)}, {"model", to_json(r.model_ms)}}},
          {"chain", std::move(chain)},
          {"rollouts", std::move(rollouts)},
          {"offline", r.offline ? to_json(*r.offline) : json(nullptr)},
          {"elapsed_s", r.elapsed_s}};
}

EvalResults results_from_json(const json& j, const std::string& where) {
  if (!j.is_object() || j.value("format", "") != kFormat)
    throw std::invalid_argument(where + ": not pmp eval results (field 'format' is not \"" +
                                kFormat + "\")");
  const int version = field<int>(j, "version", where);
  if (version != kVersion)
    throw std::invalid_argument(where + ": results version " + std::to_string(version) +
                                " (this pmp reads version " + std::to_string(kVersion) + ")");
  EvalResults r;
  r.variant = field<std::string>(j, "variant", where);
  r.policy = field<std::string>(j, "policy", where);
  if (const json c = j.value("checkpoint", json()); !c.is_null())
    r.checkpoint = checkpoint_ref_from_json(c, where + ": checkpoint");
  r.settings = eval_settings_from_json(j.value("settings", json::object()), where + ": settings");
  const json tasks = field<json>(j, "tasks", where);
  for (size_t i = 0; i < tasks.size(); ++i) {
    const std::string at = where + ": tasks[" + std::to_string(i) + "]";
    TaskResult t;
    t.task = field<std::string>(tasks[i], "task", at);
    t.category = field_or<std::string>(tasks[i], "category", "", at);
    t.max_steps = field_or<int>(tasks[i], "max_steps", 0, at);
    t.stats = stats_from_json(tasks[i], at + " ('" + t.task + "')");
    r.tasks.push_back(std::move(t));
  }
  r.average = stats_from_json(field<json>(j, "average", where), where + ": average");
  const json episodes = field_or<json>(j, "episodes", json::array(), where);
  for (size_t i = 0; i < episodes.size(); ++i) {
    const std::string at = where + ": episodes[" + std::to_string(i) + "]";
    EpisodeOutcome e;
    e.task = field<std::string>(episodes[i], "task", at);
    e.seed = field<uint64_t>(episodes[i], "seed", at);
    e.success = field<bool>(episodes[i], "success", at);
    e.steps = field<int>(episodes[i], "steps", at);
    e.seconds = field_or<double>(episodes[i], "seconds", 0, at);
    if (const json d = episodes[i].value("target_distance_m", json()); d.is_number())
      e.target_distance_m = d.get<double>();
    e.probe_abs_error = field_or<std::vector<double>>(episodes[i], "probe_abs_error", {}, at);
    e.probe_abs_error_first =
        field_or<std::vector<double>>(episodes[i], "probe_abs_error_first", {}, at);
    r.episodes.push_back(std::move(e));
  }
  const json latency = field_or<json>(j, "latency_ms", json::object(), where);
  r.act_ms = distribution_from_json(latency.value("act", json()), where + ": latency_ms.act");
  r.model_ms = distribution_from_json(latency.value("model", json()), where + ": latency_ms.model");
  const json chain = j.value("chain", json());
  if (!chain.is_null()) {
    const json sequences = field<json>(chain, "sequences", where + ": chain");
    for (size_t i = 0; i < sequences.size(); ++i) {
      const std::string at = where + ": chain.sequences[" + std::to_string(i) + "]";
      ChainRecord c;
      c.seed = field<uint64_t>(sequences[i], "seed", at);
      c.tasks = field<std::vector<std::string>>(sequences[i], "tasks", at);
      c.outcomes = field<std::vector<bool>>(sequences[i], "outcomes", at);
      r.chains.push_back(std::move(c));
    }
    ChainStats s;
    s.length = field<int>(chain, "length", where + ": chain");
    s.chains = field<int64_t>(chain, "chains", where + ": chain");
    s.average_length = field<double>(chain, "average_length", where + ": chain");
    s.success_at = field<std::vector<double>>(chain, "success_at", where + ": chain");
    r.chain = s;
  }
  const json rollouts = field_or<json>(j, "rollouts", json::array(), where);
  for (size_t i = 0; i < rollouts.size(); ++i) {
    const std::string at = where + ": rollouts[" + std::to_string(i) + "]";
    RolloutMedia m;
    m.task = field<std::string>(rollouts[i], "task", at);
    m.seed = field<uint64_t>(rollouts[i], "seed", at);
    m.success = field<bool>(rollouts[i], "success", at);
    m.files = field<std::vector<std::string>>(rollouts[i], "files", at);
    r.rollouts.push_back(std::move(m));
  }
  if (const json o = j.value("offline", json()); !o.is_null())
    r.offline = offline_metrics_from_json(o, where + ": offline");
  r.elapsed_s = field_or<double>(j, "elapsed_s", 0, where);
  return r;
}

void write_results(const EvalResults& results, const fs::path& file) {
  pmp::write_file_atomic_or_throw(file, to_json(results).dump(2) + "\n");
}

EvalResults read_results(const fs::path& file) {
  std::ifstream in(file);
  if (!in) throw std::runtime_error(file.string() + ": cannot open eval results");
  std::stringstream buffer;
  buffer << in.rdbuf();
  json j;
  try {
    j = json::parse(buffer.str());
  } catch (const json::exception& e) {
    throw std::runtime_error(file.string() + ": not JSON: " + e.what());
  }
  try {
    return results_from_json(j, file.string());
  } catch (const std::invalid_argument& e) {
    throw std::runtime_error(e.what());
  }
}

}  // namespace pmp::evaluate
