// Training-run configuration (run_config.hpp): files, overrides, validation, and what is
// derived from the policy and the dataset. Torch-free.
#include "pmp/train/run_config.hpp"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <set>
#include <sstream>
#include <stdexcept>
#include <string_view>

#include "pmp/core/json_reader.hpp"
#include "pmp/datasets/normalize.hpp"

namespace pmp::train {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

[[noreturn]] void fail_config(const std::string& key, const std::string& what) {
  throw std::invalid_argument("config: " + key + ": " + what);
}

// Reads the fields of one object of the configuration with the shared field reader
// (pmp/core/json_reader.hpp); finish() rejects unknown keys. FieldErrors become "config: ..."
// std::invalid_argument.
class Fields {
 public:
  Fields(const json& object, std::string prefix)
      : r_(guard([&] { return fields::ObjectReader(object, prefix); })) {}
  std::string key(const std::string& name) const { return r_.key_path(name); }
  const json* get(const std::string& name) { return r_.find(name); }
  void number(const std::string& name, double& out, double min, bool exclusive,
              double max = std::numeric_limits<double>::infinity()) {
    guard([&] { return r_.number(name, out, min, exclusive, max), 0; });
  }
  template <class Int>
  void integer(const std::string& name, Int& out, int64_t min) {
    guard([&] { return r_.read(name, out, static_cast<Int>(min)), 0; });
  }
  void boolean(const std::string& name, bool& out) {
    guard([&] { return r_.read(name, out), 0; });
  }
  void finish() const {
    guard([&] { return r_.finish(), 0; });
  }

 private:
  template <class F>
  static auto guard(F&& f) -> decltype(f()) {
    try {
      return f();
    } catch (const fields::FieldError& e) {
      throw std::invalid_argument(std::string("config: ") + e.what());
    }
  }
  fields::ObjectReader r_;
};

size_t skip_digits(std::string_view s, size_t i) {
  while (i < s.size() && s[i] >= '0' && s[i] <= '9') ++i;
  return i;
}
size_t skip_sign(std::string_view s, size_t i) {
  return i < s.size() && (s[i] == '-' || s[i] == '+') ? i + 1 : i;
}
/// YAML core-schema integer: [-+]?[0-9]+ (the whole scalar).
bool is_yaml_integer(std::string_view s) {
  const size_t start = skip_sign(s, 0), end = skip_digits(s, start);
  return end > start && end == s.size();
}
/// YAML core-schema float: [-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)? (the whole scalar;
/// .inf and .nan are handled apart). Written out instead of std::regex, which costs this file
/// a third of its compile time.
bool is_yaml_real(std::string_view s) {
  const size_t start = skip_sign(s, 0);
  size_t i = skip_digits(s, start);
  const bool whole = i > start;
  bool fraction = false;
  if (i < s.size() && s[i] == '.') {
    const size_t f = i + 1;
    i = skip_digits(s, f);
    fraction = i > f;
  }
  if (!whole && !fraction) return false;
  if (i < s.size() && (s[i] == 'e' || s[i] == 'E')) {
    const size_t e = skip_sign(s, i + 1);
    i = skip_digits(s, e);
    if (i == e) return false;
  }
  return i == s.size();
}

json yaml_node_to_json(const YAML::Node& node) {
  switch (node.Type()) {
    case YAML::NodeType::Null:
    case YAML::NodeType::Undefined:
      return nullptr;
    case YAML::NodeType::Sequence: {
      json a = json::array();
      for (const auto& e : node) a.push_back(yaml_node_to_json(e));
      return a;
    }
    case YAML::NodeType::Map: {
      json o = json::object();
      for (const auto& e : node) o[e.first.as<std::string>()] = yaml_node_to_json(e.second);
      return o;
    }
    case YAML::NodeType::Scalar:
      break;
  }
  const std::string s = node.Scalar();
  if (node.Tag() == "!") return s;  // quoted: always a string
  if (s == "~" || s == "null" || s == "Null" || s == "NULL") return nullptr;
  if (s == "true" || s == "True" || s == "TRUE") return true;
  if (s == "false" || s == "False" || s == "FALSE") return false;
  if (is_yaml_integer(s)) {
    try {
      return std::stoll(s);
    } catch (const std::out_of_range&) {
      return std::stod(s);
    }
  }
  if (is_yaml_real(s)) return std::stod(s);
  if (s == ".inf" || s == "+.inf") return std::numeric_limits<double>::infinity();
  if (s == "-.inf") return -std::numeric_limits<double>::infinity();
  return s;
}

PolicyConfig parse_policy(const json& v) {
  try {
    if (v.is_string()) return preset(v.get<std::string>());
    if (!v.is_object())
      fail_config("policy", "must be a preset name or a policy map, got " + v.dump());
    json tree = v;
    if (tree.contains("preset")) {
      if (!tree["preset"].is_string()) fail_config("policy.preset", "must be a preset name");
      json base = policy_config_to_json(preset(tree["preset"].get<std::string>()));
      tree.erase("preset");
      base.merge_patch(tree);
      tree = std::move(base);
    }
    PolicyConfig c = policy_config_from_json(tree);
    validate(c);
    return c;
  } catch (const std::invalid_argument& e) {
    const std::string m = e.what();
    if (m.rfind("config: ", 0) == 0) throw;
    throw std::invalid_argument("config: policy: " + m);
  }
}

const formats::StreamSpec* need_stream(const formats::Dataset& ds, const std::string& name,
                                       const std::string& why) {
  const auto* s = ds.stream(name);
  if (!s)
    throw std::invalid_argument("dataset " + ds.path().string() + " has no stream '" + name +
                                "' (" + why + ")");
  return s;
}

}  // namespace

