#include "frames.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "pmp/formats/dataset.hpp"
#include "pmp/plot/plot.hpp"
#include "pmp/preprocess/pointmap.hpp"

namespace pmp::view {

namespace {

using formats::Array;
using formats::Dataset;
using formats::EpisodeInfo;

Array read_step(const Dataset& ds, const EpisodeInfo& e, const std::string& stream, int64_t step) {
  auto a = ds.read_array(e.index, stream, step, step + 1);
  if (!a.ok()) throw std::runtime_error(a.status().message);
  return std::move(a).value();
}

std::string encode(const cv::Mat& image, bool jpeg) {
  std::vector<uint8_t> bytes;
  const std::vector<int> params = jpeg ? std::vector<int>{cv::IMWRITE_JPEG_QUALITY, 90}
                                       : std::vector<int>{cv::IMWRITE_PNG_COMPRESSION, 1};
  if (!cv::imencode(jpeg ? ".jpg" : ".png", image, bytes, params))
    throw std::runtime_error("image encoding failed");
  return {bytes.begin(), bytes.end()};
}

/// An RGB picture as PNG (OpenCV encodes BGR).
std::string png_of_rgb(const uint8_t* rgb, int width, int height, bool jpeg = false) {
  cv::Mat view(height, width, CV_8UC3, const_cast<uint8_t*>(rgb)), bgr;
  cv::cvtColor(view, bgr, cv::COLOR_RGB2BGR);
  return encode(bgr, jpeg);
}

Reply image_reply(std::string body, bool jpeg = false) {
  Reply r;
  r.content_type = jpeg ? "image/jpeg" : "image/png";
  r.body = std::move(body);
  r.cacheable = true;
  return r;
}

std::string number(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.6g", v);
  return buf;
}

/// The depth of a step in metres, [H, W].
std::vector<float> depth_metres(const Dataset& ds, const EpisodeInfo& e, const std::string& camera,
                                int64_t step, int& width, int& height) {
  const std::string name = "depth/" + camera;
  const formats::StreamSpec& spec = *ds.stream(name);
  const Array a = read_step(ds, e, name, step);
  height = static_cast<int>(a.shape.at(1));
  width = static_cast<int>(a.shape.at(2));
  return a.to_float32(formats::depth_metres_per_unit(spec));
}

}  // namespace

std::optional<ImageKind> image_kind_from_name(const std::string& name) {
  if (name == "rgb") return ImageKind::kRgb;
  if (name == "depth") return ImageKind::kDepth;
  if (name == "pointmap") return ImageKind::kPointmap;
  if (name == "valid") return ImageKind::kValid;
  return std::nullopt;
}

std::optional<Pose> read_extrinsics(const Dataset& ds, const EpisodeInfo& e,
                                    const std::string& camera, int64_t step) {
  const std::string name = "extrinsics/" + camera;
  if (!e.has_stream(name)) return std::nullopt;
  const std::vector<float> m = read_step(ds, e, name, step).to_float32();
  if (m.size() != 16) return std::nullopt;
  Pose pose;
  for (size_t i = 0; i < 16; ++i) pose[i] = m[i];
  return pose;
}

std::optional<PointMap> read_point_map(const Dataset& ds, const EpisodeInfo& e,
                                       const std::string& camera, int64_t step) {
  PointMap pm;
  const std::string stored = "pointmap/" + camera;
  if (e.has_stream(stored)) {
    const Array a = read_step(ds, e, stored, step);
    pm.height = static_cast<int>(a.shape.at(1));
    pm.width = static_cast<int>(a.shape.at(2));
    pm.xyz = a.to_float32();
    const size_t pixels = size_t(pm.width) * size_t(pm.height);
    const std::string valid_name = "pointmap_valid/" + camera;
    if (e.has_stream(valid_name)) {
      Array v = read_step(ds, e, valid_name, step);
      if (v.bytes.size() == pixels) pm.valid = std::move(v.bytes);
    }
    if (pm.valid.empty()) {  // SPEC: masked points are stored as 0
      pm.valid.assign(pixels, 0);
      for (size_t i = 0; i < pixels; ++i) {
        const float* p = &pm.xyz[3 * i];
        pm.valid[i] = std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]) &&
                      (p[0] != 0 || p[1] != 0 || p[2] != 0);
      }
    }
    pm.valid_count = std::count_if(pm.valid.begin(), pm.valid.end(), [](uint8_t v) { return v; });
    return pm;
  }
  auto intrinsics = e.cameras.find(camera);
  if (!e.has_stream("depth/" + camera) || intrinsics == e.cameras.end()) return std::nullopt;
  std::vector<float> metres = depth_metres(ds, e, camera, step, pm.width, pm.height);
  formats::Intrinsics k = intrinsics->second;
  if (k.width != pm.width || k.height != pm.height) return std::nullopt;  // nothing to trust
  const Pose pose = read_extrinsics(ds, e, camera, step).value_or(identity_pose());
  pm.xyz.resize(metres.size() * 3);
  pm.valid.resize(metres.size());
  pm.valid_count =
      preprocess::unproject_depth(metres.data(), k, pose, {}, pm.xyz.data(), pm.valid.data());
  pm.computed = true;
  return pm;
}

