#include "pmp/train/policy_config.hpp"

#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>
#include <set>
#include <stdexcept>
#include <utility>

#include "pmp/core/json_reader.hpp"

namespace pmp::train {
namespace {

using nlohmann::json;

[[noreturn]] void fail(const std::string& key, const std::string& what) {
  throw std::invalid_argument("policy config: " + key + ": " + what);
}

template <class E>
struct Names {
  std::vector<std::pair<E, const char*>> table;
  std::string name(E e) const {
    for (const auto& [v, n] : table)
      if (v == e) return n;
    return "?";
  }
  std::string all() const {
    std::string s;
    for (const auto& [v, n] : table) s += (s.empty() ? "" : ", ") + std::string(n);
    return s;
  }
  E parse(const std::string& key, const json& j) const {
    if (!j.is_string()) fail(key, "expected a string, one of " + all());
    const auto s = j.get<std::string>();
    for (const auto& [v, n] : table)
      if (s == n) return v;
    fail(key, "unknown value \"" + s + "\", expected one of " + all());
  }
};

const Names<Variant> kVariants{{{Variant::kRgb, "rgb"},
                                {Variant::kDepth, "depth"},
                                {Variant::kPmpXyz, "pmp-xyz"},
                                {Variant::kPmp6ch, "pmp-6ch"},
                                {Variant::kPmpAdd, "pmp-add"},
                                {Variant::kPmpCat, "pmp"},
                                {Variant::kPmpAttn, "pmp-attn"},
                                {Variant::kPointNetXyz, "pointnet-xyz"},
                                {Variant::kPointNetColor, "pointnet-color"},
                                {Variant::kPointPatch, "pointpatch"},
                                {Variant::kState, "state"}}};
const Names<ImageEncoder> kEncoders{{{ImageEncoder::kResNet18, "resnet18"},
                                     {ImageEncoder::kResNet34, "resnet34"},
                                     {ImageEncoder::kResNet50, "resnet50"},
                                     {ImageEncoder::kConvNeXtV2Atto, "convnextv2-atto"},
                                     {ImageEncoder::kConvNeXtV2Femto, "convnextv2-femto"},
                                     {ImageEncoder::kConvNeXtV2Pico, "convnextv2-pico"},
                                     {ImageEncoder::kConvNeXtV2Nano, "convnextv2-nano"},
                                     {ImageEncoder::kConvNeXtV2Tiny, "convnextv2-tiny"}}};
const Names<Norm> kNorms{{{Norm::kBatch, "batch"}, {Norm::kGroup, "group"}}};
const Names<BackboneKind> kBackbones{
    {{BackboneKind::kXBlock, "xblock"}, {BackboneKind::kTransformer, "transformer"}}};
const Names<LanguageSource> kLanguages{{{LanguageSource::kNone, "none"},
                                        {LanguageSource::kStored, "stored"},
                                        {LanguageSource::kVocabulary, "vocabulary"},
                                        {LanguageSource::kTorchScript, "torchscript"}}};

// Reads the keys of one JSON object with the shared field reader (pmp/core/json_reader.hpp),
// rejecting unknown ones so that typos are caught; its FieldErrors become "policy config: ..."
// std::invalid_argument.
class ObjectReader {
 public:
  ObjectReader(const json& j, std::string path)
      : r_(guard([&] { return fields::ObjectReader(j, path); })) {}
  std::string key(const char* k) const { return r_.key_path(k); }
  const json* find(const char* k) { return r_.find(k); }
  void integer(const char* k, int& out, int min_value) {
    guard([&] { return r_.read(k, out, min_value), 0; });
  }
  void number(const char* k, double& out, bool positive) {
    const double lowest = positive ? 0.0 : -std::numeric_limits<double>::infinity();
    guard([&] { return r_.number(k, out, lowest, positive), 0; });
  }
  void boolean(const char* k, bool& out) {
    guard([&] { return r_.read(k, out), 0; });
  }
  void string(const char* k, std::string& out) {
    guard([&] { return r_.read(k, out), 0; });
  }
  template <class E>
  void enumeration(const char* k, E& out, const Names<E>& names) {
    if (const json* v = find(k)) out = names.parse(key(k), *v);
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
      throw std::invalid_argument(std::string("policy config: ") + e.what());
    }
  }
  fields::ObjectReader r_;
};

}  // namespace