// ------------------------------------------------------------------------------ to_json

json RunConfig::to_json() const {
  const char* kind = schedule.kind == ScheduleKind::kCosine ? "cosine" : "constant";
  return {{"policy", policy_config_to_json(policy)},
          {"loader", loader_overrides},
          {"optim",
           {{"lr", optim.lr},
            {"beta1", optim.beta1},
            {"beta2", optim.beta2},
            {"weight_decay", optim.weight_decay},
            {"eps", optim.eps},
            {"grad_clip", optim.grad_clip}}},
          {"schedule",
           {{"kind", kind},
            {"warmup_steps", schedule.warmup_steps},
            {"min_lr_ratio", schedule.min_lr_ratio}}},
          {"ema", {{"enabled", ema.enabled}, {"decay", ema.decay}, {"warmup", ema.warmup}}},
          {"steps", steps},
          {"val_every", val_every},
          {"val_batches", val_batches},
          {"val_sampling_steps", val_sampling_steps},
          {"checkpoint_every", checkpoint_every},
          {"keep_checkpoints", keep_checkpoints},
          {"seed", seed},
          {"fit_to_dataset", fit_to_dataset},
          {"threads", threads},
          {"dist_timeout_s", dist_timeout_s}};
}

// ------------------------------------------------------------------------------ reading

json yaml_to_json(const std::string& text) {
  try {
    return yaml_node_to_json(YAML::Load(text));
  } catch (const YAML::Exception& e) {
    throw std::invalid_argument("line " + std::to_string(e.mark.line + 1) + ": " + e.msg);
  }
}

json read_config_file(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::invalid_argument(path.string() + ": cannot open the configuration file");
  std::stringstream ss;
  ss << in.rdbuf();
  const std::string text = ss.str();
  const std::string ext = path.extension().string();
  const bool yaml = ext == ".yaml" || ext == ".yml";
  if (!yaml) {
    try {
      return json::parse(text);
    } catch (const json::parse_error& e) {
      if (ext == ".json") throw std::invalid_argument(path.string() + ": " + e.what());
    }
  }
  try {
    return yaml_to_json(text);
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(path.string() + ": " + e.what());
  }
}

void apply_override(json& config, const std::string& assignment) {
  const auto eq = assignment.find('=');
  if (eq == std::string::npos || eq == 0)
    throw std::invalid_argument("--set " + assignment + ": expected key=value");
  const std::string key = assignment.substr(0, eq);
  json value;
  try {
    value = yaml_to_json(assignment.substr(eq + 1));
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument("--set " + key + ": " + e.what());
  }
  if (!config.is_object()) config = json::object();
  // Overriding a field of a preset-name policy: expand the preset first.
  if (key.rfind("policy.", 0) == 0 && config.contains("policy") && config["policy"].is_string())
    config["policy"] = {{"preset", config["policy"]}};
  json* node = &config;
  std::string::size_type begin = 0;
  while (true) {
    const auto dot = key.find('.', begin);
    const std::string part = key.substr(begin, dot == std::string::npos ? dot : dot - begin);
    if (part.empty()) throw std::invalid_argument("--set " + key + ": empty key component");
    if (!node->is_object()) {
      if (!node->is_null())
        throw std::invalid_argument("--set " + key + ": '" + key.substr(0, begin - 1) +
                                    "' is not a map");
      *node = json::object();
    }
    node = &(*node)[part];
    if (dot == std::string::npos) break;
    begin = dot + 1;
  }
  *node = std::move(value);
}

