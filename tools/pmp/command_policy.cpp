// `pmp policy presets|config` and `pmp bench policy`: the policy presets with their parameter
// counts, and the policy latency / training-step benchmark (benchmarks/train/policy_bench.hpp).
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>

#include "cli.hpp"
#include "pmp/train/policy_config.hpp"
#include "train/policy_bench.hpp"

namespace pmp::cli {
namespace {

train::PolicyConfig preset_or_throw(const std::string& name) {
  try {
    return train::preset(name);
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
}

void register_presets(CLI::App* policy) {
  auto* sub = policy->add_subcommand("presets", "List the policy presets with parameter counts");
  sub->footer(
      "Builds each preset on the CPU (random weights) and counts its trainable parameters: "
      "encoders (with FiLM, projections and fusion), language, and the score network. The "
      "paper column is PointMapPolicy's count for that setting; the description says which "
      "configuration the count is.");
  auto json = std::make_shared<bool>(false);
  sub->add_flag("--json", *json, "Print JSON on stdout instead of the table");
  set_body(sub, [json] {
    nlohmann::ordered_json out = nlohmann::ordered_json::array();
    if (!*json)
      std::printf("%-14s %9s %9s %9s %9s %6s  %s\n", "preset", "params", "encoders", "language",
                  "backbone", "paper", "configuration");
    for (const auto& p : train::preset_list()) {
      const auto n = train::count_parameters(train::preset(p.name));
      const auto m = [](int64_t v) { return double(v) / 1e6; };
      if (*json) {
        out.push_back({{"name", p.name},
                       {"parameters", n.total},
                       {"encoders", n.encoders},
                       {"language", n.language},
                       {"backbone", n.backbone},
                       {"paper", p.paper_params},
                       {"configuration", p.description}});
      } else {
        std::printf("%-14s %8.2fM %8.2fM %8.3fM %8.2fM %6s  %s\n", p.name.c_str(), m(n.total),
                    m(n.encoders), m(n.language), m(n.backbone),
                    p.paper_params.empty() ? "-" : p.paper_params.c_str(), p.description.c_str());
        std::fflush(stdout);
      }
    }
    if (*json) std::printf("%s\n", out.dump(2).c_str());
    return kExitOk;
  });
}

void register_config(CLI::App* policy) {
  auto* sub = policy->add_subcommand("config", "Print a preset's configuration as JSON");
  sub->footer("The JSON is the policy configuration format (train/policy_config.hpp).");
  auto name = std::make_shared<std::string>();
  sub->add_option("--preset", *name, "Preset name (see `pmp policy presets`)")->required();
  set_body(sub, [name] {
    std::printf("%s\n", train::policy_config_to_json(preset_or_throw(*name)).dump(2).c_str());
    return kExitOk;
  });
}

void register_bench_policy(CLI::App* bench) {
  auto* sub = bench->add_subcommand("policy", "Policy inference latency and training step time");
  sub->footer(
      "Builds each preset with random weights and times, on random inputs of its image sizes: "
      "one prediction (encoders once + the DDIM steps, default 4) with a breakdown into the "
      "encoders, each denoising step and one backbone pass, and training steps (loss forward + "
      "backward, and the backbone's forward + backward alone) at each --train-batch. The same "
      "model in PyTorch eager (benchmarks/train/policy_reference.py, an independent Python "
      "implementation, run by --python) is measured in the same run with the same threads; its "
      "parameter count must equal the C++ one (exit 1 otherwise) and the C++/PyTorch ratios "
      "are printed. Each time is given as wall-clock min and median and as the median of the "
      "process's CPU time, which a loaded machine inflates far less. The paper's GPU figures "
      "(2.9 ms PMP-xyz, 3.9 ms PMP, RTX 5080) are printed for scale. --suite runs the standard "
      "set: PMP-xyz and PMP at the small preset and at RoboCasa's (the paper-sized presets run "
      "only their smallest training batch unless --full; --quick makes the whole suite take a "
      "few minutes on 2 cores). CPU, float32. Progress goes to stderr.");
  auto o = std::make_shared<bench::PolicyBenchOptions>();
  auto json = std::make_shared<bool>(false);
  auto suite = std::make_shared<bool>(false);
  auto quick = std::make_shared<bool>(false);
  auto reference = std::make_shared<std::string>(bench::default_policy_reference_script());
  sub->add_option("--preset", o->presets, "Preset names, one or more (default tiny-pmp)")
      ->delimiter(',');
  sub->add_flag("--suite", *suite,
                "Benchmark tiny-xyz, tiny-pmp, robocasa and robocasa-pmp (PMP-xyz and PMP)");
  sub->add_flag("--quick", *quick, "5 predictions, 1 training step, training batch 32 only");
  sub->add_flag("--full", o->full, "Paper-sized presets also run the larger training batches");
  sub->add_option("--batch", o->batch, "Inference batch (default 1)")->check(CLI::Range(1, 4096));
  sub->add_option("--runs", o->runs, "Timed predictions (default 20)")
      ->check(CLI::Range(1, 100000));
  sub->add_option("--train-batch", o->train_batches,
                  "Training-step batches, one or more (default 32 128); 0 skips training")
      ->delimiter(',')
      ->check(CLI::Range(0, 4096));
  sub->add_option("--train-runs", o->train_runs, "Timed training steps per batch (default 3)")
      ->check(CLI::Range(1, 1000));
  sub->add_option("--steps", o->steps, "DDIM steps (default: the preset's, 4)")
      ->check(CLI::Range(0, 1000));
  sub->add_option("--threads", o->threads, "CPU threads (default: every hardware thread)")
      ->check(CLI::Range(0, 256));
  sub->add_option("--reference", *reference,
                  "PyTorch reference script, or \"off\" for C++ only (default: the source tree's "
                  "benchmarks/train/policy_reference.py)");
  sub->add_option("--python", o->python,
                  "Interpreter with torch for the reference "
                  "(default /usr/bin/python3)");
  sub->add_flag("--json", *json, "Print JSON on stdout instead of the table");
  set_body(sub, [sub, o, json, suite, quick, reference] {
    if (*suite) o->presets = bench::policy_bench_suite();
    if (o->presets.empty()) throw UsageError("--preset: expected at least one preset name");
    for (const auto& p : o->presets) (void)preset_or_throw(p);
    if (*quick) {
      if (sub->count("--runs") == 0) o->runs = 5;
      if (sub->count("--train-runs") == 0) o->train_runs = 1;
      if (sub->count("--train-batch") == 0) o->train_batches = {32};
    }
    std::erase(o->train_batches, 0);
    o->reference_script = *reference == "off" ? "" : *reference;
    o->progress = [](const std::string& line) {
      std::fprintf(stderr, "bench: %s\n", line.c_str());
    };
    const auto report = bench::run_policy_bench(*o);
    if (*json)
      std::printf("%s\n", report.to_json().dump(2).c_str());
    else
      std::fputs(report.table().c_str(), stdout);
    std::fflush(stdout);
    if (!report.parameters_equal())
      throw UserError("the PyTorch reference's parameter count differs from the C++ policy's");
    return kExitOk;
  });
}

}  // namespace

void register_policy(CLI::App& app) {
  auto* policy = app.add_subcommand("policy", "Policy presets and configurations");
  policy->require_subcommand(1);
  register_presets(policy);
  register_config(policy);
  register_bench_policy(app.get_subcommand("bench"));
}

}  // namespace pmp::cli
