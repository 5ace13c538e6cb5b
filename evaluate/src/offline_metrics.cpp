// Offline metrics records (offline_metrics.hpp): their JSON form in results.json.
#include "pmp/evaluate/offline_metrics.hpp"

#include <cmath>
#include <nlohmann/json.hpp>
#include <stdexcept>

namespace pmp::evaluate {

namespace {

using nlohmann::json;

json finite_or_null(double x) { return std::isfinite(x) ? json(x) : json(nullptr); }

/// Reads the fields of one JSON object; every error names "<where>.<key>".
class Fields {
 public:
  Fields(const json& j, std::string where) : j_(j), where_(std::move(where)) {
    if (!j.is_object())
      throw std::invalid_argument(where_ + ": expected an object, got " + j.dump());
  }
  const json* find(const char* key) const {
    return j_.contains(key) && !j_[key].is_null() ? &j_[key] : nullptr;
  }
  std::string at(const char* key) const { return where_ + "." + key; }
  [[noreturn]] void fail(const char* key, const char* expected) const {
    throw std::invalid_argument(at(key) + ": expected " + expected + ", got " + j_[key].dump());
  }
  void text(const char* key, std::string& out) const {
    if (const json* v = find(key)) {
      if (!v->is_string()) fail(key, "a string");
      out = v->get<std::string>();
    }
  }
  void integer(const char* key, int64_t& out) const {
    if (const json* v = find(key)) {
      if (!v->is_number_integer()) fail(key, "an integer");
      out = v->get<int64_t>();
    }
  }
  /// null or absent: NaN (not measured).
  void number(const char* key, double& out) const {
    if (j_.contains(key) && j_[key].is_null()) out = std::nan("");
    if (const json* v = find(key)) {
      if (!v->is_number()) fail(key, "a number or null");
      out = v->get<double>();
    }
  }
  void numbers(const char* key, std::vector<double>& out) const {
    if (const json* v = find(key)) {
      if (!v->is_array()) fail(key, "an array of numbers");
      out.clear();
      for (const auto& x : *v) {
        if (!x.is_number() && !x.is_null()) fail(key, "an array of numbers");
        out.push_back(x.is_null() ? std::nan("") : x.get<double>());
      }
    }
  }
  const json& object() const { return j_; }
  const std::string& where() const { return where_; }

 private:
  const json& j_;
  std::string where_;
};

void write_held_out(const HeldOutMetrics& m, json& j) {
  j.update(to_json(m.chunks));
  j["samples"] = m.samples;
  j["denoising_loss"] = finite_or_null(m.denoising_loss);
  j["action_mse"] = finite_or_null(m.action_mse);
  j["action_mse_dataset_units"] = finite_or_null(m.action_mse_dataset_units);
}

HeldOutMetrics read_held_out(const Fields& f) {
  HeldOutMetrics m;
  read_chunk_error_summary(f.object(), f.where(), m.chunks);
  f.integer("samples", m.samples);
  f.number("denoising_loss", m.denoising_loss);
  f.number("action_mse", m.action_mse);
  f.number("action_mse_dataset_units", m.action_mse_dataset_units);
  return m;
}

json to_json(const ProbeErrors& p) {
  json rms = json::array(), median = json::array();
  for (const double x : p.rms) rms.push_back(finite_or_null(x));
  for (const double x : p.median_abs) median.push_back(finite_or_null(x));
  return {{"rms", rms}, {"median_abs", median}, {"samples", p.samples}};
}

ProbeErrors read_probe_errors(const Fields& f) {
  ProbeErrors p;
  f.numbers("rms", p.rms);
  f.numbers("median_abs", p.median_abs);
  f.integer("samples", p.samples);
  return p;
}

std::map<std::string, ProbeErrors> read_per_task(const Fields& f, const char* key) {
  std::map<std::string, ProbeErrors> out;
  if (const json* v = f.find(key)) {
    if (!v->is_object()) f.fail(key, "an object of tasks");
    for (const auto& [task, errors] : v->items())
      out[task] = read_probe_errors(Fields(errors, f.at(key) + "." + task));
  }
  return out;
}

}  // namespace

json to_json(const OfflineMetrics& m) {
  json j = json::object();
  write_held_out(m.held_out, j);
  j["dataset"] = m.dataset;
  j["split"] = m.split;
  j["batches"] = m.batches;
  if (m.checkpoint_step) j["checkpoint_step"] = *m.checkpoint_step;
  if (m.normalization_matches) j["normalization_matches"] = *m.normalization_matches;
  if (m.probe) {
    json p = to_json(m.probe->all);
    p["per_task"] = json::object();
    for (const auto& [task, e] : m.probe->per_task) p["per_task"][task] = to_json(e);
    p["first_step_per_task"] = json::object();
    for (const auto& [task, e] : m.probe->first_step_per_task)
      p["first_step_per_task"][task] = to_json(e);
    j["probe"] = std::move(p);
  }
  if (m.ablation) {
    json a = json::object();
    write_held_out(m.ablation->metrics, a);
    a["input"] = m.ablation->input;
    a["loss_ratio"] = finite_or_null(m.ablation->loss_ratio);
    a["rms_ratio"] = finite_or_null(m.ablation->rms_ratio);
    j["ablation"] = std::move(a);
  }
  return j;
}

OfflineMetrics offline_metrics_from_json(const json& j, const std::string& where) {
  const Fields f(j, where);
  OfflineMetrics m;
  m.held_out = read_held_out(f);
  f.text("dataset", m.dataset);
  f.text("split", m.split);
  f.integer("batches", m.batches);
  if (f.find("checkpoint_step")) f.integer("checkpoint_step", m.checkpoint_step.emplace());
  if (const json* v = f.find("normalization_matches")) {
    if (!v->is_boolean()) f.fail("normalization_matches", "true or false");
    m.normalization_matches = v->get<bool>();
  }
  if (const json* v = f.find("probe")) {
    const Fields p(*v, f.at("probe"));
    ProbeMetrics& probe = m.probe.emplace();
    probe.all = read_probe_errors(p);
    probe.per_task = read_per_task(p, "per_task");
    probe.first_step_per_task = read_per_task(p, "first_step_per_task");
  }
  if (const json* v = f.find("ablation")) {
    const Fields a(*v, f.at("ablation"));
    AblationMetrics& ablation = m.ablation.emplace();
    ablation.metrics = read_held_out(a);
    a.text("input", ablation.input);
    a.number("loss_ratio", ablation.loss_ratio);
    a.number("rms_ratio", ablation.rms_ratio);
  }
  return m;
}

std::vector<std::pair<std::string, double>> scalar_metrics(const OfflineMetrics& m) {
  std::vector<std::pair<std::string, double>> out;
  auto add = [&](const char* key, double value) {
    if (std::isfinite(value)) out.emplace_back(key, value);
  };
  const HeldOutMetrics& h = m.held_out;
  add("denoising_loss", h.denoising_loss);
  add("action_mse", h.action_mse);
  add("action_mse_dataset_units", h.action_mse_dataset_units);
  add("action_rms", h.chunks.action_rms);
  add("along_path_rms", h.chunks.along_path_rms);
  add("across_path_rms", h.chunks.across_path_rms);
  if (h.samples > 0) add("samples", double(h.samples));
  if (m.batches > 0) add("batches", double(m.batches));
  if (m.checkpoint_step) add("checkpoint_step", double(*m.checkpoint_step));
  if (m.ablation) {
    add("ablation_loss_ratio", m.ablation->loss_ratio);
    add("ablation_rms_ratio", m.ablation->rms_ratio);
  }
  return out;
}

}  // namespace pmp::evaluate
