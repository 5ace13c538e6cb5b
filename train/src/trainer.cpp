// The trainer (trainer.hpp) and the batch adapter (batch_adapter.hpp): one torch TU.
#include "pmp/train/trainer.hpp"

#include <ATen/CPUGeneratorImpl.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <sstream>
#include <stdexcept>
#include <thread>

#include "pmp/core/file.hpp"
#include "pmp/core/random.hpp"
#include "pmp/core/time.hpp"
#include "pmp/datasets/loader.hpp"
#include "pmp/plot/plot.hpp"
#include "pmp/train/batch_adapter.hpp"
#include "pmp/train/checkpoint.hpp"
#include "pmp/train/distributed.hpp"
#include "pmp/train/held_out.hpp"
#include "pmp/train/run_config.hpp"
#include "pmp/train/runtime.hpp"

namespace pmp::train {

// --------------------------------------------------------------------------- batch adapter

torch::ScalarType torch_dtype(formats::DType dtype) {
  switch (dtype) {
    case formats::DType::kUInt8:
      return torch::kUInt8;
    case formats::DType::kInt16:
      return torch::kInt16;
    case formats::DType::kInt32:
      return torch::kInt32;
    case formats::DType::kInt64:
      return torch::kInt64;
    case formats::DType::kFloat16:
      return torch::kFloat16;
    case formats::DType::kFloat32:
      return torch::kFloat32;
    case formats::DType::kFloat64:
      return torch::kFloat64;
    default:
      throw std::invalid_argument("uint16 tensors have no torch dtype (the reader converts depth)");
  }
}

torch::Tensor wrap_tensor(const datasets::Tensor& t, std::shared_ptr<void> storage) {
  if (t.elements() == 0) return torch::empty(t.shape, torch::TensorOptions(torch_dtype(t.dtype)));
  auto* holder = new std::shared_ptr<void>(std::move(storage));
  return torch::from_blob(
      t.data, t.shape, [holder](void*) { delete holder; },
      torch::TensorOptions().dtype(torch_dtype(t.dtype)));
}

Observation to_observation(const datasets::Batch& batch, torch::Device device) {
  Observation o;
  const auto put = [&](const datasets::Tensor& t) {
    auto x = wrap_tensor(t, batch.storage);
    return device.is_cpu() ? x : x.to(device, /*non_blocking=*/false);
  };
  for (const auto& [key, t] : batch.tensors) {
    const auto slash = key.find('/');
    const std::string kind = key.substr(0, slash);
    const std::string cam = slash == std::string::npos ? "" : key.substr(slash + 1);
    if (kind == "rgb" && !cam.empty())
      o.rgb[cam] = put(t);
    else if (kind == "pointmap" && !cam.empty())
      o.pointmap[cam] = put(t);
    else if (kind == "depth" && !cam.empty())
      o.depth[cam] = put(t);
    else if (key == "state")
      o.state = put(t);
    else if (key == "object_state")
      o.object_state = put(t);
    else if (key == "pointcloud")
      o.point_cloud = put(t);
    else if (key == "patches")
      o.patches = put(t);
    else if (key == "patch_centers")
      o.patch_centers = put(t);
    else if (key == "language_embedding")
      o.lang_emb = put(t);
  }
  o.instructions = batch.text;
  return o;
}

Batch to_train_batch(const datasets::Batch& batch, torch::Device device,
                     const std::string& action_key) {
  Batch b;
  b.observation = to_observation(batch, device);
  if (const auto it = batch.tensors.find(action_key); it != batch.tensors.end()) {
    b.actions = wrap_tensor(it->second, batch.storage);
    if (!device.is_cpu()) b.actions = b.actions.to(device);
  }
  if (const auto it = batch.tensors.find(action_key + "_is_pad"); it != batch.tensors.end())
    b.actions_is_pad = wrap_tensor(it->second, batch.storage).to(device, torch::kBool);
  return b;
}

// ------------------------------------------------------------------------------ metrics

nlohmann::json StepMetrics::to_json() const {
  nlohmann::json j = {{"step", step},           {"epoch", epoch},
                      {"loss", loss},           {"lr", lr},
                      {"grad_norm", grad_norm}, {"samples_per_s", samples_per_s},
                      {"data_wait", data_wait}, {"step_s", step_s}};
  if (std::isfinite(probe_mse)) j["probe_mse"] = probe_mse;
  if (validated) {
    j["val_loss"] = val_loss;
    j["val_action_mse"] = val_action_mse;
    if (!val_probe_rms.empty()) {
      j["val_probe_mse"] = val_probe_mse;
      j["val_probe_rms"] = val_probe_rms;
    }
  }
  return j;
}

nlohmann::json TrainResult::to_json() const {
  return {{"step", step},
          {"interrupted", interrupted},
          {"checkpoint", checkpoint.string()},
          {"loss", loss},
          {"samples_per_s", samples_per_s},
          {"steps_per_s", steps_per_s},
          {"data_wait", data_wait},
          {"world_size", world_size}};
}

namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// σ {B} and ε {B, H, A} of a batch, each sample's from its own generator keyed by (seed,
// epoch, sample index), so they are the same whatever the batching, ranks or resume point.
std::pair<torch::Tensor, torch::Tensor> keyed_noise(const PolicyConfig& config, uint64_t seed,
                                                    int64_t epoch,
                                                    const std::vector<int64_t>& samples) {
  std::vector<torch::Tensor> sigmas, noises;
  for (const int64_t s : samples) {
    auto gen = at::make_generator<at::CPUGeneratorImpl>(splitmix64(
        seed ^ splitmix64(uint64_t(epoch) * 0x100000001b3ull ^ splitmix64(uint64_t(s)))));
    sigmas.push_back(sample_training_sigma(1, config.edm, gen));
    noises.push_back(torch::randn({config.horizon, config.action_dim}, gen));
  }
  return {torch::cat(sigmas), torch::stack(noises)};
}

// Parameters without weight decay: biases, norm scales and shifts (every tensor whose elements
// all lie along its last axis), learned tokens and positional tables ({1, n, d}) and the
// tables of embedding modules.
bool decays(const std::string& name, const torch::Tensor& p,
            const std::vector<std::string>& embedding_prefixes) {
  if (p.numel() == p.size(-1)) return false;
  if (p.dim() >= 3 && p.size(0) == 1) return false;  // learned tokens {1, n, d}
  if (name.size() >= 9 && name.compare(name.size() - 9, 9, "positions") == 0) return false;
  for (const auto& e : embedding_prefixes)
    if (name.rfind(e, 0) == 0) return false;
  return true;
}

std::unique_ptr<torch::optim::AdamW> make_optimizer(Policy& model, const OptimConfig& o) {
  std::vector<std::string> embeddings;
  for (const auto& m : model->named_modules())
    if (dynamic_cast<const torch::nn::EmbeddingImpl*>(m.value().get()))
      embeddings.push_back(m.key() + ".");
  std::vector<torch::Tensor> decay, no_decay;
  for (const auto& p : model->named_parameters()) {
    if (!p.value().requires_grad()) continue;
    (decays(p.key(), p.value(), embeddings) ? decay : no_decay).push_back(p.value());
  }
  const auto options = [&](double wd) {
    auto x = std::make_unique<torch::optim::AdamWOptions>(o.lr);
    x->betas({o.beta1, o.beta2}).eps(o.eps).weight_decay(wd);
    return x;
  };
  std::vector<torch::optim::OptimizerParamGroup> groups;
  groups.emplace_back(decay, options(o.weight_decay));
  groups.emplace_back(no_decay, options(0.0));
  return std::make_unique<torch::optim::AdamW>(
      groups, torch::optim::AdamWOptions(o.lr).betas({o.beta1, o.beta2}));
}

// probe.points: the fixed affine from a point's coordinates as the loader hands the point
// maps to the policy (workspace box or metres) to the normalised object state, per coordinate
// the probe reads off the object points (probe.point_scale, point_offset). Both
// normalisations are affine per axis, so two points give it.
void set_probe_point_affine(PolicyConfig& p, const formats::Dataset& ds,
                            const datasets::LoaderConfig& loader) {
  const auto coordinates = probe_point_coordinates(p.probe);
  if (coordinates.empty()) return;
  const auto norm = datasets::Normalization::for_reader(ds, loader);
  if (!norm.ok()) throw std::invalid_argument(norm.status().message);
  const std::string pointmap = "pointmap/" + p.cameras.at(0).name;
  p.probe.point_scale.clear();
  p.probe.point_offset.clear();
  for (const auto& c : coordinates) {
    std::array<double, 2> out{};
    for (int v = 0; v < 2; ++v) {
      std::array<float, 3> point{0, 0, 0};
      point[size_t(c.axis)] = float(v);
      norm->invert(pointmap, point);  // -> world metres
      std::vector<float> state(size_t(p.probe.dim), 0.0f);
      state[size_t(c.index)] = point[size_t(c.axis)];
      norm->apply("object_state", state);
      out[size_t(v)] = state[size_t(c.index)];
    }
    p.probe.point_scale.push_back(out[1] - out[0]);
    p.probe.point_offset.push_back(out[0]);
  }
}

// Copies every parameter and buffer of `from` into `to` (same configuration).
void copy_weights(Policy& from, Policy& to) {
  torch::NoGradGuard no_grad;
  auto src = from->parameters(), dst = to->parameters();
  for (size_t i = 0; i < src.size(); ++i) dst[i].copy_(src[i]);
  auto bs = from->buffers(), bd = to->buffers();
  for (size_t i = 0; i < bs.size(); ++i) bd[i].copy_(bs[i]);
}

// Rows of metrics.jsonl / metrics.csv, and the loss curve drawn from them.
class MetricsLog {
 public:
  static constexpr const char* kColumns[] = {
      "step",      "epoch",          "loss",      "lr",
      "grad_norm", "samples_per_s",  "data_wait", "step_s",
      "val_loss",  "val_action_mse", "probe_mse", "val_probe_mse"};

