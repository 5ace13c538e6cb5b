// Charts and picture grids drawn by pmp itself (OpenCV raster, PNG out): loss curves, success
// rates with confidence intervals, rollout frames. No LibTorch, no plotting dependency.
//
// Every write_* function renders, encodes PNG and writes it atomically (temporary file in the
// same directory, fsync, rename); on failure it throws std::runtime_error naming the path and
// leaves no partial file. Bad chart data throws std::invalid_argument naming the series/group.
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <limits>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

namespace pmp::plot {

/// An 8-bit RGB picture, row-major, `rgb.size() == width * height * 3`.
struct Image {
  int width = 0;
  int height = 0;
  std::vector<uint8_t> rgb;

  Image() = default;
  /// A width x height picture filled with `fill` (RGB).
  Image(int width, int height, std::array<uint8_t, 3> fill = {0, 0, 0});
  /// The RGB triple at column x, row y (no bounds check beyond an assert).
  std::array<uint8_t, 3> at(int x, int y) const;
};

/// The colour of series / variant `index` in every chart (a 10-colour qualitative palette,
/// repeating), so that a variant keeps its colour across a report's charts.
std::array<uint8_t, 3> series_color(size_t index);

/// One line of a line chart: points (x[i], y[i]); x and y have the same length. Non-finite
/// points are skipped and break the line (a gap), so a metric logged every N steps can share
/// a chart with one logged every step.
struct Series {
  std::string label;
  std::vector<double> x, y;
};

/// A line chart with a legend (one entry per series, in order). With `log_y` the y axis is
/// logarithmic (base 10) and every finite y must be > 0.
struct LineChart {
  std::string title, x_label, y_label;
  bool log_y = false;
  std::vector<Series> series;
};

/// Renders a line chart into a width x height picture (pixels; at least 200 x 150).
/// Throws std::invalid_argument on mismatched x/y lengths or, with log_y, a y <= 0 (the
/// message names the series and the point).
Image render_line_chart(const LineChart& chart, int width = 800, int height = 500);
/// render_line_chart + atomic PNG write.
void write_line_chart(const LineChart& chart, const std::filesystem::path& png, int width = 800,
                      int height = 500);

/// One bar: `value` with an interval [lo, hi] drawn as an error bar (NaN lo/hi: no error bar;
/// NaN value: the bar is missing and drawn as "n/a").
struct Bar {
  double value = std::numeric_limits<double>::quiet_NaN();
  double lo = std::numeric_limits<double>::quiet_NaN();
  double hi = std::numeric_limits<double>::quiet_NaN();
};

/// Grouped bars: one group per entry of `groups` (e.g. tasks) along x, inside each group one
/// bar per entry of `variants` (e.g. policies), coloured by series_color(variant index).
/// `bars[v][g]` is variant v in group g. The y range is [y_min, y_max] where given (e.g. 0..1
/// for success rates), else fitted to the data and intervals (always including 0).
struct BarChart {
  std::string title, y_label;
  std::vector<std::string> groups;
  std::vector<std::string> variants;
  std::vector<std::vector<Bar>> bars;
  double y_min = std::numeric_limits<double>::quiet_NaN();
  double y_max = std::numeric_limits<double>::quiet_NaN();
  bool value_labels = true;  ///< print each bar's value above it
};

/// Renders a grouped bar chart (width and height in pixels; width 0 picks one from the number
/// of bars). Throws std::invalid_argument if `bars` is not variants x groups.
Image render_bar_chart(const BarChart& chart, int width = 0, int height = 500);
/// render_bar_chart + atomic PNG write.
void write_bar_chart(const BarChart& chart, const std::filesystem::path& png, int width = 0,
                     int height = 500);

/// Rows of labelled pictures, e.g. one row per camera view (RGB, depth, point map) and one
/// column per rollout time step. Pictures are scaled (nearest neighbour, aspect kept) to
/// `tile_height` pixels; rows may have different lengths; an empty Image leaves a grey cell.
struct ImageGrid {
  std::string title;
  std::vector<std::string> row_labels;     ///< drawn left of each row (may be shorter)
  std::vector<std::string> column_labels;  ///< drawn above each column (may be shorter)
  std::vector<std::vector<Image>> rows;
  int tile_height = 128;
};

/// Renders an image grid. Throws std::invalid_argument on an Image whose rgb size does not
/// match width x height x 3.
Image render_image_grid(const ImageGrid& grid);
/// render_image_grid + atomic PNG write.
void write_image_grid(const ImageGrid& grid, const std::filesystem::path& png);

/// Writes any Image as PNG, atomically.
void write_png(const Image& image, const std::filesystem::path& png);

/// Writes frames as an animated GIF (looping), `delay_s` seconds per frame (GIF resolution
/// 0.01 s). All frames must have the same size. Colours are mapped to a fixed 6x7x6 RGB cube
/// palette, so no frame-dependent quantisation is needed.
void write_gif(const std::vector<Image>& frames, const std::filesystem::path& gif,
               double delay_s = 0.1);

/// The depth range [lo, hi] in metres over the valid depths of a depth map (finite and > 0;
/// anything else means "no measurement").
struct DepthRange {
  float lo = 0, hi = 0;
};
/// The range depth_image fits when given none; nullopt when no depth is valid.
std::optional<DepthRange> valid_depth_range(std::span<const float> metres);

/// A depth map {height, width} in metres shown with a perceptual colour map (turbo: near =
/// blue, far = red) over [lo, hi] metres, depth d at 255 * (d - lo) / (hi - lo) of the map
/// (clamped); non-finite or <= 0 depths (no measurement) are black. With lo >= hi the range is
/// fitted to the valid depths (valid_depth_range; a single depth spans 1 mm); with none valid
/// the picture is all black. This is the one depth colouring of `pmp render` and
/// `pmp sim render`.
Image depth_image(std::span<const float> metres, int width, int height, float lo = 0, float hi = 0);

/// A point map {height, width, 3} (metres, any frame) shown as RGB = (x, y, z), each axis
/// scaled over the valid points; invalid points are black. A point is valid when all three
/// coordinates are finite and, without `valid`, not all zero; with `valid` ({height, width},
/// non-zero = measured, e.g. a pointmap_valid stream) when its entry is non-zero.
Image pointmap_image(std::span<const float> xyz, int width, int height,
                     std::span<const uint8_t> valid = {});
/// The number of points pointmap_image treats as valid (same arguments).
size_t pointmap_valid_count(std::span<const float> xyz, int width, int height,
                            std::span<const uint8_t> valid = {});

}  // namespace pmp::plot
