// Charts and picture grids: decodable PNGs of the requested size, data drawn where the axes
// say, clear errors for data a chart cannot show, and GIFs that a GIF decoder reads back.
#include "pmp/plot/plot.hpp"

#include <gmock/gmock.h>

#include <cmath>
#include <fstream>
#include <opencv2/imgcodecs.hpp>

#include "test_support.hpp"

namespace pmp::plot {
namespace {

/// Pixels of `image` equal to `colour`, as (x, y).
std::vector<std::pair<int, int>> pixels_of(const Image& image, std::array<uint8_t, 3> colour) {
  std::vector<std::pair<int, int>> out;
  for (int y = 0; y < image.height; ++y)
    for (int x = 0; x < image.width; ++x)
      if (image.at(x, y) == colour) out.emplace_back(x, y);
  return out;
}

double mean_y_in_columns(const std::vector<std::pair<int, int>>& px, int x0, int x1) {
  double sum = 0;
  int n = 0;
  for (auto [x, y] : px)
    if (x >= x0 && x < x1) sum += y, ++n;
  return n ? sum / n : NAN;
}

int min_x(const std::vector<std::pair<int, int>>& px) {
  int m = INT32_MAX;
  for (auto [x, y] : px) m = std::min(m, x);
  return m;
}
int max_x(const std::vector<std::pair<int, int>>& px) {
  int m = -1;
  for (auto [x, y] : px) m = std::max(m, x);
  return m;
}

TEST(PlotTest, LineChartWritesDecodablePngOfTheRequestedSize) {
  testing::TempDir dir;
  LineChart chart{"loss", "step", "loss", false, {{"train", {0, 1, 2, 3}, {4, 3, 2, 1}}}};
  write_line_chart(chart, dir / "loss.png", 640, 360);
  const cv::Mat png = cv::imread((dir / "loss.png").string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(png.empty());
  EXPECT_EQ(png.cols, 640);
  EXPECT_EQ(png.rows, 360);
  // No temporary files are left beside it.
  int files = 0;
  for ([[maybe_unused]] const auto& e : std::filesystem::directory_iterator(dir.path())) ++files;
  EXPECT_EQ(files, 1);
}

TEST(PlotTest, DecreasingSeriesRunsFromTopLeftToBottomRight) {
  std::vector<double> x, y;
  for (int i = 0; i <= 100; ++i) x.push_back(i), y.push_back(100 - i);
  LineChart chart{"", "", "", false, {{"", x, y}}};  // no legend swatch
  const Image image = render_line_chart(chart, 600, 400);
  const auto px = pixels_of(image, series_color(0));
  ASSERT_GT(px.size(), 300u);  // a 2-pixel line across most of the plot (plus the legend swatch)
  // The line's left end is higher (smaller row) than its right end.
  const int lo = min_x(px), hi = max_x(px);
  const double left = mean_y_in_columns(px, lo + 60, lo + 80);
  const double right = mean_y_in_columns(px, hi - 20, hi);
  EXPECT_LT(left + 150, right);
}

TEST(PlotTest, SeriesKeepTheirOwnColoursAndOrderOfValues) {
  LineChart chart{"two", "x", "y", false, {{"high", {0, 10}, {5, 5}}, {"low", {0, 10}, {1, 1}}}};
  const Image image = render_line_chart(chart, 500, 400);
  const auto high = pixels_of(image, series_color(0));
  const auto low = pixels_of(image, series_color(1));
  ASSERT_FALSE(high.empty());
  ASSERT_FALSE(low.empty());
  // Compare in the middle of the plot, away from the legend.
  const double yh = mean_y_in_columns(high, 200, 300), yl = mean_y_in_columns(low, 200, 300);
  EXPECT_LT(yh + 100, yl);  // larger values are drawn higher up
}

TEST(PlotTest, NonFiniteValuesBreakTheLineInsteadOfFailing) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  std::vector<double> x, y;
  for (int i = 0; i <= 100; ++i) x.push_back(i), y.push_back((i > 40 && i < 60) ? nan : 1.0);
  LineChart chart{"", "", "", false, {{"", x, y}}};  // no label: no legend swatch
  const Image image = render_line_chart(chart, 600, 300);
  const auto px = pixels_of(image, series_color(0));
  ASSERT_FALSE(px.empty());
  const int lo = min_x(px), hi = max_x(px);
  // Columns across the gap (x = 45..55 in data) hold no series pixel.
  const int g0 = lo + (hi - lo) * 45 / 100, g1 = lo + (hi - lo) * 55 / 100;
  EXPECT_TRUE(std::isnan(mean_y_in_columns(px, g0, g1)));
  EXPECT_FALSE(std::isnan(mean_y_in_columns(px, lo, lo + 10)));
  // A chart with no finite point at all still renders (empty axes).
  LineChart empty{"empty", "", "", true, {{"nan", {nan}, {nan}}}};
  EXPECT_EQ(render_line_chart(empty).width, 800);
}

TEST(PlotTest, LogAxisRejectsZeroAndNegativeValuesNamingTheSeries) {
  LineChart chart{"loss", "step", "loss", true, {{"val_loss", {0, 1, 2}, {1.0, 0.0, 0.5}}}};
  try {
    render_line_chart(chart);
    FAIL() << "expected an error";
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("val_loss"));
    EXPECT_THAT(e.what(), ::testing::HasSubstr("y = 0 at x = 1"));
    EXPECT_THAT(e.what(), ::testing::HasSubstr("logarithmic"));
  }
  chart.series[0].y = {1.0, -2.0, 0.5};
  EXPECT_THROW(render_line_chart(chart), std::invalid_argument);
  // Positive values over several decades draw, and decades are evenly spaced: 1 -> 100 puts
  // the middle point (10) halfway up.
  chart.series[0] = {"", {0, 1, 2}, {100, 10, 1}};  // no label: no legend swatch
  const Image image = render_line_chart(chart, 600, 400);
  const auto px = pixels_of(image, series_color(0));
  const int lo = min_x(px), hi = max_x(px), mid = (lo + hi) / 2;
  const double yl = mean_y_in_columns(px, lo, lo + 3), yr = mean_y_in_columns(px, hi - 2, hi + 1);
  EXPECT_LT(yl + 200, yr);  // 100 at the top, 1 at the bottom
  EXPECT_NEAR(mean_y_in_columns(px, mid - 1, mid + 2), (yl + yr) / 2, 4);
}

TEST(PlotTest, MismatchedSeriesLengthsAreAnError) {
  LineChart chart{"c", "", "", false, {{"s", {0, 1, 2}, {1, 2}}}};
  EXPECT_THROW(render_line_chart(chart), std::invalid_argument);
}

TEST(PlotTest, WriteFailureNamesThePathAndLeavesNothing) {
  testing::TempDir dir;
  LineChart chart{"c", "", "", false, {{"s", {0, 1}, {1, 2}}}};
  const auto bad = dir / "missing-dir" / "x.png";
  try {
    write_line_chart(chart, bad);
    FAIL() << "expected an error";
  } catch (const std::runtime_error& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr(bad.string()));
  }
  EXPECT_FALSE(std::filesystem::exists(bad));
}