Reply camera_image(const Dataset& ds, const EpisodeInfo& e, const std::string& camera,
                   ImageKind kind, int64_t step, bool jpeg) {
  switch (kind) {
    case ImageKind::kRgb: {
      const std::string name = "rgb/" + camera;
      if (!e.has_stream(name)) throw HttpError(404, formats::episode_label(e) + " has no " + name);
      const Array a = read_step(ds, e, name, step);
      return image_reply(png_of_rgb(a.bytes.data(), static_cast<int>(a.shape.at(2)),
                                    static_cast<int>(a.shape.at(1)), jpeg),
                         jpeg);
    }
    case ImageKind::kDepth: {
      if (!e.has_stream("depth/" + camera))
        throw HttpError(404, formats::episode_label(e) + " has no depth/" + camera);
      int w = 0, h = 0;
      const std::vector<float> metres = depth_metres(ds, e, camera, step, w, h);
      const auto range = plot::valid_depth_range(metres);
      const plot::Image image =
          plot::depth_image(metres, w, h, range ? range->lo : 0, range ? range->hi : 0);
      Reply r = image_reply(png_of_rgb(image.rgb.data(), w, h));
      const int64_t valid = std::count_if(metres.begin(), metres.end(),
                                          [](float d) { return std::isfinite(d) && d > 0; });
      r.headers.emplace_back("X-Pmp-Valid", std::to_string(valid));
      if (range) {
        r.headers.emplace_back("X-Pmp-Min", number(range->lo));
        r.headers.emplace_back("X-Pmp-Max", number(range->hi));
      }
      return r;
    }
    case ImageKind::kPointmap:
    case ImageKind::kValid: {
      auto pm = read_point_map(ds, e, camera, step);
      if (!pm)
        throw HttpError(404, formats::episode_label(e) + " has no pointmap/" + camera +
                                 " and no depth/" + camera + " with intrinsics to compute one");
      Reply r;
      if (kind == ImageKind::kValid) {
        cv::Mat mask(pm->height, pm->width, CV_8UC1);
        for (size_t i = 0; i < pm->valid.size(); ++i) mask.data[i] = pm->valid[i] ? 255 : 0;
        r = image_reply(encode(mask, false));
      } else {
        const plot::Image image = plot::pointmap_image(pm->xyz, pm->width, pm->height, pm->valid);
        r = image_reply(png_of_rgb(image.rgb.data(), pm->width, pm->height));
        double lo[3], hi[3];
        std::fill(lo, lo + 3, std::numeric_limits<double>::infinity());
        std::fill(hi, hi + 3, -std::numeric_limits<double>::infinity());
        for (size_t i = 0; i < pm->valid.size(); ++i) {
          if (!pm->valid[i]) continue;
          for (int c = 0; c < 3; ++c) {
            lo[c] = std::min(lo[c], double(pm->xyz[3 * i + c]));
            hi[c] = std::max(hi[c], double(pm->xyz[3 * i + c]));
          }
        }
        if (pm->valid_count > 0)
          r.headers.emplace_back("X-Pmp-Range", number(lo[0]) + "," + number(hi[0]) + "," +
                                                    number(lo[1]) + "," + number(hi[1]) + "," +
                                                    number(lo[2]) + "," + number(hi[2]));
      }
      r.headers.emplace_back("X-Pmp-Valid", std::to_string(pm->valid_count));
      r.headers.emplace_back("X-Pmp-Computed", pm->computed ? "1" : "0");
      return r;
    }
  }
  throw HttpError(400, "unknown image kind");
}

Reply depth_colormap_png() {
  std::vector<float> ramp(256);
  for (int i = 0; i < 256; ++i) ramp[i] = 1.0f + static_cast<float>(i);
  const plot::Image image = plot::depth_image(ramp, 256, 1, 1.0f, 256.0f);
  return image_reply(png_of_rgb(image.rgb.data(), 256, 1));
}

namespace {

/// The points and colours a cloud reply carries.
struct Cloud {
  std::vector<float> xyz;
  std::vector<uint8_t> rgb;
  std::string cameras;  // "name:count,..."

  void add(const float* p, std::array<uint8_t, 3> c) {
    xyz.insert(xyz.end(), p, p + 3);
    rgb.insert(rgb.end(), c.begin(), c.end());
  }
  size_t size() const { return xyz.size() / 3; }
  Reply reply() const {
    Reply r;
    r.content_type = "application/octet-stream";
    r.body.resize(xyz.size() * sizeof(float) + rgb.size());
    std::memcpy(r.body.data(), xyz.data(), xyz.size() * sizeof(float));  // x86: little-endian
    std::memcpy(r.body.data() + xyz.size() * sizeof(float), rgb.data(), rgb.size());
    r.headers.emplace_back("X-Pmp-Points", std::to_string(size()));
    if (!cameras.empty()) r.headers.emplace_back("X-Pmp-Cameras", cameras);
    r.cacheable = true;
    return r;
  }
};

}  // namespace

