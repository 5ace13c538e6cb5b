// `pmp eval`: closed-loop rollouts of a checkpoint (or the scripted expert, or random actions)
// on the built-in task suite, and offline metrics on a dataset. `pmp report`: Markdown + HTML
// comparing runs and evaluations. See evaluate/README.md.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "cli.hpp"
#include "pmp/core/file.hpp"
#include "pmp/evaluate/client.hpp"
#include "pmp/evaluate/report.hpp"
#include "pmp/evaluate/rollout.hpp"
#include "sampling_options.hpp"
#if PMP_WITH_TORCH
#include "pmp/evaluate/policy_eval.hpp"
#endif

namespace pmp::cli {

namespace fs = std::filesystem;

namespace {

/// A task's median closest approach to its target, cm ("-" when it names none).
std::string closest_cm(const evaluate::EvalResults& r, const std::string& task) {
  const double d = evaluate::median_target_distance(r.episodes, task);
  if (d < 0) return "-";
  char b[32];
  std::snprintf(b, sizeof b, "%.1f", d * 100);
  return b;
}

void print_summary(const evaluate::EvalResults& r) {
  std::printf("%-22s %-12s %9s %7s %16s %10s %12s\n", "task", "category", "episodes", "success",
              "95% Wilson", "mean steps", "closest (cm)");
  auto row = [&](const std::string& name, const std::string& cat, const evaluate::SuccessStats& s) {
    std::printf("%-22s %-12s %5lld/%-3lld %6.1f%%  [%5.1f, %5.1f]%% %10.1f %12s\n", name.c_str(),
                cat.c_str(), (long long)s.successes, (long long)s.episodes, s.rate * 100,
                s.ci.lo * 100, s.ci.hi * 100, s.mean_steps, closest_cm(r, name).c_str());
  };
  for (const auto& t : r.tasks) row(t.task, t.category, t.stats);
  std::printf("%-22s %-12s %9s %6.1f%%\n", "average (of tasks)", "", "", r.average.rate * 100);
  if (r.chain) {
    std::printf("chains: %lld, average length %.2f of %d; in a row:", (long long)r.chain->chains,
                r.chain->average_length, r.chain->length);
    for (double v : r.chain->success_at) std::printf(" %.0f%%", v * 100);
    std::printf("\n");
  }
  if (r.act_ms.count)
    std::printf("latency per chunk: median %.2f ms, p99 %.2f ms (%lld chunks)\n", r.act_ms.median,
                r.act_ms.p99, (long long)r.act_ms.count);
  std::printf("%.1f s\n", r.elapsed_s);
}

std::vector<std::string> split_list(const std::vector<std::string>& items) {
  std::vector<std::string> out;
  for (const auto& item : items) {
    size_t start = 0;
    while (start <= item.size()) {
      const size_t end = item.find(',', start);
      const std::string part = item.substr(start, end == std::string::npos ? end : end - start);
      if (!part.empty()) out.push_back(part);
      if (end == std::string::npos) break;
      start = end + 1;
    }
  }
  return out;
}

void register_eval_command(CLI::App& app) {
  auto* sub = app.add_subcommand(
      "eval", "Evaluate a policy closed-loop on the built-in tasks, or offline on a dataset");
  struct Args {
    std::string checkpoint, out, data, label, split = "auto", server, token, ablate;
    std::string action_mode = "joints";
    bool expert = false, random = false, chain = false, json = false, keep_going = false;
    bool teacher_forced = false, policy_drives = false;
    std::vector<std::string> tasks;
    int episodes = 10, threads = 0, execute = 0, sampling_steps = 0, save_rollouts = 1;
    evaluate::RunnerOptions runner;      ///< --samples, --temperature, ...
    evaluate::ChunkExecution execution;  ///< --ensemble*, --binary-gripper
    int chains = 0, chain_length = 5, width = 96, height = 96, max_steps = 0;
    int64_t max_batches = 0;
    uint64_t seed = 100000000;
    double noise = 1.0;
    double joint_error = 0;
    double object_state_error = 0;
  };
  auto a = std::make_shared<Args>();
  sub->add_option("--checkpoint", a->checkpoint, "Training run directory (or checkpoint file)");
  sub->add_flag("--expert", a->expert, "Evaluate the scripted expert through the same rollouts");
  sub->add_flag("--random", a->random, "Evaluate random actions (the floor to beat)");
  sub->add_option("--server", a->server,
                  "HOST:PORT of a `pmp serve`: run the policy through the server instead of "
                  "in-process (same seeds give the same chunks, so the same results)");
  sub->add_option("--token", a->token, "Shared token of the server (--server)");
  sub->add_option("--tasks", a->tasks, "Tasks, comma-separated (default: every task)");
  sub->add_option("--episodes", a->episodes, "Episodes per task")
      ->capture_default_str()
      ->check(CLI::Range(0, 100000));
  CLI::Option* seed_option =
      sub->add_option("--seed", a->seed,
                      "Seed of episode 0 (episode i uses seed + i; training demos use 0, 1, ...); "
                      "with --data, the seed of the loss and sampling noise (default: the run's, "
                      "so --split val reports the run's validation numbers)")
          ->capture_default_str();
  sub->add_option("--threads", a->threads, "Parallel rollouts (0: one per core)")
      ->capture_default_str()
      ->check(CLI::Range(0, 1024));
  sub->add_option("--out", a->out, "Output directory (default: RUN_DIR/eval, or eval-<kind>)");
  sub->add_option("--label", a->label, "Variant name in results and reports");
  sub->add_flag("--chain", a->chain, "Also run CALVIN-style chains of instructions in a row");
  sub->add_option("--chains", a->chains, "Chains to run with --chain (default: --episodes)")
      ->check(CLI::Range(0, 100000));
  sub->add_option("--chain-length", a->chain_length, "Instructions per chain")
      ->capture_default_str()
      ->check(CLI::Range(1, 100));
  sub->add_option("--execute", a->execute,
                  "Actions of each predicted chunk executed open loop before re-planning "
                  "(0: the whole chunk)")
      ->capture_default_str()
      ->check(CLI::Range(0, 10000));
  sub->add_option("--ensemble", a->execution.ensemble,
                  "Temporal ensembling (ACT): re-plan at every control step and execute the "
                  "weighted mean of every prediction covering the step, the i-th oldest weighted "
                  "exp(-M * i) (0: plain mean; M < 0 favours the newest); excludes --execute "
                  "(default off)")
      ->check(CLI::Range(-100.0, 100.0));
  sub->add_option("--ensemble-window", a->execution.ensemble_window,
                  "--ensemble over the newest K predictions only (0: all that cover the step)")
      ->capture_default_str()
      ->check(CLI::Range(0, 10000));
  sub->add_option("--ensemble-tolerance", a->execution.ensemble_tolerance,
                  "--ensemble: fade older predictions that disagree with the newest, weight "
                  "x exp(-d^2 / 2 TOL^2), d in action units (rad, m); 0: off")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 100.0));
  sub->add_flag_function(
      "--binary-gripper",
      [a](int64_t) { a->execution.gripper_open = float(sim::kMaxGripperWidth); },
      "Snap the predicted gripper width to fully open or closed, whichever is nearer");
  add_sampling_options(sub, a->runner);
  sub->add_option("--sampling-steps", a->sampling_steps, "DDIM steps per chunk (0: the policy's)")
      ->capture_default_str();
  sub->add_option("--save-rollouts", a->save_rollouts,
                  "Rollouts per task saved as PNG strips and GIFs per camera, and step by step "
                  "as the dataset OUT/recordings (with the predicted chunks; pmp view OUT)")
      ->capture_default_str()
      ->check(CLI::Range(0, 1000));
  sub->add_option("--max-steps", a->max_steps, "Control steps per episode (0: the task's)")
      ->capture_default_str();
  sub->add_option("--width", a->width, "Camera width for --expert/--random (a policy sets its own)")
      ->capture_default_str();
  sub->add_option("--height", a->height, "Camera height for --expert/--random")
      ->capture_default_str();
  sub->add_option("--noise", a->noise, "Expert noise scale (--expert)")->capture_default_str();
  sub->add_option("--action-mode", a->action_mode,
                  "--expert/--random: joints (joint targets) or pose (TCP pose commands solved "
                  "by IK); a policy's mode follows its action stream")
      ->check(CLI::IsMember({"joints", "pose"}))
      ->capture_default_str();
  sub->add_option("--joint-error", a->joint_error,
                  "--expert: add a Gaussian offset of this std (rad) to each joint target, "
                  "redrawn every 5 steps: how much joint-space error a task tolerates")
      ->check(CLI::NonNegativeNumber);
  sub->add_option("--object-state-error", a->object_state_error,
                  "Add a Gaussian offset of this std (m), one per episode, to the target and goal "
                  "positions in the object state a policy reads: how much localisation error "
                  "the privileged-state lane tolerates")
      ->check(CLI::NonNegativeNumber);
  sub->add_flag("--teacher-forced", a->teacher_forced,
                "The expert drives each episode while the policy predicts a chunk from the live "
                "observation at every step: per-index and along/across-path error against the "
                "expert's actions (compare with --data on the demonstrations of the same seeds)");
  sub->add_flag("--policy-drives", a->policy_drives,
                "--teacher-forced: the policy drives (first action of each chunk) and the "
                "expert's plan labels every step: how fast the error compounds");
  sub->add_option("--data", a->data,
                  "Offline evaluation on this dataset instead of rollouts: denoising loss and "
                  "action-chunk MSE on held-out episodes");
  sub->add_option("--ablate", a->ablate,
                  "Offline: permute one input across each batch (rgb, pointmap, state, "
                  "object_state, language) and report how the loss and action error change")
      ->check(CLI::IsMember({"rgb", "pointmap", "state", "object_state", "language"}));
  sub->add_option("--split", a->split, "Offline split: auto, val (held out), train or all")
      ->capture_default_str();
  sub->add_option("--max-batches", a->max_batches, "Offline: batches to read (0: all)")
      ->capture_default_str();
  sub->add_flag("--json", a->json, "Print the results JSON on stdout instead of the table");
  sub->footer(
      "Closed loop: each task runs --episodes episodes; the policy predicts a chunk of H "
      "actions from the current observation, --execute of them run open loop, then it "
      "re-plans, until the task succeeds or its step limit. Success rates come with 95 % "
      "Wilson intervals. Writes OUT/results.json (read by `pmp report`) and OUT/rollouts/.");
  set_body(sub, [a, seed_option] {
    const int kinds =
        int(!a->checkpoint.empty()) + int(a->expert) + int(a->random) + int(!a->server.empty());
    if (kinds != 1)
      throw UsageError("eval: give exactly one of --checkpoint, --server, --expert, --random");
    if (a->policy_drives && !a->teacher_forced)
      throw UsageError("eval --policy-drives goes with --teacher-forced");
    if (a->teacher_forced && (a->checkpoint.empty() || !a->data.empty()))
      throw UsageError("eval --teacher-forced needs --checkpoint and no --data");
    if (!a->ablate.empty() && a->data.empty())
      throw UsageError("eval --ablate needs --data (it is an offline measurement)");
    if (a->execution.ensemble && a->execute > 0)
      throw UsageError(
          "eval --ensemble re-plans at every step and executes the mean; it "
          "excludes --execute");
    using evaluate::PolicyKind;
    const PolicyKind kind = a->expert            ? PolicyKind::kExpert
                            : a->random          ? PolicyKind::kRandom
                            : !a->server.empty() ? PolicyKind::kServer
                                                 : PolicyKind::kCheckpoint;
    const std::string kind_name = evaluate::policy_kind_name(kind);
    fs::path out = a->out;
    if (out.empty())
      out = kind == PolicyKind::kCheckpoint
                ? fs::path(a->checkpoint) / (a->teacher_forced ? "eval-teacher-forced"
                                             : a->data.empty() ? "eval"
                                                               : "eval-offline")
                : fs::path("eval-" + kind_name);
    std::string label = a->label;
    if (label.empty()) {
      fs::path p =
          fs::absolute(a->checkpoint.empty() ? fs::path(kind_name) : fs::path(a->checkpoint))
              .lexically_normal();
      if (p.filename().empty()) p = p.parent_path();
      label = kind == PolicyKind::kCheckpoint ? p.filename().string() : kind_name;
    }
    evaluate::EvalResults results;
    fs::create_directories(out);
    if (a->teacher_forced) {
#if PMP_WITH_TORCH
      evaluate::TeacherForcedOptions t;
      t.tasks = split_list(a->tasks);
      t.episodes = a->episodes;
      t.seed = a->seed;
      t.threads = threads_or_cores(a->threads);
      t.noise = a->noise;
      t.driver =
          a->policy_drives ? evaluate::TeacherDriver::kPolicy : evaluate::TeacherDriver::kExpert;
      evaluate::RunnerOptions ro;
      ro.sampling_steps = a->sampling_steps;
      ro.unknown_instruction_as_none = true;
      auto replicas = std::make_shared<evaluate::PolicyReplicas>(
          evaluate::load_policy_replicas(a->checkpoint, t.threads, ro));
      evaluate::fit_env_to_policy(replicas->runners[0]->metadata(), t.env);
      WorkerProgress progress("teacher-forced " + label);
      t.progress = progress.callback();
      nlohmann::json tf = evaluate::teacher_forced_suite(
          t, [&](int w) -> evaluate::ActionSource& { return *replicas->runners[size_t(w)]; });
      progress.finish();
      tf["checkpoint"] = evaluate::to_json(replicas->checkpoint);
      tf["variant"] = label;
      pmp::write_file_atomic_or_throw(out / "teacher_forced.json", tf.dump(2) + "\n");
      if (a->json) {
        std::printf("%s\n", tf.dump(2).c_str());
      } else {
        std::printf("%-16s %9s %11s %11s %11s %9s\n", "task", "rms", "along", "across", "rms[k=0]",
                    tf["driver"] == "policy" ? "success" : "");
        auto row = [&](const std::string& name, const nlohmann::json& j) {
          const auto num = [](const nlohmann::json& v) {
            return v.is_number() ? v.get<double>() : std::nan("");
          };
          std::printf("%-16s %9.4f %11.4f %11.4f %11.4f", name.c_str(), num(j["action_rms"]),
                      num(j["along_path_rms"]), num(j["across_path_rms"]),
                      num(j["rms_per_index"][0]));
          if (j.contains("success_rate"))
            std::printf(" %8.1f%%", j["success_rate"].get<double>() * 100);
          std::printf("\n");
        };
        for (const auto& [task, j] : tf["tasks"].items()) row(task, j);
        row("all", tf["all"]);
      }
      std::fprintf(stderr, "wrote %s\n", (out / "teacher_forced.json").c_str());
      return kExitOk;
#else
      throw UserError("eval --teacher-forced: this pmp was built without LibTorch");
#endif
    }
    if (!a->data.empty()) {  // offline
#if PMP_WITH_TORCH
      if (kind != evaluate::PolicyKind::kCheckpoint)
        throw UsageError("eval --data needs --checkpoint");
      evaluate::OfflineOptions o;
      o.split = a->split;
      o.max_batches = a->max_batches;
      o.sampling_steps = a->sampling_steps;
      if (seed_option->count() > 0) o.seed = a->seed;
      o.ablate = a->ablate;
      results.checkpoint.emplace();
      results.offline = evaluate::evaluate_offline(a->checkpoint, a->data, o, &*results.checkpoint);
#else
      throw UserError("eval --data: this pmp was built without LibTorch");
#endif
    } else {
      evaluate::SuiteOptions s;
      s.tasks = split_list(a->tasks);
      s.episodes = a->episodes;
      s.seed = a->seed;
      s.threads = threads_or_cores(a->threads);
      s.env.width = a->width;
      s.env.height = a->height;
      s.env.action_mode = a->action_mode == "pose" ? sim::ActionMode::kEndEffectorPose
                                                   : sim::ActionMode::kJointPositions;
      s.rollout.max_steps = a->max_steps;
      s.rollout.object_state_error = a->object_state_error;
      s.save_rollouts = a->save_rollouts;
      s.media_dir = out / "rollouts";
      s.recordings_dir = out / "recordings";  // pmp view OUT shows them step by step
      s.chains = a->chain ? (a->chains > 0 ? a->chains : a->episodes) : 0;
      s.chain_length = a->chain_length;
      evaluate::ControllerSpec spec;
      spec.kind = kind;
      spec.execute_steps = a->execute;
      spec.execution = a->execution;
      spec.expert_noise = a->noise;
      spec.expert_joint_error_rad = a->joint_error;
      // A policy's action source per rollout thread, kept alive by the lambda that hands them out.
      std::function<evaluate::ActionSource&(int)> source;
      if (kind == evaluate::PolicyKind::kServer) {
        // One connection per rollout thread; the server serialises nothing across them.
        auto [host, port] = evaluate::parse_host_port(a->server);
        auto clients = std::make_shared<std::vector<std::unique_ptr<evaluate::PolicyClient>>>();
        for (int w = 0; w < s.threads; ++w)
          clients->push_back(std::make_unique<evaluate::PolicyClient>(
              evaluate::ClientOptions{.host = host, .port = port, .token = a->token}));
        const auto& meta = (*clients)[0]->metadata();
        evaluate::fit_env_to_policy(meta, s.env);
        results.checkpoint = meta.checkpoint;
        results.checkpoint->server = a->server;
        source = [clients](int w) -> evaluate::ActionSource& { return *(*clients)[size_t(w)]; };
      } else if (kind == evaluate::PolicyKind::kCheckpoint) {
#if PMP_WITH_TORCH
        evaluate::RunnerOptions ro = a->runner;
        ro.sampling_steps = a->sampling_steps;
        ro.unknown_instruction_as_none = true;  // see RunnerOptions: unseen colours etc.
        auto replicas = std::make_shared<evaluate::PolicyReplicas>(
            evaluate::load_policy_replicas(a->checkpoint, s.threads, ro));
        evaluate::fit_env_to_policy(replicas->runners[0]->metadata(), s.env);
        results.checkpoint = replicas->checkpoint;
        source = [replicas](int w) -> evaluate::ActionSource& {
          return *replicas->runners[size_t(w)];
        };
#else
        throw UserError("eval --checkpoint: this pmp was built without LibTorch");
#endif
      }
      const auto make = evaluate::make_controllers(spec, source);
      WorkerProgress progress("eval " + label);
      s.progress = progress.callback();
      const evaluate::EvalResults suite = evaluate::evaluate_suite(s, make);
      progress.finish();
      const auto checkpoint = results.checkpoint;
      results = suite;
      results.checkpoint = checkpoint;
      evaluate::record_controller_settings(spec, results.settings);
      record_sampling(a->runner, results.settings);
      results.settings.sampling_steps = a->sampling_steps;
      results.settings.object_state_error_m = a->object_state_error;
    }
    results.variant = label;
    results.policy = evaluate::policy_kind_name(kind);
    evaluate::write_results(results, out / "results.json");
    if (a->json) {
      std::printf("%s\n", evaluate::to_json(results).dump(2).c_str());
    } else if (results.offline) {
      std::printf("%s\n", evaluate::to_json(*results.offline).dump(2).c_str());
    } else {
      print_summary(results);
    }
    std::fprintf(stderr, "wrote %s\n", (out / "results.json").c_str());
    return kExitOk;
  });
}

