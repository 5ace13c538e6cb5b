// Checkpoints (checkpoint.hpp): one torch archive per save, written atomically, and loading a
// trained policy for inference.
#include "pmp/train/checkpoint.hpp"

#include <ATen/CPUGeneratorImpl.h>

#include <algorithm>
#include <charconv>
#include <fstream>
#include <sstream>
#include <stdexcept>

#include "pmp/core/file.hpp"
#include "pmp/core/json_reader.hpp"
#include "pmp/train/run_config.hpp"

namespace pmp::train {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

constexpr const char* kFormat = "pmp-checkpoint";

// Step number of a checkpoint file name step_<N>.pt, or -1.
int64_t step_of(const fs::path& p) {
  const std::string name = p.filename().string();
  const std::string_view prefix = "step_", suffix = ".pt";
  if (name.size() <= prefix.size() + suffix.size() || !name.starts_with(prefix) ||
      !name.ends_with(suffix))
    return -1;
  const std::string_view digits(name.data() + prefix.size(),
                                name.size() - prefix.size() - suffix.size());
  if (!std::all_of(digits.begin(), digits.end(), [](char c) { return c >= '0' && c <= '9'; }))
    return -1;
  int64_t step = -1;
  const auto ec = std::from_chars(digits.data(), digits.data() + digits.size(), step).ec;
  return ec == std::errc() ? step : -1;  // out of range: not a checkpoint of ours
}

[[noreturn]] void bad_file(const fs::path& path, const std::string& what) {
  throw std::runtime_error(path.string() + ": " + what);
}

torch::serialize::InputArchive open_archive(const fs::path& path) {
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) bad_file(path, "no such checkpoint file");
  torch::serialize::InputArchive ar;
  try {
    ar.load_from(path.string());
  } catch (const c10::Error& e) {
    bad_file(path, "not a readable checkpoint (truncated or foreign file): " +
                       std::string(e.what_without_backtrace()));
  }
  return ar;
}

json read_meta(torch::serialize::InputArchive& ar, const fs::path& path) {
  c10::IValue v;
  if (!ar.try_read("meta", v) || !v.isString())
    bad_file(path, "not a pmp checkpoint (no meta record)");
  json meta;
  try {
    meta = json::parse(v.toStringRef());
  } catch (const json::exception& e) {
    bad_file(path, std::string("corrupt meta record: ") + e.what());
  }
  if (meta.value("format", "") != kFormat) bad_file(path, "not a pmp checkpoint");
  if (meta.value("format_version", 0) > kCheckpointFormatVersion)
    bad_file(path, "written by a newer pmp (checkpoint format " +
                       std::to_string(meta.value("format_version", 0)) + ")");
  return meta;
}

void read_module(torch::serialize::InputArchive& ar, const char* key, torch::nn::Module& module,
                 const fs::path& path) {
  torch::serialize::InputArchive sub;
  if (!ar.try_read(key, sub)) bad_file(path, std::string("no '") + key + "' record");
  try {
    module.load(sub);
  } catch (const c10::Error& e) {
    bad_file(path, std::string("'") + key +
                       "' does not fit the policy configuration: " + e.what_without_backtrace());
  }
}

}  // namespace

void save_checkpoint(const fs::path& path, const CheckpointState& state) {
  TORCH_CHECK(state.model, "save_checkpoint: no model");
  const json meta = to_json(state.meta);
  torch::serialize::OutputArchive ar;
  ar.write("meta", c10::IValue(meta.dump()));
  torch::serialize::OutputArchive model;
  state.model->save(model);
  ar.write("model", model);
  torch::serialize::OutputArchive ema;
  (state.ema ? state.ema : state.model)->save(ema);
  ar.write("ema", ema);
  if (state.optimizer) {
    torch::serialize::OutputArchive optim;
    state.optimizer->save(optim);
    ar.write("optimizer", optim);
  }
  ar.write("rng/cpu", at::detail::getDefaultCPUGenerator().get_state(), /*is_buffer=*/true);
  std::string bytes;
  ar.save_to([&](const void* data, size_t n) {
    bytes.append(static_cast<const char*>(data), n);
    return n;
  });
  pmp::write_file_atomic_or_throw(path, bytes);
}

fs::path save_run_checkpoint(const fs::path& run_dir, int64_t step, const CheckpointState& state,
                             int keep) {
  const fs::path dir = run_dir / "checkpoints";
  fs::create_directories(dir);
  const fs::path file = dir / ("step_" + std::to_string(step) + ".pt");
  save_checkpoint(file, state);
  pmp::write_file_atomic_or_throw(dir / "latest", file.filename().string() + "\n");
  std::vector<std::pair<int64_t, fs::path>> all;
  for (const auto& e : fs::directory_iterator(dir))
    if (const int64_t s = step_of(e.path()); s >= 0) all.emplace_back(s, e.path());
  std::sort(all.begin(), all.end());
  for (size_t i = 0; i + size_t(std::max(1, keep)) < all.size(); ++i)
    if (all[i].second != file) fs::remove(all[i].second);
  return file;
}

