// Drawing helpers shared by the charts and the image grid. Private to pmp_plot.
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "pmp/plot/plot.hpp"

namespace pmp::plot::detail {

// Canvases are CV_8UC3 in RGB order (OpenCV drawing does not care about channel order);
// encode_png converts to OpenCV's BGR.
inline const cv::Scalar kBackground(255, 255, 255);
inline const cv::Scalar kText(30, 30, 30);
inline const cv::Scalar kAxis(60, 60, 60);
inline const cv::Scalar kGrid(225, 225, 225);
inline constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;
inline constexpr double kTickScale = 0.42;
inline constexpr double kLabelScale = 0.5;
inline constexpr double kTitleScale = 0.6;

enum class Align { kLeft, kCentre, kRight };

/// Width and height (pixels) of `text` at `scale`; height excludes the baseline.
cv::Size text_size(const std::string& text, double scale);

/// Draws `text` with its horizontal anchor at x (per `align`) and vertically centred on y.
void put_text(cv::Mat& canvas, const std::string& text, int x, int y, double scale,
              Align align = Align::kLeft, const cv::Scalar& colour = kText);

/// Draws `text` centred in `box`, shrinking and then shortening it ("..") until it fits.
void put_text_fit(cv::Mat& canvas, std::string text, const cv::Rect& box, double scale,
                  const cv::Scalar& colour = kText);

/// Draws `text` rotated 90 degrees counter-clockwise, centred on (x, y).
void put_text_vertical(cv::Mat& canvas, const std::string& text, int x, int y, double scale);

/// A cv::Scalar for series_color(index).
cv::Scalar colour_of(size_t index);

/// A horizontal legend (colour swatch + label per entry, wrapping) inside `width` pixels
/// starting at row y; returns the height used (0 if every label is empty).
int draw_legend(cv::Mat* canvas, const std::vector<std::string>& labels, int x, int y, int width);

/// Tick positions covering [lo, hi]: multiples of 1, 2 or 5 x 10^k, about `target` of them.
std::vector<double> nice_ticks(double lo, double hi, int target);

/// A tick label with as many decimals as the tick step needs ("0.25", "1e-05", "20000").
std::string format_tick(double value, double step);

/// Image <-> canvas conversions (both RGB).
Image to_image(const cv::Mat& canvas);
cv::Mat to_mat(const Image& image);

}  // namespace pmp::plot::detail
