#include "rosbag2_map.hpp"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cctype>
#include <set>

namespace pmp::ingest::rosbag2 {

std::string Map::where(const std::string& key) const { return file.string() + ": " + key; }

namespace {

struct Reader {
  const Map& map;
  Status error;

  bool check_keys(const YAML::Node& node, const std::string& at,
                  const std::set<std::string>& allowed) {
    if (!node.IsMap()) return fail(at, "must be a map");
    for (const auto& kv : node) {
      const std::string k = kv.first.as<std::string>();
      if (!allowed.count(k)) {
        std::string list;
        for (const auto& a : allowed) list += (list.empty() ? "" : ", ") + a;
        return fail(at.empty() ? k : at + "." + k, "unknown key (expected one of: " + list + ")");
      }
    }
    return true;
  }
  bool fail(const std::string& key, const std::string& what) {
    if (error.ok()) error = make_error(StatusCode::kInvalidArgument, map.where(key) + ": " + what);
    return false;
  }
  template <class T>
  bool get(const YAML::Node& node, const char* key, const std::string& at, T& out) {
    const YAML::Node v = node[key];
    if (!v) return true;
    try {
      out = v.as<T>();
    } catch (const YAML::Exception&) {
      return fail(at.empty() ? key : at + "." + key, "has the wrong type");
    }
    return true;
  }
  bool latency(const YAML::Node& node, const std::string& at, double& out) {
    double ms = 0;
    if (!get(node, "latency_ms", at, ms)) return false;
    out = ms * 1e-3;
    return true;
  }
  bool joints(const YAML::Node& node, const std::string& at, JointTopic& out, bool need_joints) {
    if (!check_keys(node, at, {"topic", "joints", "field", "latency_ms"})) return false;
    if (!get(node, "topic", at, out.topic) || !get(node, "joints", at, out.joints) ||
        !get(node, "field", at, out.field) || !latency(node, at, out.latency_s))
      return false;
    if (out.topic.empty()) return fail(at + ".topic", "is required");
    if (need_joints && out.joints.empty())
      return fail(at + ".joints", "is required (the gripper's joint names)");
    if (out.field != "position" && out.field != "velocity" && out.field != "effort")
      return fail(at + ".field", "must be position, velocity or effort");
    return true;
  }
};

}  // namespace

Result<Map> read_map(const std::filesystem::path& file) {
  Map map;
  map.file = file;
  YAML::Node root;
  try {
    root = YAML::LoadFile(file.string());
  } catch (const YAML::BadFile&) {
    return make_error(StatusCode::kNotFound, file.string() + ": cannot read the map file");
  } catch (const YAML::Exception& e) {
    return make_error(StatusCode::kInvalidArgument, file.string() + ": " + e.what());
  }
  Reader r{map, OkStatus()};
  auto done = [&]() -> Result<Map> {
    if (!r.error.ok()) return r.error;
    return map;
  };
  if (!r.check_keys(
          root, "",
          {"robot", "task", "language", "time", "rate_hz", "reference", "tolerance_ms",
           "frame_match", "world_frame", "tf_topic", "tf_static_topic", "leader", "follower",
           "leader_gripper", "follower_gripper", "ee_pose", "cameras", "streams", "episodes"}))
    return done();
  r.get(root, "robot", "", map.robot);
  r.get(root, "task", "", map.task);
  r.get(root, "time", "", map.time);
  if (root["rate_hz"]) map.rate_hz = 0, r.get(root, "rate_hz", "", *map.rate_hz);
  if (root["tolerance_ms"])
    map.tolerance_ms = 0, r.get(root, "tolerance_ms", "", *map.tolerance_ms);
  if (root["reference"]) map.reference = "", r.get(root, "reference", "", *map.reference);
  if (root["frame_match"]) map.frame_match = "", r.get(root, "frame_match", "", *map.frame_match);
  r.get(root, "world_frame", "", map.world_frame);
  r.get(root, "tf_topic", "", map.tf_topic);
  r.get(root, "tf_static_topic", "", map.tf_static_topic);
  if (map.time != "header" && map.time != "log") r.fail("time", "must be header or log");
  if (map.frame_match && *map.frame_match != "nearest" && *map.frame_match != "latest")
    r.fail("frame_match", "must be nearest or latest");
  if (const YAML::Node lang = root["language"]) {
    if (lang.IsScalar()) {
      map.language_text = lang.as<std::string>();
    } else if (r.check_keys(lang, "language", {"topic"})) {
      r.get(lang, "topic", "language", map.language_topic);
    }
  }
  for (const char* key : {"leader", "follower"}) {
    const YAML::Node n = root[key];
    if (!n) {
      r.fail(key, "is required (a sensor_msgs/JointState topic)");
      continue;
    }
    r.joints(n, key, std::string(key) == "leader" ? map.leader : map.follower, false);
  }
  for (const char* key : {"leader_gripper", "follower_gripper"}) {
    const YAML::Node n = root[key];
    if (!n) continue;
    JointTopic j;
    if (!r.joints(n, key, j, true)) continue;
    (std::string(key) == "leader_gripper" ? map.leader_gripper : map.follower_gripper) = j;
  }
  if (const YAML::Node ee = root["ee_pose"]) {
    if (r.check_keys(ee, "ee_pose", {"topic", "latency_ms"})) {
      r.get(ee, "topic", "ee_pose", map.ee_pose_topic);
      r.latency(ee, "ee_pose", map.ee_pose_latency_s);
    }
  }
  if (const YAML::Node cams = root["cameras"]) {
    if (!cams.IsMap()) {
      r.fail("cameras", "must be a map of camera name -> topics");
    } else {
      for (const auto& kv : cams) {
        CameraMap c;
        c.name = kv.first.as<std::string>();
        const std::string at = "cameras." + c.name;
        const YAML::Node n = kv.second;
        if (!r.check_keys(n, at, {"color", "depth", "info", "frame", "latency_ms", "depth_scale"}))
          break;
        r.get(n, "color", at, c.color);
        r.get(n, "depth", at, c.depth);
        r.get(n, "info", at, c.info);
        r.get(n, "frame", at, c.frame);
        r.latency(n, at, c.latency_s);
        r.get(n, "depth_scale", at, c.depth_scale);
        if (c.color.empty())
          r.fail(at + ".color", "is required (an Image or CompressedImage topic)");
        if (!(c.depth_scale > 0)) r.fail(at + ".depth_scale", "must be > 0");
        const bool plain =
            !c.name.empty() && std::all_of(c.name.begin(), c.name.end(), [](char ch) {
              return std::isalnum(static_cast<unsigned char>(ch)) || ch == '_' || ch == '-';
            });
        if (!plain) r.fail(at, "camera names are letters, digits, '_' and '-'");
        map.cameras.push_back(c);
      }
    }
  }
  if (const YAML::Node streams = root["streams"]) {
    if (!streams.IsMap()) {
      r.fail("streams", "must be a map of stream name -> {topic, fields}");
    } else {
      for (const auto& kv : streams) {
        StreamMap m;
        m.name = kv.first.as<std::string>();
        const std::string at = "streams." + m.name;
        if (!r.check_keys(kv.second, at, {"topic", "fields", "latency_ms"})) break;
        r.get(kv.second, "topic", at, m.topic);
        r.get(kv.second, "fields", at, m.fields);
        r.latency(kv.second, at, m.latency_s);
        if (m.topic.empty()) r.fail(at + ".topic", "is required");
        if (m.fields.empty()) r.fail(at + ".fields", "is required (paths such as wrench.force.x)");
        const bool plain = !m.name.empty() && std::all_of(m.name.begin(), m.name.end(), [](char c) {
          return (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_';
        });
        if (!plain || m.name == "actions" || m.name == "state" || m.name == "timestamp")
          r.fail(at,
                 "stream names are lower-case letters, digits and '_', not actions, state or "
                 "timestamp");
        map.streams.push_back(m);
      }
    }
  }
  if (const YAML::Node ep = root["episodes"]) {
    if (r.check_keys(ep, "episodes", {"marker", "gap_s"})) {
      r.get(ep, "marker", "episodes", map.marker_topic);
      r.get(ep, "gap_s", "episodes", map.gap_s);
      if (map.gap_s < 0) r.fail("episodes.gap_s", "must be >= 0");
    }
  }
  return done();
}

}  // namespace pmp::ingest::rosbag2
