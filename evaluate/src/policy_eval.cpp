// Policy replicas for parallel rollouts and offline metrics on a dataset (LibTorch).
#include "pmp/evaluate/policy_eval.hpp"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "pmp/datasets/loader.hpp"
#include "pmp/evaluate/metrics.hpp"
#include "pmp/train/batch_adapter.hpp"
#include "pmp/train/checkpoint.hpp"
#include "pmp/train/held_out.hpp"
#include "pmp/train/run_config.hpp"
#include "pmp/train/runtime.hpp"

namespace pmp::evaluate {

namespace fs = std::filesystem;

namespace {

CheckpointRef checkpoint_ref(const fs::path& run_dir, const train::LoadedPolicy& p) {
  CheckpointRef c;
  c.run_dir = fs::absolute(run_dir).lexically_normal().string();
  c.file = p.file.string();
  c.step = p.step;
  c.variant = train::to_string(p.policy->config().variant);
  c.dataset = p.dataset;
  return c;
}

}  // namespace

PolicyReplicas load_policy_replicas(const fs::path& run_dir, int count,
                                    const RunnerOptions& options) {
  if (count < 1)
    throw std::invalid_argument("load_policy_replicas: count " + std::to_string(count));
  // Rollout threads each run their own replica; one intra-op thread each keeps them from
  // fighting over the cores.
  if (count > 1) train::set_num_threads(1);
  PolicyReplicas r;
  for (int i = 0; i < count; ++i) {
    train::LoadedPolicy p = train::load_policy(run_dir);
    if (i == 0) r.checkpoint = checkpoint_ref(run_dir, p);
    r.runners.push_back(std::make_unique<PolicyRunner>(std::move(p), options));
  }
  return r;
}

namespace {

/// `obs` with one input permuted across the batch (the same permutation for every camera).
train::Observation ablated(const train::Observation& obs, const std::string& input,
                           const torch::Tensor& perm) {
  train::Observation o = obs;
  auto shuffle = [&](torch::Tensor& t) {
    if (t.defined()) t = t.index_select(0, perm);
  };
  if (input == "rgb") {
    for (auto& [cam, t] : o.rgb) shuffle(t);
  } else if (input == "pointmap") {
    for (auto& [cam, t] : o.pointmap) shuffle(t);
    for (auto& [cam, t] : o.depth) shuffle(t);
    shuffle(o.point_cloud);
    shuffle(o.patches);
    shuffle(o.patch_centers);
  } else if (input == "state") {
    shuffle(o.state);
  } else if (input == "object_state") {
    shuffle(o.object_state);
  } else if (input == "language") {
    shuffle(o.lang_emb);
    shuffle(o.lang_id);
    shuffle(o.lang_tokens);
    if (!o.instructions.empty()) {
      const auto idx = perm.contiguous();
      std::vector<std::string> text(o.instructions.size());
      for (size_t i = 0; i < text.size(); ++i)
        text[i] = obs.instructions[size_t(idx[int64_t(i)].item<int64_t>())];
      o.instructions = std::move(text);
    }
  }
  return o;
}

/// Whether the policy reads `input` at all (an ablation of an unread input is an error), from
/// the streams its reader was given (train::policy_observation_streams).
bool reads_input(const train::PolicyConfig& c, const std::string& input) {
  if (input == "language") return c.language.source != train::LanguageSource::kNone;
  for (const std::string& s : train::policy_observation_streams(c)) {
    const bool points = s.rfind("pointmap/", 0) == 0 || s.rfind("depth/", 0) == 0 ||
                        s == "pointcloud" || s == "patches";
    if ((input == "rgb" && s.rfind("rgb/", 0) == 0) || (input == "pointmap" && points) ||
        input == s)
      return true;
  }
  return false;
}

/// Sums of the metrics over the samples of a split (one set per observation variant): the
/// held-out loss and MSE (train::evaluate_held_out's, as validation computes them) plus the
/// errors in dataset units.
struct ErrorSums {
  train::HeldOutSums held_out;
  double mse_units = 0;
  ChunkErrors chunks;

  ErrorSums(int64_t horizon, int64_t dims) : chunks(horizon, dims) {}

  /// pred, truth: {B, H, A} dataset units; keep {B, H} 1 for real steps.
  void add_chunks(const torch::Tensor& pred, const torch::Tensor& truth,
                  const torch::Tensor& keep) {
    const int64_t B = pred.size(0), H = pred.size(1), A = pred.size(2);
    const auto mask = keep.to(torch::kBool).contiguous();
    for (int64_t b = 0; b < B; ++b)
      chunks.add(pred.data_ptr<float>() + b * H * A, truth.data_ptr<float>() + b * H * A,
                 mask.data_ptr<bool>() + b * H);
  }