RunConfig parse_run_config(const json& tree) {
  RunConfig c;
  Fields top(tree, "");
  if (const json* p = top.get("policy")) c.policy = parse_policy(*p);
  if (const json* l = top.get("loader")) {
    if (!l->is_object()) fail_config("loader", "must be a map of LoaderConfig fields");
    c.loader_overrides = *l;
  }
  if (const json* o = top.get("optim")) {
    Fields f(*o, "optim");
    f.number("lr", c.optim.lr, 0, true);
    f.number("beta1", c.optim.beta1, 0, false, 0.999999);
    f.number("beta2", c.optim.beta2, 0, false, 0.999999);
    f.number("weight_decay", c.optim.weight_decay, 0, false);
    f.number("eps", c.optim.eps, 0, true);
    f.number("grad_clip", c.optim.grad_clip, 0, false);
    f.finish();
  }
  top.integer("steps", c.steps, 1);
  if (const json* s = top.get("schedule")) {
    Fields f(*s, "schedule");
    if (const json* k = f.get("kind")) {
      if (*k == "cosine")
        c.schedule.kind = ScheduleKind::kCosine;
      else if (*k == "constant")
        c.schedule.kind = ScheduleKind::kConstant;
      else
        fail_config("schedule.kind", "must be \"cosine\" or \"constant\", got " + k->dump());
    }
    f.integer("warmup_steps", c.schedule.warmup_steps, -1);
    f.number("min_lr_ratio", c.schedule.min_lr_ratio, 0, false, 1);
    f.finish();
  }
  if (c.schedule.warmup_steps < 0) c.schedule.warmup_steps = std::min<int64_t>(1000, c.steps / 20);
  if (const json* e = top.get("ema")) {
    Fields f(*e, "ema");
    f.boolean("enabled", c.ema.enabled);
    f.number("decay", c.ema.decay, 0, false, 1);
    f.boolean("warmup", c.ema.warmup);
    f.finish();
  }
  top.integer("val_every", c.val_every, 0);
  top.integer("val_batches", c.val_batches, 0);
  top.integer("val_sampling_steps", c.val_sampling_steps, 1);
  top.integer("checkpoint_every", c.checkpoint_every, 1);
  top.integer("keep_checkpoints", c.keep_checkpoints, 1);
  top.integer("seed", c.seed, 0);
  top.boolean("fit_to_dataset", c.fit_to_dataset);
  top.integer("threads", c.threads, 0);
  top.number("dist_timeout_s", c.dist_timeout_s, 0, true);
  top.finish();
  return c;
}

// ------------------------------------------------------------------------ dataset fitting

std::vector<std::string> policy_observation_streams(const PolicyConfig& p) {
  std::vector<std::string> out;
  const auto v = p.variant;
  if (uses_images(v)) {
    const bool rgb = v == Variant::kRgb || v == Variant::kPmp6ch || v == Variant::kPmpAdd ||
                     v == Variant::kPmpCat || v == Variant::kPmpAttn;
    const bool xyz = v == Variant::kPmpXyz || v == Variant::kPmp6ch || v == Variant::kPmpAdd ||
                     v == Variant::kPmpCat || v == Variant::kPmpAttn;
    for (const auto& cam : p.cameras) {
      if (rgb) out.push_back("rgb/" + cam.name);
      if (xyz) out.push_back("pointmap/" + cam.name);
      if (v == Variant::kDepth) out.push_back("depth/" + cam.name);
    }
  } else if (v == Variant::kPointPatch) {
    out.push_back("patches");
    out.push_back("patch_centers");
  } else if (is_point_variant(v)) {
    out.push_back("pointcloud");
  }
  if (p.state_dim > 0) out.push_back("state");
  if (p.object_state_dim > 0) out.push_back("object_state");
  return out;
}

