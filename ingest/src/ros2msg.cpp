#include "ros2msg.hpp"

#include <cstring>
#include <functional>
#include <sstream>

namespace pmp::ingest::ros2 {

namespace {

/// Definitions of the common types (the fields as in the ROS 2 .msg files; constants and
/// comments left out), used when a bag carries no definition of a type.
const std::map<std::string, std::string>& builtin_fields() {
  static const std::map<std::string, std::string> m = {
      {"builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n"},
      {"builtin_interfaces/Duration", "int32 sec\nuint32 nanosec\n"},
      {"std_msgs/Header", "builtin_interfaces/Time stamp\nstring frame_id\n"},
      {"std_msgs/String", "string data\n"},
      {"std_msgs/Empty", "uint8 structure_needs_at_least_one_member\n"},
      {"std_msgs/Bool", "bool data\n"},
      {"sensor_msgs/Image",
       "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 "
       "is_bigendian\nuint32 step\nuint8[] data\n"},
      {"sensor_msgs/CompressedImage", "std_msgs/Header header\nstring format\nuint8[] data\n"},
      {"sensor_msgs/RegionOfInterest",
       "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"},
      {"sensor_msgs/CameraInfo",
       "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] "
       "d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 "
       "binning_y\nsensor_msgs/RegionOfInterest roi\n"},
      {"sensor_msgs/JointState",
       "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] "
       "effort\n"},
      {"geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n"},
      {"geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n"},
      {"geometry_msgs/Quaternion", "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"},
      {"geometry_msgs/Pose",
       "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"},
      {"geometry_msgs/PoseStamped", "std_msgs/Header header\ngeometry_msgs/Pose pose\n"},
      {"geometry_msgs/Transform",
       "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"},
      {"geometry_msgs/TransformStamped",
       "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n"},
      {"tf2_msgs/TFMessage", "geometry_msgs/TransformStamped[] transforms\n"},
  };
  return m;
}

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t' || s.front() == '\r'))
    s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r'))
    s.remove_suffix(1);
  return s;
}

bool primitive(std::string_view t, Prim& p) {
  static const std::map<std::string_view, Prim> m = {
      {"bool", Prim::kBool},       {"byte", Prim::kByte},     {"char", Prim::kByte},
      {"int8", Prim::kInt8},       {"uint8", Prim::kUint8},   {"int16", Prim::kInt16},
      {"uint16", Prim::kUint16},   {"int32", Prim::kInt32},   {"uint32", Prim::kUint32},
      {"int64", Prim::kInt64},     {"uint64", Prim::kUint64}, {"float32", Prim::kFloat32},
      {"float64", Prim::kFloat64}, {"string", Prim::kString}, {"wstring", Prim::kWString},
      {"float", Prim::kFloat32},   {"double", Prim::kFloat64}};
  auto it = m.find(t);
  if (it == m.end()) return false;
  p = it->second;
  return true;
}

std::string package_of(const std::string& type) { return type.substr(0, type.find('/')); }

}  // namespace

std::string normalise_type(std::string_view name) {
  std::string s(name);
  const size_t a = s.find("/msg/");
  if (a != std::string::npos) s.erase(a, 4);
  return s;
}

int MsgType::field(std::string_view name) const {
  for (size_t i = 0; i < fields.size(); ++i)
    if (fields[i].name == name) return static_cast<int>(i);
  return -1;
}

