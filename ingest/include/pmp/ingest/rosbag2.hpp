// `pmp ingest rosbag2 BAG OUT --map MAP.yaml`: ROS 2 bags (MCAP or SQLite storage) of a
// leader–follower rig: image, depth, camera-info, joint-state, pose and TF topics, mapped to
// pmp's streams by a map file (ingest/ROSBAG2.md) and aligned like teleop logs
// (ingest/TELEOP_LOG.md, "Alignment").
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "pmp/core/status.hpp"
#include "pmp/formats/types.hpp"
#include "pmp/ingest/driver.hpp"
#include "pmp/ingest/teleop.hpp"

namespace pmp::ingest {

struct Rosbag2Options {
  /// A bag (folder with metadata.yaml, or one .mcap / .db3 file), or a folder of bags (one
  /// episode each, unless the map cuts them).
  std::filesystem::path input;
  std::filesystem::path map_file;  ///< the map (ingest/ROSBAG2.md), YAML
  /// Optional camera file (ingest/CAMERAS.md): its K/distortion override CameraInfo, its
  /// camera_to_world / hand_eye override TF.
  std::filesystem::path cameras_file;
  // Overrides of the map's alignment settings (unset: the map's, else the defaults).
  std::optional<double> rate_hz;                ///< control rate, Hz
  std::optional<std::string> reference_camera;  ///< one step per frame of this camera
  std::optional<bool> latest_frame;             ///< latest-before frame matching
  std::optional<int64_t> tolerance_ns;          ///< largest |step - frame time|, ns
  std::optional<std::string> time_source;       ///< "header" or "log"
  bool keep_violations = false;
  /// Stream (camera, "leader", "follower", "leader_gripper", "follower_gripper", "ee_pose")
  /// -> capture latency in seconds, replacing the map's.
  std::map<std::string, double> latency_s;
  formats::Codec rgb_codec = formats::Codec::kPng;
};

/// The rosbag2 source. Thread-safe as Source requires; totals() may be read after run_ingest.
class Rosbag2Source : public Source {
 public:
  ~Rosbag2Source() override;
  /// Camera name -> alignment totals over the episodes convert() finished in this run.
  virtual std::map<std::string, TeleopCameraTotals> totals() const = 0;
};

/// Reads and checks the map file and options; bags are read by list_episodes / convert.
/// Errors name the map file and key.
pmp::Result<std::unique_ptr<Rosbag2Source>> make_rosbag2_source(const Rosbag2Options& options);

/// One topic of a bag, as `pmp ingest rosbag2 BAG --list` shows it.
struct BagTopicInfo {
  std::string name, type;
  int64_t messages = 0;
  int64_t first_ns = 0, last_ns = 0;  ///< log times
  double rate_hz = 0;                 ///< (messages - 1) / (last - first)
  int64_t bytes = 0;                  ///< serialised payload
  bool decodable = false;             ///< a definition is known (from the bag or built in)
  std::string note;                   ///< why not decodable, or image sizes/encodings seen
  /// What the first message is, for a draft map: "joints", "color", "depth", "camera_info",
  /// "tf", "pose", "text", or "" (anything else).
  std::string kind;
  std::string frame_id;                                    ///< of the first message's header
  std::vector<std::string> joints;                         ///< of a JointState
  std::vector<std::pair<std::string, std::string>> edges;  ///< parent, child of TF messages
};

/// A bag's contents and the time a full read took (every chunk decompressed and CRC-checked:
/// the raw read rate).
struct BagListing {
  std::string path, storage;
  std::vector<std::string> files;
  int64_t bytes = 0;  ///< storage files
  int64_t messages = 0;
  double seconds = 0;  ///< wall time of the scan
  std::vector<BagTopicInfo> topics;
  /// Why the bag could not be read to its end ("" if it could); topics hold what was read.
  std::string error;
  nlohmann::json to_json() const;
};

/// A starting point for a map file of this bag (YAML text, ingest/ROSBAG2.md): JointState
/// topics named like leader/follower, cameras grouped by topic namespace (colour, depth and
/// camera-info topics), the TF root as world_frame, a String topic as language. Every guess is
/// marked for the user to check.
std::string draft_map(const BagListing& listing);

/// Scans every bag of `input` (as Rosbag2Options::input) and lists its topics; a bag that
/// fails to read is listed with its error (the others still are). Errors: no bag found.
pmp::Result<std::vector<BagListing>> list_bags(const std::filesystem::path& input);

}  // namespace pmp::ingest
