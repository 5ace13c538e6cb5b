#include "ros_messages.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <functional>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace pmp::ingest::rosmsg {

using ros2::Value;

namespace {

const Value* path(const Value& v, std::initializer_list<std::string_view> names) {
  const Value* cur = &v;
  for (auto n : names) {
    cur = cur->get(n);
    if (!cur) return nullptr;
  }
  return cur;
}

Status missing(const std::string& origin, const std::string& field) {
  return make_error(StatusCode::kInvalidArgument,
                    origin + ": the message has no field '" + field + "'");
}

std::string text_of(const Value& msg, std::string_view name) {
  const Value* v = msg.get(name);
  return v && v->kind == Value::Kind::kString ? v->s : "";
}

Result<cv::Mat> imdecode_bytes(std::span<const uint8_t> bytes, int flags,
                               const std::string& origin) {
  if (bytes.empty()) return make_error(StatusCode::kCorrupt, origin + ": empty image data");
  if (bytes.size() > static_cast<size_t>(INT32_MAX))
    return make_error(StatusCode::kCorrupt, origin + ": image data larger than 2 GiB");
  cv::Mat image;
  try {
    image = cv::imdecode(
        cv::Mat(1, static_cast<int>(bytes.size()), CV_8UC1, const_cast<uint8_t*>(bytes.data())),
        flags);
  } catch (const cv::Exception& e) {
    return make_error(StatusCode::kCorrupt, origin + ": cannot decode the image: " + e.what());
  }
  if (image.empty())
    return make_error(StatusCode::kCorrupt,
                      origin + ": cannot decode the compressed image (not JPEG/PNG, or truncated)");
  return image;
}

/// An Image's pixel rows, checked against step and data size.
struct Raw {
  int width = 0, height = 0;
  size_t step = 0;
  std::string encoding;
  bool big_endian = false;
  std::span<const uint8_t> data;
};

Result<Raw> raw_image(const Value& msg, size_t bytes_per_pixel, const std::string& origin) {
  Raw r;
  const Value* w = msg.get("width");
  const Value* h = msg.get("height");
  const Value* step = msg.get("step");
  const Value* data = msg.get("data");
  if (!w || !h || !step || !data || data->kind != Value::Kind::kBytes)
    return missing(origin, "width/height/step/data (not a sensor_msgs/Image?)");
  r.width = static_cast<int>(w->number());
  r.height = static_cast<int>(h->number());
  r.step = static_cast<size_t>(step->number());
  r.encoding = text_of(msg, "encoding");
  if (const Value* be = msg.get("is_bigendian")) r.big_endian = be->number() != 0;
  r.data = data->bytes;
  if (r.width <= 0 || r.height <= 0 || r.width > 65535 || r.height > 65535)
    return make_error(StatusCode::kCorrupt, origin + ": image size " + std::to_string(r.width) +
                                                "x" + std::to_string(r.height));
  if (r.step < static_cast<size_t>(r.width) * bytes_per_pixel)
    return make_error(StatusCode::kCorrupt, origin + ": step " + std::to_string(r.step) +
                                                " is less than width " + std::to_string(r.width) +
                                                " x " + std::to_string(bytes_per_pixel) +
                                                " bytes (encoding " + r.encoding + ")");
  if (r.data.size() <
      r.step * static_cast<size_t>(r.height - 1) + static_cast<size_t>(r.width) * bytes_per_pixel)
    return make_error(StatusCode::kCorrupt, origin + ": data holds " +
                                                std::to_string(r.data.size()) + " bytes, " +
                                                std::to_string(r.height) + " rows of step " +
                                                std::to_string(r.step) + " need more");
  return r;
}

/// A view of the rows as a cv::Mat of `type` (no copy; rows `step` apart).
cv::Mat view(const Raw& r, int type) {
  return cv::Mat(r.height, r.width, type, const_cast<uint8_t*>(r.data.data()), r.step);
}

cv::Mat depth_from_u16(const cv::Mat& u16, double scale) {
  cv::Mat out(u16.rows, u16.cols, CV_32FC1);
  for (int y = 0; y < u16.rows; ++y) {
    const uint16_t* in = u16.ptr<uint16_t>(y);
    float* o = out.ptr<float>(y);
    for (int x = 0; x < u16.cols; ++x) o[x] = static_cast<float>(in[x] * scale);
  }
  return out;
}

}  // namespace

