// robomimic / RoboCasa HDF5 source (robomimic.hpp).
#include "pmp/ingest/robomimic.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <set>

#include "hdf5_io.hpp"
#include "hdf5_sources.hpp"

namespace pmp::ingest {

using formats::DType;
using formats::StreamSpec;

double mujoco_zbuffer_to_metres(double d, double near, double far) {
  return near / (1.0 - d * (1.0 - near / far));
}

namespace {

const std::vector<std::string> kDefaultStateKeys = {"robot0_eef_pos", "robot0_eef_quat",
                                                    "robot0_gripper_qpos"};
constexpr double kMujocoZnear = 0.01, kMujocoZfar = 50.0;  ///< MuJoCo's <map> defaults
constexpr double kRobosuiteRateHz = 20.0;                  ///< robosuite's control_freq default
constexpr size_t kBatchBytes = 32u << 20;                  ///< image bytes read per batch of steps

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() > suffix.size() &&
         s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

/// The value of attribute `attr` of the first <tag ...> element in `xml` (after `from`).
std::optional<double> xml_attr(const std::string& xml, const std::string& tag,
                               const std::string& attr, size_t from = 0) {
  size_t pos = from;
  while ((pos = xml.find("<" + tag, pos)) != std::string::npos) {
    const size_t after = pos + tag.size() + 1;
    if (after < xml.size() && (std::isspace(static_cast<unsigned char>(xml[after])) ||
                               xml[after] == '/' || xml[after] == '>'))
      break;
    pos = after;
  }
  if (pos == std::string::npos) return std::nullopt;
  const size_t end = xml.find('>', pos);
  const std::string element = xml.substr(pos, end == std::string::npos ? end : end - pos);
  for (size_t a = element.find(attr); a != std::string::npos; a = element.find(attr, a + 1)) {
    if (a == 0 || !std::isspace(static_cast<unsigned char>(element[a - 1]))) continue;
    size_t p = a + attr.size();
    while (p < element.size() && std::isspace(static_cast<unsigned char>(element[p]))) ++p;
    if (p >= element.size() || element[p] != '=') continue;
    ++p;
    while (p < element.size() && std::isspace(static_cast<unsigned char>(element[p]))) ++p;
    if (p >= element.size() || (element[p] != '"' && element[p] != '\'')) continue;
    const char quote = element[p];
    const size_t close = element.find(quote, p + 1);
    if (close == std::string::npos) return std::nullopt;
    try {
      size_t used = 0;
      const std::string text = element.substr(p + 1, close - p - 1);
      const double v = std::stod(text, &used);
      if (used == text.size() && std::isfinite(v)) return v;
    } catch (const std::exception&) {
    }
    return std::nullopt;
  }
  return std::nullopt;
}

/// One low-dimensional stream copied as stored: obs/<key>, sim_state.
struct PlainStream {
  std::string name;  ///< pmp stream name
  std::string path;  ///< relative to the demo group
  DType dtype;
  std::vector<int64_t> per_step;
  hid_t memory_type;
};

hid_t memory_type_for(DType d) {
  switch (d) {
    case DType::kUInt8:
      return H5T_NATIVE_UINT8;
    case DType::kUInt16:
      return H5T_NATIVE_UINT16;
    case DType::kInt16:
      return H5T_NATIVE_INT16;
    case DType::kInt32:
      return H5T_NATIVE_INT32;
    case DType::kInt64:
      return H5T_NATIVE_INT64;
    case DType::kFloat32:
      return H5T_NATIVE_FLOAT;
    default:
      return H5T_NATIVE_DOUBLE;
  }
}

struct Camera {
  std::string name;
  bool rgb = false, depth = false;
  int64_t height = 0, width = 0;
  bool depth_has_channel = false;  ///< (N,H,W,1) rather than (N,H,W)
  std::optional<CameraParams> params;
  bool extrinsics = false;  ///< an extrinsics/<cam> stream is written
};

class RobomimicSource final : public Source {
 public:
  RobomimicSource(RobomimicOptions options, h5::File file)
      : opt_(std::move(options)), file_(std::move(file)) {}

  std::string name() const override { return "robomimic"; }

