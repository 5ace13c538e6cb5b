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
      "Builds the preset with random weights and times, on random inputs of its image sizes: "
      "one prediction (encoders once + the DDIM steps, default 4) with min/median/p99 over "
      "--runs runs, the encoders alone, one backbone pass, and a training step (loss forward + "
      "backward) at --train-batch. CPU, float32. Progress goes to stderr.");
  auto o = std::make_shared<bench::PolicyBenchOptions>();
  auto json = std::make_shared<bool>(false);
  sub->add_option("--preset", o->preset, "Preset name (default tiny-pmp)");
  sub->add_option("--batch", o->batch, "Inference batch (default 1)")->check(CLI::Range(1, 4096));
  sub->add_option("--runs", o->runs, "Timed predictions (default 20)")
      ->check(CLI::Range(1, 100000));
  sub->add_option("--train-batch", o->train_batch, "Training-step batch; 0 skips (default 32)")
      ->check(CLI::Range(0, 4096));
  sub->add_option("--train-runs", o->train_runs, "Timed training steps (default 3)")
      ->check(CLI::Range(1, 1000));
  sub->add_option("--steps", o->steps, "DDIM steps (default: the preset's, 4)")
      ->check(CLI::Range(0, 1000));
  sub->add_option("--threads", o->threads, "LibTorch threads (default: every hardware thread)")
      ->check(CLI::Range(0, 256));
  sub->add_flag("--json", *json, "Print JSON on stdout instead of the table");
  set_body(sub, [o, json] {
    (void)preset_or_throw(o->preset);
    o->progress = [](const std::string& line) {
      std::fprintf(stderr, "bench: %s\n", line.c_str());
    };
    const auto report = bench::run_policy_bench(*o);
    if (*json)
      std::printf("%s\n", report.to_json().dump(2).c_str());
    else
      std::fputs(report.table().c_str(), stdout);
    std::fflush(stdout);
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
