// ROS 2 message definitions (`ros2msg` schema text, as rosbag2 stores it in MCAP Schema
// records and in SQLite's message_definitions table) and the CDR decoder driven by them.
// Private to pmp_ingest.
//
// Schema text: the top-level type's fields, then for each type it uses a line of '=' signs,
// "MSG: pkg/Type" and that type's fields. A field line is `type name [default]`; a constant is
// `type NAME=value` (skipped: not on the wire). Types: bool, byte, char, int8..int64,
// uint8..uint64, float32, float64, string, wstring, string<=N, and pkg/Type (or Type of the same
// package, Header = std_msgs/Header); arrays T[] (unbounded), T[N] (fixed), T[<=N] (bounded).
//
// CDR (XCDR1, what rmw implementations write): a 4-byte encapsulation header (0x00 0x00: big
// endian, 0x00 0x01: little endian), then the fields in order, each primitive aligned to its
// size (8-byte types to 8) relative to the end of the header; strings are a u32 length with
// the terminating NUL, then the bytes; unbounded and bounded sequences a u32 count, then the
// elements; fixed arrays the elements alone.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "pmp/core/status.hpp"

namespace pmp::ingest::ros2 {

enum class Prim : uint8_t {
  kBool,
  kByte,  ///< byte, uint8, char, int8: 1 byte
  kInt8,
  kUint8,
  kInt16,
  kUint16,
  kInt32,
  kUint32,
  kInt64,
  kUint64,
  kFloat32,
  kFloat64,
  kString,
  kWString,
  kStruct,  ///< a nested message type
};

struct MsgType;

struct FieldDef {
  std::string name;
  Prim prim = Prim::kStruct;
  const MsgType* type = nullptr;  ///< for kStruct
  enum class Array : uint8_t { kNone, kFixed, kSequence } array = Array::kNone;
  uint32_t count = 0;  ///< fixed length, or the bound of a bounded sequence (0: unbounded)
};

struct MsgType {
  std::string name;  ///< "pkg/Type"
  std::vector<FieldDef> fields;
  /// Index of `name` in fields, or -1.
  int field(std::string_view name) const;
};

/// A parsed schema with every type it references. Owns the types.
class Schema {
 public:
  /// Parses `text` for top-level type `type_name` ("pkg/msg/Type" or "pkg/Type"). Errors name
  /// `origin`, the type and the line.
  static pmp::Result<std::shared_ptr<const Schema>> parse(const std::string& type_name,
                                                          const std::string& text,
                                                          const std::string& origin);
  /// The built-in definition of a common type (std_msgs, sensor_msgs Image, CompressedImage,
  /// CameraInfo, JointState, geometry_msgs poses and transforms, tf2_msgs/TFMessage), for
  /// SQLite bags recorded before rosbag2 stored definitions; nullptr if not known.
  static std::shared_ptr<const Schema> builtin(const std::string& type_name);

  const MsgType& root() const { return *root_; }

 private:
  std::map<std::string, std::unique_ptr<MsgType>> types_;
  const MsgType* root_ = nullptr;
};

/// "pkg/msg/Type" -> "pkg/Type".
std::string normalise_type(std::string_view name);

/// A decoded value. Arrays of 1-byte numbers (uint8[], byte[], char[], int8[]) stay raw bytes
/// that point into the message (`bytes`), so images are not copied; other arrays are `items`.
struct Value {
  enum class Kind : uint8_t { kNone, kBool, kInt, kUint, kFloat, kString, kBytes, kArray, kStruct };
  Kind kind = Kind::kNone;
  bool b = false;
  int64_t i = 0;
  uint64_t u = 0;
  double f = 0;
  std::string s;
  std::span<const uint8_t> bytes;
  std::vector<Value> items;       ///< array elements, or struct fields in schema order
  const MsgType* type = nullptr;  ///< for kStruct: field names

  /// The struct field `name`, or nullptr (also for non-structs).
  const Value* get(std::string_view name) const;
  /// A number as double (bool, ints, floats); 0 otherwise.
  double number() const;
};

/// Decodes one CDR message of type `schema.root()`. Errors say the field path and the byte
/// offset, prefixed by `origin` (bag, topic, message index).
pmp::Result<Value> decode_cdr(const Schema& schema, std::span<const uint8_t> data,
                              const std::string& origin);

}  // namespace pmp::ingest::ros2