Result<std::shared_ptr<const Schema>> Schema::parse(const std::string& type_name,
                                                    const std::string& text,
                                                    const std::string& origin) {
  auto schema = std::make_shared<Schema>();
  // Sections of the text: type name -> field lines.
  std::map<std::string, std::string> sections;
  const std::string root_name = normalise_type(type_name);
  {
    std::istringstream in(text);
    std::string line, current = root_name, body;
    while (std::getline(in, line)) {
      std::string_view t = trim(line);
      if (t.size() >= 3 && t.find_first_not_of('=') == std::string_view::npos) {
        sections[current] = body;
        body.clear();
        current.clear();
        continue;
      }
      if (current.empty()) {
        if (t.empty()) continue;
        if (t.substr(0, 4) == "MSG:") {
          current = normalise_type(trim(t.substr(4)));
          continue;
        }
        if (t.substr(0, 4) == "IDL:")
          return make_error(
              StatusCode::kUnsupported,
              origin + ": schema of " + type_name + " is ros2idl; pmp reads ros2msg definitions");
        return make_error(StatusCode::kCorrupt, origin + ": schema of " + type_name +
                                                    ": expected 'MSG: pkg/Type' after a '===' "
                                                    "line, got '" +
                                                    std::string(t) + "'");
      }
      body += line;
      body += '\n';
    }
    if (!current.empty() && !text.empty()) sections[current] = body;
  }
  // Types are created on first use, from the text or the built-in definitions.
  std::function<Result<const MsgType*>(const std::string&, int)> resolve;
  resolve = [&](const std::string& name, int depth) -> Result<const MsgType*> {
    if (auto it = schema->types_.find(name); it != schema->types_.end()) return it->second.get();
    if (depth > 32)
      return make_error(StatusCode::kCorrupt,
                        origin + ": schema of " + type_name + " nests types too deep at " + name);
    std::string body;
    if (auto s = sections.find(name); s != sections.end())
      body = s->second;
    else if (auto b = builtin_fields().find(name); b != builtin_fields().end())
      body = b->second;
    else
      return make_error(StatusCode::kCorrupt, origin + ": schema of " + type_name + " uses type " +
                                                  name + ", which it does not define");
    auto type = std::make_unique<MsgType>();
    type->name = name;
    MsgType* raw = type.get();
    schema->types_[name] = std::move(type);
    std::istringstream in(body);
    std::string line;
    int line_no = 0;
    while (std::getline(in, line)) {
      ++line_no;
      std::string_view t = line;
      if (const size_t hash = t.find('#'); hash != std::string_view::npos) t = t.substr(0, hash);
      t = trim(t);
      if (t.empty()) continue;
      const size_t sp = t.find_first_of(" \t");
      auto fail = [&](const std::string& what) {
        return make_error(StatusCode::kCorrupt, origin + ": schema of " + type_name + ", type " +
                                                    name + " line " + std::to_string(line_no) +
                                                    " '" + std::string(t) + "': " + what);
      };
      if (sp == std::string_view::npos) return fail("expected 'type name'");
      std::string_view ftype = t.substr(0, sp);
      std::string_view rest = trim(t.substr(sp));
      const size_t name_end = rest.find_first_of(" \t=");
      std::string_view fname = rest.substr(0, name_end);
      if (name_end != std::string_view::npos && trim(rest.substr(name_end)).substr(0, 1) == "=")
        continue;  // a constant
      if (fname.empty()) return fail("no field name");
      FieldDef f;
      f.name = std::string(fname);
      if (const size_t br = ftype.find('['); br != std::string_view::npos) {
        const size_t close = ftype.find(']', br);
        if (close == std::string_view::npos) return fail("unclosed '['");
        std::string_view inside = ftype.substr(br + 1, close - br - 1);
        ftype = ftype.substr(0, br);
        f.array = inside.empty() || inside.substr(0, 2) == "<=" ? FieldDef::Array::kSequence
                                                                : FieldDef::Array::kFixed;
        if (inside.substr(0, 2) == "<=") inside.remove_prefix(2);
        if (!inside.empty()) {
          try {
            f.count = static_cast<uint32_t>(std::stoul(std::string(inside)));
          } catch (const std::exception&) {
            return fail("bad array length");
          }
        }
      }
      if (const size_t le = ftype.find("<="); le != std::string_view::npos)
        ftype = ftype.substr(0, le);  // bounded string: the bound is not on the wire
      if (!primitive(ftype, f.prim)) {
        std::string ref = normalise_type(ftype);
        if (ref == "Header")
          ref = "std_msgs/Header";
        else if (ref.find('/') == std::string::npos)
          ref = package_of(name) + "/" + ref;
        auto sub = resolve(ref, depth + 1);
        if (!sub.ok()) return sub.status();
        f.prim = Prim::kStruct;
        f.type = *sub;
      }
      raw->fields.push_back(std::move(f));
    }
    return static_cast<const MsgType*>(raw);
  };
  auto root = resolve(root_name, 0);
  if (!root.ok()) return root.status();
  schema->root_ = *root;
  return std::shared_ptr<const Schema>(std::move(schema));
}

