// Closed-loop rollouts on the built-in suite: controllers, the episode loop, parallel suite
// evaluation, chains and rollout pictures.
#include "pmp/evaluate/rollout.hpp"

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <exception>
#include <limits>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <span>
#include <stdexcept>
#include <thread>

#include "pmp/core/time.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/plot/plot.hpp"
#include "pmp/preprocess/pointmap.hpp"

namespace pmp::evaluate {

namespace fs = std::filesystem;

namespace {

/// Uniform in [lo, hi), as float.
float uniform(pmp::Rng& rng, double lo, double hi) { return float(rng.uniform(lo, hi)); }

/// Runs body(worker, failed) on `threads` workers (worker 0 on the calling thread). The first
/// exception a worker throws sets `failed`, which bodies poll to stop early, and is rethrown
/// here once every worker has returned.
void run_workers(int threads, const std::function<void(int, const std::atomic<bool>&)>& body) {
  std::mutex mutex;
  std::atomic<bool> failed{false};
  std::exception_ptr error;
  auto worker = [&](int w) {
    try {
      body(w, failed);
    } catch (...) {
      std::lock_guard lock(mutex);
      if (!error) error = std::current_exception();
      failed = true;
    }
  };
  std::vector<std::thread> pool;
  for (int w = 1; w < threads; ++w) pool.emplace_back(worker, w);
  worker(0);
  for (auto& t : pool) t.join();
  if (error) std::rethrow_exception(error);
}

}  // namespace

// --- Controllers ---------------------------------------------------------------------------

PolicyController::PolicyController(ActionSource& source, int execute_steps,
                                   ChunkExecution execution)
    : source_(source), execute_steps_(execute_steps), execution_(execution) {}

void PolicyController::reset(uint64_t seed) {
  seed_ = seed;
  chunk_ = 0;
  step_ = 0;
  predictions_.clear();
}

bool PolicyController::needs_images() const { return !source_.metadata().cameras.empty(); }

PlannedChunk PolicyController::plan(const sim::Env& env, const sim::Observation& obs) {
  const RawObservation raw = to_raw_observation(obs, &source_.metadata());
  const uint64_t noise_seed = pmp::Rng(seed_ * 1000003ull + chunk_++).next();
  const Stopwatch act_time;
  const ActionChunk chunk = source_.act(raw, noise_seed);
  PlannedChunk out;
  out.act_ms = act_time.ms();
  out.model_ms = chunk.timing.model_ms;
  out.object_state_estimate = chunk.object_state_estimate;
  for (int64_t t = 0; t < chunk.horizon; ++t)
    out.predicted.emplace_back(chunk.at(t), chunk.at(t) + chunk.action_dim);
  if (chunk.action_dim != env.action_dim())
    throw std::runtime_error("policy returns " + std::to_string(chunk.action_dim) +
                             "-D actions, task '" + env.task().name + "' takes " +
                             std::to_string(env.action_dim()) + "-D actions");
  if (execution_.ensemble) {
    // One action per control step: the weighted mean over the predictions covering it.
    predictions_.push_back({step_, chunk.actions, chunk.horizon});
    std::erase_if(predictions_, [&](const Prediction& p) { return p.start + p.horizon <= step_; });
    const auto window = size_t(execution_.ensemble_window);
    if (window > 0 && predictions_.size() > window)
      predictions_.erase(predictions_.begin(), predictions_.end() - std::ptrdiff_t(window));
    std::vector<double> mean(size_t(chunk.action_dim), 0.0);
    double total = 0;
    const float* newest = chunk.at(0);
    for (size_t i = 0; i < predictions_.size(); ++i) {
      const Prediction& p = predictions_[i];
      const float* a = p.actions.data() + (step_ - p.start) * chunk.action_dim;
      double w = std::exp(-*execution_.ensemble * double(i));
      if (execution_.ensemble_tolerance > 0) {
        double d2 = 0;
        for (int64_t d = 0; d < chunk.action_dim; ++d) {
          const double diff = double(a[d]) - double(newest[d]);
          d2 += diff * diff;
        }
        const double tol = execution_.ensemble_tolerance;
        w *= std::exp(-d2 / (2 * tol * tol));
      }
      for (size_t d = 0; d < mean.size(); ++d) mean[d] += w * a[d];
      total += w;
    }
    out.actions.emplace_back(mean.size());
    for (size_t d = 0; d < mean.size(); ++d) out.actions[0][d] = float(mean[d] / total);
    ++step_;
  } else {
    const int64_t n =
        execute_steps_ > 0 ? std::min<int64_t>(execute_steps_, chunk.horizon) : chunk.horizon;
    for (int64_t t = 0; t < n; ++t)
      out.actions.emplace_back(chunk.at(t), chunk.at(t) + chunk.action_dim);
  }
  if (execution_.gripper_open > 0) {
    const float middle = 0.5f * (execution_.gripper_open + execution_.gripper_closed);
    for (auto& a : out.actions)
      a.back() = a.back() < middle ? execution_.gripper_closed : execution_.gripper_open;
  }
  return out;
}

void ExpertController::reset(uint64_t seed) {
  expert_ = std::make_unique<sim::Expert>(seed, noise_);
  rng_ = pmp::Rng(seed ^ 0x1E770Bull);
  steps_ = 0;
}

PlannedChunk ExpertController::plan(const sim::Env& env, const sim::Observation&) {
  if (!expert_) throw std::logic_error("ExpertController::plan before reset");
  PlannedChunk out;
  out.actions.push_back(expert_->act(env));
  if (joint_error_ > 0 && env.options().action_mode == sim::ActionMode::kJointPositions) {
    if (steps_++ % kJointErrorHold == 0) {
      offset_.resize(sim::kArmJoints);
      for (auto& o : offset_) o = float(rng_.normal(0.0, joint_error_));
    }
    for (int j = 0; j < sim::kArmJoints; ++j) out.actions[0][size_t(j)] += offset_[size_t(j)];
  }
  return out;
}

bool ExpertController::done() const { return expert_ && expert_->done(); }

PlannedChunk RandomController::plan(const sim::Env& env, const sim::Observation&) {
  std::vector<float> a(size_t(env.action_dim()));
  if (env.options().action_mode == sim::ActionMode::kJointPositions) {
    const std::vector<float> state = env.state();
    for (int j = 0; j < sim::kArmJoints; ++j)
      a[size_t(j)] = state[size_t(j)] + uniform(rng_, -0.25, 0.25);
    a[sim::kArmJoints] = uniform(rng_, 0, sim::kMaxGripperWidth);
  } else if (env.options().action_mode == sim::ActionMode::kEndEffectorPose) {
    // A random TCP position near the current one, pointing down with a random yaw.
    const auto tcp = env.tcp_pose();
    for (int j = 0; j < 3; ++j) a[size_t(j)] = float(tcp[size_t(j)]) + uniform(rng_, -0.05, 0.05);
    const float yaw = uniform(rng_, -3.14159, 3.14159);
    const float r[6] = {std::cos(yaw), std::sin(yaw), 0, std::sin(yaw), -std::cos(yaw), 0};
    std::copy(r, r + 6, a.begin() + 3);
    a[9] = uniform(rng_, 0, sim::kMaxGripperWidth);
  } else {
    for (int j = 0; j < 3; ++j) a[size_t(j)] = uniform(rng_, -0.02, 0.02);
    for (int j = 3; j < 6; ++j) a[size_t(j)] = uniform(rng_, -0.1, 0.1);
    a[6] = uniform(rng_, 0, sim::kMaxGripperWidth);
  }
  PlannedChunk out;
  out.actions.push_back(std::move(a));
  return out;
}

RawObservation to_raw_observation(const sim::Observation& obs, const PolicyMetadata* metadata) {
  RawObservation raw;
  auto add = [&](const sim::CameraView& cam) {
    CameraObservation c;
    c.rgb = ArrayView::of(cam.rgb.data(), {cam.height, cam.width, 3});
    if (!cam.depth.empty()) c.depth = ArrayView::of(cam.depth.data(), {cam.height, cam.width});
    formats::Intrinsics k;
    k.fx = cam.K[0], k.fy = cam.K[1], k.cx = cam.K[2], k.cy = cam.K[3];
    k.width = cam.width, k.height = cam.height;
    c.intrinsics = k;
    c.camera_to_world = cam.camera_to_world;
    raw.cameras[cam.name] = c;
  };
  if (metadata) {
    for (const auto& want : metadata->cameras) {
      auto it = std::find_if(obs.cameras.begin(), obs.cameras.end(),
                             [&](const sim::CameraView& c) { return c.name == want.name; });
      if (it == obs.cameras.end()) {
        std::string have;
        for (const auto& c : obs.cameras) have += (have.empty() ? "" : ", ") + c.name;
        throw ObservationError("camera '" + want.name + "': the policy reads it but task '" +
                               obs.task + "' renders only [" + have + "]");
      }
      add(*it);
    }
  } else {
    for (const auto& cam : obs.cameras) add(cam);
  }
  raw.state = ArrayView::of(obs.state.data(), {int64_t(obs.state.size())});
  if (!obs.object_state.empty())
    raw.extra["object_state"] =
        ArrayView::of(obs.object_state.data(), {int64_t(obs.object_state.size())});
  raw.instruction = obs.instruction;
  return raw;
}

// --- The episode loop ----------------------------------------------------------------------

Rollout run_rollout(sim::Env& env, Controller& controller, uint64_t seed,
                    const RolloutOptions& options) {
  const Stopwatch episode_time;
  env.reset(seed);
  controller.reset(seed);
  const int max_steps = options.max_steps > 0 ? options.max_steps : env.max_steps();
  const bool render = controller.needs_images() || options.record;
  const int stride = std::max(1, max_steps / std::max(1, options.record_columns - 1));
  Rollout r;
  r.outcome.task = env.task().name;
  r.outcome.seed = seed;
  // A perception module's error: one offset per episode and position value.
  std::array<float, sim::kObjectStateDim> object_state_offset{};
  if (options.object_state_error > 0) {
    pmp::Rng rng(seed ^ 0x0B1EC7E44ull);
    for (const int i : sim::kObjectStatePositionIndices)
      object_state_offset[size_t(i)] = float(options.object_state_error * rng.normal());
  }
  auto observe = [&] {
    sim::Observation obs = render ? env.observe() : sim::Observation{};
    if (!render) {
      obs.state = env.state();
      obs.object_state = env.object_state();
      obs.instruction = env.instruction();
      obs.task = env.task().name;
      obs.step = env.steps_taken();
    }
    for (size_t i = 0; i < obs.object_state.size() && i < object_state_offset.size(); ++i)
      obs.object_state[i] += object_state_offset[i];
    if (options.record) {
      std::vector<std::vector<uint8_t>> frame;
      for (const auto& cam : obs.cameras) frame.push_back(cam.rgb);
      r.rgb.push_back(std::move(frame));
      if (obs.step % stride == 0) r.strip.push_back(obs);
    }
    return obs;
  };
  bool success = false;
  // A movable object only: press_button's target is a button, the drawer tasks name none.
  std::string target = env.target_object();
  const auto movable = env.object_names();
  if (std::find(movable.begin(), movable.end(), target) == movable.end()) target.clear();
  auto track_target = [&] {
    if (target.empty()) return;
    const auto tcp = env.tcp_pose();
    const auto obj = env.object_pose(target);
    const double d = std::hypot(tcp[0] - obj[0], tcp[1] - obj[1], tcp[2] - obj[2]);
    if (r.outcome.target_distance_m < 0 || d < r.outcome.target_distance_m)
      r.outcome.target_distance_m = d;
  };
  track_target();
  std::vector<std::vector<float>> probe_errors;  // [value][plan]: |estimate - truth|
  sim::Observation obs = observe();
  while (env.steps_taken() < max_steps && !controller.done()) {
    PlannedChunk chunk = controller.plan(env, obs);
    if (chunk.actions.empty()) throw std::runtime_error("controller returned no actions");
    if (!chunk.object_state_estimate.empty()) {
      const auto truth = env.object_state();
      const size_t n = std::min(truth.size(), chunk.object_state_estimate.size());
      probe_errors.resize(n);
      for (size_t i = 0; i < n; ++i)
        probe_errors[i].push_back(std::abs(chunk.object_state_estimate[i] - truth[i]));
    }
    if (chunk.act_ms > 0) r.act_ms.push_back(chunk.act_ms);
    if (chunk.model_ms > 0) r.model_ms.push_back(chunk.model_ms);
    std::vector<std::array<double, 3>> plan_tcp;
    if (options.record)
      plan_tcp =
          env.commanded_tcp_positions(chunk.predicted.empty() ? chunk.actions : chunk.predicted);
    for (size_t i = 0; i < chunk.actions.size(); ++i) {  // open loop
      const auto& action = chunk.actions[i];
      if (options.record) {
        // Every control step, not only the planning ones: the first sees what the plan saw.
        RecordedStep rec{i == 0 ? obs : env.observe(), action, plan_tcp, i == 0, {}};
        const auto tcp = env.tcp_pose();
        rec.tcp = {tcp[0], tcp[1], tcp[2]};
        r.steps.push_back(std::move(rec));
      }
      env.step(action);
      track_target();
      success = env.success();
      if ((success && options.stop_on_success) || env.steps_taken() >= max_steps ||
          controller.done())
        break;
    }
    if (success && options.stop_on_success) break;
    obs = observe();
  }
  success = env.success();
  if (options.record && (r.strip.empty() || r.strip.back().step != env.steps_taken()))
    r.strip.push_back(env.observe());  // the final state
  r.outcome.success = success;
  r.outcome.steps = env.steps_taken();
  r.outcome.seconds = episode_time.seconds();
  for (auto& errors : probe_errors) {
    r.outcome.probe_abs_error_first.push_back(double(errors.front()));
    std::nth_element(errors.begin(), errors.begin() + std::ptrdiff_t(errors.size() / 2),
                     errors.end());
    r.outcome.probe_abs_error.push_back(double(errors[errors.size() / 2]));
  }
  return r;
}

void write_rollout_recording(const Rollout& rollout, formats::DatasetWriter& writer,
                             const std::string& key) {
  using formats::DType;
  using formats::StreamSpec;
  if (rollout.steps.empty()) return;
  const auto fail = [&](const Status& st) {
    if (!st.ok()) throw std::runtime_error("rollout recording '" + key + "': " + st.message);
  };
  const sim::Observation& first = rollout.steps.front().observation;
  const int64_t action_dim = int64_t(rollout.steps.front().action.size());
  // One declaration for every recording of a dataset, whatever each policy's chunk length.
  constexpr size_t plan_length = kRecordedPlanPoints;
  std::vector<StreamSpec> specs;
  auto declare = [&](std::string name, DType dtype, std::vector<int64_t> shape,
                     formats::Codec codec, nlohmann::json attrs = nlohmann::json::object()) {
    StreamSpec spec;
    spec.name = std::move(name);
    spec.dtype = dtype;
    spec.shape = std::move(shape);
    spec.codec = codec;
    spec.attrs = std::move(attrs);
    specs.push_back(spec);
  };
  for (const auto& cam : first.cameras) {
    declare("rgb/" + cam.name, DType::kUInt8, {cam.height, cam.width, 3}, formats::Codec::kLz4);
    declare("depth/" + cam.name, DType::kFloat32, {cam.height, cam.width}, formats::Codec::kZstd,
            {{"unit", "m"}});
    declare("extrinsics/" + cam.name, DType::kFloat32, {4, 4}, formats::Codec::kZstd);
  }
  declare("state", DType::kFloat32, {int64_t(first.state.size())}, formats::Codec::kZstd);
  declare("actions", DType::kFloat32, {action_dim}, formats::Codec::kZstd);
  declare("tcp", DType::kFloat32, {3}, formats::Codec::kZstd,
          {{"columns", {"x", "y", "z"}}, {"unit", "m"}});
  declare("plan_tcp", DType::kFloat32, {int64_t(plan_length), 3}, formats::Codec::kZstd,
          {{"unit", "m"}, {"frame", "world"}});
  declare("planned", DType::kUInt8, {}, formats::Codec::kZstd);
  std::vector<std::string> names;
  for (const auto& spec : specs) {
    fail(writer.declare_stream(spec));
    names.push_back(spec.name);
  }
  auto begun = writer.begin_episode(key, names);
  fail(begun.status());
  formats::EpisodeWriter& ep = **begun;
  for (const auto& step : rollout.steps) {
    const sim::Observation& obs = step.observation;
    for (const auto& cam : obs.cameras) {
      fail(ep.append("rgb/" + cam.name, cam.rgb.data(), cam.rgb.size()));
      fail(ep.append("depth/" + cam.name, cam.depth.data(), cam.depth.size() * sizeof(float)));
      std::array<float, 16> pose;
      for (size_t i = 0; i < 16; ++i) pose[i] = float(cam.camera_to_world[i]);
      fail(ep.append("extrinsics/" + cam.name, pose.data(), sizeof pose));
    }
    fail(ep.append("state", obs.state.data(), obs.state.size() * sizeof(float)));
    std::vector<float> action = step.action;
    action.resize(size_t(action_dim), std::numeric_limits<float>::quiet_NaN());
    fail(ep.append("actions", action.data(), action.size() * sizeof(float)));
    const std::array<float, 3> tcp = {float(step.tcp[0]), float(step.tcp[1]), float(step.tcp[2])};
    fail(ep.append("tcp", tcp.data(), sizeof tcp));
    std::vector<float> plan(plan_length * 3, std::numeric_limits<float>::quiet_NaN());
    for (size_t i = 0; i < std::min(step.plan_tcp.size(), plan_length); ++i)
      for (size_t k = 0; k < 3; ++k) plan[3 * i + k] = float(step.plan_tcp[i][k]);
    fail(ep.append("plan_tcp", plan.data(), plan.size() * sizeof(float)));
    const uint8_t planned = step.planned ? 1 : 0;
    fail(ep.append("planned", &planned, 1));
  }
  for (const auto& cam : first.cameras) {
    formats::Intrinsics k;
    k.fx = cam.K[0], k.fy = cam.K[1], k.cx = cam.K[2], k.cy = cam.K[3];
    k.width = cam.width, k.height = cam.height;
    ep.set_camera(cam.name, k);
  }
  const int64_t steps = int64_t(rollout.steps.size());
  ep.set_language({{0, steps, first.instruction, rollout.outcome.task, {}}});
  ep.set_metadata({{"source", "pmp eval"},
                   {"task", rollout.outcome.task},
                   {"seed", rollout.outcome.seed},
                   {"success", rollout.outcome.success},
                   {"steps", rollout.outcome.steps}});
  fail(ep.finish());
}

std::vector<std::string> write_rollout_media(const Rollout& rollout, const fs::path& dir,
                                             const std::string& stem) {
  std::vector<std::string> files;
  if (rollout.strip.empty()) return files;
  fs::create_directories(dir);
  const auto& cameras = rollout.strip.front().cameras;
  for (size_t c = 0; c < cameras.size(); ++c) {
    plot::ImageGrid grid;
    grid.title = rollout.outcome.task + " seed " + std::to_string(rollout.outcome.seed) + " (" +
                 (rollout.outcome.success ? "success" : "failure") + ", " +
                 std::to_string(rollout.outcome.steps) + " steps), camera " + cameras[c].name;
    grid.row_labels = {"rgb", "depth", "point map"};
    grid.rows.resize(3);
    grid.tile_height = std::max(96, cameras[c].height);
    for (const sim::Observation& obs : rollout.strip) {
      if (c >= obs.cameras.size()) continue;
      const sim::CameraView& cam = obs.cameras[c];
      grid.column_labels.push_back("t=" + std::to_string(obs.step));
      plot::Image rgb;
      rgb.width = cam.width, rgb.height = cam.height, rgb.rgb = cam.rgb;
      grid.rows[0].push_back(std::move(rgb));
      grid.rows[1].push_back(plot::depth_image(cam.depth, cam.width, cam.height));
      formats::Intrinsics k;
      k.fx = cam.K[0], k.fy = cam.K[1], k.cx = cam.K[2], k.cy = cam.K[3];
      k.width = cam.width, k.height = cam.height;
      std::vector<float> xyz(size_t(cam.width) * size_t(cam.height) * 3);
      std::vector<uint8_t> valid(size_t(cam.width) * size_t(cam.height));
      preprocess::unproject_depth(cam.depth.data(), k, cam.camera_to_world, {}, xyz.data(),
                                  valid.data());
      grid.rows[2].push_back(plot::pointmap_image(xyz, cam.width, cam.height));
    }
    const std::string png = stem + "_" + cameras[c].name + ".png";
    plot::write_image_grid(grid, dir / png);
    files.push_back(png);
    std::vector<plot::Image> frames;
    for (const auto& step : rollout.rgb) {
      if (c >= step.size()) continue;
      plot::Image f;
      f.width = cameras[c].width, f.height = cameras[c].height, f.rgb = step[c];
      frames.push_back(std::move(f));
    }
    if (!frames.empty()) {
      const std::string gif = stem + "_" + cameras[c].name + ".gif";
      plot::write_gif(frames, dir / gif, 1.0 / sim::kControlHz);
      files.push_back(gif);
    }
  }
  return files;
}

// --- Parallel suite evaluation -------------------------------------------------------------

const char* policy_kind_name(PolicyKind kind) {
  switch (kind) {
    case PolicyKind::kCheckpoint:
      return "checkpoint";
    case PolicyKind::kServer:
      return "server";
    case PolicyKind::kExpert:
      return "expert";
    case PolicyKind::kRandom:
      return "random";
  }
  return "unknown";
}

std::function<std::unique_ptr<Controller>(int)> make_controllers(
    const ControllerSpec& spec, std::function<ActionSource&(int)> source) {
  switch (spec.kind) {
    case PolicyKind::kExpert:
      return [spec](int) {
        return std::make_unique<ExpertController>(spec.expert_noise, spec.expert_joint_error_rad);
      };
    case PolicyKind::kRandom:
      return [](int) { return std::make_unique<RandomController>(); };
    case PolicyKind::kCheckpoint:
    case PolicyKind::kServer:
      break;
  }
  if (!source)
    throw std::invalid_argument(std::string("make_controllers: a ") + policy_kind_name(spec.kind) +
                                " policy needs an action source per rollout thread");
  return [spec, source = std::move(source)](int worker) {
    return std::make_unique<PolicyController>(source(worker), spec.execute_steps, spec.execution);
  };
}

void record_controller_settings(const ControllerSpec& spec, EvalSettings& settings) {
  if (spec.kind == PolicyKind::kExpert) {
    settings.expert_noise = spec.expert_noise;
    settings.joint_error_rad = spec.expert_joint_error_rad;
  }
  if (spec.kind != PolicyKind::kCheckpoint && spec.kind != PolicyKind::kServer) return;
  settings.execute = spec.execute_steps;
  if (const ChunkExecution& ex = spec.execution; ex.ensemble) {
    settings.ensemble = *ex.ensemble;
    settings.ensemble_window = ex.ensemble_window;
    settings.ensemble_tolerance = ex.ensemble_tolerance;
  }
  settings.binary_gripper = spec.execution.gripper_open > 0;
}

void fit_env_to_policy(const PolicyMetadata& policy, sim::EnvOptions& env) {
  env.action_mode = policy.action_key == sim::kPoseCommandStream ? sim::ActionMode::kEndEffectorPose
                                                                 : sim::ActionMode::kJointPositions;
  if (policy.cameras.empty()) return;
  env.width = policy.cameras[0].width;
  env.height = policy.cameras[0].height;
  for (const auto& c : policy.cameras)
    if (c.width != env.width || c.height != env.height)
      throw std::invalid_argument("policy " + policy.checkpoint.file +
                                  ": reads cameras of different sizes (" + c.name + " " +
                                  std::to_string(c.width) + "x" + std::to_string(c.height) +
                                  "); the built-in tasks render every camera at one size");
}

EvalResults evaluate_suite(const SuiteOptions& options,
                           const std::function<std::unique_ptr<Controller>(int)>& make_controller) {
  const Stopwatch suite_time;
  std::vector<std::string> tasks = options.tasks;
  if (tasks.empty())
    for (const auto& t : sim::tasks()) tasks.push_back(t.name);
  std::map<std::string, TaskMeta> meta;
  for (const auto& t : tasks) {
    const sim::TaskInfo& info = sim::task_info(t);  // throws listing the known names
    meta[t] = {sim::category_name(info.category), info.max_steps};
  }
  if (options.episodes < 0 || options.chains < 0 || options.chain_length < 1)
    throw std::invalid_argument("evaluate_suite: episodes, chains must be >= 0, chain length >= 1");

  // Jobs: every (task, episode), then every chain.
  struct Job {
    int task = -1;  // -1: a chain
    int index = 0;
  };
  std::vector<Job> jobs;
  for (int t = 0; t < int(tasks.size()); ++t)
    for (int e = 0; e < options.episodes; ++e) jobs.push_back({t, e});
  for (int c = 0; c < options.chains; ++c) jobs.push_back({-1, c});
  const int threads = std::max(
      1, std::min<int>(options.threads > 0 ? options.threads
                                           : int(std::max(1u, std::thread::hardware_concurrency())),
                       int(std::max<size_t>(jobs.size(), 1))));

  EvalResults results;
  std::vector<std::pair<size_t, EpisodeOutcome>> outcomes;  // (job index, outcome)
  std::vector<std::pair<size_t, ChainRecord>> chains;
  std::vector<std::pair<size_t, RolloutMedia>> media;
  std::vector<double> act_ms, model_ms;
  std::mutex mutex;
  std::atomic<size_t> next{0};
  size_t done = 0;
  std::string kind;
  // The recordings belong to this evaluation: an older run's are replaced, not mixed in.
  std::unique_ptr<formats::DatasetWriter> recordings;
  if (!options.recordings_dir.empty() && !options.media_dir.empty() && options.save_rollouts > 0) {
    std::error_code ec;
    fs::remove_all(options.recordings_dir, ec);
    formats::WriterOptions wo;
    wo.writer = "pmp eval";
    auto w = formats::DatasetWriter::open(options.recordings_dir, wo);
    if (!w.ok()) throw std::runtime_error(w.status().message);
    recordings = std::move(w).value();
  }

  run_workers(threads, [&](int w, const std::atomic<bool>& failed) {
    std::unique_ptr<Controller> controller = make_controller(w);
    {
      std::lock_guard lock(mutex);
      kind = controller->kind();
    }
    std::map<std::string, sim::Env> envs;  // one per task, built on first use
    auto env_for = [&](const std::string& task) -> sim::Env& {
      auto it = envs.find(task);
      if (it == envs.end()) it = envs.emplace(task, sim::Env(task, options.env)).first;
      return it->second;
    };
    for (size_t j; !failed && (j = next.fetch_add(1)) < jobs.size();) {
      const Job job = jobs[j];
      std::vector<double> job_act, job_model;
      if (job.task >= 0) {
        const std::string& task = tasks[size_t(job.task)];
        RolloutOptions ro = options.rollout;
        ro.record = !options.media_dir.empty() && job.index < options.save_rollouts;
        const uint64_t seed = options.seed + uint64_t(job.index);
        Rollout r = run_rollout(env_for(task), *controller, seed, ro);
        std::vector<std::string> files;
        if (ro.record)
          for (const auto& f :
               write_rollout_media(r, options.media_dir, task + "_" + std::to_string(seed)))
            files.push_back(options.media_prefix + "/" + f);
        std::lock_guard lock(mutex);
        if (ro.record && recordings)
          write_rollout_recording(r, *recordings, task + "_" + std::to_string(seed));
        outcomes.emplace_back(j, r.outcome);
        act_ms.insert(act_ms.end(), r.act_ms.begin(), r.act_ms.end());
        model_ms.insert(model_ms.end(), r.model_ms.begin(), r.model_ms.end());
        if (!files.empty())
          media.emplace_back(j, RolloutMedia{task, seed, r.outcome.success, files});
      } else {
        ChainRecord chain;
        pmp::Rng rng(options.seed ^ (0xC4A1Dull << 20) ^ uint64_t(job.index));
        chain.seed = options.seed + uint64_t(job.index);
        for (int k = 0; k < options.chain_length; ++k)
          chain.tasks.push_back(tasks[rng.next() % tasks.size()]);
        std::vector<double> a, m;
        for (int k = 0; k < options.chain_length; ++k) {
          const uint64_t seed = chain.seed * 16 + uint64_t(k);
          Rollout r =
              run_rollout(env_for(chain.tasks[size_t(k)]), *controller, seed, options.rollout);
          a.insert(a.end(), r.act_ms.begin(), r.act_ms.end());
          m.insert(m.end(), r.model_ms.begin(), r.model_ms.end());
          chain.outcomes.push_back(r.outcome.success);
          if (!r.outcome.success) break;
        }
        std::lock_guard lock(mutex);
        chains.emplace_back(j, std::move(chain));
        act_ms.insert(act_ms.end(), a.begin(), a.end());
        model_ms.insert(model_ms.end(), m.begin(), m.end());
      }
      std::lock_guard lock(mutex);
      ++done;
      if (options.progress) options.progress(done, jobs.size());
    }
  });

  // Job order, not completion order: results do not depend on the thread count.
  std::sort(outcomes.begin(), outcomes.end(), [](auto& a, auto& b) { return a.first < b.first; });
  std::sort(chains.begin(), chains.end(), [](auto& a, auto& b) { return a.first < b.first; });
  std::sort(media.begin(), media.end(), [](auto& a, auto& b) { return a.first < b.first; });
  for (auto& [j, o] : outcomes) results.episodes.push_back(std::move(o));
  for (auto& [j, c] : chains) results.chains.push_back(std::move(c));
  for (auto& [j, m] : media) results.rollouts.push_back(std::move(m));
  if (recordings) {
    const Status closed = recordings->close();
    if (!closed.ok()) throw std::runtime_error(closed.message);
  }
  results.policy = kind;
  results.act_ms = distribution(act_ms);
  results.model_ms = distribution(model_ms);
  EvalSettings& settings = results.settings;
  settings.tasks = tasks;
  settings.episodes = options.episodes;
  settings.seed = options.seed;
  settings.threads = threads;
  settings.image_width = options.env.width;
  settings.image_height = options.env.height;
  settings.stop_on_success = options.rollout.stop_on_success;
  settings.chains = options.chains;
  settings.chain_length = options.chain_length;
  finalize(results, tasks, meta);
  results.elapsed_s = suite_time.seconds();
  return results;
}

// --- Teacher forcing -------------------------------------------------------------------------

namespace {

/// One teacher-forced episode's record.
struct TeacherEpisode {
  std::vector<ActionChunk> chunks;         ///< one per control step
  std::vector<std::vector<float>> labels;  ///< the expert's action at each step
  bool success = false;
};

TeacherEpisode run_teacher_episode(sim::Env& env, ActionSource& source, uint64_t seed,
                                   const TeacherForcedOptions& options) {
  env.reset(seed);
  sim::Expert expert(seed, options.noise);
  const PolicyMetadata& meta = source.metadata();
  const bool images = !meta.cameras.empty();
  TeacherEpisode ep;
  pmp::Rng noise_seeds(seed * 1000003ull);
  while (env.steps_taken() < env.max_steps()) {
    sim::Observation obs;
    if (images) {
      obs = env.observe();
    } else {
      obs.state = env.state();
      obs.object_state = env.object_state();
      obs.instruction = env.instruction();
      obs.task = env.task().name;
    }
    const ActionChunk chunk = source.act(to_raw_observation(obs, &meta), noise_seeds.next());
    if (chunk.action_dim != env.action_dim())
      throw std::runtime_error("policy returns " + std::to_string(chunk.action_dim) +
                               "-D actions, task '" + env.task().name + "' takes " +
                               std::to_string(env.action_dim()) + "-D actions");
    std::vector<float> label = expert.act(env);
    const bool policy_drives = options.driver == TeacherDriver::kPolicy;
    env.step(policy_drives ? std::span<const float>(chunk.at(0), size_t(chunk.action_dim))
                           : std::span<const float>(label));
    ep.chunks.push_back(chunk);
    ep.labels.push_back(std::move(label));
    if (policy_drives ? env.success() : expert.done()) break;
  }
  ep.success = env.success();
  return ep;
}

struct TeacherSums {
  std::optional<ChunkErrors> chunks;
  std::vector<double> step_sq, step_n;
  int64_t episodes = 0, successes = 0;

