#include "pmp/ingest/cameras.hpp"

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>

namespace pmp::ingest {

namespace {

pmp::Status field_error(const std::string& origin, const std::string& camera,
                        const std::string& field, const std::string& what) {
  return make_error(StatusCode::kInvalidArgument,
                    origin + ": camera '" + camera + "', field '" + field + "': " + what);
}

/// A 4x4 matrix given as 4 rows of 4 numbers, or 16 numbers row-major.
Result<Pose> read_matrix4(const nlohmann::json& j, const std::string& origin,
                          const std::string& camera, const std::string& field) {
  std::vector<double> values;
  if (j.is_array() && j.size() == 4 && j[0].is_array()) {
    for (const auto& row : j) {
      if (!row.is_array() || row.size() != 4)
        return field_error(origin, camera, field, "expected 4 rows of 4 numbers");
      for (const auto& v : row) {
        if (!v.is_number()) return field_error(origin, camera, field, "not a number");
        values.push_back(v.get<double>());
      }
    }
  } else if (j.is_array() && j.size() == 16) {
    for (const auto& v : j) {
      if (!v.is_number()) return field_error(origin, camera, field, "not a number");
      values.push_back(v.get<double>());
    }
  } else {
    return field_error(origin, camera, field, "expected a 4x4 matrix (4 rows of 4 numbers)");
  }
  Pose p;
  std::copy(values.begin(), values.end(), p.begin());
  if (std::abs(p[12]) > 1e-9 || std::abs(p[13]) > 1e-9 || std::abs(p[14]) > 1e-9 ||
      std::abs(p[15] - 1) > 1e-9)
    return field_error(origin, camera, field, "last row must be 0 0 0 1");
  return p;
}

}  // namespace

Result<CameraFile> parse_camera_file(const nlohmann::json& json, const std::string& origin) {
  if (!json.is_object() || !json.contains("cameras") || !json["cameras"].is_object())
    return make_error(StatusCode::kInvalidArgument,
                      origin + ": expected an object with a \"cameras\" object");
  static const std::set<std::string> known = {"width",       "height",     "K",
                                              "fovy_deg",    "distortion", "camera_to_world",
                                              "hand_eye",    "convention", "extrinsics_key",
                                              "depth_scale", "comment"};
  CameraFile file;
  for (const auto& [name, j] : json["cameras"].items()) {
    if (!j.is_object())
      return make_error(StatusCode::kInvalidArgument,
                        origin + ": camera '" + name + "': expected an object");
    for (const auto& [key, value] : j.items())
      if (!known.count(key)) return field_error(origin, name, key, "unknown field");
    CameraParams p;
    auto positive_int = [&](const char* key) -> Result<std::optional<int>> {
      if (!j.contains(key)) return std::optional<int>{};
      if (!j[key].is_number_integer() || j[key].get<int64_t>() <= 0)
        return field_error(origin, name, key, "expected a positive integer");
      return std::optional<int>{j[key].get<int>()};
    };
    auto width = positive_int("width");
    if (!width.ok()) return width.status();
    auto height = positive_int("height");
    if (!height.ok()) return height.status();
    p.width = *width;
    p.height = *height;
    if (j.contains("K")) {
      const auto& k = j["K"];
      bool ok = k.is_array() && k.size() == 3;
      for (size_t r = 0; ok && r < 3; ++r) {
        ok = k[r].is_array() && k[r].size() == 3;
        for (size_t c = 0; ok && c < 3; ++c) ok = k[r][c].is_number();
      }
      if (!ok) return field_error(origin, name, "K", "expected 3 rows of 3 numbers");
      p.fx_fy_cx_cy = std::array<double, 4>{k[0][0].get<double>(), k[1][1].get<double>(),
                                            k[0][2].get<double>(), k[1][2].get<double>()};
      if ((*p.fx_fy_cx_cy)[0] <= 0 || (*p.fx_fy_cx_cy)[1] <= 0)
        return field_error(origin, name, "K", "focal lengths must be positive");
      if (!p.width || !p.height)
        return field_error(origin, name, "K", "needs \"width\" and \"height\" (its image size)");
    }
    if (j.contains("fovy_deg")) {
      if (!j["fovy_deg"].is_number() || j["fovy_deg"].get<double>() <= 0 ||
          j["fovy_deg"].get<double>() >= 180)
        return field_error(origin, name, "fovy_deg", "expected degrees in (0, 180)");
      p.fovy_deg = j["fovy_deg"].get<double>();
    }
    if (j.contains("distortion")) {
      const auto& d = j["distortion"];
      if (!d.is_object() || !d.contains("model") || !d["model"].is_string() ||
          !d.contains("coeffs") || !d["coeffs"].is_array())
        return field_error(origin, name, "distortion",
                           "expected {\"model\": \"plumb_bob\", \"coeffs\": [k1, k2, p1, p2, k3]}");
      p.distortion_model = d["model"].get<std::string>();
      if (p.distortion_model != "plumb_bob" && p.distortion_model != "none")
        return field_error(origin, name, "distortion.model",
                           "'" + p.distortion_model + "' is not one of plumb_bob, none");
      for (const auto& c : d["coeffs"]) {
        if (!c.is_number()) return field_error(origin, name, "distortion.coeffs", "not a number");
        p.distortion.push_back(c.get<double>());
      }
      if (p.distortion_model == "plumb_bob" && p.distortion.size() != 4 &&
          p.distortion.size() != 5 && p.distortion.size() != 8)
        return field_error(origin, name, "distortion.coeffs", "expected 4, 5 or 8 coefficients");
    }
    std::string convention = "opencv";
    if (j.contains("convention")) {
      if (!j["convention"].is_string() ||
          (j["convention"] != "opencv" && j["convention"] != "opengl"))
        return field_error(origin, name, "convention", "expected \"opencv\" or \"opengl\"");
      convention = j["convention"].get<std::string>();
    }
    for (const char* key : {"camera_to_world", "hand_eye"}) {
      if (!j.contains(key)) continue;
      auto m = read_matrix4(j[key], origin, name, key);
      if (!m.ok()) return m.status();
      Pose pose = convention == "opengl" ? opengl_to_opencv(*m) : *m;
      (std::string(key) == "camera_to_world" ? p.camera_to_world : p.hand_eye) = pose;
    }
    if (j.contains("extrinsics_key")) {
      if (!j["extrinsics_key"].is_string())
        return field_error(origin, name, "extrinsics_key", "expected a string");
      p.extrinsics_key = j["extrinsics_key"].get<std::string>();
    }
    if (j.contains("depth_scale")) {
      if (!j["depth_scale"].is_number() || j["depth_scale"].get<double>() <= 0)
        return field_error(origin, name, "depth_scale", "expected metres per unit, > 0");
      p.depth_scale = j["depth_scale"].get<double>();
    }
    file.emplace(name, std::move(p));
  }
  return file;
}

Result<CameraFile> load_camera_file(const std::filesystem::path& path) {
  std::ifstream in(path);
  if (!in)
    return make_error(StatusCode::kNotFound, "camera file " + path.string() + ": cannot open");
  nlohmann::json json;
  try {
    in >> json;
  } catch (const std::exception& e) {
    return make_error(StatusCode::kInvalidArgument,
                      "camera file " + path.string() + ": not valid JSON: " + e.what());
  }
  return parse_camera_file(json, "camera file " + path.string());
}

formats::Intrinsics intrinsics_from_fovy(double fovy_deg, int width, int height, double cx,
                                         double cy) {
  formats::Intrinsics k;
  k.fy = 0.5 * height / std::tan(fovy_deg * M_PI / 360.0);
  k.fx = k.fy;
  k.cx = cx;
  k.cy = cy;
  k.width = width;
  k.height = height;
  return k;
}

Result<std::optional<formats::Intrinsics>> intrinsics_for(const CameraParams& params,
                                                          const std::string& camera, int width,
                                                          int height) {
  std::optional<formats::Intrinsics> k;
  if (params.fx_fy_cx_cy) {
    const auto [fx, fy, cx, cy] = *params.fx_fy_cx_cy;
    // K was calibrated at the file's size; scale it to the image's (pixel centres at
    // integer coordinates, as preprocess::rescale_intrinsics).
    const double sx = double(width) / *params.width, sy = double(height) / *params.height;
    k = formats::Intrinsics{fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5,
                            width,   height};
  } else if (params.fovy_deg) {
    k = intrinsics_from_fovy(*params.fovy_deg, width, height, width / 2.0, height / 2.0);
  } else {
    return k;
  }
  if (params.width && params.height && !params.fx_fy_cx_cy &&
      (*params.width != width || *params.height != height))
    return make_error(StatusCode::kInvalidArgument,
                      "camera '" + camera + "': the camera file says " +
                          std::to_string(*params.width) + "x" + std::to_string(*params.height) +
                          " but the images are " + std::to_string(width) + "x" +
                          std::to_string(height));
  k->distortion_model = params.distortion_model;
  k->distortion = params.distortion;
  return k;
}

}  // namespace pmp::ingest
