// Text, ticks, legend, conversions and atomic file output shared by every picture.
#include "canvas.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cassert>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <stdexcept>

#include "pmp/core/file.hpp"

namespace pmp::plot {

namespace fs = std::filesystem;

Image::Image(int w, int h, std::array<uint8_t, 3> fill) : width(w), height(h) {
  if (w < 0 || h < 0) throw std::invalid_argument("plot::Image: negative size");
  rgb.resize(size_t(w) * size_t(h) * 3);
  for (size_t i = 0; i < rgb.size(); i += 3) std::copy(fill.begin(), fill.end(), &rgb[i]);
}

std::array<uint8_t, 3> Image::at(int x, int y) const {
  assert(x >= 0 && x < width && y >= 0 && y < height);
  const size_t i = (size_t(y) * size_t(width) + size_t(x)) * 3;
  return {rgb[i], rgb[i + 1], rgb[i + 2]};
}

std::array<uint8_t, 3> series_color(size_t index) {
  // A colour-blind-aware qualitative palette (the common "tab10" hues).
  static constexpr std::array<std::array<uint8_t, 3>, 10> kPalette = {{{31, 119, 180},
                                                                       {255, 127, 14},
                                                                       {44, 160, 44},
                                                                       {214, 39, 40},
                                                                       {148, 103, 189},
                                                                       {140, 86, 75},
                                                                       {227, 119, 194},
                                                                       {127, 127, 127},
                                                                       {188, 189, 34},
                                                                       {23, 190, 207}}};
  return kPalette[index % kPalette.size()];
}

namespace detail {

cv::Size text_size(const std::string& text, double scale) {
  int baseline = 0;
  return cv::getTextSize(text, kFont, scale, 1, &baseline);
}

void put_text(cv::Mat& canvas, const std::string& text, int x, int y, double scale, Align align,
              const cv::Scalar& colour) {
  const cv::Size size = text_size(text, scale);
  if (align == Align::kCentre) x -= size.width / 2;
  if (align == Align::kRight) x -= size.width;
  cv::putText(canvas, text, cv::Point(x, y + size.height / 2), kFont, scale, colour, 1,
              cv::LINE_AA);
}

void put_text_fit(cv::Mat& canvas, std::string text, const cv::Rect& box, double scale,
                  const cv::Scalar& colour) {
  cv::Size size = text_size(text, scale);
  while (size.width > box.width - 4 && scale > 0.33) {
    scale -= 0.03;
    size = text_size(text, scale);
  }
  while (size.width > box.width - 4 && text.size() > 3) {
    text = text.substr(0, text.size() - 3) + "..";
    size = text_size(text, scale);
  }
  put_text(canvas, text, box.x + box.width / 2, box.y + box.height / 2, scale, Align::kCentre,
           colour);
}

void put_text_vertical(cv::Mat& canvas, const std::string& text, int x, int y, double scale) {
  if (text.empty()) return;
  const cv::Size size = text_size(text, scale);
  cv::Mat strip(size.height + 8, size.width + 4, CV_8UC3, kBackground);
  put_text(strip, text, 2, strip.rows / 2, scale);
  cv::Mat rotated;
  cv::rotate(strip, rotated, cv::ROTATE_90_COUNTERCLOCKWISE);
  cv::Rect target(x - rotated.cols / 2, y - rotated.rows / 2, rotated.cols, rotated.rows);
  target &= cv::Rect(0, 0, canvas.cols, canvas.rows);
  if (target.area() <= 0) return;
  rotated(cv::Rect(target.x - (x - rotated.cols / 2), target.y - (y - rotated.rows / 2),
                   target.width, target.height))
      .copyTo(canvas(target));
}

cv::Scalar colour_of(size_t index) {
  const auto c = series_color(index);
  return cv::Scalar(c[0], c[1], c[2]);
}

int draw_legend(cv::Mat* canvas, const std::vector<std::string>& labels, int x0, int y0,
                int width) {
  constexpr int kSwatch = 22, kGap = 16, kRow = 20;
  int x = x0, y = y0, used = 0;
  for (size_t i = 0; i < labels.size(); ++i) {
    if (labels[i].empty()) continue;
    const int w = kSwatch + 6 + text_size(labels[i], kTickScale).width;
    if (x > x0 && x + w > x0 + width) {  // wrap
      x = x0;
      y += kRow;
    }
    if (canvas) {
      cv::rectangle(*canvas, cv::Rect(x, y + kRow / 2 - 5, kSwatch, 10), colour_of(i), cv::FILLED);
      put_text(*canvas, labels[i], x + kSwatch + 6, y + kRow / 2, kTickScale);
    }
    x += w + kGap;
    used = y - y0 + kRow;
  }
  return used;
}

std::vector<double> nice_ticks(double lo, double hi, int target) {
  std::vector<double> ticks;
  if (!(hi > lo) || !std::isfinite(lo) || !std::isfinite(hi)) return ticks;
  const double raw = (hi - lo) / std::max(1, target);
  const double magnitude = std::pow(10.0, std::floor(std::log10(raw)));
  const double r = raw / magnitude;
  const double step = (r < 1.5 ? 1 : r < 3 ? 2 : r < 7 ? 5 : 10) * magnitude;
  for (double k = std::ceil(lo / step - 1e-9); k * step <= hi + step * 1e-9; k += 1) {
    const double v = k * step;
    ticks.push_back(std::abs(v) < step * 1e-9 ? 0.0 : v);
  }
  return ticks;
}

std::string format_tick(double value, double step) {
  char buf[32];
  const double a = std::abs(value);
  if (value != 0 && (a >= 1e6 || a < 1e-3 || step < 1e-4)) {
    std::snprintf(buf, sizeof buf, "%.3g", value);
  } else {
    const int decimals = step >= 1 ? 0 : int(std::ceil(-std::log10(step) - 1e-9));
    std::snprintf(buf, sizeof buf, "%.*f", std::clamp(decimals, 0, 6), value);
  }
  return buf;
}

Image to_image(const cv::Mat& canvas) {
  assert(canvas.type() == CV_8UC3 && canvas.isContinuous());
  Image image;
  image.width = canvas.cols;
  image.height = canvas.rows;
  image.rgb.assign(canvas.data, canvas.data + canvas.total() * 3);
  return image;
}

cv::Mat to_mat(const Image& image) {
  if (image.width < 0 || image.height < 0 ||
      image.rgb.size() != size_t(image.width) * size_t(image.height) * 3)
    throw std::invalid_argument("plot::Image: " + std::to_string(image.rgb.size()) +
                                " bytes do not match " + std::to_string(image.width) + "x" +
                                std::to_string(image.height) + "x3");
  return cv::Mat(image.height, image.width, CV_8UC3, const_cast<uint8_t*>(image.rgb.data()))
      .clone();
}

}  // namespace detail

void write_png(const Image& image, const fs::path& png) {
  cv::Mat bgr;
  cv::cvtColor(detail::to_mat(image), bgr, cv::COLOR_RGB2BGR);
  std::vector<uint8_t> bytes;
  if (!cv::imencode(".png", bgr, bytes))
    throw std::runtime_error("cannot write " + png.string() + ": PNG encoding failed");
  pmp::write_file_atomic_or_throw(
      png, std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size()));
}