std::vector<ProbePointCoordinate> probe_point_coordinates(const ObjectStateProbe& probe) {
  std::vector<ProbePointCoordinate> out;
  for (size_t j = 0; j < probe.points.size(); ++j)
    for (int a = 0; a < 3; ++a)
      if (probe.points[j][size_t(a)] >= 0) out.push_back({int(j), a, probe.points[j][size_t(a)]});
  return out;
}

bool reads_rgb(Variant v) {
  return v == Variant::kRgb || v == Variant::kPmp6ch || v == Variant::kPmpAdd ||
         v == Variant::kPmpCat || v == Variant::kPmpAttn;
}

bool reads_pointmaps(Variant v) {
  return v == Variant::kPmpXyz || v == Variant::kPmp6ch || v == Variant::kPmpAdd ||
         v == Variant::kPmpCat || v == Variant::kPmpAttn;
}

bool is_point_variant(Variant v) {
  return v == Variant::kPointNetXyz || v == Variant::kPointNetColor || v == Variant::kPointPatch;
}
bool uses_images(Variant v) { return !is_point_variant(v) && v != Variant::kState; }

std::string to_string(Variant v) { return kVariants.name(v); }
std::string to_string(ImageEncoder e) { return kEncoders.name(e); }
std::string to_string(BackboneKind b) { return kBackbones.name(b); }
std::string to_string(LanguageSource s) { return kLanguages.name(s); }
Variant variant_from_string(const std::string& s) { return kVariants.parse("variant", s); }