  // Opens the files; on resume keeps the rows of steps <= `keep_through` (a killed run may
  // have logged steps after its last checkpoint) and drops the rest.
  MetricsLog(const fs::path& dir, bool resume, int64_t keep_through) : dir_(dir) {
    std::vector<json> rows;
    if (resume) {
      std::ifstream in(dir / "metrics.jsonl");
      std::string line;
      while (std::getline(in, line)) {
        try {
          json r = json::parse(line);
          if (r.value("step", int64_t(0)) <= keep_through) rows.push_back(std::move(r));
        } catch (const json::exception&) {
          break;  // a line cut by the kill
        }
      }
    }
    std::string jl, csv = header() + "\n";
    for (const auto& r : rows) {
      jl += r.dump() + "\n";
      csv += csv_row(r) + "\n";
      remember(r);
    }
    pmp::write_file_atomic_or_throw(dir / "metrics.jsonl", jl);
    pmp::write_file_atomic_or_throw(dir / "metrics.csv", csv);
    jsonl_ = std::fopen((dir / "metrics.jsonl").c_str(), "a");
    csv_ = std::fopen((dir / "metrics.csv").c_str(), "a");
    if (!jsonl_ || !csv_)
      throw std::runtime_error("cannot append to " + (dir / "metrics.*").string());
  }
  ~MetricsLog() {
    if (jsonl_) std::fclose(jsonl_);
    if (csv_) std::fclose(csv_);
  }