namespace {

bool depth_valid(float d) { return std::isfinite(d) && d > 0; }

/// Checks pointmap_image's arguments and returns its per-pixel validity test.
auto pointmap_validity(std::span<const float> xyz, int width, int height,
                       std::span<const uint8_t> valid) {
  const size_t pixels = size_t(std::max(width, 0)) * size_t(std::max(height, 0));
  if (width <= 0 || height <= 0 || xyz.size() != pixels * 3)
    throw std::invalid_argument("plot::pointmap_image: " + std::to_string(xyz.size()) +
                                " values do not match " + std::to_string(width) + "x" +
                                std::to_string(height) + "x3");
  if (!valid.empty() && valid.size() != pixels)
    throw std::invalid_argument("plot::pointmap_image: " + std::to_string(valid.size()) +
                                " validity flags do not match " + std::to_string(width) + "x" +
                                std::to_string(height));
  return [xyz, valid](size_t i) {
    const float* p = &xyz[i * 3];
    if (!std::isfinite(p[0]) || !std::isfinite(p[1]) || !std::isfinite(p[2])) return false;
    return valid.empty() ? (p[0] != 0 || p[1] != 0 || p[2] != 0) : valid[i] != 0;
  };
}

}  // namespace

std::optional<DepthRange> valid_depth_range(std::span<const float> metres) {
  DepthRange r{std::numeric_limits<float>::max(), std::numeric_limits<float>::lowest()};
  for (float d : metres)
    if (depth_valid(d)) r.lo = std::min(r.lo, d), r.hi = std::max(r.hi, d);
  if (r.lo > r.hi) return std::nullopt;
  return r;
}

