// ROS 2 bag fixtures for the rosbag2 tests: a scenario (channels with their ros2msg
// definitions, messages as JSON) written by independent writers — MCAP by
// tests/fixtures/node/write_mcap.js (@mcap/core, @foxglove/rosmsg2-serialization), SQLite by
// tests/fixtures/ros2/write_sqlite_bag.py (Python sqlite3 and a hand-checked CDR encoder).
#pragma once

#include <gtest/gtest.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "test_support.hpp"
#include "tools/pmp_runner.hpp"

namespace pmp::testing::ros2 {

inline std::filesystem::path fixtures_dir() {
  return std::filesystem::path(PMP_SOURCE_DIR) / "tests" / "fixtures";
}

/// The ros2msg definition texts rosbag2 stores, by type ("sensor_msgs/msg/Image").
inline const nlohmann::json& definitions() {
  static const nlohmann::json d =
      nlohmann::json::parse(read_all(fixtures_dir() / "ros2" / "definitions.json"));
  return d;
}

/// A bag's contents, written by either writer.
struct Scenario {
  nlohmann::json json = {{"channels", nlohmann::json::array()},
                         {"messages", nlohmann::json::array()}};

  /// A topic of `type`; with_definition false: a channel without schema (the type is then
  /// serialised as `serialize_as`, a definition the bag does not carry).
  void channel(const std::string& topic, const std::string& type, bool with_definition = true,
               const std::string& serialize_as = "") {
    nlohmann::json c = {{"topic", topic}, {"type", type}};
    c["definition"] = with_definition ? definitions().at(type) : nlohmann::json(nullptr);
    if (!serialize_as.empty()) c["serialize_as"] = definitions().at(serialize_as);
    json["channels"].push_back(c);
  }
  void message(const std::string& topic, int64_t log_time_ns, nlohmann::json msg) {
    json["messages"].push_back(
        {{"topic", topic}, {"log_time", std::to_string(log_time_ns)}, {"msg", std::move(msg)}});
  }
  /// A message whose serialised bytes are given (e.g. a corrupt one).
  void raw(const std::string& topic, int64_t log_time_ns, const std::string& hex) {
    json["messages"].push_back(
        {{"topic", topic}, {"log_time", std::to_string(log_time_ns)}, {"raw_hex", hex}});
  }
};

inline std::string hex(const void* data, size_t n) {
  static const char* digits = "0123456789abcdef";
  std::string s;
  s.reserve(2 * n);
  const auto* p = static_cast<const uint8_t*>(data);
  for (size_t i = 0; i < n; ++i) s += digits[p[i] >> 4], s += digits[p[i] & 15];
  return s;
}
inline nlohmann::json bytes_json(const void* data, size_t n) { return {{"$hex", hex(data, n)}}; }

inline nlohmann::json header(int64_t stamp_ns, const std::string& frame) {
  return {{"stamp", {{"sec", stamp_ns / 1'000'000'000}, {"nanosec", stamp_ns % 1'000'000'000}}},
          {"frame_id", frame}};
}

/// How MCAP is written.
struct McapLayout {
  bool chunked = true;
  std::string compression = "zstd";  ///< "", "lz4", "zstd"
  bool summary = true;
  int chunk_size = 16384;
};

/// Runs a fixture writer; fails the test (not skips) when Node or the npm packages are missing.
inline bool run_writer(const std::string& command, const std::filesystem::path& scratch) {
  const auto log = scratch / "writer.log";
  const int rc = std::system((command + " >" + quote(log.string()) + " 2>&1").c_str());
  EXPECT_EQ(rc, 0) << command << "\n" << read_all(log);
  return rc == 0;
}

/// Writes `s` as an MCAP file at `out` with @mcap/core.
inline bool write_mcap(Scenario s, const std::filesystem::path& out, const McapLayout& layout,
                       const std::filesystem::path& scratch) {
  const auto node_dir = fixtures_dir() / "node";
  if (std::system("command -v node >/dev/null 2>&1") != 0 ||
      !std::filesystem::exists(node_dir / "node_modules" / "@mcap" / "core")) {
    ADD_FAILURE() << "the MCAP fixture writer needs Node.js and the npm packages of "
                  << node_dir.string() << ": run scripts/setup.sh (npm ci --prefix "
                  << node_dir.string() << ")";
    return false;
  }
  s.json["out"] = out.string();
  s.json["chunked"] = layout.chunked;
  s.json["compression"] = layout.compression;
  s.json["summary"] = layout.summary;
  s.json["chunk_size"] = layout.chunk_size;
  const auto file = scratch / "scenario.json";
  std::ofstream(file) << s.json.dump();
  return run_writer(
      "node " + quote((node_dir / "write_mcap.js").string()) + " " + quote(file.string()), scratch);
}

/// Writes `s` as a rosbag2 SQLite bag folder `bag` (metadata.yaml + <name>_0.db3).
inline bool write_sqlite(const Scenario& s, const std::filesystem::path& bag,
                         const std::filesystem::path& scratch, bool big_endian, bool definitions) {
  const auto file = scratch / "scenario.json";
  std::ofstream(file) << s.json.dump();
  return run_writer(
      "/usr/bin/python3 " + quote((fixtures_dir() / "ros2" / "write_sqlite_bag.py").string()) +
          " " + quote(file.string()) + " " + quote(bag.string()) +
          (big_endian ? " --big-endian" : "") + (definitions ? "" : " --no-definitions"),
      scratch);
}

}  // namespace pmp::testing::ros2