  void append(const StepMetrics& m) {
    const json r = m.to_json();
    std::fprintf(jsonl_, "%s\n", r.dump().c_str());
    std::fprintf(csv_, "%s\n", csv_row(r).c_str());
    std::fflush(jsonl_);
    std::fflush(csv_);
    remember(r);
  }

  // RUN_DIR/loss.png: training loss per step, its running mean, and the validation loss.
  void plot(const std::string& title) const {
    if (steps_.empty()) return;
    plot::LineChart chart;
    chart.title = title;
    chart.x_label = "step";
    chart.y_label = "denoising loss";
    chart.log_y = true;
    plot::Series raw{"train loss", steps_, loss_}, smooth{"train loss (mean of 20)", {}, {}};
    double sum = 0;
    for (size_t i = 0; i < loss_.size(); ++i) {
      sum += loss_[i];
      if (i >= 20) sum -= loss_[i - 20];
      smooth.x.push_back(steps_[i]);
      smooth.y.push_back(sum / double(std::min<size_t>(i + 1, 20)));
    }
    chart.series = {raw, smooth};
    if (!val_steps_.empty()) chart.series.push_back({"validation loss (EMA)", val_steps_, val_});
    for (const auto& s : chart.series)
      for (const double y : s.y)
        if (std::isfinite(y) && y <= 0) chart.log_y = false;
    plot::write_line_chart(chart, dir_ / "loss.png");
  }

 private:
  static std::string header() {
    std::string h;
    for (const char* c : kColumns) h += std::string(h.empty() ? "" : ",") + c;
    return h;
  }
  static std::string csv_row(const json& r) {
    std::string s;
    bool first = true;
    for (const char* c : kColumns) {
      if (!first) s += ",";
      first = false;
      if (r.contains(c)) s += r[c].dump();
    }
    return s;
  }
  void remember(const json& r) {
    const double step = r.value("step", 0.0);
    steps_.push_back(step);
    loss_.push_back(r.value("loss", std::numeric_limits<double>::quiet_NaN()));
    if (r.contains("val_loss")) {
      val_steps_.push_back(step);
      val_.push_back(r["val_loss"].get<double>());
    }
  }