  Result<std::vector<SourceEpisode>> list_episodes() override {
    if (!file_.is_group("/data"))
      return make_error(StatusCode::kCorrupt,
                        file_.where("/data") + ": missing (not a robomimic file?)");
    auto env_args = file_.json_attr("/data", "env_args");
    if (!env_args.ok()) return env_args.status();
    if (*env_args) env_args_ = **env_args;
    std::vector<std::string> demos;
    if (opt_.filter_key.empty()) {
      auto members = file_.members("/data");
      if (!members.ok()) return members.status();
      for (const auto& m : *members)
        if (m.rfind("demo", 0) == 0 && file_.is_group("/data/" + m)) demos.push_back(m);
      h5::sort_numerically(demos, "demo_");
    } else {
      const std::string mask = "/mask/" + opt_.filter_key;
      if (!file_.exists(mask)) {
        std::string known;
        if (file_.is_group("/mask")) {
          auto keys = file_.members("/mask");
          if (keys.ok())
            for (const auto& k : *keys) known += (known.empty() ? "" : ", ") + k;
        }
        return make_error(StatusCode::kInvalidArgument, file_.where(mask) +
                                                            ": no such filter key (the file has: " +
                                                            (known.empty() ? "none" : known) + ")");
      }
      auto d = file_.dataset(mask);
      if (!d.ok()) return d.status();
      auto names = d->read_strings();
      if (!names.ok()) return names.status();
      for (const auto& n : *names) {
        if (!file_.is_group("/data/" + n))
          return make_error(StatusCode::kCorrupt, file_.where(mask) + ": lists demo '" + n +
                                                      "', which /data does not have");
        demos.push_back(n);
      }
    }
    std::vector<SourceEpisode> episodes;
    for (const auto& demo : demos) {
      SourceEpisode e;
      e.key = demo;
      e.origin = file_.origin() + ":/data/" + demo;
      auto n = file_.number_attr("/data/" + demo, "num_samples");
      if (n.ok() && *n && **n >= 0 && **n < 1e12) e.frames = static_cast<int64_t>(**n);
      episodes.push_back(std::move(e));
    }
    demos_ = std::move(demos);
    return episodes;
  }

  Result<std::vector<StreamSpec>> streams() override {
    if (demos_.empty())
      return make_error(
          StatusCode::kInvalidArgument,
          file_.origin() + ": no demos to convert" +
              (opt_.filter_key.empty() ? "" : " in filter '" + opt_.filter_key + "'"));
    PMP_RETURN_IF_ERROR(learn_layout("/data/" + demos_.front()));
    std::vector<StreamSpec> specs;
    for (const auto& c : cams_) {
      if (c.rgb)
        specs.push_back(make_stream_spec("rgb/" + c.name, DType::kUInt8, {c.height, c.width, 3}));
      if (c.depth)
        specs.push_back(make_stream_spec(
            "depth/" + c.name, DType::kFloat32, {c.height, c.width},
            {{"unit", "m"},
             {"source_units",
              opt_.depth_units == RobomimicOptions::DepthUnits::kZBuffer ? "zbuffer" : "meters"}}));
      if (c.extrinsics)
        specs.push_back(make_stream_spec("extrinsics/" + c.name, DType::kFloat32, {4, 4},
                                         {{"frame", "camera_to_world"}, {"unit", "m"}}));
    }
    specs.push_back(make_stream_spec("actions", DType::kFloat32, {action_dim_}));
    specs.push_back(make_stream_spec(
        "state", DType::kFloat32, {state_dim_},
        {{"keys", state_from_states_ ? std::vector<std::string>{"states"} : state_keys_}}));
    for (const auto& p : plain_) specs.push_back(make_stream_spec(p.name, p.dtype, p.per_step));
    if (has_rewards_) specs.push_back(make_stream_spec("rewards", DType::kFloat32, {}));
    if (has_dones_) specs.push_back(make_stream_spec("dones", DType::kUInt8, {}));
    specs.push_back(make_stream_spec("timestamp", DType::kInt64, {}, {{"unit", "ns"}}));
    return specs;
  }

  nlohmann::json attrs() const override {
    nlohmann::json cams = nlohmann::json::object();
    for (const auto& c : cams_)
      cams[c.name] = {{"rgb", c.rgb},
                      {"depth", c.depth},
                      {"extrinsics", c.extrinsics},
                      {"intrinsics", c.params && (c.params->fovy_deg || c.params->fx_fy_cx_cy)}};
    nlohmann::json a = {
        {"file", opt_.file.filename().string()},
        {"filter_key", opt_.filter_key},
        {"state", state_from_states_ ? std::vector<std::string>{"states"} : state_keys_},
        {"depth_units",
         opt_.depth_units == RobomimicOptions::DepthUnits::kZBuffer ? "zbuffer" : "meters"},
        {"flip", flip_},
        {"flip_option", opt_.flip == RobomimicOptions::Flip::kAuto
                            ? "auto"
                            : (opt_.flip == RobomimicOptions::Flip::kYes ? "yes" : "no")},
        {"rate_hz", rate_hz_},
        {"cameras", cams},
        {"extrinsics_convention", opt_.extrinsics_convention},
        {"obs_skipped", skipped_obs_},
        {"env_args", env_args_}};
    if (opt_.znear) a["znear"] = *opt_.znear;
    if (opt_.zfar) a["zfar"] = *opt_.zfar;
    if (opt_.extent) a["extent"] = *opt_.extent;
    return a;
  }

