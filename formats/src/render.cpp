// One PNG per step showing every camera: a column per camera, a row per image kind.
#include "pmp/formats/render.hpp"

#include <algorithm>
#include <cstdio>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "file_io.hpp"
#include "pmp/core/file.hpp"
#include "pmp/formats/codec.hpp"
#include "pmp/plot/plot.hpp"

namespace pmp::formats {

namespace fs = std::filesystem;

namespace {

constexpr int kMinTileHeight = 192;  // small sensors are scaled up to stay readable
constexpr int kDefaultTile = 192;    // size of a placeholder when a camera's size is unknown
constexpr int kBar = 22;             // label bar above and caption bar below each tile
constexpr int kPad = 6;
constexpr int kTitle = 28;
const cv::Scalar kBackground(32, 32, 32);
const cv::Scalar kMissing(96, 96, 96);
const cv::Scalar kText(235, 235, 235);

/// Image kinds drawn, one row each, in this order.
constexpr const char* kKinds[] = {"rgb", "depth", "pointmap"};

/// A rendered cell: the picture plus the lines above and below it.
struct Tile {
  cv::Mat image;  // CV_8UC3, BGR, already scaled up
  std::string label, caption;
};

/// Draws `text` left-aligned in `box`, shrinking and then shortening it until it fits.
void put_text_fit(cv::Mat& canvas, std::string text, const cv::Rect& box, bool centred = false) {
  const int font = cv::FONT_HERSHEY_SIMPLEX;
  double scale = 0.45;
  int baseline = 0;
  cv::Size size = cv::getTextSize(text, font, scale, 1, &baseline);
  while (size.width > box.width - 6 && scale > 0.32) {
    scale -= 0.03;
    size = cv::getTextSize(text, font, scale, 1, &baseline);
  }
  while (size.width > box.width - 6 && text.size() > 3) {
    text = text.substr(0, text.size() - 3) + "..";
    size = cv::getTextSize(text, font, scale, 1, &baseline);
  }
  const int x = centred ? box.x + std::max(0, (box.width - size.width) / 2) : box.x + 3;
  cv::putText(canvas, text, cv::Point(x, box.y + (box.height + size.height) / 2), font, scale,
              kText, 1, cv::LINE_AA);
}

/// Nearest-neighbour upscale by an integer factor so that the height reaches kMinTileHeight.
cv::Mat scale_up(const cv::Mat& image) {
  if (image.rows <= 0 || image.rows >= kMinTileHeight) return image;
  const int s = (kMinTileHeight + image.rows - 1) / image.rows;
  cv::Mat out;
  cv::resize(image, out, cv::Size(image.cols * s, image.rows * s), 0, 0, cv::INTER_NEAREST);
  return out;
}

cv::Size scaled_size(int width, int height) {
  if (height <= 0 || width <= 0) return {kDefaultTile, kDefaultTile};
  const int s = height >= kMinTileHeight ? 1 : (kMinTileHeight + height - 1) / height;
  return {width * s, height * s};
}

/// A grey placeholder tile, sized like the camera's other tiles.
Tile missing_tile(cv::Size size, const std::string& label, const std::string& why) {
  Tile t;
  t.image = cv::Mat(size, CV_8UC3, kMissing);
  put_text_fit(t.image, why, cv::Rect(0, size.height / 2 - kBar / 2, size.width, kBar), true);
  t.label = label;
  return t;
}

std::string format_range(const char* fmt, double lo, double hi) {
  char buf[96];
  std::snprintf(buf, sizeof buf, fmt, lo, hi);
  return buf;
}

Tile rgb_tile(const Array& a, const std::string& label) {
  const int h = static_cast<int>(a.shape[1]), w = static_cast<int>(a.shape[2]);
  // A read-only view: cvtColor only reads it.
  cv::Mat rgb(h, w, CV_8UC3, const_cast<uint8_t*>(a.bytes.data()));
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  Tile t;
  t.image = scale_up(bgr);
  t.label = label;
  t.caption = std::to_string(w) + "x" + std::to_string(h);
  return t;
}

/// A plot::Image (RGB) as the BGR Mat the tiles are drawn on.
cv::Mat bgr_of_plot(const plot::Image& image) {
  cv::Mat rgb(image.height, image.width, CV_8UC3, const_cast<uint8_t*>(image.rgb.data())), bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  return bgr;
}

// The colouring itself is plot's (depth_image, pointmap_image), shared with `pmp sim render`
// and reports; this file only adds the placeholders and captions.
Tile depth_tile(const Array& a, const StreamSpec& spec, const std::string& label) {
  const int h = static_cast<int>(a.shape[1]), w = static_cast<int>(a.shape[2]);
  const std::vector<float> metres = a.to_float32(depth_metres_per_unit(spec));
  // Zero, negative and non-finite depths mean "no measurement".
  const std::optional<plot::DepthRange> range = plot::valid_depth_range(metres);
  if (!range) return missing_tile(scaled_size(w, h), label, "no valid depth");
  Tile t;
  t.image = scale_up(bgr_of_plot(plot::depth_image(metres, w, h, range->lo, range->hi)));
  t.label = label;
  t.caption = format_range("min %.3f m, max %.3f m", range->lo, range->hi);
  return t;
}

Tile pointmap_tile(const Array& a, const Array* valid_map, const std::string& label) {
  const int h = static_cast<int>(a.shape[1]), w = static_cast<int>(a.shape[2]);
  const std::vector<float> xyz = a.to_float32();
  const size_t pixels = size_t(h) * size_t(w);
  // A pointmap_valid stream of the right size decides validity; otherwise all-zero points are
  // missing ones.
  std::span<const uint8_t> valid;
  if (valid_map && size_t(valid_map->elements()) == pixels)
    valid = std::span<const uint8_t>(valid_map->bytes.data(), pixels);
  const size_t count = plot::pointmap_valid_count(xyz, w, h, valid);
  if (count == 0) return missing_tile(scaled_size(w, h), label, "no valid points");
  Tile t;
  t.image = scale_up(bgr_of_plot(plot::pointmap_image(xyz, w, h, valid)));
  t.label = label;
  char buf[64];
  std::snprintf(buf, sizeof buf, "xyz as rgb, %zu valid", count);
  t.caption = buf;
  return t;
}

/// The unscaled size of a camera's images, from whichever image stream or intrinsics has it.
cv::Size camera_size(const Dataset& dataset, const EpisodeInfo& e, const std::string& camera) {
  for (const char* kind : kKinds) {
    const StreamSpec* spec = dataset.stream(std::string(kind) + "/" + camera);
    if (spec && spec->shape.size() >= 2)
      return {static_cast<int>(spec->shape[1]), static_cast<int>(spec->shape[0])};
  }
  if (auto it = e.cameras.find(camera); it != e.cameras.end())
    return {it->second.width, it->second.height};
  return {0, 0};
}

Result<Tile> make_tile(const Dataset& dataset, const EpisodeInfo& e, int64_t frame,
                       const std::string& kind, const std::string& camera) {
  const std::string name = kind + "/" + camera;
  const std::string label = camera + ": " + kind;
  const cv::Size size = camera_size(dataset, e, camera);
  if (!e.has_stream(name))
    return missing_tile(scaled_size(size.width, size.height), label, "no " + kind);
  auto a = dataset.read_array(e.index, name, frame, frame + 1);
  if (!a.ok()) return a.status();
  const StreamSpec& spec = *dataset.stream(name);
  if (kind == "rgb") return rgb_tile(*a, label);
  if (kind == "depth") return depth_tile(*a, spec, label);
  const std::string valid_name = "pointmap_valid/" + camera;
  if (e.has_stream(valid_name)) {
    auto valid = dataset.read_array(e.index, valid_name, frame, frame + 1);
    if (!valid.ok()) return valid.status();
    return pointmap_tile(*a, &*valid, label);
  }
  return pointmap_tile(*a, nullptr, label);
}

}  // namespace

Status render_step_png(const Dataset& dataset, int64_t episode, int64_t frame,
                       const fs::path& out) {
  const std::string where = "dataset " + dataset.path().string();
  const auto& episodes = dataset.episodes();
  if (episode < 0 || episode >= int64_t(episodes.size()))
    return make_error(StatusCode::kNotFound, where + ": episode " + std::to_string(episode) +
                                                 " does not exist (" +
                                                 std::to_string(episodes.size()) + " episodes)");
  const EpisodeInfo& e = episodes[static_cast<size_t>(episode)];
  if (frame < 0 || frame >= e.num_steps)
    return make_error(StatusCode::kInvalidArgument, episode_context(dataset, e) + ": frame " +
                                                        std::to_string(frame) + " outside [0, " +
                                                        std::to_string(e.num_steps) + ")");
  const std::vector<std::string> cameras = dataset.cameras();
  if (cameras.empty()) return make_error(StatusCode::kNotFound, where + ": no cameras to render");

  // Rows for the kinds some camera has; at least the RGB row, so every camera shows up.
  std::vector<std::string> kinds;
  for (const char* kind : kKinds)
    for (const auto& camera : cameras)
      if (dataset.stream(std::string(kind) + "/" + camera)) {
        kinds.emplace_back(kind);
        break;
      }
  if (kinds.empty()) kinds.emplace_back("rgb");

  try {
    std::vector<std::vector<Tile>> grid(kinds.size());
    std::vector<int> col_width(cameras.size(), 0), row_height(kinds.size(), 0);
    for (size_t r = 0; r < kinds.size(); ++r) {
      for (size_t c = 0; c < cameras.size(); ++c) {
        auto tile = make_tile(dataset, e, frame, kinds[r], cameras[c]);
        if (!tile.ok()) return tile.status();
        col_width[c] = std::max(col_width[c], tile->image.cols);
        row_height[r] = std::max(row_height[r], tile->image.rows);
        grid[r].push_back(std::move(tile).value());
      }
    }
    int width = kPad, height = kTitle + kPad;
    for (int w : col_width) width += w + kPad;
    for (int h : row_height) height += kBar + h + kBar + kPad;
    width = std::max(width, 320);  // room for the title

    cv::Mat canvas(height, width, CV_8UC3, kBackground);
    put_text_fit(canvas,
                 dataset.path().filename().string() + "  episode " + std::to_string(episode) +
                     " '" + e.key + "'  step " + std::to_string(frame) + " / " +
                     std::to_string(e.num_steps),
                 cv::Rect(kPad, 0, width - 2 * kPad, kTitle));
    int y = kTitle + kPad;
    for (size_t r = 0; r < kinds.size(); ++r) {
      int x = kPad;
      for (size_t c = 0; c < cameras.size(); ++c) {
        const Tile& t = grid[r][c];
        put_text_fit(canvas, t.label, cv::Rect(x, y, col_width[c], kBar));
        t.image.copyTo(canvas(cv::Rect(x, y + kBar, t.image.cols, t.image.rows)));
        put_text_fit(canvas, t.caption, cv::Rect(x, y + kBar + row_height[r], col_width[c], kBar));
        x += col_width[c] + kPad;
      }
      y += kBar + row_height[r] + kBar + kPad;
    }

    std::vector<uint8_t> png;
    if (!cv::imencode(".png", canvas, png))
      return make_error(StatusCode::kIoError, where + ": cannot encode PNG for " + out.string());
    return write_file_atomic(fs::absolute(out), std::string(png.begin(), png.end()));
  } catch (const cv::Exception& ex) {
    return make_error(StatusCode::kInvalidArgument, episode_context(dataset, e) + ", frame " +
                                                        std::to_string(frame) +
                                                        ": cannot render: " + ex.what());
  }
}

}  // namespace pmp::formats