  fs::path dir_;
  FILE* jsonl_ = nullptr;
  FILE* csv_ = nullptr;
  std::vector<double> steps_, loss_, val_steps_, val_;
};

torch::Device pick_device(const std::string& name, const DistEnv& env) {
  if (name == "cpu") return torch::kCPU;
  if (name.rfind("cuda", 0) == 0) {
    if (!torch::cuda::is_available())
      throw std::invalid_argument("--device " + name +
                                  ": this LibTorch has no CUDA or no GPU is visible");
    if (name == "cuda") return torch::Device(torch::kCUDA, int8_t(env.local_rank));
    try {
      return torch::Device(name);
    } catch (const c10::Error&) {
    }
  }
  throw std::invalid_argument("--device " + name + ": expected cpu, cuda or cuda:<index>");
}

std::shared_ptr<formats::Dataset> open_dataset(const fs::path& path) {
  formats::OpenOptions o;
  o.cache_bytes = 0;  // the loader has its own cache
  auto ds = formats::Dataset::open(path, o);
  if (!ds.ok()) throw std::invalid_argument(ds.status().message);
  return std::move(ds).value();
}

std::unique_ptr<datasets::Loader> open_loader(std::shared_ptr<formats::Dataset> ds,
                                              const datasets::LoaderConfig& config,
                                              std::optional<datasets::Position> start) {
  auto l = datasets::Loader::create(std::move(ds), config, start);
  if (!l.ok()) throw std::invalid_argument(l.status().message);
  return std::move(l).value();
}

// The resolved configuration tree: the run configuration with the full reader configuration
// as its "loader" section (minus the fields the trainer sets per rank and split).
json resolved_tree(const RunConfig& config, const datasets::LoaderConfig& loader) {
  json tree = config.to_json();
  json l = loader.to_json();
  for (const char* k : {"split", "world_size", "rank", "epochs"}) l.erase(k);
  tree["loader"] = l;
  return tree;
}

struct Resolved {
  RunConfig config;
  datasets::LoaderConfig loader;  // training split, this rank
  json tree;
};

Resolved resolve(const json& tree, const formats::Dataset& ds, int world, int rank) {
  Resolved r;
  r.config = parse_run_config(tree);
  fit_policy_to_dataset(r.config, ds);
  r.loader = resolve_loader(r.config, ds, datasets::SplitPart::kTrain, world, rank);
  set_probe_point_affine(r.config.policy, ds, r.loader);
  r.tree = resolved_tree(r.config, resolve_loader(r.config, ds, datasets::SplitPart::kTrain));
  return r;
}

struct Validation {
  double loss = 0, action_mse = 0;
  double probe_mse = 0;
  std::vector<double> probe_rms;  // per object-state value, dataset units
};

// Denoising loss and MSE of sampled chunks against the demonstrations over the held-out
// episodes, with the EMA weights (evaluate_held_out: the numbers `pmp eval --data` reports),
// and the object-state probe's error where the policy has one.
Validation validate_held_out(Policy& ema, const RunConfig& config,
                             std::shared_ptr<formats::Dataset> ds, torch::Device device,
                             const datasets::Normalization& norm) {
  auto lc = resolve_loader(config, *ds, datasets::SplitPart::kVal);
  lc.shuffle = datasets::ShuffleMode::kNone;
  lc.epochs = 1;
  lc.augment = {};
  lc.workers = 1;
  lc.prefetch_batches = 2;
  auto loader = open_loader(ds, lc, std::nullopt);
  torch::NoGradGuard no_grad;
  ema->eval();
  double probe_norm_sum = 0, probe_rows = 0;
  std::vector<double> probe_sq;
  HeldOutOptions options;
  options.seed = config.seed;
  options.max_batches = config.val_batches;
  options.sampling_steps = config.val_sampling_steps;
  options.action_key = lc.action;
  options.device = device;
  const HeldOutSums sums = evaluate_held_out(
      ema, *loader, options, [&](const datasets::Batch&, const Batch& batch, const HeldOutChunk&) {
        const auto& target = batch.observation.object_state;
        if (!target.defined()) return;
        const auto pred = ema->probe(batch.observation);
        if (!pred.defined()) return;
        auto t = target.reshape(pred.sizes()).to(torch::kCPU, torch::kFloat32).contiguous();
        auto p = pred.to(torch::kCPU, torch::kFloat32).contiguous();
        probe_norm_sum += (p - t).pow(2).sum().item<double>();
        for (auto* x : {&p, &t})
          norm.invert("object_state", {x->data_ptr<float>(), size_t(x->numel())});
        const auto sq = (p - t).pow(2).sum(0);  // {D}
        if (probe_sq.empty()) probe_sq.assign(size_t(sq.numel()), 0.0);
        for (size_t i = 0; i < probe_sq.size(); ++i) probe_sq[i] += sq[int64_t(i)].item<double>();
        probe_rows += double(p.size(0));
      });
  Validation v;
  v.loss = sums.denoising_loss();
  v.action_mse = sums.action_mse();
  if (probe_rows > 0) {
    v.probe_mse = probe_norm_sum / (probe_rows * double(probe_sq.size()));
    for (const double sq : probe_sq) v.probe_rms.push_back(std::sqrt(sq / probe_rows));
  }
  return v;
}

const char* const kResumable[] = {"steps", "val_every", "val_batches", "checkpoint_every",
                                  "keep_checkpoints"};

}  // namespace