std::shared_ptr<const Schema> Schema::builtin(const std::string& type_name) {
  const std::string name = normalise_type(type_name);
  if (!builtin_fields().count(name)) return nullptr;
  auto s = parse(name, "", "built-in definitions");
  return s.ok() ? *s : nullptr;
}

const Value* Value::get(std::string_view name) const {
  if (kind != Kind::kStruct || !type) return nullptr;
  const int i = type->field(name);
  return i < 0 ? nullptr : &items[static_cast<size_t>(i)];
}

double Value::number() const {
  switch (kind) {
    case Kind::kBool:
      return b ? 1 : 0;
    case Kind::kInt:
      return static_cast<double>(i);
    case Kind::kUint:
      return static_cast<double>(u);
    case Kind::kFloat:
      return f;
    default:
      return 0;
  }
}

namespace {

struct Decoder {
  std::span<const uint8_t> data;  ///< after the encapsulation header
  size_t pos = 0;
  bool swap = false;  ///< big-endian payload on this little-endian host
  std::string path;   ///< field path, for errors
  std::string error;

  bool fail(const std::string& what) {
    if (error.empty())
      error = "field '" + path + "' at byte " + std::to_string(pos + 4) + ": " + what;
    return false;
  }
  bool align(size_t n) {
    const size_t p = (pos + n - 1) / n * n;
    if (p > data.size()) return fail("message ends early");
    pos = p;
    return true;
  }
  template <class T>
  bool read(T& v) {
    if (!align(sizeof(T)) || data.size() - pos < sizeof(T)) return fail("message ends early");
    uint8_t b[sizeof(T)];
    std::memcpy(b, data.data() + pos, sizeof(T));
    if (swap)
      for (size_t k = 0; k < sizeof(T) / 2; ++k) std::swap(b[k], b[sizeof(T) - 1 - k]);
    std::memcpy(&v, b, sizeof(T));
    pos += sizeof(T);
    return true;
  }
  bool count(uint32_t& n, size_t min_element_bytes) {
    if (!read(n)) return false;
    if (min_element_bytes > 0 && n > (data.size() - pos) / min_element_bytes)
      return fail("length " + std::to_string(n) + " exceeds the " +
                  std::to_string(data.size() - pos) + " bytes left");
    return true;
  }

  bool prim(Prim p, Value& v) {
    switch (p) {
      case Prim::kBool: {
        uint8_t x = 0;
        if (!read(x)) return false;
        v.kind = Value::Kind::kBool, v.b = x != 0;
        return true;
      }
      case Prim::kByte:
      case Prim::kUint8:
        return uint_of<uint8_t>(v);
      case Prim::kInt8:
        return int_of<int8_t>(v);
      case Prim::kInt16:
        return int_of<int16_t>(v);
      case Prim::kUint16:
        return uint_of<uint16_t>(v);
      case Prim::kInt32:
        return int_of<int32_t>(v);
      case Prim::kUint32:
        return uint_of<uint32_t>(v);
      case Prim::kInt64:
        return int_of<int64_t>(v);
      case Prim::kUint64:
        return uint_of<uint64_t>(v);
      case Prim::kFloat32: {
        float x = 0;
        if (!read(x)) return false;
        v.kind = Value::Kind::kFloat, v.f = x;
        return true;
      }
      case Prim::kFloat64: {
        double x = 0;
        if (!read(x)) return false;
        v.kind = Value::Kind::kFloat, v.f = x;
        return true;
      }
      case Prim::kString: {
        uint32_t n = 0;
        if (!count(n, 1)) return false;
        v.kind = Value::Kind::kString;
        // The length counts the terminating NUL; tolerate writers that leave it out.
        size_t len = n;
        if (len > 0 && data[pos + len - 1] == 0) --len;
        v.s.assign(reinterpret_cast<const char*>(data.data() + pos), len);
        pos += n;
        return true;
      }
      case Prim::kWString: {
        uint32_t n = 0;
        if (!count(n, 4)) return false;  // UTF-32 code units (Fast DDS); kept as raw bytes
        v.kind = Value::Kind::kBytes;
        v.bytes = data.subspan(pos, size_t{n} * 4);
        pos += size_t{n} * 4;
        return true;
      }
      case Prim::kStruct:
        return fail("internal: struct as primitive");
    }
    return fail("unknown type");
  }
  template <class T>
  bool int_of(Value& v) {
    T x{};
    if (!read(x)) return false;
    v.kind = Value::Kind::kInt, v.i = x;
    return true;
  }
  template <class T>
  bool uint_of(Value& v) {
    T x{};
    if (!read(x)) return false;
    v.kind = Value::Kind::kUint, v.u = x;
    return true;
  }

