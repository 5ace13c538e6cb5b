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

void fnv(uint64_t& h, std::string_view s) {
  for (const unsigned char c : s) {
    h ^= c;
    h *= 1099511628211ull;
  }
  h ^= 0xff;  // separator, so ("ab", "c") and ("a", "bc") differ
  h *= 1099511628211ull;
}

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

json to_json(const DatasetIdentity& d) {
  return {{"path", d.path},         {"uuid", d.uuid.empty() ? json(nullptr) : json(d.uuid)},
          {"version", d.version},   {"fingerprint", d.fingerprint},
          {"episodes", d.episodes}, {"steps", d.steps},
          {"source", d.source},     {"attrs_ingest", d.attrs_ingest}};
}

DatasetIdentity dataset_identity_from_json(const json& j) {
  DatasetIdentity d;
  if (j.is_null()) return d;
  try {
    fields::ObjectReader r(j, "dataset");
    r.read("path", d.path);
    if (const json* u = r.find("uuid")) d.uuid = u->is_string() ? u->get<std::string>() : u->dump();
    r.read("version", d.version);
    r.read("fingerprint", d.fingerprint);
    r.read("episodes", d.episodes);
    r.read("steps", d.steps);
    if (const json* s = r.find("source")) d.source = *s;
    if (const json* a = r.find("attrs_ingest")) d.attrs_ingest = *a;
  } catch (const fields::FieldError& e) {
    throw std::invalid_argument(e.what());
  }
  return d;
}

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
    m.dataset = dataset_identity_from_json(j.value("dataset", json(nullptr)));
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

DatasetIdentity dataset_identity(const formats::Dataset& ds) {
  const auto& m = ds.manifest();
  uint64_t h = 1469598103934665603ull;
  for (const auto& [name, s] : m.streams) {
    fnv(h, name);
    fnv(h, formats::dtype_name(s.dtype));
    for (const int64_t d : s.shape) fnv(h, std::to_string(d));
  }
  for (const auto& e : m.episodes) {
    fnv(h, e.key);
    fnv(h, std::to_string(e.num_steps));
    for (const auto& [stream, blocks] : e.blocks) {
      fnv(h, stream);
      for (const auto& b : blocks) fnv(h, std::to_string(b.crc32c));
    }
  }
  char hex[17];
  std::snprintf(hex, sizeof hex, "%016llx", static_cast<unsigned long long>(h));
  const json& attrs = m.attrs;
  const auto attr = [&](const char* k) -> json {
    return attrs.is_object() && attrs.contains(k) ? attrs[k] : json(nullptr);
  };
  DatasetIdentity d;
  d.path = fs::absolute(ds.path()).lexically_normal().string();
  const json uuid = attr("uuid");
  d.uuid = uuid.is_null() ? "" : uuid.is_string() ? uuid.get<std::string>() : uuid.dump();
  d.version = m.version;
  d.fingerprint = hex;
  d.episodes = int64_t(m.episodes.size());
  d.steps = ds.total_steps();
  d.source = attr("source");
  d.attrs_ingest = attr("ingest");
  return d;
}

std::string dataset_mismatch(const DatasetIdentity& saved, const DatasetIdentity& current) {
  if (!saved.uuid.empty() && !current.uuid.empty() && saved.uuid != current.uuid)
    return "dataset uuid " + current.uuid + " is not the run's " + saved.uuid;
  if (saved.fingerprint != current.fingerprint)
    return "dataset content differs from the one the run trained on (fingerprint " +
           current.fingerprint + ", run: " + saved.fingerprint + ", version " +
           std::to_string(current.version) + " vs " + std::to_string(saved.version) + ", " +
           std::to_string(current.episodes) + " vs " + std::to_string(saved.episodes) +
           " episodes; run dataset " + saved.path + ")";
  return {};
}

}  // namespace pmp::train
