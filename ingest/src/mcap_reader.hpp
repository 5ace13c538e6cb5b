// A reader of MCAP files (https://mcap.dev/spec), rosbag2's default storage since ROS 2 Iron.
// Written for pmp from the specification; private to pmp_ingest.
//
// Layout it reads:
//   1. magic "\x89MCAP0\r\n" (8 bytes);
//   2. records: opcode (u8), content length (u64 LE), content;
//   3. the data section: Header, Schema, Channel, Message, Chunk (compressed records: none,
//      lz4 frame or zstd, with a CRC-32 of the uncompressed bytes), Message Index, Attachment,
//      Metadata; it ends with Data End (a CRC-32 of every byte before it);
//   4. an optional summary section (repeated schemas/channels, indexes, statistics), a
//      Footer and the magic again.
//
// The data section is scanned in order, so a file without summary or indexes reads like one
// with them. CRCs that are not zero are checked: each chunk's, the data section's and the
// summary's. A file that ends before its Data End record
// (a recorder that crashed, a copy cut short) is an error that says where it ends.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <set>
#include <span>
#include <string>
#include <vector>

#include "pmp/core/status.hpp"

namespace pmp::ingest::mcap {

struct Schema {
  uint16_t id = 0;
  std::string name;      ///< e.g. "sensor_msgs/msg/Image"
  std::string encoding;  ///< "ros2msg", "ros2idl", "jsonschema", ...
  std::string data;      ///< the schema text
};

struct Channel {
  uint16_t id = 0;
  uint16_t schema_id = 0;  ///< 0: no schema
  std::string topic;
  std::string message_encoding;  ///< "cdr" for ROS 2
};

/// Where a message's bytes are: `chunk` is the file offset of its Chunk record (kNoChunk for a
/// message outside chunks), `offset` the offset of the data in the chunk's uncompressed
/// records (or in the file), `size` its length in bytes.
struct Location {
  static constexpr uint64_t kNoChunk = ~uint64_t{0};
  uint64_t chunk = kNoChunk;
  uint64_t offset = 0;
  uint32_t size = 0;
};

/// One message met by scan(). `data` is valid during the callback only.
struct Message {
  uint16_t channel = 0;
  uint32_t sequence = 0;
  uint64_t log_time_ns = 0, publish_time_ns = 0;
  std::span<const uint8_t> data;
  Location where;
  uint64_t index = 0;  ///< 0-based ordinal of the message in the file, for messages
};

/// What a full scan found, for `--list` and the benchmark.
struct ScanStats {
  uint64_t messages = 0, chunks = 0;
  uint64_t bytes_uncompressed = 0;   ///< message payload bytes
  bool has_summary = false;          ///< a summary section follows Data End
  bool data_crc_checked = false;     ///< Data End held a CRC and it matched
  bool summary_crc_checked = false;  ///< the Footer held a summary CRC and it matched
};

/// An open MCAP file (memory-mapped). Not thread-safe: one per thread.
class File {
 public:
  ~File();
  /// Maps the file and checks the leading magic. Errors name the file.
  static pmp::Result<std::unique_ptr<File>> open(const std::filesystem::path& path);

  /// Reads the data section in file order, calling `on_message` for every message (schemas
  /// and channels are known before their messages). A failing callback stops the scan with
  /// its status. Errors name the file, the byte offset and the last message read.
  pmp::Result<ScanStats> scan(const std::function<Status(const Message&)>& on_message);

  /// The bytes of a message found by scan(); decompresses (and caches) its chunk. The span is
  /// valid until the next read().
  pmp::Result<std::span<const uint8_t>> read(const Location& where);

  /// Schemas and channels by id, complete after scan().
  const std::map<uint16_t, Schema>& schemas() const { return schemas_; }
  const std::map<uint16_t, Channel>& channels() const { return channels_; }
  const std::filesystem::path& path() const { return path_; }
  uint64_t size_bytes() const { return size_; }

 private:
  File() = default;
  pmp::Result<std::span<const uint8_t>> chunk_records(uint64_t chunk_offset);

  std::filesystem::path path_;
  const uint8_t* data_ = nullptr;
  uint64_t size_ = 0;
  std::map<uint16_t, Schema> schemas_;
  std::map<uint16_t, Channel> channels_;
  /// Decompressed chunks, by file offset; a few kept so that reads in time order across
  /// interleaved chunks do not decompress each chunk again and again.
  struct Cached {
    uint64_t offset = 0;
    /// Not value-initialised: a zero fill of every chunk would cost as much as zstd itself.
    std::unique_ptr<uint8_t[]> bytes;
    size_t size = 0, capacity = 0;
    uint64_t used = 0;
  };
  std::vector<Cached> cache_;
  uint64_t clock_ = 0;
  std::set<uint64_t> verified_;  ///< chunks whose CRC matched
};

/// True if the file starts with the MCAP magic.
bool has_magic(const std::filesystem::path& path);

}  // namespace pmp::ingest::mcap
