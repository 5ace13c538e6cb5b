// Plain observation, chunk and metadata types (observation.hpp): sizes and JSON forms.
#include "pmp/evaluate/observation.hpp"

#include <cmath>
#include <limits>

#include "pmp/core/json_reader.hpp"
#include "pmp/core/text.hpp"

namespace pmp::evaluate {

int64_t ArrayView::elements() const {
  int64_t n = 1;
  for (int64_t d : shape) n *= d;
  return n;
}

size_t ArrayView::bytes() const { return size_t(elements()) * formats::dtype_size(dtype); }

std::string describe(formats::DType dtype, const std::vector<int64_t>& shape) {
  return std::string(formats::dtype_name(dtype)) + " " + shape_text(shape);
}

nlohmann::json ActTiming::to_json() const {
  return {{"receive_ms", receive_ms}, {"decode_ms", decode_ms}, {"prepare_ms", prepare_ms},
          {"queue_ms", queue_ms},     {"model_ms", model_ms},   {"server_ms", server_ms}};
}

ActTiming ActTiming::from_json(const nlohmann::json& json) {
  ActTiming t;
  if (!json.is_object()) return t;
  const auto get = [&](const char* k) {
    const auto it = json.find(k);
    return it != json.end() && it->is_number() ? it->get<double>() : 0.0;
  };
  t.receive_ms = get("receive_ms");
  t.decode_ms = get("decode_ms");
  t.prepare_ms = get("prepare_ms");
  t.queue_ms = get("queue_ms");
  t.model_ms = get("model_ms");
  t.server_ms = get("server_ms");
  return t;
}

const PolicyMetadata::Camera* PolicyMetadata::camera(const std::string& name) const {
  for (const auto& c : cameras)
    if (c.name == name) return &c;
  return nullptr;
}

nlohmann::json PolicyMetadata::to_json() const {
  nlohmann::json cams = nlohmann::json::array();
  for (const auto& c : cameras) {
    nlohmann::json inputs = nlohmann::json::array();
    if (c.rgb) inputs.push_back("rgb");
    if (c.pointmap) inputs.push_back("pointmap");
    if (c.depth) inputs.push_back("depth");
    cams.push_back(
        {{"name", c.name}, {"height", c.height}, {"width", c.width}, {"inputs", inputs}});
  }
  return {{"cameras", cams},
          {"observation_keys", observation_keys},
          {"action_key", action_key},
          {"state_key", state_key},
          {"action_dim", action_dim},
          {"horizon", horizon},
          {"state_dim", state_dim},
          {"language", {{"mode", language}, {"dim", language_dim}, {"vocabulary", vocabulary}}},
          {"extra_keys", extra_keys},
          {"min_depth", min_depth},
          // JSON has no infinity: null means "no upper bound".
          {"max_depth", std::isfinite(max_depth) ? nlohmann::json(max_depth) : nlohmann::json()},
          {"sampling_steps", sampling_steps},
          {"variant", variant},
          {"normalization", normalization},
          {"policy_config", policy_config},
          {"checkpoint", evaluate::to_json(checkpoint)}};
}

PolicyMetadata PolicyMetadata::from_json(const nlohmann::json& j) {
  try {
    PolicyMetadata m;
    for (const auto& c : j.at("cameras")) {
      Camera cam;
      cam.name = c.at("name").get<std::string>();
      cam.height = c.at("height").get<int>();
      cam.width = c.at("width").get<int>();
      for (const auto& in : c.at("inputs")) {
        const auto s = in.get<std::string>();
        cam.rgb |= s == "rgb";
        cam.pointmap |= s == "pointmap";
        cam.depth |= s == "depth";
      }
      m.cameras.push_back(cam);
    }
    m.observation_keys = j.at("observation_keys").get<std::vector<std::string>>();
    m.action_key = j.at("action_key").get<std::string>();
    m.state_key = j.at("state_key").get<std::string>();
    m.action_dim = j.at("action_dim").get<int64_t>();
    m.horizon = j.at("horizon").get<int64_t>();
    m.state_dim = j.at("state_dim").get<int64_t>();
    const auto& lang = j.at("language");
    m.language = lang.at("mode").get<std::string>();
    m.language_dim = lang.at("dim").get<int64_t>();
    m.vocabulary = lang.at("vocabulary").get<std::vector<std::string>>();
    m.extra_keys = j.at("extra_keys").get<std::vector<std::string>>();
    m.min_depth = j.at("min_depth").get<float>();
    m.max_depth = j.at("max_depth").is_null() ? std::numeric_limits<float>::infinity()
                                              : j.at("max_depth").get<float>();
    m.sampling_steps = j.at("sampling_steps").get<int>();
    m.variant = j.at("variant").get<std::string>();
    m.normalization = j.value("normalization", nlohmann::json::object());
    m.policy_config = j.value("policy_config", nlohmann::json::object());
    m.checkpoint = checkpoint_ref_from_json(j.value("checkpoint", nlohmann::json()),
                                            "policy metadata: checkpoint");
    return m;
  } catch (const nlohmann::json::exception& e) {
    throw std::invalid_argument(std::string("policy metadata: ") + e.what());
  }
}

nlohmann::json to_json(const CheckpointRef& c) {
  nlohmann::json j = nlohmann::json::object();
  if (!c.run_dir.empty()) j["run_dir"] = c.run_dir;
  if (!c.file.empty()) j["file"] = c.file;
  if (c.step) j["step"] = *c.step;
  if (!c.variant.empty()) j["variant"] = c.variant;
  if (!c.server.empty()) j["server"] = c.server;
  if (c.dataset) j["dataset"] = formats::to_json(*c.dataset);
  return j;
}

CheckpointRef checkpoint_ref_from_json(const nlohmann::json& j, const std::string& where) {
  CheckpointRef c;
  if (j.is_null()) return c;
  try {
    fields::ObjectReader r(j, where);
    r.read("run_dir", c.run_dir);
    r.read("file", c.file);
    if (r.find("step")) r.read("step", c.step.emplace());
    r.read("variant", c.variant);
    r.read("server", c.server);
    if (const nlohmann::json* d = r.find("dataset"))
      c.dataset = formats::dataset_identity_from_json(*d);
  } catch (const fields::FieldError& e) {
    throw std::invalid_argument(e.what());
  } catch (const std::invalid_argument& e) {  // the dataset record's own field error
    throw std::invalid_argument(where + "." + e.what());
  }
  return c;
}

}  // namespace pmp::evaluate
