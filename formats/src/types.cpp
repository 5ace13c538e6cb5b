#include "pmp/formats/types.hpp"

#include <array>
#include <cctype>

#include "pmp/core/status.hpp"
#include "pmp/core/text.hpp"

namespace pmp::formats {

namespace {

struct DTypeInfo {
  DType dtype;
  std::string_view name;
  size_t size;
  bool is_float;
};

constexpr std::array<DTypeInfo, 8> kDTypes{{
    {DType::kUInt8, "uint8", 1, false},
    {DType::kUInt16, "uint16", 2, false},
    {DType::kInt16, "int16", 2, false},
    {DType::kInt32, "int32", 4, false},
    {DType::kInt64, "int64", 8, false},
    {DType::kFloat16, "float16", 2, true},
    {DType::kFloat32, "float32", 4, true},
    {DType::kFloat64, "float64", 8, true},
}};

constexpr std::array<std::pair<Codec, std::string_view>, 5> kCodecs{{
    {Codec::kNone, "none"},
    {Codec::kZstd, "zstd"},
    {Codec::kLz4, "lz4"},
    {Codec::kPng, "png"},
    {Codec::kJpeg, "jpeg"},
}};

constexpr std::array<std::pair<Filter, std::string_view>, 4> kFilters{{
    {Filter::kNone, "none"},
    {Filter::kShuffle, "shuffle"},
    {Filter::kDelta, "delta"},
    {Filter::kDeltaShuffle, "delta+shuffle"},
}};

const DTypeInfo& info(DType dtype) {
  static constexpr DTypeInfo kUnknown{DType::kUInt8, "?", 0, false};  // a corrupt enum value
  for (const auto& i : kDTypes)
    if (i.dtype == dtype) return i;
  return kUnknown;
}

template <class Table, class Enum>
std::string_view name_of(const Table& table, Enum value) {
  for (const auto& [v, name] : table)
    if (v == value) return name;
  return "?";
}

template <class Enum, class Table>
std::optional<Enum> value_of(const Table& table, std::string_view name) {
  for (const auto& [v, n] : table)
    if (n == name) return v;
  return std::nullopt;
}

}  // namespace

size_t dtype_size(DType dtype) { return info(dtype).size; }
std::string_view dtype_name(DType dtype) { return info(dtype).name; }
bool dtype_is_float(DType dtype) { return info(dtype).is_float; }
std::optional<DType> dtype_from_name(std::string_view name) {
  for (const auto& i : kDTypes)
    if (i.name == name) return i.dtype;
  return std::nullopt;
}

std::string_view codec_name(Codec codec) { return name_of(kCodecs, codec); }
std::optional<Codec> codec_from_name(std::string_view name) {
  return value_of<Codec>(kCodecs, name);
}
std::string_view filter_name(Filter filter) { return name_of(kFilters, filter); }
std::optional<Filter> filter_from_name(std::string_view name) {
  return value_of<Filter>(kFilters, name);
}

int64_t StreamSpec::step_elements() const {
  int64_t n = 1;
  for (int64_t d : shape) n *= d;
  return n;
}

int64_t StreamSpec::step_bytes() const {
  return step_elements() * static_cast<int64_t>(dtype_size(dtype));
}

std::string validate_stream_spec(const StreamSpec& spec) {
  const std::string& n = spec.name;
  if (n.empty() || n.front() == '/' || n.back() == '/' || n.find("//") != std::string::npos)
    return "stream name '" + n + "' must be a non-empty path like 'rgb/static'";
  for (char c : n)
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-' || c == '.' ||
          c == '/'))
      return "stream name '" + n + "' may hold only letters, digits, '_', '-', '.', '/'";
  if (spec.shape.size() > 8) return "stream '" + n + "': at most 8 per-step dimensions";
  int64_t elements = 1;
  for (int64_t d : spec.shape) {
    if (d <= 0 || d > (int64_t(1) << 24))
      return "stream '" + n + "': dimension " + std::to_string(d) + " out of range";
    elements *= d;
    if (elements > (int64_t(1) << 32))
      return "stream '" + n + "': a step may hold at most 2^32 elements";
  }
  const auto kind = n.substr(0, n.find('/'));
  const bool has_camera = n.find('/') != std::string::npos;
  const auto& s = spec.shape;
  const std::string what =
      "stream '" + n + "' (" + std::string(dtype_name(spec.dtype)) + " " + shape_text(s) + ")";
  if (kind == "rgb") {
    if (!has_camera) return what + ": name must be rgb/<camera>";
    if (spec.dtype != DType::kUInt8 || s.size() != 3 || s[2] != 3)
      return what + ": rgb/<camera> must be uint8 [H,W,3]";
  } else if (kind == "depth") {
    if (!has_camera) return what + ": name must be depth/<camera>";
    if (s.size() != 2 || (spec.dtype != DType::kFloat32 && spec.dtype != DType::kUInt16))
      return what + ": depth/<camera> must be float32 [H,W] (metres) or uint16 [H,W]";
    if (spec.dtype == DType::kUInt16 && !spec.attrs.contains("depth_scale"))
      return what + ": uint16 depth needs attrs.depth_scale (metres per unit)";
  } else if (kind == "pointmap") {
    if (!has_camera) return what + ": name must be pointmap/<camera>";
    if (s.size() != 3 || s[2] != 3 ||
        (spec.dtype != DType::kFloat32 && spec.dtype != DType::kFloat16))
      return what + ": pointmap/<camera> must be float32 or float16 [H,W,3]";
  } else if (kind == "pointmap_valid") {
    if (!has_camera || spec.dtype != DType::kUInt8 || s.size() != 2)
      return what + ": pointmap_valid/<camera> must be uint8 [H,W]";
  } else if (kind == "extrinsics") {
    if (!has_camera || s != std::vector<int64_t>{4, 4} ||
        (spec.dtype != DType::kFloat32 && spec.dtype != DType::kFloat64))
      return what + ": extrinsics/<camera> must be float32 or float64 [4,4]";
  } else if (n == "actions" || n == "state") {
    if (spec.dtype != DType::kFloat32 || s.size() != 1)
      return what + ": " + n + " must be float32 [D]";
  } else if (n == "timestamp") {
    if (spec.dtype != DType::kInt64 || !s.empty()) return what + ": timestamp must be int64 []";
  }
  if ((spec.codec == Codec::kPng || spec.codec == Codec::kJpeg) && spec.filter != Filter::kNone)
    return what + ": image codecs take no filter";
  if (spec.codec == Codec::kJpeg && spec.dtype != DType::kUInt8) return what + ": jpeg needs uint8";
  if (spec.codec == Codec::kPng && spec.dtype != DType::kUInt8 && spec.dtype != DType::kUInt16)
    return what + ": png needs uint8 or uint16";
  if (spec.codec == Codec::kPng || spec.codec == Codec::kJpeg) {
    const bool image = (s.size() == 2) || (s.size() == 3 && (s[2] == 1 || s[2] == 3 || s[2] == 4));
    if (!image) return what + ": image codecs need [H,W] or [H,W,C] with C in 1,3,4";
    if (spec.codec == Codec::kJpeg && s.size() == 3 && s[2] == 4)
      return what + ": jpeg has no alpha";
    if (spec.dtype == DType::kUInt16 && s.size() == 3 && s[2] != 1)
      return what + ": 16-bit png is single-channel here";
  }
  return {};
}

}  // namespace pmp::formats