TEST(PlotTest, BarHeightsFollowValuesAndErrorBarsSpanTheirInterval) {
  BarChart chart;
  chart.title = "success";
  chart.y_label = "success rate";
  chart.groups = {"red", "blue"};
  chart.variants = {"pmp", "rgb"};
  chart.bars = {{{1.0, 0.8, 1.0}, {0.5, 0.3, 0.7}}, {{0.25, 0.1, 0.4}, {0.0, 0.0, 0.2}}};
  chart.y_min = 0;
  chart.y_max = 1;
  const Image image = render_bar_chart(chart, 0, 400);
  const auto pmp = pixels_of(image, series_color(0));
  const auto rgb = pixels_of(image, series_color(1));
  // Bar area is proportional to the value: pmp (1.0 + 0.5) has 6x the pixels of rgb (0.25 + 0);
  // the legend swatches add the same small count to both.
  ASSERT_GT(pmp.size(), 1000u);
  const double ratio = double(pmp.size()) / double(rgb.size());
  EXPECT_GT(ratio, 4.0);
  EXPECT_LT(ratio, 7.0);
  // Mismatched shapes name the variant.
  chart.bars[1].pop_back();
  try {
    render_bar_chart(chart);
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("'rgb'"));
  }
}

TEST(PlotTest, MissingBarsAndFittedRangesRender) {
  BarChart chart;
  chart.groups = {"a", "b", "c"};
  chart.variants = {"x"};
  chart.bars = {{{3.0, NAN, NAN}, {NAN, NAN, NAN}, {-1.0, -2.0, 0.5}}};
  const Image image = render_bar_chart(chart, 500, 300);
  EXPECT_EQ(image.width, 500);
  EXPECT_FALSE(pixels_of(image, series_color(0)).empty());
}