int64_t stamp_ns(const Value& msg) {
  const Value* stamp = path(msg, {"header", "stamp"});
  if (!stamp) return -1;
  const Value* sec = stamp->get("sec");
  const Value* nsec = stamp->get("nanosec");
  if (!sec || !nsec) return -1;
  return static_cast<int64_t>(sec->number()) * 1'000'000'000 + static_cast<int64_t>(nsec->number());
}

std::string frame_id(const Value& msg) {
  const Value* h = msg.get("header");
  return h ? text_of(*h, "frame_id") : "";
}

bool is_compressed(const Value& msg) { return msg.get("format") && !msg.get("encoding"); }

Result<cv::Size> image_size(const Value& msg, const std::string& origin) {
  if (is_compressed(msg)) {
    const std::string format = text_of(msg, "format");
    if (format.find("compressedDepth") != std::string::npos) {
      auto d = depth_image(msg, 1.0, origin);
      if (!d.ok()) return d.status();
      return d->size();
    }
    const Value* data = msg.get("data");
    if (!data) return missing(origin, "data");
    auto m = imdecode_bytes(data->bytes, cv::IMREAD_UNCHANGED, origin);
    if (!m.ok()) return m.status();
    return m->size();
  }
  const Value* w = msg.get("width");
  const Value* h = msg.get("height");
  if (!w || !h) return missing(origin, "width/height");
  return cv::Size(static_cast<int>(w->number()), static_cast<int>(h->number()));
}

Result<cv::Mat> colour_image(const Value& msg, const std::string& origin) {
  cv::Mat rgb;
  if (is_compressed(msg)) {
    const std::string format = text_of(msg, "format");
    if (format.find("compressedDepth") != std::string::npos)
      return make_error(StatusCode::kInvalidArgument,
                        origin + ": a compressedDepth image on a colour topic");
    const Value* data = msg.get("data");
    if (!data) return missing(origin, "data");
    auto m = imdecode_bytes(data->bytes, cv::IMREAD_UNCHANGED, origin);
    if (!m.ok()) return m.status();
    // image_transport encodes colour as bgr8 (OpenCV's order) unless it says "compressed rgb8".
    const bool stored_rgb = format.find("compressed rgb") != std::string::npos;
    if (m->type() == CV_8UC3)
      stored_rgb ? (void)(rgb = *m) : cv::cvtColor(*m, rgb, cv::COLOR_BGR2RGB);
    else if (m->type() == CV_8UC4)
      cv::cvtColor(*m, rgb, stored_rgb ? cv::COLOR_RGBA2RGB : cv::COLOR_BGRA2RGB);
    else if (m->type() == CV_8UC1)
      cv::cvtColor(*m, rgb, cv::COLOR_GRAY2RGB);
    else
      return make_error(StatusCode::kUnsupported,
                        origin + ": compressed image '" + format + "' decodes to " +
                            std::to_string(m->channels()) + " channels of a non-8-bit type");
    return rgb;
  }
  const std::string enc = text_of(msg, "encoding");
  static const std::map<std::string, std::pair<size_t, int>> kinds = {
      {"rgb8", {3, CV_8UC3}},  {"bgr8", {3, CV_8UC3}},  {"8UC3", {3, CV_8UC3}},
      {"rgba8", {4, CV_8UC4}}, {"bgra8", {4, CV_8UC4}}, {"8UC4", {4, CV_8UC4}},
      {"mono8", {1, CV_8UC1}}, {"8UC1", {1, CV_8UC1}}};
  auto kind = kinds.find(enc);
  if (kind == kinds.end())
    return make_error(StatusCode::kUnsupported,
                      origin + ": colour encoding '" + enc +
                          "' (pmp reads rgb8, bgr8, rgba8, bgra8, mono8 and compressed JPEG/PNG; "
                          "a depth encoding belongs on a camera's depth topic)");
  auto raw = raw_image(msg, kind->second.first, origin);
  if (!raw.ok()) return raw.status();
  cv::Mat v = view(*raw, kind->second.second);
  if (enc == "rgb8")
    rgb = v.clone();
  else if (enc == "bgr8" || enc == "8UC3")
    cv::cvtColor(v, rgb, cv::COLOR_BGR2RGB);
  else if (enc == "rgba8")
    cv::cvtColor(v, rgb, cv::COLOR_RGBA2RGB);
  else if (enc == "bgra8" || enc == "8UC4")
    cv::cvtColor(v, rgb, cv::COLOR_BGRA2RGB);
  else
    cv::cvtColor(v, rgb, cv::COLOR_GRAY2RGB);
  return rgb;
}