  void add(const TeacherEpisode& ep) {
    if (ep.chunks.empty()) return;
    const int64_t H = ep.chunks[0].horizon, A = ep.chunks[0].action_dim;
    if (!chunks) chunks.emplace(H, A);
    ++episodes;
    successes += ep.success;
    const int64_t n = int64_t(ep.labels.size());
    std::vector<float> truth(size_t(H * A));
    std::unique_ptr<bool[]> keep(new bool[size_t(H)]);
    for (int64_t t = 0; t < n; ++t) {
      for (int64_t k = 0; k < H; ++k) {
        const int64_t at = std::min(t + k, n - 1);  // past the end: padded, as the reader pads
        std::copy(ep.labels[size_t(at)].begin(), ep.labels[size_t(at)].end(),
                  truth.begin() + k * A);
        keep[size_t(k)] = t + k < n;
      }
      chunks->add(ep.chunks[size_t(t)].actions.data(), truth.data(), keep.get());
      if (step_sq.size() <= size_t(t)) {
        step_sq.resize(size_t(t) + 1, 0);
        step_n.resize(size_t(t) + 1, 0);
      }
      double sq = 0;
      for (int64_t d = 0; d < A; ++d) {
        const double e =
            double(ep.chunks[size_t(t)].at(0)[d]) - double(ep.labels[size_t(t)][size_t(d)]);
        sq += e * e;
      }
      step_sq[size_t(t)] += sq;
      step_n[size_t(t)] += 1;
    }
  }