CheckpointMeta load_checkpoint(const fs::path& path, const CheckpointState& state) {
  auto ar = open_archive(path);
  CheckpointMeta meta = checkpoint_meta_from_json(read_meta(ar, path), path);
  if (state.model) read_module(ar, "model", *state.model.ptr(), path);
  if (state.ema) read_module(ar, "ema", *state.ema.ptr(), path);
  if (state.optimizer) {
    torch::serialize::InputArchive sub;
    if (!ar.try_read("optimizer", sub)) bad_file(path, "no optimizer record (a weights-only file)");
    try {
      state.optimizer->load(sub);
    } catch (const c10::Error& e) {
      bad_file(path, std::string("optimizer state does not fit: ") + e.what_without_backtrace());
    }
  }
  torch::Tensor rng;
  if (ar.try_read("rng/cpu", rng, /*is_buffer=*/true)) {
    at::Generator cpu = at::detail::getDefaultCPUGenerator();  // shares the default's state
    cpu.set_state(rng);
  }
  return meta;
}

CheckpointMeta read_checkpoint_meta(const fs::path& path) {
  auto ar = open_archive(path);
  return checkpoint_meta_from_json(read_meta(ar, path), path);
}

// --- Records ------------------------------------------------------------------------------

json to_json(const CheckpointMeta& m) {
  json j = {{"format", kFormat},
            {"format_version", kCheckpointFormatVersion},
            {"step", m.step},
            {"epoch", m.epoch},
            {"config", m.config},
            {"loader", m.loader.to_json()},
            {"dataset", to_json(m.dataset)},
            {"normalization", m.normalization.to_json()},
            {"ema_updates", m.ema_updates},
            {"world_size", m.world_size}};
  if (m.loader_position) j["loader_position"] = m.loader_position->to_json();
  if (!m.device.empty()) j["device"] = m.device;
  if (!m.metrics.is_null()) j["metrics"] = m.metrics;
  return j;
}

CheckpointMeta checkpoint_meta_from_json(const json& j, const fs::path& file) {
  CheckpointMeta m;
  try {
    if (!j.contains("config")) bad_file(file, "incomplete meta record: no \"config\"");
    if (!j.contains("loader")) bad_file(file, "incomplete meta record: no \"loader\"");
    m.config = j.at("config");
    m.step = fields::get<int64_t>(j, "step", "meta");
    fields::read(j, "epoch", "meta", m.epoch);
    fields::read(j, "ema_updates", "meta", m.ema_updates);
    fields::read(j, "world_size", "meta", m.world_size, 1);
    fields::read(j, "device", "meta", m.device);
    if (j.contains("metrics")) m.metrics = j.at("metrics");
    m.dataset = formats::dataset_identity_from_json(j.value("dataset", json(nullptr)));
    auto loader = datasets::LoaderConfig::from_json(j.at("loader"));
    if (!loader.ok()) bad_file(file, loader.status().message);
    m.loader = std::move(loader).value();
    auto norm = datasets::Normalization::from_json(j.value("normalization", json::object()));
    if (!norm.ok()) bad_file(file, norm.status().message);
    m.normalization = std::move(norm).value();
    if (j.contains("loader_position")) {
      auto p = datasets::Position::from_json(j.at("loader_position"));
      if (!p.ok()) bad_file(file, p.status().message);
      m.loader_position = p.value();
    }
  } catch (const fields::FieldError& e) {
    bad_file(file, std::string("meta record: ") + e.what());
  } catch (const std::invalid_argument& e) {
    bad_file(file, std::string("meta record: ") + e.what());
  }
  return m;
}

fs::path resolve_checkpoint(const fs::path& run_dir_or_file) {
  std::error_code ec;
  if (fs::is_regular_file(run_dir_or_file, ec)) return run_dir_or_file;
  if (!fs::is_directory(run_dir_or_file, ec))
    throw std::runtime_error(run_dir_or_file.string() + ": no such run directory or checkpoint");
  const fs::path dir = run_dir_or_file / "checkpoints";
  const fs::path latest = dir / "latest";
  if (fs::is_regular_file(latest, ec)) {
    std::string name = read_file(latest).value_or("");
    while (!name.empty() && (name.back() == '\n' || name.back() == '\r' || name.back() == ' '))
      name.pop_back();
    if (!name.empty() && name.find('/') == std::string::npos && fs::is_regular_file(dir / name, ec))
      return dir / name;
  }
  // No usable pointer (e.g. written by hand): the highest-numbered step file.
  int64_t best = -1;
  fs::path best_path;
  if (fs::is_directory(dir, ec))
    for (const auto& e : fs::directory_iterator(dir))
      if (const int64_t s = step_of(e.path()); s > best) best = s, best_path = e.path();
  if (best < 0)
    throw std::runtime_error(run_dir_or_file.string() + ": the run has no checkpoint yet (" +
                             dir.string() + " holds no step_<N>.pt)");
  return best_path;
}

LoadedPolicy load_policy(const fs::path& run_dir_or_file, torch::Device device) {
  LoadedPolicy out;
  out.file = resolve_checkpoint(run_dir_or_file);
  auto ar = open_archive(out.file);
  CheckpointMeta meta = checkpoint_meta_from_json(read_meta(ar, out.file), out.file);
  try {
    out.run_config = std::move(meta.config);
    out.dataset = std::move(meta.dataset);
    out.step = meta.step;
    PolicyConfig config = policy_config_from_json(out.run_config.at("policy"));
    out.loader = std::move(meta.loader);
    out.normalization = std::move(meta.normalization);
    out.policy = Policy(std::move(config));
  } catch (const json::exception& e) {
    bad_file(out.file, std::string("incomplete meta record: ") + e.what());
  } catch (const std::invalid_argument& e) {
    bad_file(out.file, e.what());
  }
  read_module(ar, "ema", *out.policy, out.file);
  out.policy->to(device);
  out.policy->eval();
  return out;
}

}  // namespace pmp::train
