// `pmp ingest <source>` (the shared part; each source adds its subcommand from its own file)
// and `pmp merge OUT IN...`.
#include <atomic>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>

#include "cli.hpp"
#include "ingest_cli.hpp"
#include "pmp/formats/dataset.hpp"

namespace pmp::cli {

namespace {

std::atomic<bool> g_interrupted{false};
extern "C" void on_interrupt(int) { g_interrupted.store(true); }

void print_summary(const ingest::IngestSummary& s) {
  std::printf("%s -> %s (version %lld)\n", s.source.c_str(), s.dataset.string().c_str(),
              static_cast<long long>(s.version));
  std::printf(
      "  episodes: %lld written, %lld already present, %zu skipped (%lld in shard, %lld "
      "listed)\n",
      static_cast<long long>(s.episodes_written), static_cast<long long>(s.episodes_present),
      s.skipped.size(), static_cast<long long>(s.episodes_in_shard),
      static_cast<long long>(s.episodes_listed));
  std::printf("  frames:   %lld written in %.1f s (%.0f frames/s)",
              static_cast<long long>(s.frames_written), s.seconds,
              s.seconds > 0 ? double(s.frames_written) / s.seconds : 0.0);
  if (s.frames_skipped > 0)
    std::printf(", %lld in skipped episodes", static_cast<long long>(s.frames_skipped));
  std::printf("\n");
  for (const auto& k : s.skipped)
    std::printf("  skipped %s (%s): %s\n", k.key.c_str(), k.origin.c_str(), k.reason.c_str());
  for (const auto& w : s.warnings) std::printf("  warning: %s\n", w.c_str());
  if (s.cancelled) std::printf("  interrupted: rerun the same command to finish\n");
}

struct MergeArgs {
  std::string out;
  std::vector<std::string> inputs;
  bool json = false;
};

void register_merge(CLI::App& app) {
  auto* sub = app.add_subcommand(
      "merge", "Join datasets (e.g. the shards of one ingest job) without re-encoding chunks");
  auto a = std::make_shared<MergeArgs>();
  sub->add_option("out", a->out, "New dataset directory (must not exist or be empty)")->required();
  sub->add_option("inputs", a->inputs, "Datasets to join, in episode order")->required();
  sub->add_flag("--json", a->json, "Print the result as JSON");
  set_body(sub, [a] {
    std::vector<std::filesystem::path> inputs(a->inputs.begin(), a->inputs.end());
    std::unique_ptr<ProgressBar> bar;
    auto report =
        check(formats::merge_datasets(a->out, inputs, "pmp merge", [&](size_t done, size_t total) {
          if (!bar) bar = std::make_unique<ProgressBar>("merge: data files", total);
          bar->update(done);
        }));
    bar.reset();
    if (a->json) {
      std::printf("%s\n", nlohmann::json{{"dataset", a->out},
                                         {"episodes", report.episodes},
                                         {"files_linked", report.files_linked},
                                         {"files_copied", report.files_copied},
                                         {"bytes", report.bytes},
                                         {"notes", report.notes}}
                              .dump(2)
                              .c_str());
    } else {
      std::printf(
          "merged %zu datasets into %s: %lld episodes, %lld data files linked, %lld "
          "copied, %.1f MB\n",
          inputs.size(), a->out.c_str(), static_cast<long long>(report.episodes),
          static_cast<long long>(report.files_linked), static_cast<long long>(report.files_copied),
          double(report.bytes) / 1e6);
      for (const auto& n : report.notes) std::printf("  note: %s\n", n.c_str());
    }
    return kExitOk;
  });
}

}  // namespace

void add_alignment_options(CLI::App* sub, AlignArgs& a, const std::string& rate_default,
                           const std::string& tolerance_default) {
  sub->add_option("--rate", a.rate,
                  "Control rate of the output steps, Hz, without --reference (default: " +
                      rate_default + ")")
      ->check(CLI::PositiveNumber);
  sub->add_option("--reference", a.reference,
                  "One step per frame of this camera instead of a fixed --rate");
  sub->add_option("--frame-match", a.frame_match,
                  "nearest: the frame closest in time; latest: the last frame at or before the "
                  "step")
      ->check(CLI::IsMember({"nearest", "latest"}));
  sub->add_option("--tolerance-ms", a.tolerance_ms,
                  "Largest |step - frame capture time|, ms; an episode over it is rejected "
                  "(default: " +
                      tolerance_default + ")")
      ->check(CLI::NonNegativeNumber);
  sub->add_flag("--keep-violations", a.keep_violations,
                "Keep episodes over the tolerance (reported as warnings) instead of rejecting");
  sub->add_option("--latency", a.latency,
                  "Capture latency per stream, subtracted from its timestamps: "
                  "cam_wrist=0.125,cam_left=30ms (seconds, or ms with the suffix)");
  sub->add_option("--cameras", a.cameras,
                  "Camera file (ingest/CAMERAS.md): intrinsics and extrinsics overriding the "
                  "source's");
}

void add_ingest_common_options(CLI::App* sub, IngestCommonArgs& args) {
  sub->add_option("--threads", args.threads, "Episodes converted at once (0: one per core)")
      ->check(CLI::NonNegativeNumber);
  sub->add_option("--shard", args.shard,
                  "i/N: convert every N-th episode starting at i (join shards with pmp merge)");
  sub->add_flag("--skip-bad", args.skip_bad,
                "Skip episodes that fail to convert and list them, instead of stopping");
  sub->add_option("--max-episodes", args.max_episodes,
                  "Convert at most this many episodes of the shard (-1: all)");
  sub->add_option("--chunk-mib", args.chunk_mib, "Target chunk size in MiB (all streams)")
      ->check(CLI::PositiveNumber);
  sub->add_option("--rgb-codec", args.rgb_codec,
                  "Codec of the rgb/<camera> streams: png (default), jpeg, or lz4 / zstd, which "
                  "are larger but decode ~5x faster when training (see pmp bench loader)")
      ->check(CLI::IsMember({"png", "zstd", "lz4", "jpeg"}));
  sub->add_option("--commit-every", args.commit_every,
                  "Commit after N finished episodes (e.g. 100) or T seconds (e.g. 30s), "
                  "whichever comes first with the default of 1 episode; fewer commits save "
                  "fsyncs, and a killed job redoes at most the episodes since the last one")
      ->capture_default_str();
  sub->add_option("--report", args.report, "Also write the JSON summary to this file");
  sub->add_flag("--json", args.json, "Print the summary as JSON");
}

int run_ingest_command(ingest::Source& source, const std::string& out,
                       const IngestCommonArgs& args) {
  ingest::IngestOptions options;
  auto shard = check(ingest::parse_shard(args.shard));
  options.shard_index = shard.first;
  options.shard_count = shard.second;
  options.threads = args.threads;
  options.skip_bad = args.skip_bad;
  options.max_episodes = args.max_episodes;
  options.writer.chunk_bytes = static_cast<uint64_t>(args.chunk_mib * (1 << 20));
  {  // --commit-every N | Ts
    const std::string& every = args.commit_every;
    char* end = nullptr;
    const double value = std::strtod(every.c_str(), &end);
    const std::string unit = end ? std::string(end) : "";
    if (every.empty() || end == every.c_str() || !(value > 0) || (unit != "" && unit != "s") ||
        (unit.empty() && value != std::floor(value)))
      throw UsageError("--commit-every '" + every +
                       "': expected a whole number of episodes (100) or seconds (30s)");
    if (unit == "s") {
      options.writer.commit_every_episodes = std::numeric_limits<int>::max();
      options.writer.commit_every_seconds = value;
    } else {
      options.writer.commit_every_episodes = int(std::min(value, 1e9));
    }
  }
  if (!args.rgb_codec.empty()) options.rgb_codec = *formats::codec_from_name(args.rgb_codec);
  options.cancel = &g_interrupted;
  std::unique_ptr<ProgressBar> bar;
  options.progress = [&](const ingest::IngestProgress& p) {
    if (!bar) bar = std::make_unique<ProgressBar>("ingest " + source.name(), p.episodes_total);
    const double seconds = bar->elapsed_seconds();
    char detail[64];
    std::snprintf(detail, sizeof detail, "%.0f frames/s",
                  seconds > 0 ? double(p.frames_done) / seconds : 0.0);
    bar->set_detail(detail);
    bar->update(p.episodes_done);
  };
  g_interrupted.store(false);
  auto previous_int = std::signal(SIGINT, on_interrupt);
  auto previous_term = std::signal(SIGTERM, on_interrupt);
  auto result = ingest::run_ingest(source, out, options);
  std::signal(SIGINT, previous_int);
  std::signal(SIGTERM, previous_term);
  bar.reset();
  const auto summary = check(std::move(result));
  const auto json = summary.to_json();
  if (!args.report.empty()) {
    std::ofstream file(args.report);
    file << json.dump(2) << "\n";
    if (!file) throw UserError("cannot write the report " + args.report);
  }
  if (args.json)
    std::printf("%s\n", json.dump(2).c_str());
  else
    print_summary(summary);
  return summary.cancelled ? kExitBadInput : kExitOk;
}

void register_ingest(CLI::App& app) {
  auto* ingest = app.add_subcommand("ingest",
                                    "Convert raw demonstrations (teleop logs, ROS 2 bags, GELLO, "
                                    "ALOHA, CALVIN, robomimic) to a dataset");
  ingest->require_subcommand(0, 1);
  // register_ingest_<source> calls go here, one per source.
  register_ingest_calvin(ingest);
  register_ingest_teleop(ingest);
  register_ingest_robomimic(ingest);
  register_ingest_aloha(ingest);
  register_ingest_rosbag2(ingest);
  register_ingest_gello(ingest);
  register_merge(app);
}

}  // namespace pmp::cli