  nlohmann::json to_json(bool with_success) const {
    nlohmann::json j = chunks ? evaluate::to_json(chunks->summary()) : nlohmann::json::object();
    nlohmann::json steps = nlohmann::json::array();
    for (size_t t = 0; t < step_sq.size(); ++t) steps.push_back(std::sqrt(step_sq[t] / step_n[t]));
    j["rms_per_step"] = steps;
    j["episodes"] = episodes;
    if (with_success) j["success_rate"] = episodes > 0 ? double(successes) / double(episodes) : 0.0;
    return j;
  }
};

}  // namespace

nlohmann::json teacher_forced_suite(const TeacherForcedOptions& options,
                                    const std::function<ActionSource&(int)>& source) {
  std::vector<std::string> tasks = options.tasks;
  if (tasks.empty())
    for (const auto& t : sim::tasks()) tasks.push_back(t.name);
  for (const auto& t : tasks) (void)sim::task_info(t);  // throws listing the known names
  if (options.episodes < 1) throw std::invalid_argument("teacher forcing: episodes must be >= 1");
  std::vector<std::pair<int, int>> jobs;
  for (int t = 0; t < int(tasks.size()); ++t)
    for (int e = 0; e < options.episodes; ++e) jobs.emplace_back(t, e);
  const int threads = std::max(
      1, std::min<int>(options.threads > 0 ? options.threads
                                           : int(std::max(1u, std::thread::hardware_concurrency())),
                       int(jobs.size())));
  std::vector<std::optional<TeacherEpisode>> records(jobs.size());
  std::mutex mutex;
  std::atomic<size_t> next{0};
  size_t done = 0;
  run_workers(threads, [&](int w, const std::atomic<bool>& failed) {
    ActionSource& src = source(w);
    std::map<std::string, sim::Env> envs;
    for (size_t j; !failed && (j = next.fetch_add(1)) < jobs.size();) {
      const std::string& task = tasks[size_t(jobs[j].first)];
      auto it = envs.find(task);
      if (it == envs.end()) it = envs.emplace(task, sim::Env(task, options.env)).first;
      TeacherEpisode ep =
          run_teacher_episode(it->second, src, options.seed + uint64_t(jobs[j].second), options);
      std::lock_guard lock(mutex);
      records[j] = std::move(ep);
      ++done;
      if (options.progress) options.progress(done, jobs.size());
    }
  });

  // Summed in job order, so the figures do not depend on the thread count.
  const bool policy = options.driver == TeacherDriver::kPolicy;
  TeacherSums all;
  std::map<std::string, TeacherSums> per_task;
  for (size_t j = 0; j < jobs.size(); ++j) {
    all.add(*records[j]);
    per_task[tasks[size_t(jobs[j].first)]].add(*records[j]);
  }
  nlohmann::json out = {{"driver", policy ? "policy" : "expert"},
                        {"episodes", options.episodes},
                        {"seed", options.seed},
                        {"all", all.to_json(policy)}};
  for (const auto& t : tasks) out["tasks"][t] = per_task[t].to_json(policy);
  return out;
}

}  // namespace pmp::evaluate