void fit_policy_to_dataset(RunConfig& config, const formats::Dataset& ds) {
  auto& p = config.policy;
  const bool fit = config.fit_to_dataset;
  const auto size_mismatch = [&](const std::string& key, int64_t have, const std::string& stream,
                                 int64_t want) {
    fail_config(key, "is " + std::to_string(have) + " but the dataset's '" + stream +
                         "' stream has " + std::to_string(want) +
                         " (set fit_to_dataset: true to adopt it)");
  };
  const std::string action = config.loader_overrides.value("action", std::string("actions"));
  const auto* a = need_stream(ds, action, "the action stream the policy predicts; loader.action");
  if (a->step_elements() != p.action_dim) {
    if (!fit) size_mismatch("policy.action_dim", p.action_dim, action, a->step_elements());
    p.action_dim = int(a->step_elements());
  }
  if (p.state_dim > 0) {
    const auto* s = need_stream(ds, "state", "policy.state_dim > 0 reads proprioception");
    if (s->step_elements() != p.state_dim) {
      if (!fit) size_mismatch("policy.state_dim", p.state_dim, "state", s->step_elements());
      p.state_dim = int(s->step_elements());
    }
  }
  if (p.object_state_dim > 0) {
    const auto* s = need_stream(ds, "object_state",
                                "policy.object_state_dim > 0 reads privileged object state");
    if (s->step_elements() != p.object_state_dim) {
      if (!fit)
        size_mismatch("policy.object_state_dim", p.object_state_dim, "object_state",
                      s->step_elements());
      p.object_state_dim = int(s->step_elements());
    }
  }
  if (p.probe.weight > 0) {
    const auto* s =
        need_stream(ds, "object_state", "policy.probe regresses the privileged object state");
    if (p.probe.dim > 0 && s->step_elements() != p.probe.dim) {
      if (!fit) size_mismatch("policy.probe.dim", p.probe.dim, "object_state", s->step_elements());
    }
    p.probe.dim = int(s->step_elements());
    validate(p);  // probe.points indices against the stream's size
  }
  for (const auto& name : policy_observation_streams(p)) {
    if (ds.stream(name)) continue;
    const auto slash = name.find('/');
    const std::string cam = slash == std::string::npos ? "" : name.substr(slash + 1);
    // Point maps can be computed on the fly from depth, extrinsics and intrinsics.
    if (name.rfind("pointmap/", 0) == 0 && ds.stream("depth/" + cam) &&
        ds.stream("extrinsics/" + cam))
      continue;
    std::string hint = "read by policy variant " + to_string(p.variant);
    if (!cam.empty()) hint += " for camera '" + cam + "'";
    if (name.rfind("pointmap/", 0) == 0)
      hint += "; compute it with `pmp preprocess " + ds.path().string() + " pointmaps`";
    if (name == "pointcloud" || name == "patches")
      hint += "; compute it with `pmp preprocess " + ds.path().string() + " " +
              (name == "pointcloud" ? "pointcloud" : "patches") + "`";
    need_stream(ds, name, hint);
  }
  for (auto& cam : p.cameras) {
    if (!uses_images(p.variant)) break;
    for (const char* kind : {"rgb/", "pointmap/", "depth/"}) {
      const auto* s = ds.stream(kind + cam.name);
      if (!s || s->shape.size() < 2) continue;
      if (fit) {
        cam.height = int(s->shape[0]);
        cam.width = int(s->shape[1]);
      }
      break;
    }
  }
  auto& lang = p.language;
  if (lang.source == LanguageSource::kVocabulary && fit) {
    std::set<std::string> texts;
    for (const auto& e : ds.episodes())
      for (const auto& seg : e.language) texts.insert(seg.text);
    if (texts.empty())
      fail_config("policy.language", "the vocabulary source needs instructions, and dataset " +
                                         ds.path().string() + " has no language segments");
    // "" is the entry of steps without an instruction and, at evaluation, of instructions the
    // training data never showed (evaluate::RunnerOptions::unknown_instruction_as_none).
    texts.insert("");
    lang.vocabulary.assign(texts.begin(), texts.end());
  }
  if (lang.source == LanguageSource::kStored) {
    size_t dims = 0;
    for (const auto& e : ds.episodes())
      for (const auto& seg : e.language) dims = std::max(dims, seg.embedding.size());
    if (dims == 0)
      fail_config("policy.language", "the stored source needs language embeddings, and dataset " +
                                         ds.path().string() + " stores none");
    if (int(dims) != lang.dim) {
      if (!fit) size_mismatch("policy.language.dim", lang.dim, "language embedding", int64_t(dims));
      lang.dim = int(dims);
    }
  }
  try {
    validate(p);
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(std::string("config: policy (fitted to the dataset): ") + e.what());
  }
}

