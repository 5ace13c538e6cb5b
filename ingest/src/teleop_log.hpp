// Readers for the files of one teleop log episode (ingest/TELEOP_LOG.md): meta.json, the CSV
// joint/gripper/pose logs and a camera folder. Private to pmp_ingest. Every error names the
// file and, where there is one, the line or field.
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "align.hpp"
#include "pmp/core/status.hpp"
#include "pmp/ingest/cameras.hpp"

namespace pmp::ingest::teleop {

/// The fields of meta.json pmp uses; `raw` keeps the whole object for the episode metadata.
struct EpisodeMeta {
  std::string robot;
  std::vector<std::string> joint_names;
  std::string language;  ///< may be empty: no language segment
  std::string task;
  std::optional<bool> success;
  /// Stream or camera name -> clock offset of the machine that timestamped it, ns
  /// (robot-clock time = logged time + offset).
  std::map<std::string, int64_t> stream_clock_offset_ns;
  /// Machine name -> (offset ns, stream names), as given.
  std::map<std::string, std::pair<int64_t, std::vector<std::string>>> machines;
  nlohmann::json raw;
};

pmp::Result<EpisodeMeta> read_meta(const std::filesystem::path& file);

/// A CSV log: header "t_ns,<name>,..." then one row per sample. Times must strictly increase.
struct CsvLog {
  std::vector<std::string> columns;  ///< value column names (without t_ns)
  align::Signal signal;
};

/// Reads a CSV log; if `expected_columns` is non-empty the value columns must be exactly those.
pmp::Result<CsvLog> read_csv_log(const std::filesystem::path& file,
                                 const std::vector<std::string>& expected_columns);

/// The follower end-effector pose log: "t_ns,x,y,z,qw,qx,qy,qz" (metres; unit quaternion,
/// normalised here), pose of the end effector in the robot base frame.
pmp::Result<align::PoseTrack> read_pose_log(const std::filesystem::path& file);

/// One recorded camera frame.
struct Frame {
  int64_t t_ns = 0;             ///< capture time as logged (camera machine's clock)
  std::filesystem::path color;  ///< image file
  std::filesystem::path depth;  ///< 16-bit PNG, or empty
  size_t line = 0;              ///< frames.csv line (1-based), 0 for file-name times
};

/// A camera folder: camera.json (overridden field by field by `override_json` if non-null)
/// and its frames in log order.
struct CameraLog {
  std::string name;
  std::filesystem::path dir;
  CameraParams params;
  int width = 0, height = 0;  ///< from camera.json, required
  bool has_depth = false;
  std::vector<Frame> frames;
  std::filesystem::path index;  ///< frames.csv, or the color folder
};

pmp::Result<CameraLog> read_camera(const std::filesystem::path& dir, const std::string& name,
                                   const nlohmann::json& override_json);

/// Camera folder names under <episode>/cameras, sorted.
pmp::Result<std::vector<std::string>> list_cameras(const std::filesystem::path& episode);

/// Whole file as bytes; errors name the file.
pmp::Result<std::string> read_file_bytes(const std::filesystem::path& file);

}  // namespace pmp::ingest::teleop
