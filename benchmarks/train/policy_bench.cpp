#include "train/policy_bench.hpp"

#include <ATen/Parallel.h>
#include <time.h>
#include <torch/version.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <thread>

#include "bench_util.hpp"
#include "pmp/train/policy.hpp"
#include "pmp/train/runtime.hpp"

namespace pmp::bench {
namespace {

using Clock = std::chrono::steady_clock;

double cpu_now_ms() {
  timespec ts{};
  ::clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return double(ts.tv_sec) * 1e3 + double(ts.tv_nsec) * 1e-6;
}

// Wall and process CPU time since construction.
struct Stopwatch {
  Clock::time_point wall0 = Clock::now();
  double cpu0 = cpu_now_ms();
  double wall_ms() const {
    return std::chrono::duration<double, std::milli>(Clock::now() - wall0).count();
  }
  double cpu_ms() const { return cpu_now_ms() - cpu0; }
};

struct Runs {
  std::vector<double> wall, cpu;
  void add(const Stopwatch& w) {
    wall.push_back(w.wall_ms());
    cpu.push_back(w.cpu_ms());
  }
  TimingStats stats() const { return TimingStats::of(wall, cpu); }
};

template <class F>
TimingStats time_runs(int runs, F&& f) {
  Runs r;
  for (int i = 0; i < runs; ++i) {
    const Stopwatch w;
    f();
    r.add(w);
  }
  return r.stats();
}

// Presets this large are the paper's settings: only their smallest training batch by default.
constexpr int64_t kPaperSized = 50'000'000;

// ------------------------------------------------------------------------ C++ measurements

void time_inference(train::Policy& policy, const PolicyBenchOptions& o, int steps,
                    ImplementationTiming& t, int blas_default,
                    std::optional<TimingStats>* predict_blas_default) {
  const int runs = std::max(1, o.runs);
  policy->eval();
  const auto obs = policy->example_observation(o.batch);
  for (int w = 0; w < 2; ++w) policy->sample(obs, steps);
  t.predict = time_runs(runs, [&] { policy->sample(obs, steps); });
  if (blas_default > 0 && blas_default != train::blas_num_threads()) {
    // The path before the fix: LibTorch at the requested threads, OpenBLAS at its own default.
    const int aligned = train::blas_num_threads();
    train::set_blas_num_threads(blas_default);
    policy->sample(obs, steps);
    *predict_blas_default = time_runs(runs, [&] { policy->sample(obs, steps); });
    train::set_blas_num_threads(aligned);
  }
  // The parts of a prediction, through the public pieces sample() is made of (which runs
  // under NoGradGuard too; the reference uses torch.inference_mode, PyTorch's fastest eager).
  torch::NoGradGuard no_grad;
  t.encode = time_runs(runs, [&] { policy->encode(obs); });
  const auto& cfg = policy->config();
  const auto sigmas = train::exponential_schedule(steps, cfg.edm);
  std::vector<Runs> per_step(static_cast<size_t>(steps));
  for (int r = 0; r < runs; ++r) {
    const auto cond = policy->encode(obs);
    size_t i = 0;
    train::ddim_sample(
        [&](const torch::Tensor& x, const torch::Tensor& sigma) {
          const Stopwatch w;
          auto d = policy->denoise(x, sigma, cond);
          per_step[i++].add(w);
          return d;
        },
        torch::randn({o.batch, cfg.horizon, cfg.action_dim}) * cfg.edm.sigma_max, sigmas);
  }
  for (const auto& s : per_step) t.denoise_steps.push_back(s.stats());
  const auto cond = policy->encode(obs);
  const auto x = torch::randn({o.batch, cfg.horizon, cfg.action_dim});
  const auto sigma = torch::full({o.batch}, 1.0f);
  t.backbone_pass = time_runs(runs, [&] { policy->denoise(x, sigma, cond); });
}

TrainTiming time_training(train::Policy& policy, int batch_size, int runs) {
  policy->train();
  const auto& cfg = policy->config();
  train::Batch batch;
  batch.observation = policy->example_observation(batch_size);
  batch.actions = torch::rand({batch_size, cfg.horizon, cfg.action_dim}) * 2 - 1;
  Runs step, fwd, bwd, bb;
  for (int r = 0; r <= runs; ++r) {  // run 0 is the warm-up
    policy->zero_grad();
    const Stopwatch t0;
    const auto loss = policy->loss(batch);
    const Stopwatch t1;
    loss.backward();
    const double step_wall = t0.wall_ms(), step_cpu = t0.cpu_ms();
    const double back_wall = t1.wall_ms(), back_cpu = t1.cpu_ms();
    torch::Tensor cond;
    {
      torch::NoGradGuard no_grad;
      cond = policy->encode(batch.observation);
    }
    // The score network alone: the same EDM loss with the observation tokens fixed.
    const Stopwatch t2;
    const auto sigma = train::sample_training_sigma(batch_size, cfg.edm);
    auto score = policy->score_network();
    train::edm_loss([&](const torch::Tensor& x_in,
                        const torch::Tensor& c_noise) { return score(x_in, c_noise, cond); },
                    batch.actions, sigma, torch::randn_like(batch.actions), {}, cfg.edm.sigma_data)
        .backward();
    if (r == 0) continue;
    bb.add(t2);
    bwd.wall.push_back(back_wall);
    bwd.cpu.push_back(back_cpu);
    fwd.wall.push_back(step_wall - back_wall);
    fwd.cpu.push_back(step_cpu - back_cpu);
    step.wall.push_back(step_wall);
    step.cpu.push_back(step_cpu);
  }
  policy->zero_grad();
  TrainTiming t;
  t.batch = batch_size;
  t.step = step.stats();
  t.forward = fwd.stats();
  t.backward = bwd.stats();
  t.backbone = bb.stats();
  return t;
}

// ------------------------------------------------------------------- the PyTorch reference

std::string shell_quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

std::string join(const std::vector<int>& v) {
  std::string s;
  for (int x : v) s += (s.empty() ? "" : ",") + std::to_string(x);
  return s;
}

// Runs the reference script on `config`; throws std::runtime_error with what went wrong.
ImplementationTiming run_reference(const PolicyBenchOptions& o, const train::PolicyConfig& config,
                                   int threads, int steps, const std::vector<int>& train_batches) {
  if (!std::filesystem::exists(o.reference_script))
    throw std::runtime_error("reference script " + o.reference_script + " not found");
  const auto dir = std::filesystem::temp_directory_path();
  const auto path =
      dir / ("pmp-policy-bench-" + std::to_string(::getpid()) + "-" + config.name + ".json");
  {
    std::ofstream out(path);
    out << train::policy_config_to_json(config).dump();
    if (!out) throw std::runtime_error("cannot write " + path.string());
  }
  const std::string cmd = shell_quote(o.python) + " " + shell_quote(o.reference_script) +
                          " --config " + shell_quote(path.string()) + " --threads " +
                          std::to_string(threads) + " --batch " + std::to_string(o.batch) +
                          " --steps " + std::to_string(steps) + " --runs " +
                          std::to_string(std::max(1, o.runs)) + " --train-batches '" +
                          join(train_batches) + "' --train-runs " + std::to_string(o.train_runs);
  std::string output;
  FILE* pipe = ::popen(cmd.c_str(), "r");
  if (!pipe) {
    std::filesystem::remove(path);
    throw std::runtime_error("cannot run " + o.python);
  }
  char buf[4096];
  for (size_t n; (n = std::fread(buf, 1, sizeof buf, pipe)) > 0;) output.append(buf, n);
  const int status = ::pclose(pipe);
  std::filesystem::remove(path);
  if (status != 0)
    throw std::runtime_error(o.python + " " + o.reference_script + " failed (status " +
                             std::to_string(status) + "; its messages are above)");
  try {
    return ImplementationTiming::from_json(nlohmann::json::parse(output));
  } catch (const nlohmann::json::exception& e) {
    throw std::runtime_error("cannot read the reference's output: " + std::string(e.what()));
  }
}

// ------------------------------------------------------------------------------- printing

std::string fmt(const char* format, double a, double b = 0, double c = 0) {
  char buf[256];
  std::snprintf(buf, sizeof buf, format, a, b, c);
  return buf;
}

// C++ / PyTorch of the CPU-time medians (robust on a loaded machine) and of the wall minima.
double cpu_ratio(const TimingStats& a, const TimingStats& b) {
  return b.cpu_median_ms > 0 ? a.cpu_median_ms / b.cpu_median_ms : 0;
}
double wall_ratio(const TimingStats& a, const TimingStats& b) {
  return b.min_ms > 0 ? a.min_ms / b.min_ms : 0;
}

// One table row: label, C++ wall min / median and CPU median, then the same for PyTorch and
// the ratios when the reference ran.
std::string row(const std::string& label, const TimingStats& cpp, const TimingStats* ref) {
  char buf[256];
  std::snprintf(buf, sizeof buf, "%-34s %9.2f %9.2f %9.2f", label.c_str(), cpp.min_ms,
                cpp.median_ms, cpp.cpu_median_ms);
  std::string s = buf;
  if (ref && ref->runs > 0) {
    std::snprintf(buf, sizeof buf, " | %9.2f %9.2f %9.2f | %6.2f %6.2f", ref->min_ms,
                  ref->median_ms, ref->cpu_median_ms, cpu_ratio(cpp, *ref), wall_ratio(cpp, *ref));
    s += buf;
  }
  return s + "\n";
}

const TimingStats* find_train(const std::optional<ImplementationTiming>& ref, int batch,
                              TimingStats TrainTiming::*field) {
  if (!ref) return nullptr;
  for (const auto& t : ref->train)
    if (t.batch == batch) return &(t.*field);
  return nullptr;
}

}  // namespace

std::string default_policy_reference_script() { return PMP_POLICY_REFERENCE_SCRIPT; }

std::vector<std::string> policy_bench_suite() {
  return {"tiny-xyz", "tiny-pmp", "robocasa", "robocasa-pmp"};
}

// ---------------------------------------------------------------------------- statistics

TimingStats TimingStats::of(std::vector<double> ms, std::vector<double> cpu_ms) {
  TimingStats t;
  t.runs = int(ms.size());
  if (ms.empty()) return t;
  std::sort(ms.begin(), ms.end());
  t.min_ms = ms.front();
  t.median_ms = median(ms);
  if (!cpu_ms.empty()) {
    t.cpu_min_ms = *std::min_element(cpu_ms.begin(), cpu_ms.end());
    t.cpu_median_ms = median(cpu_ms);
  }
  // Nearest-rank p99: with fewer than 100 runs it is the slowest run.
  t.p99_ms = ms[std::min(ms.size() - 1, size_t(std::ceil(0.99 * double(ms.size()))) - 1)];
  return t;
}

TimingStats TimingStats::from_json(const nlohmann::json& j) {
  TimingStats t;
  t.min_ms = j.at("min_ms").get<double>();
  t.median_ms = j.at("median_ms").get<double>();
  t.p99_ms = j.at("p99_ms").get<double>();
  t.runs = j.at("runs").get<int>();
  t.cpu_min_ms = j.value("cpu_min_ms", 0.0);
  t.cpu_median_ms = j.value("cpu_median_ms", 0.0);
  return t;
}

nlohmann::ordered_json TimingStats::to_json() const {
  return {{"min_ms", min_ms},         {"median_ms", median_ms},         {"p99_ms", p99_ms},
          {"cpu_min_ms", cpu_min_ms}, {"cpu_median_ms", cpu_median_ms}, {"runs", runs}};
}

double TrainTiming::samples_per_s() const {
  return step.median_ms > 0 ? 1000.0 * batch / step.median_ms : 0;
}

nlohmann::ordered_json TrainTiming::to_json() const {
  return {{"batch", batch},
          {"step", step.to_json()},
          {"forward", forward.to_json()},
          {"backward", backward.to_json()},
          {"backbone_forward_backward", backbone.to_json()},
          {"samples_per_s", samples_per_s()}};
}

nlohmann::ordered_json ImplementationTiming::to_json() const {
  nlohmann::ordered_json steps = nlohmann::ordered_json::array(),
                         train_j = nlohmann::ordered_json::array();
  for (const auto& s : denoise_steps) steps.push_back(s.to_json());
  for (const auto& t : train) train_j.push_back(t.to_json());
  return {{"parameters", parameters},
          {"predict", predict.to_json()},
          {"encode", encode.to_json()},
          {"denoise_steps", steps},
          {"backbone_pass", backbone_pass.to_json()},
          {"train", train_j}};
}

ImplementationTiming ImplementationTiming::from_json(const nlohmann::json& j) {
  ImplementationTiming t;
  t.parameters = j.at("parameters").get<int64_t>();
  t.predict = TimingStats::from_json(j.at("predict"));
  t.encode = TimingStats::from_json(j.at("encode"));
  t.backbone_pass = TimingStats::from_json(j.at("backbone_pass"));
  for (const auto& s : j.at("denoise_steps")) t.denoise_steps.push_back(TimingStats::from_json(s));
  for (const auto& e : j.at("train")) {
    TrainTiming tt;
    tt.batch = e.at("batch").get<int>();
    tt.step = TimingStats::from_json(e.at("step"));
    tt.forward = TimingStats::from_json(e.at("forward"));
    tt.backward = TimingStats::from_json(e.at("backward"));
    tt.backbone = TimingStats::from_json(e.at("backbone_forward_backward"));
    t.train.push_back(tt);
  }
  return t;
}

bool PresetBench::parameters_equal() const {
  return !reference || reference->parameters == cpp.parameters;
}

nlohmann::ordered_json PresetBench::to_json() const {
  nlohmann::ordered_json j = {{"preset", preset},
                              {"parameters", cpp.parameters},
                              {"skipped_train_batches", skipped_train_batches},
                              {"cpp", cpp.to_json()}};
  if (predict_blas_default) {
    j["predict_openblas_default_threads"] = {
        {"openblas_threads", blas_default_threads},
        {"predict", predict_blas_default->to_json()},
        {"over_fixed_cpu_median", cpu_ratio(*predict_blas_default, cpp.predict)},
        {"over_fixed_wall_min", wall_ratio(*predict_blas_default, cpp.predict)}};
  }
  if (!reference) {
    j["pytorch"] = nullptr;
    j["pytorch_error"] = reference_error;
    return j;
  }
  j["pytorch"] = reference->to_json();
  j["parameters_equal"] = parameters_equal();
  nlohmann::ordered_json cpu, wall;
  const auto add = [&](const std::string& key, const TimingStats& c, const TimingStats& p) {
    cpu[key] = cpu_ratio(c, p);
    wall[key] = wall_ratio(c, p);
  };
  add("predict", cpp.predict, reference->predict);
  add("encode", cpp.encode, reference->encode);
  add("backbone_pass", cpp.backbone_pass, reference->backbone_pass);
  for (const auto& t : cpp.train)
    if (const auto* ref = find_train(reference, t.batch, &TrainTiming::step))
      add("train_step_batch_" + std::to_string(t.batch), t.step, *ref);
  j["cpp_over_pytorch"] = {{"cpu_median", cpu}, {"wall_min", wall}};
  return j;
}

bool PolicyBenchReport::parameters_equal() const {
  return std::all_of(presets.begin(), presets.end(),
                     [](const PresetBench& p) { return p.parameters_equal(); });
}

nlohmann::ordered_json PolicyBenchReport::to_json() const {
  nlohmann::ordered_json list = nlohmann::ordered_json::array();
  for (const auto& p : presets) list.push_back(p.to_json());
  return {{"device", "cpu"},
          {"dtype", "float32"},
          {"libtorch", TORCH_VERSION},
          {"threads", threads},
          {"batch", options.batch},
          {"paper_rtx5080_ms", {{"pmp-xyz", 2.9}, {"pmp", 3.9}}},
          {"parameters_equal", parameters_equal()},
          {"presets", list}};
}

std::string PolicyBenchReport::table() const {
  std::string s = "policy benchmark: CPU, float32, LibTorch " + std::string(TORCH_VERSION) + ", " +
                  std::to_string(threads) + " intra-op thread(s), inference batch " +
                  std::to_string(options.batch) + "\n";
  s += "for scale, the paper (RTX 5080 GPU, ConvNeXt-V2, batch 1): PMP-xyz 2.9 ms, PMP 3.9 ms\n";
  for (const auto& p : presets) {
    const auto* ref = p.reference ? &*p.reference : nullptr;
    s += "\n" + p.preset + ": " + fmt("%.3fM", double(p.cpp.parameters) / 1e6) + " parameters";
    if (ref)
      s += fmt(", PyTorch reference %.3fM", double(ref->parameters) / 1e6) +
           (p.parameters_equal() ? " (equal)" : " (MISMATCH)");
    s += "\n";
    s += ref ? "                                   ----------- C++ -----------   --------- PyTorch "
               "--------- C++/PyTorch\n"
             : "                                   ----------- C++ -----------\n";
    s += "                                    wall min  wall med  cpu med";
    s += ref ? " |  wall min  wall med   cpu med |    cpu wall\n" : "\n";
    const int steps = int(p.cpp.denoise_steps.size());
    s += row("prediction (encoders + " + std::to_string(steps) + " steps)", p.cpp.predict,
             ref ? &ref->predict : nullptr);
    s += row("  encoders + language (once)", p.cpp.encode, ref ? &ref->encode : nullptr);
    for (int i = 0; i < steps; ++i)
      s += row(
          "  denoising step " + std::to_string(i + 1), p.cpp.denoise_steps[size_t(i)],
          ref && size_t(i) < ref->denoise_steps.size() ? &ref->denoise_steps[size_t(i)] : nullptr);
    s += row("  one backbone pass", p.cpp.backbone_pass, ref ? &ref->backbone_pass : nullptr);
    if (p.predict_blas_default)
      s += row("prediction, OpenBLAS at " + std::to_string(p.blas_default_threads) + " threads",
               *p.predict_blas_default, nullptr) +
           fmt("  (the path before set_num_threads: %.1fx the CPU time, %.1fx the wall min)\n",
               cpu_ratio(*p.predict_blas_default, p.cpp.predict),
               wall_ratio(*p.predict_blas_default, p.cpp.predict));
    for (const auto& t : p.cpp.train) {
      const auto* rs = find_train(p.reference, t.batch, &TrainTiming::step);
      s += row(
          "training step, batch " + std::to_string(t.batch) + fmt(" (%.0f/s)", t.samples_per_s()),
          t.step, rs);
      s += row("  forward", t.forward, find_train(p.reference, t.batch, &TrainTiming::forward));
      s += row("  backward", t.backward, find_train(p.reference, t.batch, &TrainTiming::backward));
      s += row("  backbone forward + backward", t.backbone,
               find_train(p.reference, t.batch, &TrainTiming::backbone));
    }
    for (int b : p.skipped_train_batches)
      s +=
          "training step, batch " + std::to_string(b) + ": skipped (paper-sized; --full runs it)\n";
    if (!ref && !p.reference_error.empty()) s += "PyTorch reference: " + p.reference_error + "\n";
  }
  s += "\nms per run: wall-clock min and median, and the median of the process's CPU time (all "
       "threads; a loaded machine inflates it far less than wall time). C++/PyTorch: ratio of "
       "the CPU medians and of the wall minima; below 1 the C++ path is faster.\n";
  return s;
}

PolicyBenchReport run_policy_bench(const PolicyBenchOptions& o) {
  PolicyBenchReport r;
  r.options = o;
  r.threads = o.threads > 0 ? o.threads : int(std::max(1u, std::thread::hardware_concurrency()));
  r.steps = o.steps;
  const int blas_default = train::blas_num_threads();  // OpenBLAS's own choice, before ours
  train::set_num_threads(r.threads);
  const auto say = [&](const std::string& s) {
    if (o.progress) o.progress(s);
  };
  std::vector<train::PolicyConfig> configs;
  for (const auto& name : o.presets) configs.push_back(train::preset(name));  // throws early
  for (const auto& config : configs) {
    PresetBench p;
    p.preset = config.name;
    torch::manual_seed(0);
    train::Policy policy(config);
    p.cpp.parameters = policy->parameter_counts().total;
    const int steps = o.steps > 0 ? o.steps : config.edm.sampling_steps;
    std::vector<int> batches = o.train_batches;
    std::sort(batches.begin(), batches.end());
    batches.erase(std::unique(batches.begin(), batches.end()), batches.end());
    if (p.cpp.parameters > kPaperSized && !o.full && batches.size() > 1) {
      p.skipped_train_batches.assign(batches.begin() + 1, batches.end());
      batches.resize(1);
    }
    say(p.preset + ": C++ inference, " + std::to_string(o.runs) + " predictions");
    p.blas_default_threads = blas_default;
    time_inference(policy, o, steps, p.cpp, blas_default, &p.predict_blas_default);
    for (int b : batches) {
      say(p.preset + ": C++ training, batch " + std::to_string(b));
      p.cpp.train.push_back(time_training(policy, b, std::max(1, o.train_runs)));
    }
    if (!o.reference_script.empty()) {
      say(p.preset + ": PyTorch eager reference (" + o.python + ")");
      try {
        p.reference = run_reference(o, config, r.threads, steps, batches);
      } catch (const std::exception& e) {
        p.reference_error = e.what();
      }
    } else {
      p.reference_error = "not run (--reference off)";
    }
    r.presets.push_back(std::move(p));
  }
  return r;
}

}  // namespace pmp::bench