  bool element(const FieldDef& f, Value& v, int depth) {
    if (f.prim == Prim::kStruct) return message(*f.type, v, depth + 1);
    return prim(f.prim, v);
  }

  bool message(const MsgType& type, Value& out, int depth) {
    if (depth > 64) return fail("nesting deeper than 64");
    out.kind = Value::Kind::kStruct;
    out.type = &type;
    out.items.resize(type.fields.size());
    const size_t path_len = path.size();
    for (size_t k = 0; k < type.fields.size(); ++k) {
      const FieldDef& f = type.fields[k];
      path.resize(path_len);
      if (!path.empty()) path += '.';
      path += f.name;
      Value& v = out.items[k];
      if (f.array == FieldDef::Array::kNone) {
        if (!element(f, v, depth)) return false;
        continue;
      }
      uint32_t n = f.count;
      const bool one_byte =
          f.prim == Prim::kByte || f.prim == Prim::kUint8 || f.prim == Prim::kInt8;
      // Every element takes at least a byte (an empty message has a placeholder uint8), so a
      // count beyond the bytes left is corrupt, not a reason to allocate.
      if (f.array == FieldDef::Array::kSequence) {
        if (!count(n, 1)) return false;
        if (f.count > 0 && n > f.count)
          return fail("sequence of " + std::to_string(n) + " exceeds its bound " +
                      std::to_string(f.count));
      }
      if (one_byte) {
        if (data.size() - pos < n) return fail("message ends early");
        v.kind = Value::Kind::kBytes;
        v.bytes = data.subspan(pos, n);
        pos += n;
        continue;
      }
      v.kind = Value::Kind::kArray;
      if (n > data.size() - pos)
        return fail("array of " + std::to_string(n) + " exceeds the message");
      v.items.resize(n);
      for (uint32_t e = 0; e < n; ++e)
        if (!element(f, v.items[e], depth)) return false;
    }
    path.resize(path_len);
    return true;
  }
};

}  // namespace

Result<Value> decode_cdr(const Schema& schema, std::span<const uint8_t> data,
                         const std::string& origin) {
  if (data.size() < 4)
    return make_error(StatusCode::kCorrupt,
                      origin + ": " + std::to_string(data.size()) +
                          " bytes, shorter than the CDR encapsulation header");
  if (data[0] != 0 || data[1] > 1)
    return make_error(StatusCode::kUnsupported,
                      origin + ": CDR encapsulation " + std::to_string(data[0]) + "," +
                          std::to_string(data[1]) +
                          " (pmp reads plain CDR, big or little endian; not XCDR2 or "
                          "parameter lists)");
  Decoder d;
  d.data = data.subspan(4);
  d.swap = data[1] == 0;  // 0x00 0x00: CDR_BE
  Value v;
  if (!d.message(schema.root(), v, 0))
    return make_error(StatusCode::kCorrupt, origin + ": " + schema.root().name + ": " + d.error);
  return v;
}

}  // namespace pmp::ingest::ros2
