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
  double rate = 30;
  std::string reference, frame_match = "nearest", latency, clock_offset, cameras;
  double tolerance_ms = 50;
  bool keep_violations = false;
  IngestCommonArgs common;
};

/// Per-camera alignment totals of the run, below the common summary (text mode only).
void print_alignment(const ingest::TeleopSource& source) {
  const auto totals = source.totals();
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

}  // namespace

void register_ingest_teleop(CLI::App* ingest) {
  auto* sub = ingest->add_subcommand(
      "teleop", "Leader-follower teleoperation logs (layout: ingest/TELEOP_LOG.md)");
  auto a = std::make_shared<TeleopArgs>();
  sub->add_option("log_dir", a->log_dir, "Folder of episode folders (or one episode folder)")
      ->required();
  sub->add_option("out", a->out, "Dataset directory (created; resumed if it exists)")->required();
  sub->add_option("--rate", a->rate, "Control rate of the output steps, Hz (without --reference)")
      ->check(CLI::PositiveNumber);
  sub->add_option("--reference", a->reference,
                  "One step per frame of this camera instead of a fixed --rate");
  sub->add_option("--frame-match", a->frame_match,
                  "nearest: the frame closest in time; latest: the last frame at or before the "
                  "step")
      ->check(CLI::IsMember({"nearest", "latest"}));
  sub->add_option("--tolerance-ms", a->tolerance_ms,
                  "Largest |step - frame capture time|, ms; an episode over it is rejected")
      ->check(CLI::NonNegativeNumber);
  sub->add_flag("--keep-violations", a->keep_violations,
                "Keep episodes over the tolerance (reported as warnings) instead of rejecting");
  sub->add_option("--latency", a->latency,
                  "Capture latency per stream, subtracted from its timestamps: "
                  "cam_wrist=0.125,cam_left=30ms (seconds, or ms with the suffix)");
  sub->add_option("--clock-offset", a->clock_offset,
                  "Clock offset per machine (meta.json \"machines\") or stream, added to its "
                  "timestamps; overrides meta.json: camera_pc=-3.5ms");
  sub->add_option("--cameras", a->cameras,
                  "Camera file (ingest/CAMERAS.md) whose fields override each camera.json");
  add_ingest_common_options(sub, a->common);
  set_body(sub, [a] {
    ingest::TeleopOptions options;
    options.log_dir = a->log_dir;
    options.rate_hz = a->rate;
    options.reference_camera = a->reference;
    options.latest_frame = a->frame_match == "latest";
    options.tolerance_ns = static_cast<int64_t>(std::llround(a->tolerance_ms * 1e6));
    options.keep_violations = a->keep_violations;
    options.latency_s = check(ingest::parse_named_seconds(a->latency, "--latency"));
    options.clock_offset_s = check(ingest::parse_named_seconds(a->clock_offset, "--clock-offset"));
    options.cameras_file = a->cameras;
    if (!a->common.rgb_codec.empty())
      options.rgb_codec = *formats::codec_from_name(a->common.rgb_codec);
    auto source = check(ingest::make_teleop_source(options));
    const int rc = run_ingest_command(*source, a->out, a->common);
    if (!a->common.json) print_alignment(*source);
    return rc;
  });
}

}  // namespace pmp::cli