PolicyConfig policy_config_from_json(const json& j) {
  PolicyConfig c;
  ObjectReader r(j, "");
  r.string("name", c.name);
  r.enumeration("variant", c.variant, kVariants);
  if (const json* cams = r.find("cameras")) {
    if (!cams->is_array()) fail("cameras", "expected an array of {name, height, width}");
    c.cameras.clear();
    for (size_t i = 0; i < cams->size(); ++i) {
      CameraConfig cam;
      ObjectReader cr((*cams)[i], "cameras[" + std::to_string(i) + "]");
      cr.string("name", cam.name);
      if (cam.name.empty()) fail(cr.key("name"), "expected a non-empty camera name");
      cr.integer("height", cam.height, 1);
      cr.integer("width", cam.width, 1);
      cr.finish();
      c.cameras.push_back(cam);
    }
  }
  if (const json* e = r.find("encoder")) {
    ObjectReader er(*e, "encoder");
    er.enumeration("kind", c.encoder.kind, kEncoders);
    er.integer("base_width", c.encoder.base_width, 0);
    er.boolean("film", c.encoder.film);
    er.enumeration("norm", c.encoder.norm, kNorms);
    er.integer("group_channels", c.encoder.group_channels, 1);
    er.integer("keypoints", c.encoder.keypoints, 0);
    er.boolean("stem_pool", c.encoder.stem_pool);
    er.integer("keypoint_stage", c.encoder.keypoint_stage, 0);
    er.boolean("keypoint_xyz", c.encoder.keypoint_xyz);
    er.finish();
  }
  if (const json* p = r.find("points")) {
    ObjectReader pr(*p, "points");
    pr.integer("patch_layers", c.points.patch_layers, 1);
    pr.integer("patch_heads", c.points.patch_heads, 1);
    pr.finish();
  }
  r.integer("fusion_layers", c.fusion_layers, 1);
  if (const json* o = r.find("object_points")) {
    ObjectReader orr(*o, "object_points");
    orr.integer("keypoints", c.object_points.keypoints, 0);
    orr.integer("width", c.object_points.width, 1);
    orr.integer("layers", c.object_points.layers, 1);
    orr.finish();
  }
  if (const json* b = r.find("backbone")) {
    ObjectReader br(*b, "backbone");
    br.enumeration("kind", c.backbone.kind, kBackbones);
    br.integer("blocks", c.backbone.blocks, 1);
    br.integer("heads", c.backbone.heads, 1);
    br.integer("width", c.backbone.width, 2);
    br.boolean("forget_bias_init", c.backbone.forget_bias_init);
    br.finish();
  }
  if (const json* l = r.find("language")) {
    ObjectReader lr(*l, "language");
    lr.enumeration("source", c.language.source, kLanguages);
    lr.integer("dim", c.language.dim, 1);
    if (const json* v = lr.find("vocabulary")) {
      if (!v->is_array()) fail("language.vocabulary", "expected an array of strings");
      c.language.vocabulary.clear();
      for (size_t i = 0; i < v->size(); ++i) {
        if (!(*v)[i].is_string())
          fail("language.vocabulary[" + std::to_string(i) + "]", "expected a string");
        c.language.vocabulary.push_back((*v)[i].get<std::string>());
      }
    }
    lr.string("torchscript_path", c.language.torchscript_path);
    lr.finish();
  }
  if (const json* e = r.find("edm")) {
    ObjectReader er(*e, "edm");
    er.number("sigma_data", c.edm.sigma_data, true);
    er.number("sigma_min", c.edm.sigma_min, true);
    er.number("sigma_max", c.edm.sigma_max, true);
    er.number("sigma_loc", c.edm.sigma_loc, false);
    er.number("sigma_scale", c.edm.sigma_scale, true);
    er.integer("sampling_steps", c.edm.sampling_steps, 1);
    er.finish();
  }
  r.integer("action_dim", c.action_dim, 1);
  r.integer("horizon", c.horizon, 1);
  r.integer("state_dim", c.state_dim, 0);
  r.integer("object_state_dim", c.object_state_dim, 0);
  if (const json* pr = r.find("probe")) {
    ObjectReader prr(*pr, "probe");
    prr.number("weight", c.probe.weight, false);
    prr.boolean("detach", c.probe.detach);
    prr.boolean("feed", c.probe.feed);
    prr.integer("dim", c.probe.dim, 0);
    if (const json* pts = prr.find("points")) {
      const std::string key = "probe.points";
      if (!pts->is_array()) fail(key, "expected an array of [x, y, z] object-state indices");
      c.probe.points.clear();
      for (size_t i = 0; i < pts->size(); ++i) {
        const json& t = (*pts)[i];
        const std::string at = key + "[" + std::to_string(i) + "]";
        if (!t.is_array() || t.size() != 3)
          fail(at, "expected [x, y, z]: three object-state indices");
        std::array<int, 3> triple{};
        for (size_t k = 0; k < 3; ++k) {
          if (!t[k].is_number_integer() || t[k].get<int64_t>() < -1)
            fail(at, "expected integer indices >= 0, or -1 to leave that axis to the MLP");
          triple[k] = t[k].get<int>();
        }
        c.probe.points.push_back(triple);
      }
    }
    for (const auto& [key, values] :
         {std::pair<const char*, std::vector<double>*>{"point_scale", &c.probe.point_scale},
          {"point_offset", &c.probe.point_offset}}) {
      const json* v = prr.find(key);
      if (!v) continue;
      if (!v->is_array()) fail(std::string("probe.") + key, "expected an array of numbers");
      values->clear();
      for (const auto& x : *v) {
        if (!x.is_number() || !std::isfinite(x.get<double>()))
          fail(std::string("probe.") + key, "expected finite numbers");
        values->push_back(x.get<double>());
      }
    }
    prr.finish();
  }
  r.finish();
  validate(c);
  return c;
}