TEST(PlotTest, ImageGridPlacesScaledTilesInRowsAndColumns) {
  ImageGrid grid;
  grid.title = "rollout";
  grid.row_labels = {"rgb", "depth"};
  grid.column_labels = {"t=0", "t=1"};
  grid.tile_height = 64;
  grid.rows = {{Image(32, 32, {250, 0, 0}), Image(32, 32, {0, 250, 0})},
               {Image(16, 16, {0, 0, 250}), Image()}};
  const Image image = render_image_grid(grid);
  const auto red = pixels_of(image, {250, 0, 0});
  const auto green = pixels_of(image, {0, 250, 0});
  const auto blue = pixels_of(image, {0, 0, 250});
  EXPECT_EQ(red.size(), 64u * 64u);  // scaled from 32 to the 64-pixel tile height
  EXPECT_EQ(green.size(), 64u * 64u);
  EXPECT_EQ(blue.size(), 64u * 64u);
  EXPECT_LT(max_x(red), min_x(green));                // columns left to right
  EXPECT_LT(red.back().second, blue.front().second);  // rows top to bottom
  EXPECT_EQ(min_x(red), min_x(blue));                 // same column
  // A malformed tile names its place.
  grid.rows[1][1].width = 5;
  grid.rows[1][1].height = 5;
  try {
    render_image_grid(grid);
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("row 1 column 1"));
  }
}

TEST(PlotTest, DepthAndPointMapViewsMarkMissingDataBlack) {
  std::vector<float> depth = {0.5f, 1.0f, 0.0f, NAN};
  const Image d = depth_image(depth, 2, 2);
  EXPECT_EQ(d.at(0, 1), (std::array<uint8_t, 3>{0, 0, 0}));
  EXPECT_EQ(d.at(1, 1), (std::array<uint8_t, 3>{0, 0, 0}));
  EXPECT_NE(d.at(0, 0), d.at(1, 0));  // near and far get different colours
  std::vector<float> xyz = {0, 0, 0, 1, 2, 3, -1, 0, 1, NAN, 0, 0};
  const Image p = pointmap_image(xyz, 2, 2);
  EXPECT_EQ(p.at(0, 0), (std::array<uint8_t, 3>{0, 0, 0}));
  EXPECT_EQ(p.at(1, 0), (std::array<uint8_t, 3>{255, 255, 255}));  // max on every axis
  EXPECT_EQ(p.at(0, 1), (std::array<uint8_t, 3>{0, 0, 0}));        // min on every axis
  EXPECT_THROW(depth_image(depth, 3, 2), std::invalid_argument);
}

TEST(PlotTest, DepthRangeAndPointMapValidityFlags) {
  const std::vector<float> depth = {0.5f, 1.0f, 0.0f, NAN, -1.0f, INFINITY};
  const auto range = valid_depth_range(depth);
  ASSERT_TRUE(range.has_value());
  EXPECT_EQ(range->lo, 0.5f);
  EXPECT_EQ(range->hi, 1.0f);
  EXPECT_FALSE(valid_depth_range(std::vector<float>{0.0f, NAN}).has_value());
  // A given range clamps: both depths beyond it get the far colour.
  const Image d = depth_image(std::vector<float>{2.0f, 3.0f}, 2, 1, 0.0f, 1.0f);
  EXPECT_EQ(d.at(0, 0), d.at(1, 0));

  // With flags, an all-zero point can be valid and a flagged-off one is not.
  const std::vector<float> xyz = {0, 0, 0, 1, 2, 3, -1, 0, 1, NAN, 0, 0};
  const std::vector<uint8_t> flags = {1, 0, 1, 1};  // the NaN point stays invalid
  EXPECT_EQ(pointmap_valid_count(xyz, 2, 2), 2u);
  EXPECT_EQ(pointmap_valid_count(xyz, 2, 2, flags), 2u);
  const Image p = pointmap_image(xyz, 2, 2, flags);
  EXPECT_EQ(p.at(0, 0), (std::array<uint8_t, 3>{255, 0, 0}));  // x max; y constant; z min
  EXPECT_EQ(p.at(1, 0), (std::array<uint8_t, 3>{0, 0, 0}));    // flagged off
  EXPECT_EQ(p.at(0, 1), (std::array<uint8_t, 3>{0, 0, 255}));  // x min; z max
  EXPECT_THROW(pointmap_image(xyz, 2, 2, std::vector<uint8_t>{1, 1}), std::invalid_argument);
}

// A GIF decoder written from the format description, to read back what write_gif wrote.
struct DecodedGif {
  int width = 0, height = 0;
  std::vector<std::vector<std::array<uint8_t, 3>>> frames;
  int delay_cs = 0;
};

