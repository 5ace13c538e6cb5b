// `pmp ingest teleop LOG_DIR OUT`: leader–follower teleoperation logs (ingest/TELEOP_LOG.md).
#include <cmath>
#include <cstdio>
#include <memory>
#include <string>

#include "cli.hpp"
#include "ingest_cli.hpp"
#include "pmp/ingest/teleop.hpp"

namespace pmp::cli {

namespace {

struct TeleopArgs {
  std::string log_dir, out;
  AlignArgs align;
  std::string clock_offset;
  IngestCommonArgs common;
};

}  // namespace

void print_alignment(const std::map<std::string, ingest::TeleopCameraTotals>& totals) {
  if (totals.empty()) return;
  std::printf("  alignment (|step - frame capture time|, over the episodes written):\n");
  for (const auto& [camera, t] : totals)
    std::printf(
        "    %-16s mean %.2f ms, max %.2f ms, %lld dropped, %lld duplicated, %lld steps "
        "over tolerance\n",
        camera.c_str(), t.steps > 0 ? t.sum_error_ms / double(t.steps) : 0.0, t.max_error_ms,
        static_cast<long long>(t.dropped), static_cast<long long>(t.duplicated),
        static_cast<long long>(t.violations));
}

void register_ingest_teleop(CLI::App* ingest) {
  auto* sub = ingest->add_subcommand(
      "teleop", "Leader-follower teleoperation logs (layout: ingest/TELEOP_LOG.md)");
  auto a = std::make_shared<TeleopArgs>();
  sub->add_option("log_dir", a->log_dir, "Folder of episode folders (or one episode folder)")
      ->required();
  sub->add_option("out", a->out, "Dataset directory (created; resumed if it exists)")->required();
  add_alignment_options(sub, a->align, "30 Hz", "50 ms");
  sub->add_option("--clock-offset", a->clock_offset,
                  "Clock offset per machine (meta.json \"machines\") or stream, added to its "
                  "timestamps; overrides meta.json: camera_pc=-3.5ms");
  add_ingest_common_options(sub, a->common);
  set_body(sub, [a] {
    ingest::TeleopOptions options;
    options.log_dir = a->log_dir;
    options.rate_hz = a->align.rate.value_or(30);
    options.reference_camera = a->align.reference;
    options.latest_frame = a->align.frame_match == "latest";
    options.tolerance_ns =
        static_cast<int64_t>(std::llround(a->align.tolerance_ms.value_or(50) * 1e6));
    options.keep_violations = a->align.keep_violations;
    options.latency_s = check(ingest::parse_named_seconds(a->align.latency, "--latency"));
    options.clock_offset_s = check(ingest::parse_named_seconds(a->clock_offset, "--clock-offset"));
    options.cameras_file = a->align.cameras;
    if (!a->common.rgb_codec.empty())
      options.rgb_codec = *formats::codec_from_name(a->common.rgb_codec);
    auto source = check(ingest::make_teleop_source(options));
    return run_aligned_ingest_command(*source, a->out, a->common);
  });
}

}  // namespace pmp::cli