json policy_config_to_json(const PolicyConfig& c) {
  json cams = json::array();
  for (const auto& cam : c.cameras)
    cams.push_back({{"name", cam.name}, {"height", cam.height}, {"width", cam.width}});
  return {
      {"name", c.name},
      {"variant", to_string(c.variant)},
      {"cameras", cams},
      {"encoder",
       {{"kind", to_string(c.encoder.kind)},
        {"base_width", c.encoder.base_width},
        {"film", c.encoder.film},
        {"norm", kNorms.name(c.encoder.norm)},
        {"group_channels", c.encoder.group_channels},
        {"keypoints", c.encoder.keypoints},
        {"stem_pool", c.encoder.stem_pool},
        {"keypoint_stage", c.encoder.keypoint_stage},
        {"keypoint_xyz", c.encoder.keypoint_xyz}}},
      {"points", {{"patch_layers", c.points.patch_layers}, {"patch_heads", c.points.patch_heads}}},
      {"fusion_layers", c.fusion_layers},
      {"object_points",
       {{"keypoints", c.object_points.keypoints},
        {"width", c.object_points.width},
        {"layers", c.object_points.layers}}},
      {"backbone",
       {{"kind", to_string(c.backbone.kind)},
        {"blocks", c.backbone.blocks},
        {"heads", c.backbone.heads},
        {"width", c.backbone.width},
        {"forget_bias_init", c.backbone.forget_bias_init}}},
      {"language",
       {{"source", to_string(c.language.source)},
        {"dim", c.language.dim},
        {"vocabulary", c.language.vocabulary},
        {"torchscript_path", c.language.torchscript_path}}},
      {"edm",
       {{"sigma_data", c.edm.sigma_data},
        {"sigma_min", c.edm.sigma_min},
        {"sigma_max", c.edm.sigma_max},
        {"sigma_loc", c.edm.sigma_loc},
        {"sigma_scale", c.edm.sigma_scale},
        {"sampling_steps", c.edm.sampling_steps}}},
      {"action_dim", c.action_dim},
      {"horizon", c.horizon},
      {"state_dim", c.state_dim},
      {"object_state_dim", c.object_state_dim},
      {"probe",
       {{"weight", c.probe.weight},
        {"detach", c.probe.detach},
        {"feed", c.probe.feed},
        {"dim", c.probe.dim},
        {"points", c.probe.points},
        {"point_scale", c.probe.point_scale},
        {"point_offset", c.probe.point_offset}}},
  };
}