void register_report_command(CLI::App& app) {
  auto* sub = app.add_subcommand(
      "report", "Write a Markdown + HTML report comparing training runs and evaluations");
  struct Args {
    std::vector<std::string> inputs, labels;
    std::string out = "pmp-report", title = "pmp report";
    bool json = false;
  };
  auto a = std::make_shared<Args>();
  sub->add_option("inputs", a->inputs, "RUN_DIR (with eval/) or EVAL_DIR, one per variant")
      ->required();
  sub->add_option("--out", a->out, "Output directory")->capture_default_str();
  sub->add_option("--labels", a->labels, "Variant names, comma-separated, one per input");
  sub->add_option("--title", a->title, "Report title")->capture_default_str();
  sub->add_flag("--json", a->json, "Print a JSON summary (files, rates per category)");
  sub->footer(
      "Reads RUN_DIR/metrics.jsonl (training and validation loss) and results.json of "
      "`pmp eval` (RUN_DIR/eval/ or the given directory). Writes OUT/report.md, "
      "OUT/report.html and the PNG plots they show.");
  set_body(sub, [a] {
    evaluate::ReportOptions o;
    for (const auto& i : a->inputs) o.inputs.push_back(i);
    o.labels = split_list(a->labels);
    o.out = a->out;
    o.title = a->title;
    evaluate::ReportSummary s;
    try {
      s = evaluate::write_report(o);
    } catch (const std::invalid_argument& e) {
      throw UsageError(e.what());
    } catch (const std::runtime_error& e) {
      throw UserError(e.what());
    }
    for (const auto& w : s.warnings) std::fprintf(stderr, "pmp: warning: %s\n", w.c_str());
    if (a->json) {
      nlohmann::json j = {{"markdown", s.markdown.string()},
                          {"html", s.html.string()},
                          {"variants", s.variants},
                          {"category_rates", s.category_rates},
                          {"warnings", s.warnings}};
      nlohmann::json images = nlohmann::json::array();
      for (const auto& i : s.images) images.push_back(i.string());
      j["images"] = images;
      std::printf("%s\n", j.dump(2).c_str());
    } else {
      std::printf("wrote %s and %s (%zu plots)\n", s.markdown.c_str(), s.html.c_str(),
                  s.images.size());
    }
    return kExitOk;
  });
}

}  // namespace

void register_eval(CLI::App& app) {
  register_eval_command(app);
  register_report_command(app);
}

}  // namespace pmp::cli
