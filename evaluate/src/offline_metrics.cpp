// Offline metrics records (offline_metrics.hpp): their JSON form in results.json.
#include "pmp/evaluate/offline_metrics.hpp"

#include <cmath>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "number_fields.hpp"

namespace pmp::evaluate {

namespace {

using nlohmann::json;

json finite_or_null(double x) { return std::isfinite(x) ? json(x) : json(nullptr); }

void write_held_out(const HeldOutMetrics& m, json& j) {
  j.update(to_json(m.chunks));
  j["samples"] = m.samples;
  j["denoising_loss"] = finite_or_null(m.denoising_loss);
  j["action_mse"] = finite_or_null(m.action_mse);
  j["action_mse_dataset_units"] = finite_or_null(m.action_mse_dataset_units);
}

HeldOutMetrics read_held_out(const json& j, const std::string& where, fields::ObjectReader& r) {
  HeldOutMetrics m;
  read_chunk_error_summary(j, where, m.chunks);
  r.read("samples", m.samples);
  r.read("denoising_loss", m.denoising_loss);  // absent or null: NaN, not measured
  r.read("action_mse", m.action_mse);
  r.read("action_mse_dataset_units", m.action_mse_dataset_units);
  return m;
}

json to_json(const ProbeErrors& p) {
  json rms = json::array(), median = json::array();
  for (const double x : p.rms) rms.push_back(finite_or_null(x));
  for (const double x : p.median_abs) median.push_back(finite_or_null(x));
  return {{"rms", rms}, {"median_abs", median}, {"samples", p.samples}};
}

ProbeErrors read_probe_errors(const json& j, const std::string& where) {
  fields::ObjectReader r(j, where);
  ProbeErrors p;
  read_numbers(r, "rms", p.rms);
  read_numbers(r, "median_abs", p.median_abs);
  r.read("samples", p.samples);
  return p;
}

std::map<std::string, ProbeErrors> read_per_task(fields::ObjectReader& r, const char* key) {
  std::map<std::string, ProbeErrors> out;
  if (const json* v = r.find(key)) {
    if (!v->is_object())
      throw fields::FieldError(r.key_path(key) + ": expected an object of tasks, got " +
                               fields::excerpt(*v));
    for (const auto& [task, errors] : v->items())
      out[task] = read_probe_errors(errors, r.key_path(key) + "." + task);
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
  OfflineMetrics m;
  try {
    fields::ObjectReader r(j, where);
    m.held_out = read_held_out(j, where, r);
    r.read("dataset", m.dataset);
    r.read("split", m.split);
    r.read("batches", m.batches);
    if (r.find("checkpoint_step")) r.read("checkpoint_step", m.checkpoint_step.emplace());
    if (r.find("normalization_matches"))
      r.read("normalization_matches", m.normalization_matches.emplace());
    if (const json* v = r.find("probe")) {
      fields::ObjectReader p(*v, r.key_path("probe"));
      ProbeMetrics& probe = m.probe.emplace();
      probe.all = read_probe_errors(*v, r.key_path("probe"));
      probe.per_task = read_per_task(p, "per_task");
      probe.first_step_per_task = read_per_task(p, "first_step_per_task");
    }
    if (const json* v = r.find("ablation")) {
      const std::string at = r.key_path("ablation");
      fields::ObjectReader a(*v, at);
      AblationMetrics& ablation = m.ablation.emplace();
      ablation.metrics = read_held_out(*v, at, a);
      a.read("input", ablation.input);
      a.read("loss_ratio", ablation.loss_ratio);
      a.read("rms_ratio", ablation.rms_ratio);
    }
  } catch (const fields::FieldError& e) {
    throw std::invalid_argument(e.what());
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
