// Simulator dumps of expert demonstrations (`pmp sim demos`) and scene pictures
// (`pmp sim render`). Layouts: sim/README.md; the readers are `pmp ingest teleop` and
// `pmp ingest robomimic`.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "pmp/sim/env.hpp"

namespace pmp::sim {

enum class DumpFormat {
  kTeleop,    ///< ingest/TELEOP_LOG.md: one folder per episode, CSV logs, PNG frames
  kRobomimic  ///< one robomimic-layout HDF5 file, depth as MuJoCo's normalised z-buffer
};

struct DemoOptions {
  std::vector<std::string> tasks;  ///< task names
  int episodes = 10;               ///< per task
  uint64_t seed = 0;  ///< episode i of a task runs Env/Expert seed `seed + i` (+ 1000003 per retry)
  int width = 96, height = 96;
  bool randomize_cameras = false;
  double noise = 1.0;  ///< expert noise scale
  /// DART (Laskey et al. 2017): > 0 adds N(0, dart_sigma^2) rad to each executed joint
  /// target, while the recorded action stays the expert's clean command, so the dataset holds
  /// states off the expert's path labelled with the way back. 0: the clean expert executes.
  double dart_sigma = 0.0;
  int threads = 1;             ///< episodes generated in parallel
  int attempts = 5;            ///< tries per episode until the expert succeeds
  bool keep_failures = false;  ///< record the first attempt whether or not it succeeds
  DumpFormat format = DumpFormat::kTeleop;
  /// Teleop: per camera, the delay between capture and the logged time (ms).
  std::map<std::string, double> latency_ms = {{"front", 12.0}, {"side", 17.0}, {"wrist", 8.0}};
  /// Teleop: the cameras are stamped by a second machine whose clock is this far behind the
  /// robot's (meta.json machines.camera_pc.clock_offset_ns), ns.
  int64_t camera_clock_offset_ns = 3500000;
  /// Called from the calling thread as episodes finish: (done, total, last episode's name).
  std::function<void(size_t, size_t, const std::string&)> progress;
};

struct DemoEpisode {
  std::string name;  ///< teleop folder / robomimic demo name
  std::string task, instruction;
  uint64_t seed = 0;
  int steps = 0;  ///< control steps recorded
  int attempts = 0;
  bool success = false;
};

struct DemoReport {
  std::vector<DemoEpisode> episodes;  ///< in output order
  std::filesystem::path output;       ///< the folder (teleop) or the .hdf5 file (robomimic)
  /// The pmp command that ingests the dump with the right options.
  std::string ingest_command;
  double seconds = 0;
  int64_t control_steps = 0;
};

/// Records `options.episodes` expert demonstrations of each task into `out` (created if
/// missing). Teleop: `out/<task>_<i:04d>/` per episode, each written into a hidden temporary
/// folder and renamed; robomimic: `out/demos.hdf5` (written to a temporary file and renamed)
/// and `out/cameras.json` for `pmp ingest robomimic --cameras`. Deterministic for a seed
/// whatever the thread count. Throws std::invalid_argument on bad options, std::runtime_error
/// naming the path on I/O errors or if an output exists already.
DemoReport generate_demos(const std::filesystem::path& out, const DemoOptions& options);

/// A picture of the current step of `env`: per camera (kCameraNames order) a column with the
/// RGB image above a colour map of the depth (black: no hit). `scale`: pixel enlargement
/// (0: so that a camera is at least 256 pixels tall). Writes a PNG atomically.
void write_views_png(const Env& env, const std::filesystem::path& out, int scale = 0);

}  // namespace pmp::sim