Result<cv::Mat> depth_image(const Value& msg, double depth_scale, const std::string& origin) {
  if (is_compressed(msg)) {
    const std::string format = text_of(msg, "format");
    const Value* data = msg.get("data");
    if (!data) return missing(origin, "data");
    std::span<const uint8_t> bytes = data->bytes;
    const bool compressed_depth = format.find("compressedDepth") != std::string::npos;
    float quant_a = 0, quant_b = 0;
    static const uint8_t kPng[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
    if (compressed_depth) {
      if (format.find("rvl") != std::string::npos)
        return make_error(StatusCode::kUnsupported, origin + ": compressedDepth RVL ('" + format +
                                                        "'); pmp reads the PNG "
                                                        "variant");
      // A 12-byte ConfigHeader (int32 format, float depthQuantA, depthQuantB) precedes the PNG.
      if (bytes.size() >= 20 && std::memcmp(bytes.data() + 12, kPng, 8) == 0) {
        std::memcpy(&quant_a, bytes.data() + 4, 4);
        std::memcpy(&quant_b, bytes.data() + 8, 4);
        bytes = bytes.subspan(12);
      } else if (bytes.size() < 8 || std::memcmp(bytes.data(), kPng, 8) != 0) {
        return make_error(StatusCode::kCorrupt,
                          origin + ": compressedDepth data is not a PNG after its 12-byte header");
      }
    }
    auto m = imdecode_bytes(bytes, cv::IMREAD_UNCHANGED, origin);
    if (!m.ok()) return m.status();
    if (m->type() != CV_16UC1)
      return make_error(StatusCode::kUnsupported, origin + ": compressed depth '" + format +
                                                      "' does not decode to one 16-bit channel");
    if (compressed_depth && format.rfind("32FC1", 0) == 0) {
      // Quantised inverse depth: depth = A / (v - B), 0 = no measurement.
      cv::Mat out(m->rows, m->cols, CV_32FC1);
      for (int y = 0; y < m->rows; ++y) {
        const uint16_t* in = m->ptr<uint16_t>(y);
        float* o = out.ptr<float>(y);
        for (int x = 0; x < m->cols; ++x) {
          const float d = in[x] == 0 ? 0.f : quant_a / (static_cast<float>(in[x]) - quant_b);
          o[x] = std::isfinite(d) && d > 0 ? d : 0.f;
        }
      }
      return out;
    }
    return depth_from_u16(*m, depth_scale);
  }
  const std::string enc = text_of(msg, "encoding");
  if (enc == "16UC1" || enc == "mono16") {
    auto raw = raw_image(msg, 2, origin);
    if (!raw.ok()) return raw.status();
    cv::Mat u16 = view(*raw, CV_16UC1).clone();
    if (raw->big_endian)
      for (int y = 0; y < u16.rows; ++y) {
        uint16_t* p = u16.ptr<uint16_t>(y);
        for (int x = 0; x < u16.cols; ++x) p[x] = static_cast<uint16_t>((p[x] >> 8) | (p[x] << 8));
      }
    return depth_from_u16(u16, depth_scale);
  }
  if (enc == "32FC1") {
    auto raw = raw_image(msg, 4, origin);
    if (!raw.ok()) return raw.status();
    cv::Mat f = view(*raw, CV_32FC1).clone();
    for (int y = 0; y < f.rows; ++y) {
      float* p = f.ptr<float>(y);
      for (int x = 0; x < f.cols; ++x) {
        if (raw->big_endian) {
          uint32_t u;
          std::memcpy(&u, &p[x], 4);
          u = __builtin_bswap32(u);
          std::memcpy(&p[x], &u, 4);
        }
        if (!std::isfinite(p[x]) || p[x] < 0) p[x] = 0;
      }
    }
    return f;
  }
  return make_error(StatusCode::kUnsupported, origin + ": depth encoding '" + enc +
                                                  "' (pmp reads 16UC1, mono16, 32FC1, "
                                                  "PNG and compressedDepth)");
}

Result<CameraParams> camera_info(const Value& msg, const std::string& origin) {
  CameraParams p;
  const Value* w = msg.get("width");
  const Value* h = msg.get("height");
  const Value* k = msg.get("k");
  if (!k) k = msg.get("K");  // ROS 1 names, in bags converted from ROS 1
  const Value* d = msg.get("d");
  if (!d) d = msg.get("D");
  if (!w || !h || !k || k->items.size() != 9)
    return missing(origin, "width/height/k[9] (not a sensor_msgs/CameraInfo?)");
  p.width = static_cast<int>(w->number());
  p.height = static_cast<int>(h->number());
  const auto& K = k->items;
  if (K[0].number() <= 0 || K[4].number() <= 0)
    return make_error(StatusCode::kInvalidArgument,
                      origin + ": K has no focal length (fx = " + std::to_string(K[0].number()) +
                          "): the camera is not calibrated");
  p.fx_fy_cx_cy = std::array<double, 4>{K[0].number(), K[4].number(), K[2].number(), K[5].number()};
  const std::string model = text_of(msg, "distortion_model");
  if (d)
    for (const auto& c : d->items) p.distortion.push_back(c.number());
  const bool any =
      std::any_of(p.distortion.begin(), p.distortion.end(), [](double c) { return c != 0; });
  if (!any) {
    p.distortion.clear();
    p.distortion_model = "none";
  } else if (model == "plumb_bob" || model == "rational_polynomial") {
    if (p.distortion.size() != 4 && p.distortion.size() != 5 && p.distortion.size() != 8 &&
        p.distortion.size() != 12 && p.distortion.size() != 14)
      return make_error(StatusCode::kInvalidArgument,
                        origin + ": " + std::to_string(p.distortion.size()) + " " + model +
                            " coefficients (OpenCV takes 4, 5, 8, 12 or 14)");
    p.distortion_model = "plumb_bob";
  } else {
    return make_error(StatusCode::kUnsupported,
                      origin + ": distortion model '" + model +
                          "' (pmp undistorts plumb_bob and rational_polynomial; give rectified "
                          "images, or K with no distortion in --cameras)");
  }
  return p;
}

Result<Pose> pose_of(const Value& v, const std::string& origin) {
  const Value* t = v.get("position");
  if (!t) t = v.get("translation");
  const Value* q = v.get("orientation");
  if (!q) q = v.get("rotation");
  if (!t || !q) return missing(origin, "position/orientation or translation/rotation");
  auto num = [](const Value& s, const char* n) {
    const Value* x = s.get(n);
    return x ? x->number() : 0.0;
  };
  const double qw = num(*q, "w"), qx = num(*q, "x"), qy = num(*q, "y"), qz = num(*q, "z");
  const double norm = std::sqrt(qw * qw + qx * qx + qy * qy + qz * qz);
  if (!(norm > 1e-6) || !std::isfinite(norm))
    return make_error(StatusCode::kInvalidArgument,
                      origin + ": the quaternion has zero or non-finite length");
  return make_pose(rotation_from_quaternion(qw, qx, qy, qz),
                   {num(*t, "x"), num(*t, "y"), num(*t, "z")});
}

Result<std::vector<double>> numbers_at(const Value& msg, const std::string& field_path,
                                       const std::string& origin) {
  const Value* v = &msg;
  size_t pos = 0;
  auto bad = [&](const std::string& what) {
    return make_error(StatusCode::kInvalidArgument,
                      origin + ": field '" + field_path + "': " + what);
  };
  while (pos <= field_path.size()) {
    size_t dot = field_path.find('.', pos);
    if (dot == std::string::npos) dot = field_path.size();
    std::string part = field_path.substr(pos, dot - pos);
    pos = dot + 1;
    long index = -1;
    if (const size_t br = part.find('['); br != std::string::npos) {
      if (part.back() != ']') return bad("expected name[index]");
      try {
        index = std::stol(part.substr(br + 1, part.size() - br - 2));
      } catch (const std::exception&) {
        return bad("bad index");
      }
      part.resize(br);
    }
    v = v->get(part);
    if (!v) return bad("no '" + part + "' there");
    if (index >= 0) {
      if (v->kind == Value::Kind::kBytes) {
        if (static_cast<size_t>(index) >= v->bytes.size()) return bad("index out of range");
        return std::vector<double>{static_cast<double>(v->bytes[static_cast<size_t>(index)])};
      }
      if (v->kind != Value::Kind::kArray) return bad("'" + part + "' is not an array");
      if (static_cast<size_t>(index) >= v->items.size()) return bad("index out of range");
      v = &v->items[static_cast<size_t>(index)];
    }
  }
  // Numbers as they are, arrays element by element, structs field by field (strings, such as
  // a header's frame_id, left out): "wrench.force" gives x, y, z.
  std::vector<double> out;
  std::function<void(const Value&, int)> flatten = [&](const Value& x, int depth) {
    switch (x.kind) {
      case Value::Kind::kBool:
      case Value::Kind::kInt:
      case Value::Kind::kUint:
      case Value::Kind::kFloat:
        out.push_back(x.number());
        break;
      case Value::Kind::kBytes:
        for (uint8_t b : x.bytes) out.push_back(b);
        break;
      case Value::Kind::kArray:
      case Value::Kind::kStruct:
        if (depth < 64)
          for (const auto& item : x.items) flatten(item, depth + 1);
        break;
      default:
        break;
    }
  };
  flatten(*v, 0);
  if (out.empty()) return bad("holds no numbers");
  for (double d : out)
    if (!std::isfinite(d)) return bad("not finite");
  return out;
}

std::vector<std::string> joint_names(const Value& msg) {
  std::vector<std::string> out;
  if (const Value* n = msg.get("name"))
    for (const auto& s : n->items) out.push_back(s.s);
  return out;
}

Result<std::vector<double>> joint_values(const Value& msg, const std::vector<std::string>& joints,
                                         const std::string& field, const std::string& origin) {
  const Value* names = msg.get("name");
  const Value* values = msg.get(field);
  if (!names || !values)
    return missing(origin, "name/" + field + " (not a sensor_msgs/JointState?)");
  if (values->items.size() != names->items.size())
    return make_error(StatusCode::kInvalidArgument,
                      origin + ": " + std::to_string(names->items.size()) + " names but " +
                          std::to_string(values->items.size()) + " " + field + " values");
  std::vector<double> out(joints.size());
  for (size_t j = 0; j < joints.size(); ++j) {
    size_t i = 0;
    // Usually the same order as asked: try the same index first.
    if (j < names->items.size() && names->items[j].s == joints[j])
      i = j;
    else {
      for (i = 0; i < names->items.size(); ++i)
        if (names->items[i].s == joints[j]) break;
      if (i == names->items.size())
        return make_error(StatusCode::kInvalidArgument,
                          origin + ": no joint '" + joints[j] + "' among its names");
    }
    out[j] = values->items[i].number();
    if (!std::isfinite(out[j]))
      return make_error(StatusCode::kInvalidArgument,
                        origin + ": joint '" + joints[j] + "' " + field + " is not finite");
  }
  return out;
}

}  // namespace pmp::ingest::rosmsg