  Result<EpisodeReport> convert(const SourceEpisode& episode, formats::EpisodeWriter& out) override;

 private:
  Status learn_layout(const std::string& demo);
  Result<std::vector<float>> read_extrinsics(const std::string& demo, const Camera& cam,
                                             int64_t steps, const std::vector<float>& eef_pos,
                                             const std::vector<float>& eef_quat) const;
  Result<std::pair<double, double>> depth_planes(const std::string& demo) const;

  RobomimicOptions opt_;
  h5::File file_;
  std::vector<std::string> demos_;
  nlohmann::json env_args_ = nlohmann::json::object();
  // Layout learned from the first demo; every demo must match it.
  std::vector<Camera> cams_;
  int64_t action_dim_ = 0, state_dim_ = 0;
  bool state_from_states_ = false;
  std::vector<std::string> state_keys_;
  std::vector<int64_t> state_key_dims_;
  std::vector<PlainStream> plain_;
  std::vector<std::string> skipped_obs_;
  bool has_rewards_ = false, has_dones_ = false;
  bool flip_ = false;
  bool needs_eef_pose_ = false;
  double rate_hz_ = kRobosuiteRateHz;
};

/// Per-step shape of obs/<key> of shape (N, ...): the dims after the first; an error if the
/// dataset is not at least 1-D.
Result<std::vector<int64_t>> per_step_shape(const h5::Dataset& d) {
  if (d.info().shape.empty())
    return make_error(StatusCode::kCorrupt,
                      d.where() + ": expected one row per step, found a scalar");
  return std::vector<int64_t>(d.info().shape.begin() + 1, d.info().shape.end());
}

Status RobomimicSource::learn_layout(const std::string& demo) {
  const std::string obs = demo + "/obs";
  std::vector<std::string> keys;
  if (file_.is_group(obs)) {
    auto members = file_.members(obs);
    if (!members.ok()) return members.status();
    keys = *members;
  }
  // Cameras: <cam>_image and <cam>_depth.
  std::map<std::string, Camera> cams;
  std::set<std::string> image_keys;
  for (const auto& k : keys) {
    const bool rgb = ends_with(k, "_image"), depth = ends_with(k, "_depth");
    if (!rgb && !depth) continue;
    image_keys.insert(k);
    const std::string name = k.substr(0, k.size() - 6);
    auto d = file_.dataset(obs + "/" + k);
    if (!d.ok()) return d.status();
    const auto& shape = d->info().shape;
    Camera& c = cams[name];
    c.name = name;
    if (rgb) {
      PMP_RETURN_IF_ERROR(d->expect({h5::Kind::kUnsignedInt}, {-1, -1, -1, 3}, "RGB images"));
      if (d->info().element_bytes != 1)
        return make_error(StatusCode::kCorrupt,
                          d->where() + ": expected uint8 images, found " + d->info().dtype_name());
      c.rgb = true;
    } else {
      if (shape.size() == 4) {
        PMP_RETURN_IF_ERROR(d->expect({h5::Kind::kFloat}, {-1, -1, -1, 1}, "depth images"));
        c.depth_has_channel = true;
      } else {
        PMP_RETURN_IF_ERROR(d->expect({h5::Kind::kFloat}, {-1, -1, -1}, "depth images"));
      }
      c.depth = true;
    }
    if ((c.height && c.height != shape[1]) || (c.width && c.width != shape[2]))
      return make_error(StatusCode::kCorrupt, d->where() + ": " + std::to_string(shape[2]) + "x" +
                                                  std::to_string(shape[1]) +
                                                  " differs from the camera's other images");
    c.height = shape[1];
    c.width = shape[2];
  }
  std::set<std::string> names;
  for (auto& [name, c] : cams) {
    names.insert(name);
    if (auto it = opt_.cameras.find(name); it != opt_.cameras.end()) {
      c.params = it->second;
      c.extrinsics = c.params->camera_to_world || c.params->extrinsics_key || c.params->hand_eye;
      if (c.params->hand_eye) needs_eef_pose_ = true;
    }
    cams_.push_back(c);
  }
  PMP_RETURN_IF_ERROR(check_camera_names(opt_.cameras, names, file_.origin()));

  auto actions = file_.dataset(demo + "/actions");
  if (!actions.ok()) return actions.status();
  PMP_RETURN_IF_ERROR(actions->expect({h5::Kind::kFloat}, {-1, -1}, "actions"));
  action_dim_ = actions->info().shape[1];

  // state: explicit keys, "states", or auto.
  const bool has_states = file_.exists(demo + "/states");
  state_keys_ = opt_.state_keys;
  if (state_keys_.size() == 1 && state_keys_[0] == "states") {
    state_from_states_ = true;
  } else if (state_keys_.empty()) {
    const bool all = std::all_of(kDefaultStateKeys.begin(), kDefaultStateKeys.end(),
                                 [&](const std::string& k) { return file_.exists(obs + "/" + k); });
    if (all) {
      state_keys_ = kDefaultStateKeys;
    } else if (has_states) {
      state_from_states_ = true;
    } else {
      return make_error(StatusCode::kCorrupt,
                        file_.where(demo) +
                            ": neither the obs keys robot0_eef_pos, "
                            "robot0_eef_quat, robot0_gripper_qpos nor states exist "
                            "to make the state from; pass --state-keys");
    }
  }
  if (state_from_states_) {
    auto d = file_.dataset(demo + "/states");
    if (!d.ok()) return d.status();
    PMP_RETURN_IF_ERROR(d->expect({h5::Kind::kFloat}, {-1, -1}, "simulator states"));
    state_dim_ = d->info().shape[1];
  } else {
    state_dim_ = 0;
    for (const auto& k : state_keys_) {
      auto d = file_.dataset(obs + "/" + k);
      if (!d.ok()) return d.status();
      const auto& shape = d->info().shape;
      if (shape.size() == 1) {
        PMP_RETURN_IF_ERROR(d->expect({h5::Kind::kFloat}, {-1}, "a state key"));
        state_key_dims_.push_back(1);
      } else {
        PMP_RETURN_IF_ERROR(d->expect({h5::Kind::kFloat}, {-1, -1}, "a state key"));
        state_key_dims_.push_back(shape[1]);
      }
      state_dim_ += state_key_dims_.back();
    }
  }
  if (needs_eef_pose_)
    for (const char* k : {"robot0_eef_pos", "robot0_eef_quat"})
      if (!file_.exists(obs + "/" + k))
        return make_error(StatusCode::kInvalidArgument,
                          file_.where(obs + "/" + k) +
                              ": missing, but a camera's hand_eye needs the end-effector pose");

  if (has_states) {
    auto d = file_.dataset(demo + "/states");
    if (!d.ok()) return d.status();
    PMP_RETURN_IF_ERROR(d->expect({h5::Kind::kFloat}, {-1, -1}, "simulator states"));
    plain_.push_back({"sim_state", "states", *dtype_for(d->info()), {d->info().shape[1]}, 0});
  }
  for (const auto& k : keys) {
    if (image_keys.count(k)) continue;
    auto d = file_.dataset(obs + "/" + k);
    if (!d.ok()) return d.status();
    const auto dtype = dtype_for(d->info());
    auto per_step = per_step_shape(*d);
    if (!dtype || !per_step.ok()) {
      skipped_obs_.push_back(k);
      continue;
    }
    plain_.push_back({"obs/" + k, "obs/" + k, *dtype, *per_step, 0});
  }
  for (auto& p : plain_) p.memory_type = memory_type_for(p.dtype);
  has_rewards_ = file_.exists(demo + "/rewards");
  has_dones_ = file_.exists(demo + "/dones");

  flip_ = opt_.flip == RobomimicOptions::Flip::kYes;
  rate_hz_ = kRobosuiteRateHz;
  if (opt_.rate_hz) {
    rate_hz_ = *opt_.rate_hz;
  } else if (env_args_.contains("env_kwargs") && env_args_["env_kwargs"].is_object() &&
             env_args_["env_kwargs"].contains("control_freq") &&
             env_args_["env_kwargs"]["control_freq"].is_number()) {
    const double f = env_args_["env_kwargs"]["control_freq"].get<double>();
    if (f > 0 && std::isfinite(f)) rate_hz_ = f;
  }
  return OkStatus();
}

Result<std::pair<double, double>> RobomimicSource::depth_planes(const std::string& demo) const {
  std::string xml;
  if (!opt_.znear || !opt_.zfar || !opt_.extent) {
    auto model = file_.string_attr(demo, "model_file");
    if (!model.ok()) return model.status();
    if (*model) xml = **model;
  }
  const size_t visual = xml.find("<visual");
  auto from_model = [&](const char* tag, const char* attr) -> std::optional<double> {
    if (xml.empty()) return std::nullopt;
    if (std::string(tag) == "map") {
      if (visual == std::string::npos) return std::nullopt;
      return xml_attr(xml, tag, attr, visual);
    }
    return xml_attr(xml, tag, attr);
  };
  const double znear = opt_.znear ? *opt_.znear : from_model("map", "znear").value_or(kMujocoZnear);
  const double zfar = opt_.zfar ? *opt_.zfar : from_model("map", "zfar").value_or(kMujocoZfar);
  std::optional<double> extent = opt_.extent ? opt_.extent : from_model("statistic", "extent");
  if (!extent)
    return make_error(StatusCode::kInvalidArgument,
                      file_.where(demo) +
                          ": z-buffer depth needs the model extent (MuJoCo model.stat.extent), "
                          "and model_file has no <statistic extent=...>: pass --extent, or "
                          "--depth-units meters if the depth is metric already");
  const double near = znear * *extent, far = zfar * *extent;
  if (!(near > 0) || !(far > near) || !std::isfinite(far))
    return make_error(StatusCode::kInvalidArgument,
                      file_.where(demo) + ": depth clip planes near " + std::to_string(near) +
                          " m, far " + std::to_string(far) + " m are not 0 < near < far");
  return std::pair{near, far};
}

Result<std::vector<float>> RobomimicSource::read_extrinsics(
    const std::string& demo, const Camera& cam, int64_t steps, const std::vector<float>& eef_pos,
    const std::vector<float>& eef_quat) const {
  const CameraParams& p = *cam.params;
  std::vector<float> out(static_cast<size_t>(steps) * 16);
  if (p.extrinsics_key && file_.exists(demo + "/" + *p.extrinsics_key)) {
    auto d = file_.dataset(demo + "/" + *p.extrinsics_key);
    if (!d.ok()) return d.status();
    PMP_RETURN_IF_ERROR(
        d->expect({h5::Kind::kFloat}, {steps, 4, 4}, "camera poses of '" + cam.name + "'"));
    auto poses = d->read_all<double>();
    if (!poses.ok()) return poses.status();
    for (int64_t t = 0; t < steps; ++t) {
      Pose pose;
      std::copy_n(poses->begin() + t * 16, 16, pose.begin());
      if (opt_.extrinsics_convention == "opengl") pose = opengl_to_opencv(pose);
      pose_to_float(pose, std::span<float, 16>(out.data() + t * 16, 16));
    }
    return out;
  }
  if (p.hand_eye) {
    for (int64_t t = 0; t < steps; ++t) {
      const float* q = eef_quat.data() + t * 4;  // robosuite quaternions are (x, y, z, w)
      const float* x = eef_pos.data() + t * 3;
      const Pose eef =
          make_pose(rotation_from_quaternion(q[3], q[0], q[1], q[2]), {x[0], x[1], x[2]});
      pose_to_float(multiply(eef, *p.hand_eye), std::span<float, 16>(out.data() + t * 16, 16));
    }
    return out;
  }
  if (p.camera_to_world) {
    const auto pose = pose_floats(*p.camera_to_world);
    for (int64_t t = 0; t < steps; ++t) std::copy(pose.begin(), pose.end(), out.begin() + t * 16);
    return out;
  }
  return make_error(StatusCode::kCorrupt,
                    file_.where(demo + "/" + *p.extrinsics_key) + ": missing (camera '" + cam.name +
                        "' has extrinsics_key and no static camera_to_world)");
}

Result<EpisodeReport> RobomimicSource::convert(const SourceEpisode& episode,
                                               formats::EpisodeWriter& out) {
  const std::string demo = "/data/" + episode.key;
  const std::string obs = demo + "/obs";
  auto actions_d = file_.dataset(demo + "/actions");
  if (!actions_d.ok()) return actions_d.status();
  PMP_RETURN_IF_ERROR(actions_d->expect({h5::Kind::kFloat}, {-1, action_dim_}, "actions"));
  const int64_t steps = actions_d->rows();
  if (steps == 0) return make_error(StatusCode::kCorrupt, actions_d->where() + ": no steps");
  auto num_samples = file_.number_attr(demo, "num_samples");
  if (!num_samples.ok()) return num_samples.status();
  if (*num_samples && **num_samples != double(steps))
    return make_error(StatusCode::kCorrupt,
                      file_.where(demo) + ": attribute num_samples is " +
                          std::to_string(static_cast<long long>(**num_samples)) +
                          " but actions has " + std::to_string(steps) + " rows");
  auto actions = actions_d->read_all<float>();
  if (!actions.ok()) return actions.status();

  // state
  std::vector<float> state(static_cast<size_t>(steps * state_dim_));
  if (state_from_states_) {
    auto s = read_float_rows(file_, demo + "/states", steps, {state_dim_}, "simulator states");
    if (!s.ok()) return s.status();
    state = std::move(*s);
  } else {
    int64_t offset = 0;
    for (size_t i = 0; i < state_keys_.size(); ++i) {
      const int64_t k = state_key_dims_[i];
      auto d = file_.dataset(obs + "/" + state_keys_[i]);
      if (!d.ok()) return d.status();
      const bool flat = d->info().shape.size() == 1 && k == 1;
      PMP_RETURN_IF_ERROR(d->expect(
          {h5::Kind::kFloat}, flat ? std::vector<int64_t>{steps} : std::vector<int64_t>{steps, k},
          "a state key (" + std::to_string(k) + " values per step)"));
      auto v = d->read_all<float>();
      if (!v.ok()) return v.status();
      for (int64_t t = 0; t < steps; ++t)
        std::copy_n(v->begin() + t * k, k, state.begin() + t * state_dim_ + offset);
      offset += k;
    }
  }
  // Streams copied as stored.
  std::vector<std::vector<uint8_t>> plain(plain_.size());
  for (size_t i = 0; i < plain_.size(); ++i) {
    const auto& p = plain_[i];
    auto d = file_.dataset(demo + "/" + p.path);
    if (!d.ok()) return d.status();
    std::vector<int64_t> shape{steps};
    shape.insert(shape.end(), p.per_step.begin(), p.per_step.end());
    const auto dtype = dtype_for(d->info());
    if (!dtype || *dtype != p.dtype)
      return make_error(StatusCode::kCorrupt,
                        d->where() + ": expected " + std::string(formats::dtype_name(p.dtype)) +
                            " (as in the first demo), found " + d->info().dtype_name());
    PMP_RETURN_IF_ERROR(d->expect({d->info().kind}, shape, "one row per step"));
    plain[i].resize(static_cast<size_t>(steps * d->info().row_elements()) *
                    formats::dtype_size(p.dtype));
    PMP_RETURN_IF_ERROR(d->read_rows(0, steps, p.memory_type, plain[i].data(), plain[i].size()));
  }
  std::vector<float> rewards;
  if (has_rewards_) {
    auto r = read_float_rows(file_, demo + "/rewards", steps, {}, "rewards");
    if (!r.ok()) return r.status();
    rewards = std::move(*r);
  }
  std::vector<uint8_t> dones;
  if (has_dones_) {
    auto d = file_.dataset(demo + "/dones");
    if (!d.ok()) return d.status();
    PMP_RETURN_IF_ERROR(
        d->expect({h5::Kind::kBool, h5::Kind::kSignedInt, h5::Kind::kUnsignedInt, h5::Kind::kFloat},
                  {steps}, "done flags"));
    if (d->info().kind == h5::Kind::kBool) {
      auto v = d->read_all<uint8_t>();
      if (!v.ok()) return v.status();
      dones = std::move(*v);
    } else {
      auto v = d->read_all<double>();
      if (!v.ok()) return v.status();
      for (double x : *v) dones.push_back(x != 0 ? 1 : 0);
    }
  }
  // End-effector pose for hand-eye cameras.
  std::vector<float> eef_pos, eef_quat;
  if (needs_eef_pose_) {
    auto p = read_float_rows(file_, obs + "/robot0_eef_pos", steps, {3}, "end-effector positions");
    if (!p.ok()) return p.status();
    auto q =
        read_float_rows(file_, obs + "/robot0_eef_quat", steps, {4}, "end-effector quaternions");
    if (!q.ok()) return q.status();
    eef_pos = std::move(*p);
    eef_quat = std::move(*q);
  }

  // Cameras: check the image datasets and get parameters before writing anything.
  struct Open {
    std::optional<h5::Dataset> rgb, depth;
    std::vector<float> extrinsics;
  };
  std::vector<Open> open(cams_.size());
  std::optional<std::pair<double, double>> planes;
  bool any_depth = false;
  int64_t step_image_bytes = 1;
  for (size_t i = 0; i < cams_.size(); ++i) {
    const Camera& c = cams_[i];
    if (c.rgb) {
      auto d = file_.dataset(obs + "/" + c.name + "_image");
      if (!d.ok()) return d.status();
      PMP_RETURN_IF_ERROR(d->expect({h5::Kind::kUnsignedInt}, {steps, c.height, c.width, 3},
                                    "uint8 RGB images, one per step"));
      if (d->info().element_bytes != 1)
        return make_error(StatusCode::kCorrupt,
                          d->where() + ": expected uint8 images, found " + d->info().dtype_name());
      open[i].rgb = std::move(*d);
      step_image_bytes += c.height * c.width * 3;
    }
    if (c.depth) {
      auto d = file_.dataset(obs + "/" + c.name + "_depth");
      if (!d.ok()) return d.status();
      std::vector<int64_t> shape{steps, c.height, c.width};
      if (c.depth_has_channel) shape.push_back(1);
      PMP_RETURN_IF_ERROR(d->expect({h5::Kind::kFloat}, shape, "depth images, one per step"));
      open[i].depth = std::move(*d);
      any_depth = true;
      step_image_bytes += c.height * c.width * 8;
    }
    if (c.extrinsics) {
      auto e = read_extrinsics(demo, c, steps, eef_pos, eef_quat);
      if (!e.ok()) return e.status();
      open[i].extrinsics = std::move(*e);
    }
    if (c.params) {
      auto k =
          intrinsics_for(*c.params, c.name, static_cast<int>(c.width), static_cast<int>(c.height));
      if (!k.ok()) return make_error(k.status().code, file_.origin() + ": " + k.status().message);
      if (*k) out.set_camera(c.name, **k);
    }
  }
  const bool zbuffer = opt_.depth_units == RobomimicOptions::DepthUnits::kZBuffer;
  if (any_depth && zbuffer) {
    auto p = depth_planes(demo);
    if (!p.ok()) return p.status();
    planes = *p;
  }

  // Metadata and language.
  nlohmann::json meta = {
      {"source", "robomimic"}, {"file", file_.origin()}, {"demo", episode.key}, {"flip", flip_}};
  if (!dones.empty()) meta["success"] = dones.back() != 0;
  if (!rewards.empty()) meta["final_reward"] = rewards.back();
  if (planes) meta["depth_planes_m"] = {{"near", planes->first}, {"far", planes->second}};
  auto ep_meta = file_.string_attr(demo, "ep_meta");
  if (!ep_meta.ok()) return ep_meta.status();
  if (*ep_meta) {
    auto parsed = nlohmann::json::parse(**ep_meta, nullptr, false);
    if (parsed.is_discarded())
      return make_error(StatusCode::kCorrupt,
                        file_.where(demo) + " attribute 'ep_meta': not valid JSON");
    meta["ep_meta"] = parsed;
    if (parsed.is_object() && parsed.contains("lang") && parsed["lang"].is_string() &&
        !parsed["lang"].get<std::string>().empty()) {
      formats::LanguageSegment seg;
      seg.start = 0;
      seg.end = steps;
      seg.text = parsed["lang"].get<std::string>();
      if (env_args_.contains("env_name") && env_args_["env_name"].is_string())
        seg.task = env_args_["env_name"].get<std::string>();
      out.set_language({seg});
    }
  }
  out.set_metadata(std::move(meta));

  // Write in batches of steps so that memory stays bounded for large images.
  const int64_t batch =
      std::clamp<int64_t>(static_cast<int64_t>(kBatchBytes) / step_image_bytes, 1, steps);
  const auto timestamps = fixed_rate_timestamps(steps, rate_hz_);
  std::vector<uint8_t> rgb;
  std::vector<float> depth;
  std::vector<double> zbuf;
  for (int64_t t0 = 0; t0 < steps; t0 += batch) {
    const int64_t t1 = std::min(steps, t0 + batch), n = t1 - t0;
    for (size_t i = 0; i < cams_.size(); ++i) {
      const Camera& c = cams_[i];
      const auto pixels = static_cast<size_t>(c.height * c.width);
      if (open[i].rgb) {
        rgb.resize(static_cast<size_t>(n) * pixels * 3);
        PMP_RETURN_IF_ERROR(
            open[i].rgb->read_rows(t0, t1, H5T_NATIVE_UINT8, rgb.data(), rgb.size()));
        if (flip_) flip_rows(rgb.data(), n, c.height, static_cast<size_t>(c.width) * 3);
        PMP_RETURN_IF_ERROR(out.append("rgb/" + c.name, rgb.data(), rgb.size()));
      }
      if (open[i].depth) {
        depth.resize(static_cast<size_t>(n) * pixels);
        if (zbuffer) {
          zbuf.resize(depth.size());
          PMP_RETURN_IF_ERROR(open[i].depth->read_rows(t0, t1, H5T_NATIVE_DOUBLE, zbuf.data(),
                                                       zbuf.size() * sizeof(double)));
          for (size_t j = 0; j < zbuf.size(); ++j) {
            const double d = zbuf[j];
            if (!(d >= 0.0 && d <= 1.0))
              return make_error(
                  StatusCode::kCorrupt,
                  open[i].depth->where() + ": step " + std::to_string(t0 + int64_t(j / pixels)) +
                      " holds " + std::to_string(d) +
                      ", outside a normalised z-buffer's [0, 1]; if the depth is in metres "
                      "already, pass --depth-units meters");
            depth[j] =
                static_cast<float>(mujoco_zbuffer_to_metres(d, planes->first, planes->second));
          }
        } else {
          PMP_RETURN_IF_ERROR(open[i].depth->read_rows(t0, t1, H5T_NATIVE_FLOAT, depth.data(),
                                                       depth.size() * sizeof(float)));
        }
        if (flip_)
          flip_rows(reinterpret_cast<uint8_t*>(depth.data()), n, c.height,
                    static_cast<size_t>(c.width) * sizeof(float));
        PMP_RETURN_IF_ERROR(
            out.append("depth/" + c.name, depth.data(), depth.size() * sizeof(float)));
      }
      if (c.extrinsics)
        PMP_RETURN_IF_ERROR(out.append("extrinsics/" + c.name, open[i].extrinsics.data() + t0 * 16,
                                       static_cast<size_t>(n) * 16 * sizeof(float)));
    }
    PMP_RETURN_IF_ERROR(out.append("actions", actions->data() + t0 * action_dim_,
                                   static_cast<size_t>(n * action_dim_) * sizeof(float)));
    PMP_RETURN_IF_ERROR(out.append("state", state.data() + t0 * state_dim_,
                                   static_cast<size_t>(n * state_dim_) * sizeof(float)));
    for (size_t i = 0; i < plain_.size(); ++i) {
      const size_t row = plain[i].size() / static_cast<size_t>(steps);
      PMP_RETURN_IF_ERROR(out.append(plain_[i].name,
                                     plain[i].data() + static_cast<size_t>(t0) * row,
                                     static_cast<size_t>(n) * row));
    }
    if (has_rewards_)
      PMP_RETURN_IF_ERROR(
          out.append("rewards", rewards.data() + t0, static_cast<size_t>(n) * sizeof(float)));
    if (has_dones_)
      PMP_RETURN_IF_ERROR(out.append("dones", dones.data() + t0, static_cast<size_t>(n)));
    PMP_RETURN_IF_ERROR(
        out.append("timestamp", timestamps.data() + t0, static_cast<size_t>(n) * sizeof(int64_t)));
  }
  EpisodeReport report;
  report.frames = steps;
  return report;
}

}  // namespace

Result<std::unique_ptr<Source>> make_robomimic_source(const RobomimicOptions& options) {
  if (options.rate_hz && !(*options.rate_hz > 0 && std::isfinite(*options.rate_hz)))
    return make_error(StatusCode::kInvalidArgument,
                      "robomimic: the rate must be a positive number of Hz");
  if (options.extrinsics_convention != "opengl" && options.extrinsics_convention != "opencv")
    return make_error(StatusCode::kInvalidArgument,
                      "robomimic: extrinsics convention must be opengl or opencv, not '" +
                          options.extrinsics_convention + "'");
  for (const auto* v : {&options.znear, &options.zfar, &options.extent})
    if (*v && !(**v > 0 && std::isfinite(**v)))
      return make_error(StatusCode::kInvalidArgument,
                        "robomimic: --znear, --zfar and --extent must be positive");
  auto file = h5::File::open(options.file);
  if (!file.ok()) return file.status();
  return std::unique_ptr<Source>(new RobomimicSource(options, std::move(*file)));
}

}  // namespace pmp::ingest