json resolve_training_config(const fs::path& data, const json& config) {
  auto ds = open_dataset(data);
  auto r = resolve(config, *ds, 1, 0);
  // The reader checks what only reading reveals (every key readable in every episode).
  (void)open_loader(ds, r.loader, std::nullopt);
  return r.tree;
}

// --- Trainer (trainer.hpp) ------------------------------------------------------------------

namespace {

// The exponential moving average of a model's weights (buffers copied), with the optional
// warm-up d = min(decay, (1 + n) / (10 + n)) after n updates.
struct Ema {
  Policy weights{nullptr};  ///< null: EMA disabled
  int64_t updates = 0;

  void update(Policy& model, const EmaConfig& config) {
    if (!weights) return;
    torch::NoGradGuard no_grad;
    const double n = double(updates);
    const double d = config.warmup ? std::min(config.decay, (1 + n) / (10 + n)) : config.decay;
    auto src = model->parameters(), dst = weights->parameters();
    for (size_t i = 0; i < src.size(); ++i) dst[i].mul_(d).add_(src[i], 1 - d);
    auto bs = model->buffers(), bd = weights->buffers();
    for (size_t i = 0; i < bs.size(); ++i) bd[i].copy_(bs[i]);
    ++updates;
  }
};

}  // namespace

struct Trainer::Impl {
  TrainOptions options;
  DistEnv env;
  torch::Device device = torch::kCPU;
  bool leader = true;
  fs::path run, resume_from;
  CheckpointMeta resumed;  ///< the checkpoint resumed from (options.resume)
  std::shared_ptr<formats::Dataset> ds;
  formats::DatasetIdentity identity;
  Resolved r;
  datasets::Normalization norm;  ///< the training reader's normalisers
  std::unique_ptr<datasets::Loader> loader;
  std::unique_ptr<Communicator> comm;
  Policy model{nullptr};
  Ema ema;
  std::unique_ptr<torch::optim::AdamW> optimizer;
  std::vector<torch::Tensor> params;  ///< the trainable ones
  std::unique_ptr<MetricsLog> log;
  std::string title;
  TrainResult result;
  int64_t step = 0;
  // This session's totals.
  Stopwatch session_time;
  double wait_total = 0;
  int64_t samples_total = 0, steps_this_session = 0;
  StepMetrics last;
  bool stopped = false;

  void message(const std::string& m) const {
    if (leader && options.on_message) options.on_message(m);
  }
  const RunConfig& cfg() const { return r.config; }
  Policy& eval_weights() { return ema.weights ? ema.weights : model; }

