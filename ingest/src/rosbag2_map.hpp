// The map file of `pmp ingest rosbag2` (ingest/ROSBAG2.md): which topic feeds which stream.
// Private to pmp_ingest.
#pragma once

#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "pmp/core/status.hpp"

namespace pmp::ingest::rosbag2 {

/// A JointState topic and the joints it contributes, in order.
struct JointTopic {
  std::string topic;
  std::vector<std::string> joints;  ///< empty: every joint of the first message, in its order
  std::string field = "position";   ///< position, velocity or effort
  double latency_s = 0;
};

struct CameraMap {
  std::string name;
  std::string color, depth, info;  ///< topics; depth and info optional
  std::string frame;               ///< TF frame of the camera; "": the images' header.frame_id
  double latency_s = 0;
  double depth_scale = 0.001;  ///< metres per unit of 16-bit depth
};

/// A further per-step signal: numeric fields of any message type, by dotted path.
struct StreamMap {
  std::string name;  ///< the dataset stream (lower-case letters, digits, '_')
  std::string topic;
  /// Paths into the message: "wrench.force.x", "position" (every element of an array),
  /// "position[2]" (one element). Values are concatenated in this order.
  std::vector<std::string> fields;
  double latency_s = 0;
};

struct Map {
  std::filesystem::path file;
  std::string robot, task;
  std::string language_text, language_topic;  ///< a fixed instruction, or a std_msgs/String topic
  std::string time = "header";                ///< "header" stamps or "log" (receive) times
  std::optional<double> rate_hz, tolerance_ms;
  std::optional<std::string> reference, frame_match;
  std::string world_frame;  ///< TF frame extrinsics are expressed in (the robot base)
  std::string tf_topic = "/tf", tf_static_topic = "/tf_static";
  JointTopic leader, follower;
  std::optional<JointTopic> leader_gripper, follower_gripper;
  std::string ee_pose_topic;  ///< geometry_msgs/PoseStamped, for --cameras hand_eye
  double ee_pose_latency_s = 0;
  std::vector<CameraMap> cameras;
  std::vector<StreamMap> streams;  ///< float32 streams interpolated per step
  // Cutting a bag into several episodes.
  std::string marker_topic;  ///< each message starts an episode (a String "stop"/"end" ends one)
  double gap_s = 0;          ///< a silence longer than this on the mapped topics cuts (0: never)

  /// "map.yaml: key": for messages.
  std::string where(const std::string& key) const;
};

/// Reads a map file. Unknown keys are errors (a misspelt key would otherwise be ignored);
/// errors name the file and key.
pmp::Result<Map> read_map(const std::filesystem::path& file);

}  // namespace pmp::ingest::rosbag2