Image depth_image(std::span<const float> metres, int width, int height, float lo, float hi) {
  if (width <= 0 || height <= 0 || metres.size() != size_t(width) * size_t(height))
    throw std::invalid_argument("plot::depth_image: " + std::to_string(metres.size()) +
                                " values do not match " + std::to_string(width) + "x" +
                                std::to_string(height));
  if (!(hi > lo)) {
    const std::optional<DepthRange> fitted = valid_depth_range(metres);
    if (!fitted) return Image(width, height);
    lo = fitted->lo;
    hi = fitted->hi > fitted->lo ? fitted->hi : fitted->lo + 1e-3f;
  }
  cv::Mat gray(height, width, CV_8UC1), invalid(height, width, CV_8UC1);
  for (size_t i = 0; i < metres.size(); ++i) {
    const float d = metres[i];
    invalid.data[i] = depth_valid(d) ? 0 : 255;
    const float t = depth_valid(d) ? std::clamp((d - lo) / (hi - lo), 0.0f, 1.0f) : 0.0f;
    gray.data[i] = static_cast<uint8_t>(std::lround(t * 255.0f));
  }
  cv::Mat bgr, rgb;
  cv::applyColorMap(gray, bgr, cv::COLORMAP_TURBO);
  cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  rgb.setTo(cv::Scalar(0, 0, 0), invalid);
  return detail::to_image(rgb);
}

Image pointmap_image(std::span<const float> xyz, int width, int height,
                     std::span<const uint8_t> valid_flags) {
  const auto valid = pointmap_validity(xyz, width, height, valid_flags);
  const size_t pixels = size_t(width) * size_t(height);
  float lo[3], hi[3];
  for (int c = 0; c < 3; ++c) {
    lo[c] = std::numeric_limits<float>::max();
    hi[c] = std::numeric_limits<float>::lowest();
  }
  for (size_t i = 0; i < pixels; ++i) {
    if (!valid(i)) continue;
    for (int c = 0; c < 3; ++c)
      lo[c] = std::min(lo[c], xyz[i * 3 + c]), hi[c] = std::max(hi[c], xyz[i * 3 + c]);
  }
  Image out(width, height);
  for (size_t i = 0; i < pixels; ++i) {
    if (!valid(i)) continue;
    for (int c = 0; c < 3; ++c) {
      const float span = hi[c] > lo[c] ? hi[c] - lo[c] : 1.0f;
      out.rgb[i * 3 + c] = static_cast<uint8_t>(std::lround((xyz[i * 3 + c] - lo[c]) / span * 255));
    }
  }
  return out;
}

size_t pointmap_valid_count(std::span<const float> xyz, int width, int height,
                            std::span<const uint8_t> valid_flags) {
  const auto valid = pointmap_validity(xyz, width, height, valid_flags);
  size_t count = 0;
  for (size_t i = 0; i < size_t(width) * size_t(height); ++i) count += valid(i) ? 1 : 0;
  return count;
}

}  // namespace pmp::plot