void validate(const PolicyConfig& c) {
  const int d = c.backbone.width;
  if (d % 2 != 0) fail("backbone.width", "must be even (q and k have width d/2)");
  if ((d / 2) % c.backbone.heads != 0)
    fail("backbone.heads",
         std::to_string(c.backbone.heads) + " heads do not divide d/2 = " + std::to_string(d / 2));
  if (c.variant == Variant::kState && c.state_dim == 0 && c.object_state_dim == 0)
    fail("variant", "state needs state_dim > 0 or object_state_dim > 0");
  if (!(c.probe.weight >= 0) || !std::isfinite(c.probe.weight))
    fail("probe.weight", "must be a finite number >= 0");
  if (c.probe.feed && !(c.probe.weight > 0)) fail("probe.feed", "needs probe.weight > 0");
  if (c.probe.feed && c.object_state_dim > 0)
    fail("probe.feed", "replaces the true object state: set object_state_dim to 0");
  if (uses_images(c.variant) && c.cameras.empty())
    fail("cameras", "variant " + to_string(c.variant) + " needs at least one camera");
  const bool convnext = c.encoder.kind != ImageEncoder::kResNet18 &&
                        c.encoder.kind != ImageEncoder::kResNet34 &&
                        c.encoder.kind != ImageEncoder::kResNet50;
  for (size_t i = 0; i < c.cameras.size() && convnext && uses_images(c.variant); ++i)
    if (c.cameras[i].height < 32 || c.cameras[i].width < 32)  // stride 4·2·2·2
      fail("cameras[" + std::to_string(i) + "]", "ConvNeXt-V2 needs images of at least 32x32");
  if (convnext && !c.encoder.stem_pool)
    fail("encoder.stem_pool", "only ResNets have a stem max-pool to turn off");
  if (c.encoder.keypoint_stage > 4) fail("encoder.keypoint_stage", "must be 0 (last) or 1..4");
  if ((c.encoder.keypoint_stage != 0 || c.encoder.keypoint_xyz) && c.encoder.keypoints <= 0)
    fail(c.encoder.keypoint_xyz ? "encoder.keypoint_xyz" : "encoder.keypoint_stage",
         "needs encoder.keypoints > 0");
  if (convnext && (c.encoder.keypoint_stage != 0 || c.encoder.keypoint_xyz))
    fail("encoder.keypoint_stage", "keypoint_stage and keypoint_xyz are for ResNets only");
  if (!c.probe.points.empty()) {
    if (!(c.probe.weight > 0)) fail("probe.points", "needs probe.weight > 0");
    if (int(c.probe.points.size()) > c.object_points.keypoints)
      fail("probe.points", std::to_string(c.probe.points.size()) +
                               " positions need as many object points (object_points.keypoints)");
    std::set<int> seen;
    for (const auto& t : c.probe.points)
      for (const int i : t) {
        if (i < 0) continue;
        if (c.probe.dim > 0 && i >= c.probe.dim)
          fail("probe.points", "index " + std::to_string(i) + " is past the object state's " +
                                   std::to_string(c.probe.dim) + " values");
        if (!seen.insert(i).second)
          fail("probe.points", "index " + std::to_string(i) + " is read twice");
      }
  }
  const size_t coordinates = probe_point_coordinates(c.probe).size();
  for (const auto& [key, values] : {std::pair<const char*, const std::vector<double>*>{
                                        "probe.point_scale", &c.probe.point_scale},
                                    {"probe.point_offset", &c.probe.point_offset}})
    if (!values->empty() && values->size() != coordinates)
      fail(key, std::to_string(values->size()) + " values for the " + std::to_string(coordinates) +
                    " coordinates probe.points reads");
  if (c.object_points.keypoints > 0 && !reads_pointmaps(c.variant))
    fail("object_points.keypoints",
         "object points read point maps; variant " + to_string(c.variant) + " has none");
  if (c.variant == Variant::kPointPatch && d % c.points.patch_heads != 0)
    fail("points.patch_heads", "must divide backbone.width");
  if (c.language.source == LanguageSource::kVocabulary && c.language.vocabulary.empty())
    fail("language.vocabulary", "the vocabulary source needs at least one instruction");
  if (c.language.source == LanguageSource::kTorchScript && c.language.torchscript_path.empty())
    fail("language.torchscript_path", "the torchscript source needs a module file");
  if (c.edm.sigma_min >= c.edm.sigma_max) fail("edm.sigma_min", "must be below edm.sigma_max");
}

std::vector<PresetInfo> preset_list() {
  return {
      {"calvin",
       "CALVIN ABC->D: PMP (Cat), 2 views (static 224, gripper 112) x RGB/XYZ = 4 FiLM-ResNet-50, "
       "10 X-Blocks, d 512, stored 512-d CLIP language",
       "147M"},
      {"robocasa",
       "RoboCasa: PMP-xyz, 3 cameras 128x128, one ConvNeXt-V2-tiny per view (no FiLM), 8 X-Blocks, "
       "d 512, stored 512-d language",
       "111M"},
      {"robocasa-pmp",
       "RoboCasa with PMP (Cat): 3 cameras x RGB/XYZ = 6 ConvNeXt-V2-tiny, 8 X-Blocks, d 512", ""},
      {"real",
       "real robot: PMP (Cat), 2 cameras 180x320 x RGB/XYZ = 4 FiLM-ResNet-34 (4 ResNet-50s "
       "cannot fit 96M), 6 X-Blocks, d 256",
       "96M"},
      {"tiny-pmp",
       "CPU: PMP (Cat), 2 cameras 64x64 x RGB/XYZ = 4 FiLM-ResNet-18 at base width 16, 4 X-Blocks, "
       "d 128, vocabulary language",
       ""},
      {"tiny-rgb", "CPU: as tiny-pmp with RGB only (2 encoders)", ""},
      {"tiny-xyz", "CPU: as tiny-pmp with point maps only (PMP-xyz, 2 encoders)", ""},
      {"tiny-depth", "CPU: as tiny-pmp with depth only (2 encoders)", ""},
      {"tiny-pointnet", "CPU: DP3 PointNet-xyz on the fused FPS cloud, 4 X-Blocks, d 128", ""},
      {"tiny-state",
       "CPU: privileged-state lane, no images: joint state + true object state (object_state) "
       "tokens, 4 X-Blocks, d 128, vocabulary language",
       ""},
  };
}

