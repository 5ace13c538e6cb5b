// `pmp train`: a training job from a configuration file (train/trainer.hpp) and local
// multi-process data parallel with --nproc (`pmp bench train` measures it:
// command_bench_train.cpp).
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "cli.hpp"
#include "pmp/train/distributed.hpp"
#include "pmp/train/run_config.hpp"
#include "pmp/train/trainer.hpp"

namespace pmp::cli {
namespace {

using nlohmann::json;

struct TrainArgs {
  std::string config, data, out, resume, device = "cpu";
  std::vector<std::string> sets;
  int nproc = 1;
  bool json = false, dry_run = false;
};

std::atomic<bool> g_stop{false};
std::vector<pid_t> g_children;

extern "C" void on_stop_signal(int sig) {
  if (g_stop.exchange(true)) {  // a second signal: stop now
    signal(sig, SIG_DFL);
    raise(sig);
  }
}

extern "C" void forward_signal(int sig) {
  for (const pid_t p : g_children) kill(p, sig);
}

// argv of this process (CLI11 does not keep it), for re-executing the ranks.
std::vector<std::string> own_argv() {
  std::ifstream in("/proc/self/cmdline", std::ios::binary);
  std::vector<std::string> args;
  std::string a;
  while (std::getline(in, a, '\0')) args.push_back(a);
  return args;
}

std::string describe_status(int status) {
  if (WIFEXITED(status)) return "exit code " + std::to_string(WEXITSTATUS(status));
  if (WIFSIGNALED(status)) return std::string("signal ") + strsignal(WTERMSIG(status));
  return "status " + std::to_string(status);
}

// Starts `n` copies of this command (without --nproc) as ranks 0..n-1 of one job on this
// machine, waits for them, and stops the others when one fails.
int launch_local_ranks(int n) {
  std::vector<std::string> args = own_argv();
  std::vector<std::string> child_args;
  for (size_t i = 0; i < args.size(); ++i) {
    if (args[i] == "--nproc") {
      ++i;
      continue;
    }
    if (args[i].rfind("--nproc=", 0) == 0) continue;
    child_args.push_back(args[i]);
  }
  const std::string port = std::to_string(train::free_local_port());
  struct sigaction sa {};
  sa.sa_handler = forward_signal;
  sigemptyset(&sa.sa_mask);
  sigaction(SIGINT, &sa, nullptr);
  sigaction(SIGTERM, &sa, nullptr);
  for (int r = 0; r < n; ++r) {
    const pid_t pid = fork();
    if (pid < 0) throw UserError(std::string("cannot start rank: ") + std::strerror(errno));
    if (pid == 0) {
      setpgid(0, 0);  // terminal signals reach the launcher, which forwards them once
      setenv("RANK", std::to_string(r).c_str(), 1);
      setenv("LOCAL_RANK", std::to_string(r).c_str(), 1);
      setenv("WORLD_SIZE", std::to_string(n).c_str(), 1);
      setenv("MASTER_ADDR", "127.0.0.1", 1);
      setenv("MASTER_PORT", port.c_str(), 1);
      std::vector<char*> argv;
      for (auto& a : child_args) argv.push_back(a.data());
      argv.push_back(nullptr);
      execv("/proc/self/exe", argv.data());
      std::fprintf(stderr, "pmp: cannot start rank %d: %s\n", r, std::strerror(errno));
      _exit(kExitBadInput);
    }
    g_children.push_back(pid);
  }
  int rc = kExitOk;
  std::string failure;
  size_t running = g_children.size();
  while (running > 0) {
    int status = 0;
    const pid_t pid = waitpid(-1, &status, 0);
    if (pid < 0) {
      if (errno == EINTR) continue;
      break;
    }
    --running;
    const bool ok = WIFEXITED(status) && WEXITSTATUS(status) == 0;
    if (!ok && rc == kExitOk) {
      size_t rank = 0;
      while (rank < g_children.size() && g_children[rank] != pid) ++rank;
      failure = "rank " + std::to_string(rank) + " failed (" + describe_status(status) + ")";
      rc = WIFEXITED(status) ? WEXITSTATUS(status) : kExitBadInput;
      for (const pid_t p : g_children)
        if (p != pid) kill(p, SIGTERM);
    }
  }
  g_children.clear();
  if (rc != kExitOk)
    std::fprintf(stderr, "pmp: error: %s; the other ranks were stopped\n", failure.c_str());
  return rc;
}

json config_tree(const TrainArgs& a) {
  json tree = json::object();
  if (!a.config.empty()) tree = train::read_config_file(a.config);
  if (!tree.is_object()) throw UserError(a.config + ": expected a map at the top");
  for (const auto& s : a.sets) train::apply_override(tree, s);
  return tree;
}

std::string fmt(const char* f, double v) {
  char b[64];
  std::snprintf(b, sizeof b, f, v);
  return b;
}

int run_train(const TrainArgs& a) {
  if (a.resume.empty() && (a.data.empty() || (a.out.empty() && !a.dry_run)))
    throw UsageError("train: --data and --out are required (or --resume RUN_DIR)");
  if (!a.resume.empty() && !a.config.empty())
    throw UsageError("train: --resume uses the run's saved configuration; drop --config");
  const json tree = config_tree(a);
  if (a.nproc > 1 && !std::getenv("RANK")) {
    // Check once here, so a bad configuration is reported once rather than by every rank.
    if (a.resume.empty()) (void)train::resolve_training_config(a.data, tree);
    return launch_local_ranks(a.nproc);
  }
  if (a.dry_run) {
    std::printf("%s\n", train::resolve_training_config(a.data, tree).dump(2).c_str());
    return kExitOk;
  }

  train::TrainOptions o;
  o.data = a.data;
  o.out = a.resume.empty() ? a.out : a.resume;
  o.config = tree;
  o.resume = !a.resume.empty();
  o.device = a.device;
  o.stop = &g_stop;
  struct sigaction sa {};
  sa.sa_handler = on_stop_signal;
  sigemptyset(&sa.sa_mask);
  sigaction(SIGINT, &sa, nullptr);
  sigaction(SIGTERM, &sa, nullptr);

  std::optional<ProgressBar> bar;
  int64_t first = -1;
  double rate = 0, wait = 0;
  o.on_step = [&](const train::StepMetrics& m) {
    if (first < 0) {
      first = m.step - 1;
      bar.emplace("train", size_t(m.steps - first));
    }
    // Smoothed rates: a step is short and noisy.
    const double k = m.step - first <= 1 ? 1.0 : 0.1;
    rate += k * (m.samples_per_s - rate);
    wait += k * (m.data_wait - wait);
    std::string d = "step " + std::to_string(m.step) + "/" + std::to_string(m.steps) + ", loss " +
                    fmt("%.4f", m.loss) + ", " + fmt("%.1f", rate) + " samples/s, data wait " +
                    fmt("%.1f", 100 * wait) + "%";
    if (m.validated) d += ", val loss " + fmt("%.4f", m.val_loss);
    bar->set_detail(d);
    bar->update(size_t(m.step - first));
  };
  o.on_message = [&](const std::string& line) {
    if (bar) bar->clear();
    std::fprintf(stderr, "train: %s\n", line.c_str());
  };
  const train::TrainResult r = train::run_training(o);  // errors: main() reports them
  bar.reset();
  if (std::getenv("RANK") && std::string(std::getenv("RANK")) != "0") return kExitOk;
  if (a.json) {
    std::printf("%s\n", r.to_json().dump(2).c_str());
  } else {
    std::printf(
        "%s at step %lld: %s (loss %.4f, %.1f samples/s, %.2f steps/s, data wait %.1f %%)\n",
        r.interrupted ? "stopped" : "done", static_cast<long long>(r.step), r.checkpoint.c_str(),
        r.loss, r.samples_per_s, r.steps_per_s, 100 * r.data_wait);
  }
  std::fflush(stdout);
  return kExitOk;
}

void register_train_command(CLI::App& app) {
  auto* sub = app.add_subcommand("train", "Train a policy from a configuration file");
  auto a = std::make_shared<TrainArgs>();
  sub->add_option("--config", a->config, "Run configuration, JSON or YAML (see train/README.md)");
  sub->add_option("--data", a->data, "Dataset directory");
  sub->add_option("--out", a->out, "Run directory (created; must not hold a run yet)");
  sub->add_option("--set", a->sets,
                  "Override one configuration key, dotted (optim.lr=3e-4, "
                  "policy.backbone.blocks=2, loader.batch_size=16); repeatable");
  sub->add_option("--resume", a->resume, "Continue the run in RUN_DIR from its latest checkpoint");
  sub->add_option("--device", a->device, "cpu, cuda or cuda:<index> (default cpu)");
  sub->add_option("--nproc", a->nproc, "Local data-parallel ranks (processes) to start")
      ->check(CLI::Range(1, 256));
  sub->add_flag("--dry-run", a->dry_run,
                "Print the resolved configuration (policy fitted to the dataset, reader keys) "
                "and check the dataset; do not train");
  sub->add_flag("--json", a->json, "Print the result as JSON on stdout");
  sub->footer(
      "Writes RUN_DIR/config.json (the resolved configuration), metrics.jsonl and metrics.csv "
      "(one row per step), loss.png and checkpoints/step_<N>.pt (the last keep_checkpoints "
      "kept; `latest` names the newest). SIGINT/SIGTERM: checkpoint, then exit; a NaN or "
      "infinite loss stops the job, keeping the last good checkpoint. Distributed: the "
      "RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR and MASTER_PORT variables (torchrun, SLURM) "
      "or --nproc N on one machine; loader.batch_size is per rank. Exit codes: 1 bad "
      "configuration or data or a failed run, 2 usage.");
  set_body(sub, [a] { return run_train(*a); });
}

}  // namespace

void register_train(CLI::App& app) { register_train_command(app); }

}  // namespace pmp::cli