  // ---- configuration, dataset, resume state (all checks before the first step)
  void configure() {
    json tree = options.config;
    fs::path data = options.data;
    if (options.resume) {
      resume_from = resolve_checkpoint(run);
      resumed = read_checkpoint_meta(resume_from);
      json saved = resumed.config;
      if (!tree.is_object()) tree = json::object();
      for (const auto& [k, v] : tree.items()) {
        if (std::find(std::begin(kResumable), std::end(kResumable), k) == std::end(kResumable))
          throw std::invalid_argument(
              "config: " + k +
              ": cannot change when resuming (only steps, "
              "val_every, val_batches, checkpoint_every, keep_checkpoints)");
        saved[k] = v;
      }
      tree = saved;
      if (data.empty()) data = resumed.dataset.path;
      if (resumed.world_size != env.world_size)
        throw std::invalid_argument(
            "the run was trained with " + std::to_string(resumed.world_size) +
            " ranks; resume it with the same number (got " + std::to_string(env.world_size) + ")");
    } else if (leader) {
      std::error_code ec;
      if (fs::exists(run / "checkpoints", ec) && !fs::is_empty(run / "checkpoints", ec))
        throw std::invalid_argument(run.string() +
                                    " already holds a run: pass --resume to continue it, or "
                                    "choose another --out");
    }
    ds = open_dataset(data);
    identity = formats::dataset_identity(*ds);
    r = resolve(tree, *ds, env.world_size, env.rank);
    auto loader_norm = datasets::Normalization::for_reader(*ds, r.loader);
    if (!loader_norm.ok()) throw std::invalid_argument(loader_norm.status().message);
    norm = std::move(loader_norm).value();
    std::optional<datasets::Position> start;
    if (options.resume) {
      if (const auto why = formats::dataset_mismatch(resumed.dataset, identity); !why.empty())
        throw std::invalid_argument("cannot resume " + run.string() + " on " + data.string() +
                                    ": " + why);
      if (resumed.normalization.to_json() != norm.to_json())
        throw std::invalid_argument("cannot resume " + run.string() + ": the normalisers of " +
                                    data.string() +
                                    " changed since the run started (was `pmp preprocess stats` "
                                    "rerun?)");
      if (!resumed.loader_position)
        throw std::invalid_argument(resume_from.string() +
                                    ": the checkpoint has no loader_position");
      start = *resumed.loader_position;
    }
    loader = open_loader(ds, r.loader, start);
    if (cfg().val_every > 0 && leader)  // fails early if the split or a stream is unusable
      (void)open_loader(ds, resolve_loader(cfg(), *ds, datasets::SplitPart::kVal), std::nullopt);
  }

  // ---- run-time set-up, model, EMA, optimiser, metrics log
  void build() {
    set_num_threads(cfg().threads > 0
                        ? cfg().threads
                        : std::max(1, int(std::thread::hardware_concurrency()) / env.world_size));
    tune_allocator_for_training();
    comm = Communicator::create(env, device.is_cuda(),
                                std::chrono::milliseconds(int64_t(cfg().dist_timeout_s * 1000)));
    torch::manual_seed(cfg().seed);
    model = Policy(cfg().policy);
    model->to(device);
    if (cfg().ema.enabled) {
      ema.weights = Policy(cfg().policy);
      ema.weights->to(device);
      for (auto& p : ema.weights->parameters()) p.set_requires_grad(false);
    }
    optimizer = make_optimizer(model, cfg().optim);
    if (options.resume) {
      load_checkpoint(resume_from, {model, ema.weights, optimizer.get(), {}});
      step = resumed.step;
      ema.updates = resumed.ema_updates;
      message("resuming " + run.string() + " from " + resume_from.filename().string() + " (step " +
              std::to_string(step) + ")");
    } else {
      auto all = model->parameters();
      comm->broadcast(all, 0);  // identical start on every rank
      if (ema.weights) copy_weights(model, ema.weights);
    }
    for (auto& p : model->parameters())
      if (p.requires_grad()) params.push_back(p);
    if (leader) {
      fs::create_directories(run);
      pmp::write_file_atomic_or_throw(run / "config.json", r.tree.dump(2) + "\n");
      log = std::make_unique<MetricsLog>(run, options.resume, step);
    }
    title = cfg().policy.name.empty() ? to_string(cfg().policy.variant) : cfg().policy.name;
    result.world_size = env.world_size;
    result.step = step;
  }