DecodedGif decode_gif(const std::string& bytes) {
  DecodedGif gif;
  auto u8 = [&](size_t i) { return uint8_t(bytes.at(i)); };
  auto u16 = [&](size_t i) { return u8(i) | (u8(i + 1) << 8); };
  EXPECT_EQ(bytes.substr(0, 6), "GIF89a");
  gif.width = u16(6);
  gif.height = u16(8);
  const int flags = u8(10);
  size_t pos = 13;
  std::vector<std::array<uint8_t, 3>> palette;
  if (flags & 0x80) {
    const int n = 2 << (flags & 7);
    for (int i = 0; i < n; ++i)
      palette.push_back({u8(pos + 3 * i), u8(pos + 3 * i + 1), u8(pos + 3 * i + 2)});
    pos += size_t(3 * n);
  }
  while (pos < bytes.size()) {
    const uint8_t kind = u8(pos++);
    if (kind == 0x3B) break;
    if (kind == 0x21) {
      const uint8_t label = u8(pos++);
      if (label == 0xF9) gif.delay_cs = u16(pos + 2);
      while (u8(pos) != 0) pos += u8(pos) + 1;
      ++pos;
      continue;
    }
    EXPECT_EQ(kind, 0x2C);
    const int w = u16(pos + 4), h = u16(pos + 6);
    pos += 9;
    const int min_bits = u8(pos++);
    std::string data;
    while (u8(pos) != 0) {
      data += bytes.substr(pos + 1, u8(pos));
      pos += u8(pos) + 1;
    }
    ++pos;
    const int clear = 1 << min_bits, end = clear + 1;
    std::vector<std::vector<uint8_t>> table;
    auto reset = [&] {
      table.assign(size_t(end + 1), {});
      for (int i = 0; i < clear; ++i) table[size_t(i)] = {uint8_t(i)};
    };
    reset();
    int width = min_bits + 1, prev = -1;
    size_t bit = 0;
    std::vector<uint8_t> out;
    while (bit + size_t(width) <= data.size() * 8) {
      int code = 0;
      for (int b = 0; b < width; ++b, ++bit)
        code |= ((uint8_t(data[bit / 8]) >> (bit % 8)) & 1) << b;
      if (code == clear) {
        reset();
        width = min_bits + 1;
        prev = -1;
        continue;
      }
      if (code == end) break;
      std::vector<uint8_t> entry;
      if (prev < 0) {
        entry = table.at(size_t(code));
      } else {
        if (code < int(table.size())) {
          entry = table[size_t(code)];
        } else {
          EXPECT_EQ(code, int(table.size()));
          entry = table[size_t(prev)];
          entry.push_back(entry[0]);
        }
        auto added = table[size_t(prev)];
        added.push_back(entry[0]);
        table.push_back(added);
      }
      out.insert(out.end(), entry.begin(), entry.end());
      prev = code;
      if (int(table.size()) == (1 << width) && width < 12) ++width;
    }
    EXPECT_EQ(out.size(), size_t(w) * size_t(h));
    std::vector<std::array<uint8_t, 3>> frame;
    for (uint8_t i : out) frame.push_back(palette.at(i));
    gif.frames.push_back(std::move(frame));
  }
  return gif;
}

TEST(PlotTest, GifFramesDecodeBackToTheirColours) {
  testing::TempDir dir;
  // Large, varied frames so that the LZW table fills and restarts at least once.
  std::vector<Image> frames;
  for (int f = 0; f < 3; ++f) {
    Image image(120, 90);
    for (int y = 0; y < 90; ++y)
      for (int x = 0; x < 120; ++x) {
        uint8_t* p = &image.rgb[(size_t(y) * 120 + size_t(x)) * 3];
        p[0] = uint8_t((x * 7 + f * 50) % 256);
        p[1] = uint8_t((y * 5 + x * x) % 256);
        p[2] = uint8_t(((x ^ y) * 3) % 256);
      }
    frames.push_back(std::move(image));
  }
  write_gif(frames, dir / "a.gif", 0.2);
  std::ifstream in(dir / "a.gif", std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), {});
  const DecodedGif gif = decode_gif(bytes);
  ASSERT_EQ(gif.frames.size(), 3u);
  EXPECT_EQ(gif.width, 120);
  EXPECT_EQ(gif.height, 90);
  EXPECT_EQ(gif.delay_cs, 20);
  int worst = 0;
  for (size_t f = 0; f < 3; ++f)
    for (size_t i = 0; i < gif.frames[f].size(); ++i)
      for (int c = 0; c < 3; ++c)
        worst = std::max(worst, std::abs(int(gif.frames[f][i][size_t(c)]) -
                                         int(frames[f].rgb[i * 3 + size_t(c)])));
  EXPECT_LE(worst, 26);  // half a step of the coarsest (6-level) palette axis: 255 / 5 / 2
  // Frames of different sizes are refused.
  frames[1] = Image(10, 10);
  EXPECT_THROW(write_gif(frames, dir / "b.gif"), std::invalid_argument);
  EXPECT_FALSE(std::filesystem::exists(dir / "b.gif"));
}

}  // namespace
}  // namespace pmp::plot