datasets::LoaderConfig resolve_loader(const RunConfig& config, const formats::Dataset& ds,
                                      datasets::SplitPart split, int world_size, int rank) {
  datasets::LoaderConfig d;
  d.observations = policy_observation_streams(config.policy);
  // The probe's target is read in training and validation only, never at inference.
  const bool reads_object_state =
      config.policy.object_state_dim > 0 || config.policy.probe.weight > 0;
  if (config.policy.object_state_dim == 0 && config.policy.probe.weight > 0)
    d.observations.push_back("object_state");
  d.history = 1;
  d.action_chunk = config.policy.horizon;
  d.normalize = {{"actions", datasets::NormMode::kMinMax}};
  if (config.policy.state_dim > 0) d.normalize["state"] = datasets::NormMode::kMeanStd;
  if (reads_object_state) d.normalize["object_state"] = datasets::NormMode::kMeanStd;
  d.language = config.policy.language.source != LanguageSource::kNone;
  d.seed = config.seed;
  d.split_seed = config.seed;
  d.epochs = 0;
  d.val_fraction = config.val_every > 0 ? 0.1 : 0.0;
  json tree = d.to_json();
  const json& o = config.loader_overrides;
  for (const char* k : {"split", "world_size", "rank", "epochs"})
    if (o.contains(k)) fail_config(std::string("loader.") + k, "is set by the trainer");
  // A renamed action stream is normalised under its own name.
  if (o.contains("action") && o["action"].is_string() && !o.contains("normalize")) {
    tree["normalize"] = {{o["action"].get<std::string>(), "min_max"}};
    if (config.policy.state_dim > 0) tree["normalize"]["state"] = "mean_std";
    if (reads_object_state) tree["normalize"]["object_state"] = "mean_std";
  }
  tree.merge_patch(o);
  tree["split"] = split == datasets::SplitPart::kVal     ? "val"
                  : split == datasets::SplitPart::kTrain ? "train"
                                                         : "all";
  if (tree.value("val_fraction", 0.0) <= 0) tree["split"] = "all";
  tree["world_size"] = world_size;
  tree["rank"] = rank;
  auto parsed = datasets::LoaderConfig::from_json(tree);
  if (!parsed.ok()) {
    std::string m = parsed.status().message;
    if (m.rfind("loader config: ", 0) == 0) m = m.substr(15);
    throw std::invalid_argument("config: loader: " + m);
  }
  datasets::LoaderConfig c = std::move(parsed).value();
  if (c.action_chunk != config.policy.horizon)
    fail_config("loader.action_chunk",
                "must equal policy.horizon (" + std::to_string(config.policy.horizon) + ")");
  for (const auto& s : policy_observation_streams(config.policy))
    if (std::find(c.observations.begin(), c.observations.end(), s) == c.observations.end())
      fail_config("loader.observations", "lacks '" + s + "', which the policy reads");
  if (c.history != 1) fail_config("loader.history", "the policies read one observation step");
  if (config.val_every > 0 && c.val_fraction <= 0)
    fail_config("val_every", "validation needs held-out episodes: set loader.val_fraction > 0");
  for (const auto& [key, mode] : c.normalize) {
    if (mode == datasets::NormMode::kNone) continue;
    auto n = datasets::Normalization::from_dataset(ds, {{key, mode}});
    if (!n.ok())
      throw std::invalid_argument(
          n.status().message + " (compute normalisers with `pmp preprocess " + ds.path().string() +
          " stats`, or set loader.normalize." + key + "=none)");
  }
  return c;
}

double learning_rate(const RunConfig& config, int64_t step) {
  const double lr = config.optim.lr;
  const int64_t warmup = std::max<int64_t>(0, config.schedule.warmup_steps);
  if (step < warmup) return lr * double(step + 1) / double(warmup);
  if (config.schedule.kind == ScheduleKind::kConstant) return lr;
  const double span = double(std::max<int64_t>(1, config.steps - warmup));
  const double progress = std::min(1.0, double(step - warmup) / span);
  const double floor = lr * config.schedule.min_lr_ratio;
  return floor + (lr - floor) * 0.5 * (1.0 + std::cos(M_PI * progress));
}

}  // namespace pmp::train
