#include "train/policy_bench.hpp"

#include <ATen/Parallel.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <thread>

#include "bench_util.hpp"
#include "pmp/train/policy.hpp"

namespace pmp::bench {
namespace {

template <class F>
std::vector<double> time_runs(int runs, F&& f) {
  std::vector<double> ms;
  for (int r = 0; r < runs; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    f();
    ms.push_back(
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  return ms;
}

std::string fmt(const TimingStats& t) {
  char buf[96];
  std::snprintf(buf, sizeof buf, "%10.2f %10.2f %10.2f %5d", t.min_ms, t.median_ms, t.p99_ms,
                t.runs);
  return buf;
}

}  // namespace

TimingStats TimingStats::of(std::vector<double> ms) {
  TimingStats t;
  t.runs = int(ms.size());
  if (ms.empty()) return t;
  std::sort(ms.begin(), ms.end());
  t.min_ms = ms.front();
  t.median_ms = median(ms);
  // Nearest-rank p99: with fewer than 100 runs it is the slowest run.
  t.p99_ms = ms[std::min(ms.size() - 1, size_t(std::ceil(0.99 * double(ms.size()))) - 1)];
  return t;
}

nlohmann::ordered_json TimingStats::to_json() const {
  return {{"min_ms", min_ms}, {"median_ms", median_ms}, {"p99_ms", p99_ms}, {"runs", runs}};
}

double PolicyBenchReport::train_samples_per_s() const {
  return train_step.median_ms > 0 ? 1000.0 * options.train_batch / train_step.median_ms : 0;
}

nlohmann::ordered_json PolicyBenchReport::to_json() const {
  nlohmann::ordered_json j = {
      {"preset", options.preset},   {"parameters", parameters},
      {"threads", threads},         {"batch", options.batch},
      {"ddim_steps", steps},        {"predict", predict.to_json()},
      {"encode", encode.to_json()}, {"backbone_pass", backbone_pass.to_json()}};
  if (options.train_batch > 0) {
    j["train_batch"] = options.train_batch;
    j["train_step"] = train_step.to_json();
    j["train_samples_per_s"] = train_samples_per_s();
  }
  return j;
}

std::string PolicyBenchReport::table() const {
  char head[256];
  std::snprintf(head, sizeof head,
                "policy %s: %.2fM parameters, %d threads, batch %d, %d DDIM steps (CPU, float32)\n",
                options.preset.c_str(), double(parameters) / 1e6, threads, options.batch, steps);
  std::string s = head;
  s += "                                  min_ms  median_ms     p99_ms  runs\n";
  s += "prediction (encoders + steps)   " + fmt(predict) + "\n";
  s += "  encoders + language (once)    " + fmt(encode) + "\n";
  s += "  one backbone pass             " + fmt(backbone_pass) + "\n";
  if (options.train_batch > 0) {
    char line[128];
    std::snprintf(line, sizeof line, "training step, batch %-4d      ", options.train_batch);
    s += line + fmt(train_step);
    std::snprintf(line, sizeof line, "   (%.1f samples/s)\n", train_samples_per_s());
    s += line;
  }
  return s;
}

PolicyBenchReport run_policy_bench(const PolicyBenchOptions& o) {
  PolicyBenchReport r;
  r.options = o;
  r.threads = o.threads > 0 ? o.threads : int(std::max(1u, std::thread::hardware_concurrency()));
  at::set_num_threads(r.threads);
  const auto say = [&](const std::string& s) {
    if (o.progress) o.progress(s);
  };
  torch::manual_seed(0);
  train::Policy policy(train::preset(o.preset));
  r.parameters = policy->parameter_counts().total;
  r.steps = o.steps > 0 ? o.steps : policy->config().edm.sampling_steps;
  const int runs = std::max(1, o.runs);

  policy->eval();
  {
    const auto obs = policy->example_observation(o.batch);
    torch::NoGradGuard no_grad;
    say("inference: warm-up");
    for (int w = 0; w < 2; ++w) policy->predict(obs, train::Normalizer{}, r.steps);
    say("inference: " + std::to_string(runs) + " predictions");
    r.predict = TimingStats::of(time_runs(runs, [&] { policy->predict(obs, {}, r.steps); }));
    r.encode = TimingStats::of(time_runs(runs, [&] { policy->encode(obs); }));
    const auto cond = policy->encode(obs);
    const auto x = torch::randn({o.batch, policy->config().horizon, policy->config().action_dim});
    const auto sigma = torch::full({o.batch}, 1.0f);
    r.backbone_pass = TimingStats::of(time_runs(runs, [&] { policy->denoise(x, sigma, cond); }));
  }
  if (o.train_batch > 0) {
    policy->train();
    train::Batch batch;
    batch.observation = policy->example_observation(o.train_batch);
    batch.actions =
        torch::rand({o.train_batch, policy->config().horizon, policy->config().action_dim}) * 2 - 1;
    const auto step = [&] {
      policy->zero_grad();
      policy->loss(batch).backward();
    };
    say("training: warm-up step at batch " + std::to_string(o.train_batch));
    step();
    say("training: " + std::to_string(o.train_runs) + " steps");
    r.train_step = TimingStats::of(time_runs(std::max(1, o.train_runs), step));
  }
  return r;
}

}  // namespace pmp::bench