Reply fused_cloud(const Dataset& ds, const EpisodeInfo& e, const std::vector<std::string>& cameras,
                  int64_t step, int64_t max_points) {
  std::vector<std::pair<std::string, PointMap>> maps;
  int64_t total = 0;
  for (const auto& camera : cameras) {
    auto pm = read_point_map(ds, e, camera, step);
    if (!pm) continue;
    total += pm->valid_count;
    maps.emplace_back(camera, std::move(*pm));
  }
  // One stride for every camera, so that thinning keeps their relative density.
  int64_t stride = 1;
  while (total / (stride * stride) > max_points) ++stride;
  Cloud cloud;
  for (auto& [camera, pm] : maps) {
    Array rgb;
    const std::string rgb_name = "rgb/" + camera;
    if (e.has_stream(rgb_name)) rgb = read_step(ds, e, rgb_name, step);
    const bool coloured =
        rgb.shape.size() == 4 && rgb.shape[1] == pm.height && rgb.shape[2] == pm.width;
    const size_t before = cloud.size();
    for (int v = 0; v < pm.height; v += static_cast<int>(stride))
      for (int u = 0; u < pm.width; u += static_cast<int>(stride)) {
        const size_t i = size_t(v) * size_t(pm.width) + size_t(u);
        if (!pm.valid[i]) continue;
        std::array<uint8_t, 3> c{170, 170, 170};
        if (coloured) c = {rgb.bytes[3 * i], rgb.bytes[3 * i + 1], rgb.bytes[3 * i + 2]};
        cloud.add(&pm.xyz[3 * i], c);
      }
    if (!cloud.cameras.empty()) cloud.cameras += ",";
    cloud.cameras += camera + ":" + std::to_string(cloud.size() - before);
  }
  Reply r = cloud.reply();
  r.headers.emplace_back("X-Pmp-Stride", std::to_string(stride));
  return r;
}

Reply sampled_cloud(const Dataset& ds, const EpisodeInfo& e, const std::string& kind,
                    int64_t step) {
  Cloud cloud;
  if (kind == "pointcloud") {
    if (!e.has_stream("pointcloud"))
      throw HttpError(404, formats::episode_label(e) +
                               " has no pointcloud stream (pmp preprocess DATASET pointcloud)");
    const Array a = read_step(ds, e, "pointcloud", step);
    const std::vector<float> v = a.to_float32();
    const int64_t width = a.shape.size() == 3 ? a.shape[2] : 3;
    if (width < 3) throw HttpError(422, "pointcloud stream is not [N,3] or [N,6]");
    float zlo = std::numeric_limits<float>::infinity(), zhi = -zlo;
    for (size_t i = 0; i + 2 < v.size(); i += size_t(width)) {
      zlo = std::min(zlo, v[i + 2]);
      zhi = std::max(zhi, v[i + 2]);
    }
    for (size_t i = 0; i + size_t(width) <= v.size(); i += size_t(width)) {
      std::array<uint8_t, 3> c;
      if (width >= 6) {
        for (int k = 0; k < 3; ++k)
          c[k] = static_cast<uint8_t>(std::clamp(v[i + 3 + k], 0.0f, 1.0f) * 255.0f + 0.5f);
      } else {
        const float t = zhi > zlo ? (v[i + 2] - zlo) / (zhi - zlo) : 0.5f;
        c = {static_cast<uint8_t>(60 + 195 * t), 120, static_cast<uint8_t>(255 - 195 * t)};
      }
      cloud.add(&v[i], c);
    }
    return cloud.reply();
  }
  if (kind == "patches") {
    if (!e.has_stream("patches") || !e.has_stream("patch_centers"))
      throw HttpError(404, formats::episode_label(e) +
                               " has no patches/patch_centers streams (pmp preprocess DATASET "
                               "patches)");
    const std::vector<float> centers = read_step(ds, e, "patch_centers", step).to_float32();
    const Array patches = read_step(ds, e, "patches", step);
    const std::vector<float> offsets = patches.to_float32();
    const int64_t c_count = patches.shape.at(1), k = patches.shape.at(2);
    for (int64_t c = 0; c < c_count && size_t(3 * c + 2) < centers.size(); ++c) {
      const auto colour = plot::series_color(size_t(c));
      for (int64_t j = 0; j < k; ++j) {
        const size_t o = size_t((c * k + j) * 3);
        const float p[3] = {centers[3 * c] + offsets[o], centers[3 * c + 1] + offsets[o + 1],
                            centers[3 * c + 2] + offsets[o + 2]};
        cloud.add(p, colour);
      }
    }
    return cloud.reply();
  }
  throw HttpError(400,
                  "query parameter 'kind': expected pointcloud or patches, got '" + kind + "'");
}

}  // namespace pmp::view