PolicyConfig preset(const std::string& name) {
  PolicyConfig c;
  c.name = name;
  if (name == "calvin") {
    c.variant = Variant::kPmpCat;
    c.cameras = {{"static", 224, 224}, {"gripper", 112, 112}};
    c.encoder = {ImageEncoder::kResNet50, 0, true, Norm::kBatch};
    c.backbone = {BackboneKind::kXBlock, 10, 8, 512};
    c.language = {LanguageSource::kStored, 512, {}, ""};
    c.action_dim = 7;
  } else if (name == "robocasa" || name == "robocasa-pmp") {
    c.variant = name == "robocasa" ? Variant::kPmpXyz : Variant::kPmpCat;
    c.cameras = {{"robot0_agentview_left", 128, 128},
                 {"robot0_agentview_right", 128, 128},
                 {"robot0_eye_in_hand", 128, 128}};
    c.encoder = {ImageEncoder::kConvNeXtV2Tiny, 0, false, Norm::kBatch};
    c.backbone = {BackboneKind::kXBlock, 8, 8, 512};
    c.language = {LanguageSource::kStored, 512, {}, ""};
    c.action_dim = 12;
  } else if (name == "real") {
    c.variant = Variant::kPmpCat;
    c.cameras = {{"front", 180, 320}, {"wrist", 180, 320}};
    c.encoder = {ImageEncoder::kResNet34, 0, true, Norm::kBatch};
    c.backbone = {BackboneKind::kXBlock, 6, 8, 256};
    c.language = {LanguageSource::kStored, 512, {}, ""};
    c.action_dim = 7;
  } else if (name == "tiny-state") {
    // The privileged-state lane: the tiny presets' backbone and language on joint state and
    // true object state instead of images (sizes adopted from the dataset).
    c = preset("tiny-rgb");
    c.name = name;
    c.variant = Variant::kState;
    c.cameras.clear();
    c.state_dim = 8;
    c.object_state_dim = 8;
  } else if (name == "tiny-pmp" || name == "tiny-rgb" || name == "tiny-xyz" ||
             name == "tiny-depth" || name == "tiny-pointnet") {
    c.variant = name == "tiny-pmp"     ? Variant::kPmpCat
                : name == "tiny-rgb"   ? Variant::kRgb
                : name == "tiny-xyz"   ? Variant::kPmpXyz
                : name == "tiny-depth" ? Variant::kDepth
                                       : Variant::kPointNetXyz;
    c.cameras = {{"static", 64, 64}, {"gripper", 64, 64}};
    c.encoder = {ImageEncoder::kResNet18, 16, true, Norm::kGroup};
    c.backbone = {BackboneKind::kXBlock, 4, 4, 128};
    // The built-in tasks' templated instructions; a task suite passes its own vocabulary.
    c.language = {LanguageSource::kVocabulary,
                  64,
                  {"pick up the block", "open the drawer", "push the button", "stack the blocks"},
                  ""};
    c.action_dim = 7;
  } else {
    std::string names;
    for (const auto& p : preset_list()) names += (names.empty() ? "" : ", ") + p.name;
    throw std::invalid_argument("unknown policy preset \"" + name + "\" (presets: " + names + ")");
  }
  validate(c);
  return c;
}

}  // namespace pmp::train
