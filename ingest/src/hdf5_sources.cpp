#include "hdf5_sources.hpp"

#include <cmath>
#include <cstring>

namespace pmp::ingest {

using formats::DType;

formats::StreamSpec make_stream_spec(const std::string& name, DType dtype,
                                     std::vector<int64_t> shape, nlohmann::json attrs) {
  formats::StreamSpec s;
  s.name = name;
  s.dtype = dtype;
  s.shape = std::move(shape);
  s.attrs = attrs.is_object() ? std::move(attrs) : nlohmann::json::object();
  s.level = 3;
  if (name.rfind("rgb/", 0) == 0) {
    s.codec = formats::Codec::kPng;
  } else if (name == "timestamp") {
    s.filter = formats::Filter::kDelta;
  } else if (formats::dtype_is_float(dtype) && s.step_elements() > 1) {
    s.filter = formats::Filter::kShuffle;
  }
  return s;
}

std::optional<DType> dtype_for(const h5::DatasetInfo& info) {
  using h5::Kind;
  switch (info.kind) {
    case Kind::kBool:
      return DType::kUInt8;
    case Kind::kUnsignedInt:
      if (info.element_bytes == 1) return DType::kUInt8;
      if (info.element_bytes == 2) return DType::kUInt16;
      return std::nullopt;
    case Kind::kSignedInt:
      if (info.element_bytes == 2) return DType::kInt16;
      if (info.element_bytes == 4) return DType::kInt32;
      if (info.element_bytes == 8) return DType::kInt64;
      return std::nullopt;
    case Kind::kFloat:
      if (info.element_bytes == 4) return DType::kFloat32;
      if (info.element_bytes == 8) return DType::kFloat64;
      return std::nullopt;
    default:
      return std::nullopt;
  }
}

Result<std::vector<float>> read_float_rows(const h5::File& file, const std::string& path,
                                           int64_t rows, const std::vector<int64_t>& per_step,
                                           const std::string& what) {
  auto d = file.dataset(path);
  if (!d.ok()) return d.status();
  std::vector<int64_t> shape{rows};
  shape.insert(shape.end(), per_step.begin(), per_step.end());
  PMP_RETURN_IF_ERROR(d->expect({h5::Kind::kFloat}, shape, what));
  return d->read_all<float>();
}

void flip_rows(uint8_t* data, int64_t frames, int64_t height, size_t row_bytes) {
  std::vector<uint8_t> tmp(row_bytes);
  for (int64_t f = 0; f < frames; ++f) {
    uint8_t* frame = data + static_cast<size_t>(f * height) * row_bytes;
    for (int64_t r = 0; r < height / 2; ++r) {
      uint8_t* a = frame + static_cast<size_t>(r) * row_bytes;
      uint8_t* b = frame + static_cast<size_t>(height - 1 - r) * row_bytes;
      std::memcpy(tmp.data(), a, row_bytes);
      std::memcpy(a, b, row_bytes);
      std::memcpy(b, tmp.data(), row_bytes);
    }
  }
}

std::vector<int64_t> fixed_rate_timestamps(int64_t steps, double rate_hz) {
  std::vector<int64_t> ts(static_cast<size_t>(std::max<int64_t>(steps, 0)));
  for (int64_t t = 0; t < steps; ++t)
    ts[static_cast<size_t>(t)] = std::llround(double(t) * 1e9 / rate_hz);
  return ts;
}

Status check_camera_names(const CameraFile& cameras, const std::set<std::string>& known,
                          const std::string& origin) {
  for (const auto& [name, params] : cameras) {
    if (known.count(name)) continue;
    std::string list;
    for (const auto& k : known) list += (list.empty() ? "" : ", ") + k;
    return make_error(StatusCode::kInvalidArgument,
                      "camera file names camera '" + name + "', which " + origin +
                          " does not have (its cameras: " + (list.empty() ? "none" : list) + ")");
  }
  return OkStatus();
}

std::vector<float> pose_floats(const Pose& pose) {
  std::vector<float> out(16);
  pose_to_float(pose, std::span<float, 16>(out.data(), 16));
  return out;
}

}  // namespace pmp::ingest