  // ---- one optimiser step on every rank; the metrics are global over the ranks
  StepMetrics train_step() {
    const Stopwatch step_time;
    std::optional<datasets::Batch> b;
    try {
      b = loader->next();
    } catch (const datasets::LoaderError& e) {
      throw std::runtime_error(std::string("reading the dataset: ") + e.what());
    }
    if (!b) throw std::runtime_error("the reader ended unexpectedly");
    const double wait = step_time.seconds();
    const Batch batch = to_train_batch(*b, device, r.loader.action);
    const auto [sigma, noise] = keyed_noise(cfg().policy, cfg().seed, b->epoch, b->flat_samples);
    const double lr = learning_rate(cfg(), step);
    model->train();
    optimizer->zero_grad();
    const auto terms = model->loss_terms(batch, sigma, noise);
    const auto& loss = terms.total;
    loss.backward();
    std::vector<torch::Tensor> grads;
    for (auto& p : params)
      if (p.grad().defined()) grads.push_back(p.grad());
    comm->average_gradients(grads);
    const bool stop_here = options.stop && options.stop->load();
    std::vector<torch::Tensor> flags{
        torch::tensor({loss.detach().to(torch::kCPU, torch::kFloat64).item<double>(),
                       double(stop_here), double(b->size)},
                      torch::kFloat64)};
    if (device.is_cuda()) flags[0] = flags[0].to(device);
    comm->allreduce_sum(flags);
    const auto f = flags[0].to(torch::kCPU);
    const double global_loss = f[0].item<double>() / env.world_size;
    stopped = f[1].item<double>() > 0;
    const int64_t global_samples = int64_t(f[2].item<double>());
    const double max_norm =
        cfg().optim.grad_clip > 0 ? cfg().optim.grad_clip : std::numeric_limits<double>::infinity();
    const double grad_norm = torch::nn::utils::clip_grad_norm_(params, max_norm);
    if (!std::isfinite(global_loss) || !std::isfinite(grad_norm)) {
      std::string good = result.checkpoint.empty() && options.resume ? resume_from.string()
                                                                     : result.checkpoint.string();
      throw std::runtime_error(
          "step " + std::to_string(step + 1) + " (epoch " + std::to_string(b->epoch) + "): the " +
          (std::isfinite(global_loss) ? "gradient norm" : "loss") + " is " +
          std::to_string(std::isfinite(global_loss) ? grad_norm : global_loss) +
          "; training stopped without applying it (lower optim.lr, check the data). " +
          (good.empty() ? "No checkpoint was written yet."
                        : "The last good checkpoint is " + good + "."));
    }
    for (auto& g : optimizer->param_groups())
      static_cast<torch::optim::AdamWOptions&>(g.options()).lr(lr);
    optimizer->step();
    ema.update(model, cfg().ema);
    ++step;
    ++steps_this_session;
    const double step_s = step_time.seconds();
    wait_total += wait;
    samples_total += global_samples;

    StepMetrics m;
    m.step = step;
    m.steps = cfg().steps;
    m.epoch = b->epoch;
    m.loss = global_loss;
    if (terms.probe.defined()) m.probe_mse = terms.probe.item<double>();
    m.lr = lr;
    m.grad_norm = grad_norm;
    m.step_s = step_s;
    m.samples_per_s = double(global_samples) / std::max(step_s, 1e-9);
    m.data_wait = wait / std::max(step_s, 1e-9);
    return m;
  }

  // ---- held-out metrics into `m` (rank 0), with the EMA weights
  void validate_into(StepMetrics& m) {
    const auto v = validate_held_out(eval_weights(), cfg(), ds, device, norm);
    m.validated = true;
    m.val_loss = v.loss;
    m.val_action_mse = v.action_mse;
    m.val_probe_mse = v.probe_mse;
    m.val_probe_rms = v.probe_rms;
  }

  // ---- RUN_DIR/checkpoints/step_<N>.pt (rank 0) and the loss plot
  void save(const StepMetrics* metrics) {
    if (!leader) return;
    CheckpointMeta m;
    m.step = step;
    m.epoch = loader->position().epoch;
    m.config = r.tree;
    m.loader = r.loader;  // what inference reads: no shard
    m.loader.world_size = 1;
    m.loader.rank = 0;
    m.dataset = identity;
    m.normalization = norm;
    m.loader_position = loader->position();
    m.ema_updates = ema.updates;
    m.world_size = env.world_size;
    m.device = device.str();
    if (metrics) m.metrics = metrics->to_json();
    const CheckpointState state{model, ema.weights, optimizer.get(), std::move(m)};
    result.checkpoint = save_run_checkpoint(run, step, state, cfg().keep_checkpoints);
    try {
      log->plot(title);
    } catch (const std::exception& e) {
      message(std::string("warning: loss.png not drawn: ") + e.what());
    }
    message("checkpoint " + result.checkpoint.string() + " (step " + std::to_string(step) + ")");
  }
};

Trainer::Trainer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Trainer::~Trainer() = default;