  HeldOutMetrics metrics() const {
    HeldOutMetrics m;
    m.chunks = chunks.summary();
    m.samples = int64_t(held_out.samples);
    m.denoising_loss = held_out.denoising_loss();
    m.action_mse = held_out.action_mse();
    const double count = double(chunks.count());
    if (count > 0) m.action_mse_dataset_units = mse_units / count;
    return m;
  }
};

/// Squared errors of the object-state probe (dataset units), over every sample and by task.
struct ProbeSums {
  struct Sums {
    std::vector<double> squared;
    std::vector<std::vector<float>> abs;  // [D][sample]: for the medians
    double samples = 0;
    ProbeErrors errors() const {
      ProbeErrors e;
      for (const double s : squared) e.rms.push_back(samples > 0 ? std::sqrt(s / samples) : 0.0);
      for (auto v : abs) {
        std::nth_element(v.begin(), v.begin() + std::ptrdiff_t(v.size() / 2), v.end());
        e.median_abs.push_back(v.empty() ? 0.0 : double(v[v.size() / 2]));
      }
      e.samples = int64_t(samples);
      return e;
    }
  };
  Sums all;
  std::map<std::string, Sums> by_task, first_step_by_task;

  /// pred, truth: {B, D} dataset units; task: [B] names ("" = none); first: [B] whether the
  /// sample is an episode's first step (the initial scene, the arm not yet near anything).
  void add(const torch::Tensor& pred, const torch::Tensor& truth,
           const std::vector<std::string>& task, const std::vector<bool>& first) {
    const auto sq = (pred - truth).pow(2).contiguous();
    const int64_t B = sq.size(0), D = sq.size(1);
    const float* v = sq.data_ptr<float>();
    for (int64_t b = 0; b < B; ++b) {
      const std::string name = size_t(b) < task.size() ? task[size_t(b)] : "";
      const std::string key = name.empty() ? "(none)" : name;
      std::vector<Sums*> into = {&all, &by_task[key]};
      if (first[size_t(b)]) into.push_back(&first_step_by_task[key]);
      for (Sums* s : into) {
        if (s->squared.empty()) s->squared.assign(size_t(D), 0.0), s->abs.resize(size_t(D));
        for (int64_t d = 0; d < D; ++d) {
          s->squared[size_t(d)] += v[b * D + d];
          s->abs[size_t(d)].push_back(std::sqrt(v[b * D + d]));
        }
        s->samples += 1;
      }
    }
  }
  ProbeMetrics metrics() const {
    ProbeMetrics m;
    m.all = all.errors();
    for (const auto& [name, s] : by_task) m.per_task[name] = s.errors();
    for (const auto& [name, s] : first_step_by_task) m.first_step_per_task[name] = s.errors();
    return m;
  }
};

}  // namespace

datasets::LoaderConfig offline_reader(datasets::LoaderConfig trained) {
  trained.shuffle = datasets::ShuffleMode::kNone;
  trained.epochs = 1;
  trained.augment = {};
  trained.workers = 1;
  trained.world_size = 1;
  trained.rank = 0;
  return trained;
}

OfflineMetrics evaluate_offline(const fs::path& run_dir, const fs::path& dataset,
                                const OfflineOptions& options, CheckpointRef* evaluated) {
  train::LoadedPolicy p = train::load_policy(run_dir);
  if (evaluated) *evaluated = checkpoint_ref(run_dir, p);
  datasets::LoaderConfig lc = p.loader;
  const std::string trained_on = p.dataset.path;
  std::error_code ec;
  const bool same_dataset =
      !trained_on.empty() && fs::equivalent(fs::path(trained_on), dataset, ec);
  std::string split = options.split;
  if (split == "auto") split = same_dataset && lc.val_fraction > 0 ? "val" : "all";
  if (split == "val") {
    if (!(lc.val_fraction > 0))
      throw std::runtime_error(run_dir.string() +
                               ": the run held no episodes out (val_fraction 0); use --split all");
    lc.split = datasets::SplitPart::kVal;
  } else if (split == "train") {
    if (!(lc.val_fraction > 0))
      throw std::runtime_error(run_dir.string() +
                               ": the run held no episodes out (val_fraction 0); use --split all");
    lc.split = datasets::SplitPart::kTrain;
  } else if (split == "all") {
    lc.split = datasets::SplitPart::kAll;
  } else {
    throw std::invalid_argument("offline evaluation: split '" + split +
                                "' is not one of auto, val, train, all");
  }
  const auto& cfg = p.policy->config();
  if (!options.ablate.empty()) {
    static const std::vector<std::string> known = {"rgb", "pointmap", "state", "object_state",
                                                   "language"};
    if (std::find(known.begin(), known.end(), options.ablate) == known.end())
      throw std::invalid_argument("--ablate " + options.ablate +
                                  ": expected rgb, pointmap, state, object_state or language");
    if (!reads_input(cfg, options.ablate))
      throw std::invalid_argument("--ablate " + options.ablate + ": the " +
                                  train::to_string(cfg.variant) + " policy of " + run_dir.string() +
                                  " does not read it");
  }
  // A random order, so that a batch mixes episodes and a permutation across it really swaps
  // one scene's input for another's (storage order would swap neighbouring steps).
  lc = offline_reader(lc);
  // The probe's target is read only where the dataset has it (a real robot's has none).
  if (cfg.probe.weight > 0 && cfg.object_state_dim == 0) {
    auto ds = formats::Dataset::open(dataset);
    if (ds.ok() && !(*ds)->stream("object_state")) {
      std::erase(lc.observations, std::string("object_state"));
      lc.normalize.erase("object_state");
    }
  }
  if (!options.ablate.empty()) lc.shuffle = datasets::ShuffleMode::kFullRandom;
  if (options.seed) lc.seed = *options.seed;
  if (options.batch_size > 0) lc.batch_size = options.batch_size;
  auto loader = datasets::Loader::open(dataset, lc);
  if (!loader.ok()) throw std::runtime_error(dataset.string() + ": " + loader.status().message);
  const datasets::Normalization& norm = loader.value()->normalization();
  const bool norm_matches = norm.to_json() == p.normalization.to_json();

  torch::NoGradGuard no_grad;
  train::Policy& policy = p.policy;
  policy->eval();
  ErrorSums clean(cfg.horizon, cfg.action_dim), ablation(cfg.horizon, cfg.action_dim);
  int64_t batches = 0;
  ProbeSums probe;
  // The noise of validation (train/held_out.hpp): keyed by the run's seed unless given.
  train::HeldOutOptions held_out;
  held_out.seed = options.seed ? *options.seed : p.run_config.value("seed", uint64_t(0));
  held_out.sampling_steps = options.sampling_steps > 0
                                ? options.sampling_steps
                                : p.run_config.value("val_sampling_steps", 4);
  held_out.action_key = lc.action;
  // Dataset units: predictions through the checkpoint's normaliser, targets through the
  // reader's (they differ when the dataset's statistics are not the training set's).
  auto in_units = [&](const train::Batch& batch, const train::HeldOutChunk& m, ErrorSums& into) {
    torch::Tensor pred = m.chunk.clone(), truth = batch.actions.to(torch::kFloat32).clone();
    p.normalization.invert(lc.action, {pred.data_ptr<float>(), size_t(pred.numel())});
    norm.invert(lc.action, {truth.data_ptr<float>(), size_t(truth.numel())});
    into.mse_units += ((pred - truth).pow(2).mean(-1) * m.keep).sum().item<double>();
    into.add_chunks(pred, truth, m.keep);
  };
  while (auto b = loader.value()->next()) {
    if (options.max_batches > 0 && batches >= options.max_batches) break;
    ++batches;
    const train::Batch batch = train::to_train_batch(*b, torch::kCPU, lc.action);
    in_units(batch, train::add_held_out_batch(policy, *b, batch, held_out, clean.held_out), clean);
    if (const auto& target = batch.observation.object_state; target.defined()) {
      if (auto pred = policy->probe(batch.observation); pred.defined()) {
        pred = pred.to(torch::kFloat32).contiguous();
        auto truth = target.reshape(pred.sizes()).to(torch::kFloat32).clone();
        p.normalization.invert("object_state", {pred.data_ptr<float>(), size_t(pred.numel())});
        norm.invert("object_state", {truth.data_ptr<float>(), size_t(truth.numel())});
        std::vector<bool> first;
        for (const auto& s : b->samples) first.push_back(s.step == 0);
        probe.add(pred, truth, b->task, first);
      }
    }
    if (!options.ablate.empty()) {  // the same samples, so the same noise as the clean pass
      auto gen = at::detail::createCPUGenerator(held_out.seed ^ 0xAB1A7Eull ^ uint64_t(batches));
      const auto perm = torch::randperm(batch.actions.size(0), gen, torch::kLong);
      train::Batch permuted = batch;
      permuted.observation = ablated(batch.observation, options.ablate, perm);
      in_units(permuted,
               train::add_held_out_batch(policy, *b, permuted, held_out, ablation.held_out),
               ablation);
    }
  }
  OfflineMetrics out;
  out.held_out = clean.metrics();
  out.dataset = fs::absolute(dataset).lexically_normal().string();
  out.split = split;
  out.batches = batches;
  out.checkpoint_step = p.step;
  out.normalization_matches = norm_matches;
  if (probe.all.samples > 0) out.probe = probe.metrics();
  if (!options.ablate.empty()) {
    AblationMetrics& a = out.ablation.emplace();
    a.input = options.ablate;
    a.metrics = ablation.metrics();
    const double l0 = out.held_out.denoising_loss, l1 = a.metrics.denoising_loss;
    const double r0 = clean.chunks.rms(), r1 = ablation.chunks.rms();
    if (l0 > 0) a.loss_ratio = l1 / l0;
    if (r0 > 0) a.rms_ratio = r1 / r0;
  }
  return out;
}

}  // namespace pmp::evaluate
