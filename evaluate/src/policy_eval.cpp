// Policy replicas for parallel rollouts and offline metrics on a dataset (LibTorch).
#include "pmp/evaluate/policy_eval.hpp"

#include <torch/torch.h>

#include <cmath>
#include <limits>
#include <stdexcept>

#include "pmp/datasets/loader.hpp"
#include "pmp/train/batch_adapter.hpp"
#include "pmp/train/checkpoint.hpp"

namespace pmp::evaluate {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

json checkpoint_json(const fs::path& run_dir, const train::LoadedPolicy& p) {
  return {{"run_dir", fs::absolute(run_dir).lexically_normal().string()},
          {"file", p.file.string()},
          {"step", p.step},
          {"variant", train::to_string(p.policy->config().variant)},
          {"dataset", p.dataset}};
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
    if (i == 0) r.checkpoint = checkpoint_json(run_dir, p);
    r.runners.push_back(std::make_unique<PolicyRunner>(std::move(p), options));
  }
  return r;
}

json evaluate_offline(const fs::path& run_dir, const fs::path& dataset,
                      const OfflineOptions& options) {
  train::LoadedPolicy p = train::load_policy(run_dir);
  datasets::LoaderConfig lc = p.loader;
  const std::string trained_on = p.dataset.value("path", "");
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
  } else if (split == "all") {
    lc.split = datasets::SplitPart::kAll;
  } else {
    throw std::invalid_argument("offline evaluation: split '" + split +
                                "' is not one of auto, val, all");
  }
  lc.shuffle = datasets::ShuffleMode::kNone;
  lc.epochs = 1;
  lc.augment = {};
  lc.workers = 1;
  lc.world_size = 1;
  lc.rank = 0;
  if (options.batch_size > 0) lc.batch_size = options.batch_size;
  auto loader = datasets::Loader::open(dataset, lc);
  if (!loader.is_ok()) throw std::runtime_error(dataset.string() + ": " + loader.status().message);
  const datasets::Normalization& norm = loader.value()->normalization();
  const bool norm_matches = norm.to_json() == p.normalization.to_json();

  torch::NoGradGuard no_grad;
  train::Policy& policy = p.policy;
  policy->eval();
  double loss_sum = 0, mse_sum = 0, mse_units_sum = 0, samples = 0, elements = 0;
  int64_t batches = 0;
  while (auto b = loader.value()->next()) {
    if (options.max_batches > 0 && batches >= options.max_batches) break;
    ++batches;
    const train::Batch batch = train::to_train_batch(*b, torch::kCPU, lc.action);
    auto gen = at::detail::createCPUGenerator(options.seed * 7919 + uint64_t(batches));
    loss_sum += policy->loss(batch, gen).item<double>() * double(b->size);
    samples += double(b->size);
    const torch::Tensor chunk =
        policy->sample(batch.observation, options.sampling_steps, gen).contiguous();
    const torch::Tensor target = batch.actions.to(torch::kFloat32).contiguous();
    const torch::Tensor keep = batch.actions_is_pad.defined()
                                   ? (~batch.actions_is_pad).to(torch::kFloat32)
                                   : torch::ones({chunk.size(0), chunk.size(1)});
    mse_sum += ((chunk - target).pow(2).mean(-1) * keep).sum().item<double>();
    elements += keep.sum().item<double>();
    // Dataset units: predictions through the checkpoint's normaliser, targets through the
    // reader's (they differ when the dataset's statistics are not the training set's).
    torch::Tensor pred = chunk.clone(), truth = target.clone();
    p.normalization.invert(lc.action, {pred.data_ptr<float>(), size_t(pred.numel())});
    norm.invert(lc.action, {truth.data_ptr<float>(), size_t(truth.numel())});
    mse_units_sum += ((pred - truth).pow(2).mean(-1) * keep).sum().item<double>();
  }
  const double nan = std::numeric_limits<double>::quiet_NaN();
  return {{"dataset", fs::absolute(dataset).lexically_normal().string()},
          {"split", split},
          {"samples", int64_t(samples)},
          {"batches", batches},
          {"checkpoint_step", p.step},
          {"denoising_loss", samples > 0 ? loss_sum / samples : nan},
          {"action_mse", elements > 0 ? mse_sum / elements : nan},
          {"action_mse_dataset_units", elements > 0 ? mse_units_sum / elements : nan},
          {"normalization_matches", norm_matches}};
}

}  // namespace pmp::evaluate