std::unique_ptr<Trainer> Trainer::create(const TrainOptions& options) {
  auto t = std::make_unique<Impl>();
  t->options = options;
  t->env = DistEnv::from_environment();
  t->device = pick_device(options.device, t->env);
  t->leader = t->env.rank == 0;
  t->run = options.out;
  t->configure();
  t->build();
  return std::unique_ptr<Trainer>(new Trainer(std::move(t)));
}

bool Trainer::done() const { return impl_->step >= impl_->cfg().steps || impl_->stopped; }
int64_t Trainer::step_count() const { return impl_->step; }

const StepMetrics& Trainer::step() {
  Impl& t = *impl_;
  t.last = t.train_step();
  const RunConfig& c = t.cfg();
  if (t.leader && c.val_every > 0 && (t.step % c.val_every == 0 || t.step == c.steps))
    validate(t.last);
  if (t.leader) {
    t.log->append(t.last);
    if (t.options.on_step) t.options.on_step(t.last);
  }
  if (t.step % c.checkpoint_every == 0 || t.step == c.steps || t.stopped) checkpoint();
  return t.last;
}

void Trainer::validate(StepMetrics& metrics) { impl_->validate_into(metrics); }

void Trainer::checkpoint() { impl_->save(impl_->steps_this_session > 0 ? &impl_->last : nullptr); }

TrainResult Trainer::finish() {
  Impl& t = *impl_;
  if (t.leader && t.steps_this_session == 0 && t.result.checkpoint.empty())
    t.result.checkpoint = t.options.resume ? t.resume_from : fs::path();
  t.comm->barrier();  // no rank exits while rank 0 still writes
  const double wall = t.session_time.seconds();
  TrainResult result = t.result;
  result.step = t.step;
  result.interrupted = t.step < t.cfg().steps;
  result.loss = t.last.loss;
  result.samples_per_s = double(t.samples_total) / std::max(wall, 1e-9);
  result.steps_per_s = double(t.steps_this_session) / std::max(wall, 1e-9);
  result.data_wait = t.wait_total / std::max(wall, 1e-9);
  return result;
}

TrainResult run_training(const TrainOptions& options) {
  auto trainer = Trainer::create(options);
  while (!trainer->done()) trainer->step();
  return trainer->finish();
}

// --- Held-out metrics (held_out.hpp) ----------------------------------------------------------

HeldOutChunk add_held_out_batch(Policy& policy, const datasets::Batch& raw, const Batch& batch,
                                const HeldOutOptions& options, HeldOutSums& into) {
  torch::NoGradGuard no_grad;
  const uint64_t seed = splitmix64(options.seed ^ 0x76616cull);  // "val"
  const auto [sigma, noise] = keyed_noise(policy->config(), seed, 0, raw.flat_samples);
  const auto on = [&](const torch::Tensor& t) { return t.to(options.device); };
  // The denoising loss alone, comparable with runs without a probe.
  into.loss +=
      policy->loss_terms(batch, on(sigma), on(noise)).denoising.item<double>() * double(raw.size);
  into.samples += double(raw.size);
  c10::optional<at::Generator> gen;
  if (options.device.is_cpu())
    gen = at::make_generator<at::CPUGeneratorImpl>(splitmix64(seed ^ uint64_t(raw.first_sample)));
  HeldOutChunk out;
  out.chunk = policy->sample(batch.observation, options.sampling_steps, gen)
                  .to(torch::kCPU, torch::kFloat32)
                  .contiguous();
  const auto target = batch.actions.to(torch::kCPU, torch::kFloat32);
  out.keep = batch.actions_is_pad.defined()
                 ? (~batch.actions_is_pad).to(torch::kCPU, torch::kFloat32).contiguous()
                 : torch::ones({out.chunk.size(0), out.chunk.size(1)});
  into.squared_error += ((out.chunk - target).pow(2).mean(-1) * out.keep).sum().item<double>();
  into.steps += out.keep.sum().item<double>();
  return out;
}

HeldOutSums evaluate_held_out(
    Policy& policy, datasets::Loader& loader, const HeldOutOptions& options,
    const std::function<void(const datasets::Batch&, const Batch&, const HeldOutChunk&)>& each) {
  HeldOutSums sums;
  int64_t batches = 0;
  while (auto b = loader.next()) {
    if (options.max_batches > 0 && batches >= options.max_batches) break;
    ++batches;
    const Batch batch = to_train_batch(*b, options.device, options.action_key);
    const HeldOutChunk measured = add_held_out_batch(policy, *b, batch, options, sums);
    if (each) each(*b, batch, measured);
  }
  return sums;
}

}  // namespace pmp::train
