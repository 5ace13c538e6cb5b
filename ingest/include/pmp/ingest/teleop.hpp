// `pmp ingest teleop LOG_DIR OUT`: leader–follower teleoperation logs in the layout of
// ingest/TELEOP_LOG.md (per episode: meta.json, timestamped joint/gripper/end-effector CSV logs,
// per-camera colour and depth image files with capture timestamps and a camera.json), aligned
// to a control rate or to a reference camera's frames.
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <memory>
#include <string>

#include "pmp/core/status.hpp"
#include "pmp/formats/types.hpp"
#include "pmp/ingest/driver.hpp"

namespace pmp::ingest {

struct TeleopOptions {
  std::filesystem::path log_dir;  ///< a folder of episode folders, or one episode folder
  /// Control rate of the output, Hz; used when `reference_camera` is empty.
  double rate_hz = 30;
  /// If set, one step per frame of this camera (after duplicates are removed).
  std::string reference_camera;
  bool latest_frame = false;  ///< frames matched latest-before instead of nearest
  /// Largest |step time - frame capture time| allowed, nanoseconds.
  int64_t tolerance_ns = 50'000'000;
  /// Keep episodes whose frames miss the tolerance (the violations are reported) instead of
  /// rejecting them.
  bool keep_violations = false;
  /// Stream (camera name, "leader", "follower", "leader_gripper", "follower_gripper",
  /// "ee_pose") -> latency in seconds: capture time = logged time - latency.
  std::map<std::string, double> latency_s;
  /// Machine name (meta.json "machines") -> clock offset in seconds, overriding meta.json:
  /// robot-clock time = machine time + offset.
  std::map<std::string, double> clock_offset_s;
  /// Optional camera file (ingest/CAMERAS.md) whose fields override each camera.json.
  std::filesystem::path cameras_file;
  formats::Codec rgb_codec = formats::Codec::kPng;
};

/// Per-camera alignment totals over the episodes converted so far (for the command's summary).
struct TeleopCameraTotals {
  int64_t steps = 0, dropped = 0, duplicated = 0, violations = 0;
  double sum_error_ms = 0, max_error_ms = 0;
};

/// The teleop source. Thread-safe as Source requires; totals() may be read after run_ingest.
class TeleopSource : public Source {
 public:
  ~TeleopSource() override;
  /// Camera name -> alignment totals over the episodes convert() finished in this run.
  virtual std::map<std::string, TeleopCameraTotals> totals() const = 0;
};

/// Checks the options (rate, tolerance, codec) and returns the source; episodes are read by
/// list_episodes / convert. Errors name the option.
pmp::Result<std::unique_ptr<TeleopSource>> make_teleop_source(const TeleopOptions& options);

/// Parses "name=value,name=value" where a value is seconds, or milliseconds with an "ms" suffix
/// (an "s" suffix is allowed): "cam_wrist=0.125,cam_left=30ms" -> {0.125, 0.030}. `flag` names
/// the option in errors.
pmp::Result<std::map<std::string, double>> parse_named_seconds(const std::string& text,
                                                               const std::string& flag);

}  // namespace pmp::ingest
