// In-process inference (inference.hpp, prepare.hpp): raw observation -> training's inputs ->
// DDIM -> denormalised chunk.
#include "pmp/evaluate/inference.hpp"

#include <ATen/CPUGeneratorImpl.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstring>
#include <mutex>

#include "pmp/core/time.hpp"
#include "pmp/evaluate/prepare.hpp"
#include "pmp/preprocess/pointmap.hpp"

namespace pmp::evaluate {
namespace {

using Clock = std::chrono::steady_clock;
using formats::DType;

[[noreturn]] void fail(const std::string& message) { throw ObservationError(message); }

// Checks `view` is `dtype` with `shape` (-1: any size in that dimension).
void expect(const ArrayView& view, DType dtype, const std::vector<int64_t>& shape,
            const std::string& what) {
  bool ok = view.dtype == dtype && view.shape.size() == shape.size();
  for (size_t i = 0; ok && i < shape.size(); ++i) ok = shape[i] < 0 || view.shape[i] == shape[i];
  if (!ok) {
    std::vector<int64_t> want = shape;
    std::string s = std::string(formats::dtype_name(dtype)) + " [";
    for (size_t i = 0; i < want.size(); ++i)
      s += (i ? "," : "") + (want[i] < 0 ? std::string("*") : std::to_string(want[i]));
    fail(what + ": expected " + s + "], got " + describe(view.dtype, view.shape));
  }
}

// A float32 or float64 array as float32 values into `out` (the reader turns float64 streams
// into float32 the same way).
void copy_floats(const ArrayView& v, float* out, const std::string& what) {
  const auto n = size_t(v.elements());
  if (v.dtype == DType::kFloat32) {
    std::memcpy(out, v.data, n * sizeof(float));
  } else if (v.dtype == DType::kFloat64) {
    const auto* d = static_cast<const double*>(v.data);
    for (size_t i = 0; i < n; ++i) out[i] = float(d[i]);
  } else {
    fail(what + ": expected float32 or float64, got " + describe(v.dtype, v.shape));
  }
}

void normalize(const train::LoadedPolicy& p, const std::string& key, torch::Tensor& t) {
  if (p.normalization.has(key))
    p.normalization.apply(key, {t.data_ptr<float>(), size_t(t.numel())});
}

// {1, shape...} float32 from a float array, normalised with `key`'s statistics.
torch::Tensor float_input(const train::LoadedPolicy& p, const std::string& key,
                          const ArrayView& v) {
  std::vector<int64_t> shape = {1};
  shape.insert(shape.end(), v.shape.begin(), v.shape.end());
  auto t = torch::empty(shape, torch::kFloat32);
  copy_floats(v, t.data_ptr<float>(), key);
  normalize(p, key, t);
  return t;
}

torch::Tensor pointmap_input(const train::LoadedPolicy& p, const PolicyMetadata::Camera& cam,
                             const CameraObservation& c, int64_t h, int64_t w) {
  const std::string key = "pointmap/" + cam.name;
  const std::string where = "camera '" + cam.name + "'";
  auto t = torch::empty({1, h, w, 3}, torch::kFloat32);
  if (!c.pointmap.empty()) {
    expect(c.pointmap, DType::kFloat32, {h, w, 3}, where + ": pointmap");
    std::memcpy(t.data_ptr<float>(), c.pointmap.data, c.pointmap.bytes());
  } else {
    if (c.depth.empty())
      fail(where + ": the policy reads pointmap/" + cam.name +
           ": send depth with K and camera_to_world, or a ready pointmap");
    if (c.depth.dtype != DType::kFloat32 && c.depth.dtype != DType::kUInt16)
      fail(where + ": depth: expected float32 (metres) or uint16, got " +
           describe(c.depth.dtype, c.depth.shape));
    expect(c.depth, c.depth.dtype, {h, w}, where + ": depth");
    if (!c.intrinsics) fail(where + ": depth needs intrinsics K to compute the point map");
    if (!c.camera_to_world) fail(where + ": depth needs camera_to_world to compute the point map");
    formats::Intrinsics k = *c.intrinsics;
    k.width = int(w);
    k.height = int(h);
    if (!(k.fx > 0) || !(k.fy > 0) || !std::isfinite(k.cx) || !std::isfinite(k.cy))
      fail(where + ": K needs fx > 0, fy > 0 and finite cx, cy");
    if (k.convention != "opencv" && k.convention != "opengl")
      fail(where + ": convention must be \"opencv\" or \"opengl\"");
    for (double v : *c.camera_to_world)
      if (!std::isfinite(v)) fail(where + ": camera_to_world is not finite");
    if (c.depth.dtype == DType::kUInt16 && !(c.depth_scale > 0 && std::isfinite(c.depth_scale)))
      fail(where + ": depth_scale must be > 0 for uint16 depth");
    // The reader's on-the-fly point maps (datasets/src/loader.cpp): same function, options.
    preprocess::UnprojectOptions o;
    o.min_depth = p.loader.min_depth;
    o.max_depth = p.loader.max_depth;
    o.depth_scale = c.depth.dtype == DType::kUInt16 ? c.depth_scale : 1.0f;
    thread_local std::vector<uint8_t> valid;
    valid.resize(size_t(h * w));
    Pose pose;
    std::copy(c.camera_to_world->begin(), c.camera_to_world->end(), pose.begin());
    if (c.depth.dtype == DType::kFloat32)
      preprocess::unproject_depth(static_cast<const float*>(c.depth.data), k, pose, o,
                                  t.data_ptr<float>(), valid.data());
    else
      preprocess::unproject_depth(static_cast<const uint16_t*>(c.depth.data), k, pose, o,
                                  t.data_ptr<float>(), valid.data());
  }
  normalize(p, key, t);
  return t;
}

torch::Tensor depth_input(const train::LoadedPolicy& p, const PolicyMetadata::Camera& cam,
                          const CameraObservation& c, int64_t h, int64_t w) {
  const std::string where = "camera '" + cam.name + "': depth";
  if (c.depth.empty()) fail("camera '" + cam.name + "': the policy reads depth/" + cam.name);
  auto t = torch::empty({1, h, w}, torch::kFloat32);
  float* out = t.data_ptr<float>();
  if (c.depth.dtype == DType::kUInt16) {
    expect(c.depth, DType::kUInt16, {h, w}, where);
    if (!(c.depth_scale > 0 && std::isfinite(c.depth_scale)))
      fail(where + ": depth_scale must be > 0 for uint16 depth");
    // As the reader converts uint16 depth streams: float(units) * depth_scale.
    const auto* d = static_cast<const uint16_t*>(c.depth.data);
    for (int64_t i = 0; i < h * w; ++i) out[i] = float(d[i]) * c.depth_scale;
  } else {
    expect(c.depth, DType::kFloat32, {h, w}, where);
    std::memcpy(out, c.depth.data, c.depth.bytes());
  }
  normalize(p, "depth/" + cam.name, t);
  return t;
}

int64_t cfg_object_state_dim(const train::LoadedPolicy& p) {
  return p.policy->config().object_state_dim;
}

// A policy trained on actions relative to the state (loader config relative_actions = N)
// predicts a[t + k] - s[t] in its first N dimensions: add the observed state back.
void add_state_back(const train::LoadedPolicy& p, const RawObservation& obs, ActionChunk& chunk) {
  const auto n = size_t(p.loader.relative_actions);
  if (n == 0) return;
  if (obs.state.empty() || size_t(obs.state.elements()) < n || size_t(chunk.action_dim) < n)
    throw ObservationError("state: the policy predicts its first " + std::to_string(n) +
                           " action values relative to the state, which needs at least " +
                           std::to_string(n) + " values");
  std::vector<float> state(size_t(obs.state.elements()));
  copy_floats(obs.state, state.data(), "state");
  for (int64_t t = 0; t < chunk.horizon; ++t)
    for (size_t d = 0; d < n; ++d) chunk.actions[size_t(t * chunk.action_dim) + d] += state[d];
}

}  // namespace

PolicyMetadata describe_policy(const train::LoadedPolicy& p, const RunnerOptions& options) {
  if (!p.policy) throw std::invalid_argument("describe_policy: the policy is not loaded");
  if (p.loader.history != 1)
    throw std::invalid_argument("the policy was trained with an observation history of " +
                                std::to_string(p.loader.history) + "; serving supports history 1");
  const auto& cfg = p.policy->config();
  const auto v = cfg.variant;
  PolicyMetadata m;
  if (train::uses_images(v)) {
    using train::Variant;
    for (const auto& c : cfg.cameras) {
      PolicyMetadata::Camera cam;
      cam.name = c.name;
      cam.height = c.height;
      cam.width = c.width;
      cam.rgb = v == Variant::kRgb || v == Variant::kPmp6ch || v == Variant::kPmpAdd ||
                v == Variant::kPmpCat || v == Variant::kPmpAttn;
      cam.pointmap = v == Variant::kPmpXyz || v == Variant::kPmp6ch || v == Variant::kPmpAdd ||
                     v == Variant::kPmpCat || v == Variant::kPmpAttn;
      cam.depth = v == Variant::kDepth;
      m.cameras.push_back(cam);
    }
  } else if (v == train::Variant::kPointPatch) {
    m.extra_keys = {"patches", "patch_centers"};
  } else if (train::is_point_variant(v)) {
    m.extra_keys = {"pointcloud"};
  }
  if (cfg.object_state_dim > 0) m.extra_keys.push_back("object_state");
  m.observation_keys = p.loader.observations;
  m.action_key = p.loader.action;
  m.action_dim = cfg.action_dim;
  m.horizon = cfg.horizon;
  m.state_dim = cfg.state_dim;
  // train/batch_adapter.hpp feeds the reader's "state" key as Observation::state.
  if (cfg.state_dim > 0) m.state_key = "state";
  m.language = train::to_string(cfg.language.source);
  m.language_dim = cfg.language.source == train::LanguageSource::kNone ? 0 : cfg.language.dim;
  if (cfg.language.source == train::LanguageSource::kVocabulary)
    m.vocabulary = cfg.language.vocabulary;
  m.min_depth = p.loader.min_depth;
  m.max_depth = p.loader.max_depth;
  m.sampling_steps = options.sampling_steps > 0 ? options.sampling_steps : cfg.edm.sampling_steps;
  m.variant = train::to_string(v);
  m.normalization = p.normalization.to_json();
  m.policy_config = train::policy_config_to_json(cfg);
  m.checkpoint.file = p.file.string();
  m.checkpoint.step = p.step;
  m.checkpoint.dataset = p.dataset;
  return m;
}

train::Observation prepare_observation(const train::LoadedPolicy& p, const PolicyMetadata& m,
                                       const RawObservation& obs, const RunnerOptions& options) {
  train::Observation o;
  for (const auto& cam : m.cameras) {
    const auto it = obs.cameras.find(cam.name);
    if (it == obs.cameras.end()) {
      std::string have;
      for (const auto& [name, c] : obs.cameras) have += (have.empty() ? "" : ", ") + name;
      fail("camera '" + cam.name +
           "' is missing (the request has: " + (have.empty() ? "no cameras" : have) + ")");
    }
    const CameraObservation& c = it->second;
    // The frame's size: the configured one, or (unchecked) whatever the first image has.
    int64_t h = cam.height, w = cam.width;
    if (!options.check_image_size) {
      const ArrayView& any = !c.rgb.empty() ? c.rgb : !c.depth.empty() ? c.depth : c.pointmap;
      if (any.shape.size() >= 2) {
        h = any.shape[0];
        w = any.shape[1];
      }
    }
    if (cam.rgb) {
      if (c.rgb.empty()) fail("camera '" + cam.name + "': the policy reads rgb/" + cam.name);
      expect(c.rgb, DType::kUInt8, {h, w, 3}, "camera '" + cam.name + "': rgb");
      auto t = torch::empty({1, h, w, 3}, torch::kUInt8);
      std::memcpy(t.data_ptr<uint8_t>(), c.rgb.data, c.rgb.bytes());
      o.rgb[cam.name] = t;
    }
    if (cam.pointmap) o.pointmap[cam.name] = pointmap_input(p, cam, c, h, w);
    if (cam.depth) o.depth[cam.name] = depth_input(p, cam, c, h, w);
  }
  for (const auto& key : m.extra_keys) {
    const auto it = obs.extra.find(key);
    if (it == obs.extra.end() || it->second.empty()) {
      if (key == "patch_centers") continue;  // optional: the patch means are used
      fail("the policy reads '" + key + "'; the request has no such array");
    }
    auto t = float_input(p, key, it->second);
    if (key == "object_state" && t.numel() != cfg_object_state_dim(p))
      fail("object_state: expected float32 [" + std::to_string(cfg_object_state_dim(p)) +
           "], got " + describe(it->second.dtype, it->second.shape));
    (key == "pointcloud"     ? o.point_cloud
     : key == "patches"      ? o.patches
     : key == "object_state" ? o.object_state
                             : o.patch_centers) = t;
  }
  if (m.state_dim > 0) {
    if (obs.state.empty())
      fail("state: the policy reads a state of " + std::to_string(m.state_dim) +
           " values; none was sent");
    if (obs.state.shape != std::vector<int64_t>{m.state_dim})
      fail("state: expected float32 [" + std::to_string(m.state_dim) + "], got " +
           describe(obs.state.dtype, obs.state.shape));
    o.state = float_input(p, m.state_key, obs.state);
  }
  const auto source = p.policy->config().language.source;
  if (source == train::LanguageSource::kStored) {
    if (obs.language_embedding.empty())
      fail("language_embedding: the policy reads a stored embedding of " +
           std::to_string(m.language_dim) + " values; none was sent");
    expect(obs.language_embedding, DType::kFloat32, {m.language_dim}, "language_embedding");
    auto t = torch::empty({1, m.language_dim}, torch::kFloat32);
    std::memcpy(t.data_ptr<float>(), obs.language_embedding.data, obs.language_embedding.bytes());
    o.lang_emb = t;
  } else if (source != train::LanguageSource::kNone) {
    if (obs.instruction.empty()) fail("instruction: the policy needs the instruction text");
    o.instructions = {obs.instruction};
    auto known = [&](const std::string& s) {
      return std::find(m.vocabulary.begin(), m.vocabulary.end(), s) != m.vocabulary.end();
    };
    if (source == train::LanguageSource::kVocabulary && !known(obs.instruction)) {
      if (!options.unknown_instruction_as_none || !known(""))
        fail("instruction: \"" + obs.instruction + "\" is not in the policy's vocabulary of " +
             std::to_string(m.vocabulary.size()) + " instructions (see the metadata)");
      o.instructions = {""};
    }
  }
  return o;
}

// ------------------------------------------------------------------------------ PolicyRunner

struct PolicyRunner::Impl {
  train::LoadedPolicy policy;
  RunnerOptions options;
  PolicyMetadata metadata;
  std::mutex model;  // the module's counters and text cache are not thread-safe
  std::atomic<uint64_t> unseeded{0};
  torch::Device device{torch::kCPU};
};

PolicyRunner::PolicyRunner(train::LoadedPolicy policy, RunnerOptions options)
    : impl_(std::make_unique<Impl>()) {
  impl_->metadata = describe_policy(policy, options);
  impl_->policy = std::move(policy);
  impl_->options = options;
  impl_->policy.policy->eval();
  const auto params = impl_->policy.policy->parameters();
  if (!params.empty()) impl_->device = params.front().device();
}

PolicyRunner::~PolicyRunner() = default;

const PolicyMetadata& PolicyRunner::metadata() const { return impl_->metadata; }
const train::LoadedPolicy& PolicyRunner::policy() const { return impl_->policy; }

ActionChunk PolicyRunner::act(const RawObservation& obs, std::optional<uint64_t> seed) {
  Impl& s = *impl_;
  const auto t0 = Clock::now();
  ActionChunk chunk;
  chunk.seed = seed ? *seed : s.options.seed + s.unseeded.fetch_add(1);
  chunk.checkpoint_step = s.policy.step;
  train::Observation o = prepare_observation(s.policy, s.metadata, obs, s.options);
  if (s.device != torch::kCPU) {
    for (auto* m : {&o.rgb, &o.pointmap, &o.depth})
      for (auto& [k, t] : *m) t = t.to(s.device);
    for (auto* t : {&o.point_cloud, &o.patches, &o.patch_centers, &o.state, &o.lang_emb})
      if (t->defined()) *t = t->to(s.device);
  }
  const auto t1 = Clock::now();
  torch::Tensor x;
  Clock::time_point t2;
  {
    std::lock_guard<std::mutex> lock(s.model);
    t2 = Clock::now();
    at::Generator gen;
    if (s.device == torch::kCPU) {
      gen = at::detail::createCPUGenerator(chunk.seed);
    } else {
      gen = at::globalContext().defaultGenerator(s.device).clone();
      gen.set_current_seed(chunk.seed);
    }
    try {
      // Encoded once: the chunk and the probe's estimate read the same tokens.
      torch::NoGradGuard no_grad;
      const auto cond = s.policy.policy->encode(o);
      if (s.options.samples > 1) {
        const auto wide = cond.repeat_interleave(s.options.samples, 0);  // {B N, T, d}
        x = s.policy.policy->sample_from_tokens(wide, s.options.sampling_steps, gen,
                                                s.options.temperature);
        x = x.view({cond.size(0), s.options.samples, x.size(1), x.size(2)});
        if (s.options.sample_reduce == RunnerOptions::SampleReduce::kMean) {
          x = x.mean(1);
        } else {  // per observation, the sample with the least summed squared distance
          const auto flat = x.flatten(2);                                           // {B, N, H A}
          const auto dist = (flat.unsqueeze(2) - flat.unsqueeze(1)).pow(2).sum(3);  // {B, N, N}
          const auto medoid = dist.sum(2).argmin(1);                                // {B}
          const auto rows = torch::arange(x.size(0));
          const int64_t k = std::clamp<int64_t>(s.options.medoid_neighbours, 1, x.size(1));
          // The medoid is its own nearest (distance 0), so it is always among the k.
          const auto near = std::get<1>(dist.index({rows, medoid}).topk(k, 1, false));  // {B, k}
          x = x.gather(1, near.view({x.size(0), k, 1, 1}).expand({-1, -1, x.size(2), x.size(3)}))
                  .mean(1);
        }
      } else {
        x = s.policy.policy->sample_from_tokens(cond, s.options.sampling_steps, gen,
                                                s.options.temperature);
      }
      if (const auto est = s.policy.policy->probe_from_tokens(cond); est.defined()) {
        const auto e = est.to(torch::kCPU, torch::kFloat32).contiguous();
        chunk.object_state_estimate.assign(e.data_ptr<float>(), e.data_ptr<float>() + e.numel());
        s.policy.normalization.invert("object_state", chunk.object_state_estimate);
      }
    } catch (const c10::Error& e) {
      // The policy's own input checks (TORCH_CHECK); prepare_observation catches the usual ones.
      throw ObservationError(e.what_without_backtrace());
    }
  }
  x = x.to(torch::kCPU, torch::kFloat32).contiguous();
  chunk.horizon = x.size(1);
  chunk.action_dim = x.size(2);
  chunk.actions.assign(x.data_ptr<float>(), x.data_ptr<float>() + x.numel());
  if (s.policy.normalization.has(s.metadata.action_key))
    s.policy.normalization.invert(s.metadata.action_key, chunk.actions);
  add_state_back(s.policy, obs, chunk);
  const auto t3 = Clock::now();
  chunk.timing.prepare_ms = ms_between(t0, t1);
  chunk.timing.queue_ms = ms_between(t1, t2);
  chunk.timing.model_ms = ms_between(t2, t3);
  return chunk;
}

}  // namespace pmp::evaluate
