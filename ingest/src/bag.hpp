// A ROS 2 bag, whatever its storage: a bag folder (metadata.yaml naming the storage, mcap or
// sqlite3, and one or more files, read in the order it lists them), or a single .mcap or
// .db3 file. Private to pmp_ingest.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "pmp/core/status.hpp"
#include "ros2msg.hpp"

namespace pmp::ingest::bag {

struct Topic {
  std::string name;      ///< "/camera/color/image_raw"
  std::string type;      ///< "sensor_msgs/msg/Image"
  std::string encoding;  ///< "cdr"
  /// The definition the bag carries, else pmp's built-in one for common types; null if
  /// neither (messages of the topic then cannot be decoded, only counted).
  std::shared_ptr<const ros2::Schema> schema;
  std::string schema_error;  ///< why `schema` is null, when the bag's definition is bad
};

/// Where a message's bytes are, to read them again after the scan.
struct Ref {
  uint32_t file = 0;
  uint64_t a = 0, b = 0;  ///< storage specific: chunk and offset (MCAP), row id (SQLite)
  uint32_t size = 0;
};

struct Message {
  size_t topic = 0;               ///< index into topics()
  int64_t log_time_ns = 0;        ///< when the recorder received it
  std::span<const uint8_t> data;  ///< valid during the callback
  Ref ref;
  uint64_t index = 0;  ///< 0-based ordinal of the message in the bag (all topics)
};

class Bag {
 public:
  virtual ~Bag() = default;
  /// Opens `path` (bag folder, .mcap or .db3). Errors name the path and what is wrong.
  static pmp::Result<std::unique_ptr<Bag>> open(const std::filesystem::path& path);
  /// True if `path` looks like a bag: a folder with metadata.yaml, or with exactly one .mcap
  /// or .db3 file directly inside, or such a file.
  static bool is_bag(const std::filesystem::path& path);

  /// Reads every message in storage order (topics are known before their messages). A failing
  /// callback stops the scan with its status.
  virtual Status scan(const std::function<Status(const Message&)>& on_message) = 0;
  /// The bytes of a scanned message; valid until the next read().
  virtual pmp::Result<std::span<const uint8_t>> read(const Ref& ref) = 0;
  /// Topics met so far (all of them after scan()).
  virtual const std::vector<Topic>& topics() const = 0;
  /// "mcap" or "sqlite3".
  virtual std::string storage() const = 0;
  /// The storage files, in reading order.
  virtual std::vector<std::filesystem::path> files() const = 0;
  /// Bytes of the storage files.
  virtual uint64_t size_bytes() const = 0;
  const std::filesystem::path& path() const { return path_; }

 protected:
  std::filesystem::path path_;
};

}  // namespace pmp::ingest::bag
