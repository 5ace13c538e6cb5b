// Line charts (training curves) and grouped bar charts with error bars (success rates).
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "canvas.hpp"

namespace pmp::plot {

namespace {

using detail::Align;
using detail::kAxis;
using detail::kGrid;
using detail::kLabelScale;
using detail::kTickScale;
using detail::kTitleScale;

constexpr int kMargin = 10;
constexpr int kTitleBand = 28;
constexpr int kLabelBand = 22;
constexpr int kTickBand = 20;
constexpr int kShift = 4;  // sub-pixel bits for anti-aliased lines
constexpr double kSub = 1 << kShift;

/// A value axis: maps data values (log10 of them on a log axis) linearly onto pixels.
struct Axis {
  double lo = 0, hi = 1;  // in axis units (log10 of the value on a log axis)
  bool log = false;
  double unit(double v) const { return ((log ? std::log10(v) : v) - lo) / (hi - lo); }
};

/// Tick values of an axis (in data units) and their labels.
struct Ticks {
  std::vector<double> values;
  std::vector<std::string> labels;
};

Ticks make_ticks(const Axis& axis, int target) {
  Ticks t;
  if (axis.log) {
    for (double e = std::ceil(axis.lo); e <= axis.hi + 1e-9; e += 1)
      t.values.push_back(std::pow(10, e));
    if (t.values.size() >= 2 && t.values.size() < 4) {  // few decades: label 2x and 5x too
      std::vector<double> more;
      for (double e = std::floor(axis.lo); e <= axis.hi; e += 1)
        for (double m : {1.0, 2.0, 5.0}) {
          const double v = m * std::pow(10, e), u = std::log10(v);
          if (u >= axis.lo - 1e-9 && u <= axis.hi + 1e-9) more.push_back(v);
        }
      t.values = more;
    }
    if (t.values.size() >= 2) {
      for (double v : t.values) {
        char buf[32];
        std::snprintf(buf, sizeof buf, "%g", v);
        t.labels.push_back(buf);
      }
      return t;
    }
    t.values.clear();  // less than a decade: linear ticks in value space
    const double lo = std::pow(10, axis.lo), hi = std::pow(10, axis.hi);
    t.values = detail::nice_ticks(lo, hi, target);
    std::erase_if(t.values, [](double v) { return v <= 0; });
    const double step = t.values.size() >= 2 ? t.values[1] - t.values[0] : hi - lo;
    for (double v : t.values) t.labels.push_back(detail::format_tick(v, step));
    return t;
  }
  t.values = detail::nice_ticks(axis.lo, axis.hi, target);
  const double step = t.values.size() >= 2 ? t.values[1] - t.values[0] : axis.hi - axis.lo;
  for (double v : t.values) t.labels.push_back(detail::format_tick(v, step));
  return t;
}

int max_label_width(const Ticks& t) {
  int w = 0;
  for (const auto& l : t.labels) w = std::max(w, detail::text_size(l, kTickScale).width);
  return w;
}

/// Plot-area geometry shared by both chart kinds.
struct Frame {
  cv::Rect area;  // the plot area inside the axes
  int y_of(const Axis& a, double v) const {
    return area.y + int(std::lround((1 - a.unit(v)) * (area.height - 1)));
  }
};

/// Title, legend band, y axis with grid and labels; returns the plot area's top offset.
int draw_header(cv::Mat& canvas, const std::string& title, const std::vector<std::string>& legend,
                int left) {
  int top = kMargin;
  if (!title.empty()) {
    detail::put_text(canvas, title, canvas.cols / 2, top + kTitleBand / 2 - 2, kTitleScale,
                     Align::kCentre);
    top += kTitleBand;
  }
  const int used = detail::draw_legend(&canvas, legend, left, top, canvas.cols - left - kMargin);
  return top + (used ? used + 6 : 0);
}

void draw_y_axis(cv::Mat& canvas, const Frame& f, const Axis& axis, const Ticks& ticks,
                 const std::string& label) {
  for (size_t i = 0; i < ticks.values.size(); ++i) {
    const int y = f.y_of(axis, ticks.values[i]);
    if (y < f.area.y || y >= f.area.y + f.area.height) continue;
    cv::line(canvas, {f.area.x, y}, {f.area.x + f.area.width - 1, y}, kGrid, 1);
    cv::line(canvas, {f.area.x - 4, y}, {f.area.x, y}, kAxis, 1);
    detail::put_text(canvas, ticks.labels[i], f.area.x - 7, y, kTickScale, Align::kRight);
  }
  detail::put_text_vertical(canvas, label, kMargin + kLabelBand / 2, f.area.y + f.area.height / 2,
                            kLabelScale);
}

void draw_box(cv::Mat& canvas, const Frame& f) { cv::rectangle(canvas, f.area, kAxis, 1); }

/// The finite range of `values` folded into [lo, hi].
void extend(double v, double& lo, double& hi) {
  if (!std::isfinite(v)) return;
  lo = std::min(lo, v);
  hi = std::max(hi, v);
}

}  // namespace

Image render_line_chart(const LineChart& chart, int width, int height) {
  if (width < 200 || height < 150)
    throw std::invalid_argument("line chart '" + chart.title + "': size " + std::to_string(width) +
                                "x" + std::to_string(height) + " is below 200x150");
  double xlo = INFINITY, xhi = -INFINITY, ylo = INFINITY, yhi = -INFINITY;
  std::vector<std::string> legend;
  for (const Series& s : chart.series) {
    if (s.x.size() != s.y.size())
      throw std::invalid_argument("line chart '" + chart.title + "': series '" + s.label +
                                  "' has " + std::to_string(s.x.size()) + " x values but " +
                                  std::to_string(s.y.size()) + " y values");
    for (size_t i = 0; i < s.x.size(); ++i) {
      if (!std::isfinite(s.x[i]) || !std::isfinite(s.y[i])) continue;
      if (chart.log_y && s.y[i] <= 0) {
        char buf[160];
        std::snprintf(buf, sizeof buf, "y = %g at x = %g (point %zu)", s.y[i], s.x[i], i);
        throw std::invalid_argument("line chart '" + chart.title + "': series '" + s.label +
                                    "' has " + buf +
                                    ", which a logarithmic axis cannot show (values must be > 0)");
      }
      extend(s.x[i], xlo, xhi);
      extend(s.y[i], ylo, yhi);
    }
    legend.push_back(s.label);
  }
  Axis x, y;
  y.log = chart.log_y;
  if (xlo > xhi) {  // no finite point: empty axes
    xlo = 0, xhi = 1;
    ylo = y.log ? 1 : 0, yhi = y.log ? 10 : 1;
  }
  if (xhi == xlo) xlo -= 0.5, xhi += 0.5;
  if (y.log) ylo = std::log10(ylo), yhi = std::log10(yhi);
  if (yhi == ylo) {
    const double d = y.log ? 0.5 : (ylo != 0 ? std::abs(ylo) * 0.1 : 0.5);
    ylo -= d, yhi += d;
  }
  const double pad = (yhi - ylo) * 0.05;
  x.lo = xlo, x.hi = xhi, y.lo = ylo - pad, y.hi = yhi + pad;

  const Ticks yt = make_ticks(y, std::max(3, height / 70));
  const Ticks xt = make_ticks(x, std::max(3, width / 110));
  const int left = kMargin + (chart.y_label.empty() ? 0 : kLabelBand) + max_label_width(yt) + 10;
  const int bottom = kMargin + kTickBand + (chart.x_label.empty() ? 0 : kLabelBand);
  const int right = kMargin + max_label_width(xt) / 2 + 4;

  cv::Mat canvas(height, width, CV_8UC3, detail::kBackground);
  const int top = draw_header(canvas, chart.title, legend, left);
  Frame f{cv::Rect(left, top, width - left - right, height - top - bottom)};
  if (f.area.width < 20 || f.area.height < 20)
    throw std::invalid_argument("line chart '" + chart.title + "': " + std::to_string(width) + "x" +
                                std::to_string(height) +
                                " leaves no room for the plot area (too many series?)");
  draw_y_axis(canvas, f, y, yt, chart.y_label);
  for (size_t i = 0; i < xt.values.size(); ++i) {
    const int px = f.area.x + int(std::lround(x.unit(xt.values[i]) * (f.area.width - 1)));
    const int base = f.area.y + f.area.height;
    cv::line(canvas, {px, f.area.y}, {px, base - 1}, kGrid, 1);
    cv::line(canvas, {px, base}, {px, base + 4}, kAxis, 1);
    detail::put_text(canvas, xt.labels[i], px, base + kTickBand / 2 + 2, kTickScale,
                     Align::kCentre);
  }
  if (!chart.x_label.empty())
    detail::put_text(canvas, chart.x_label, f.area.x + f.area.width / 2,
                     height - kMargin - kLabelBand / 2, kLabelScale, Align::kCentre);

  // Series are drawn into the plot area's view, so OpenCV clips them to it.
  cv::Mat area = canvas(f.area);
  for (size_t s = 0; s < chart.series.size(); ++s) {
    const Series& series = chart.series[s];
    const cv::Scalar colour = detail::colour_of(s);
    auto point = [&](size_t i) {
      return cv::Point(int(std::lround(x.unit(series.x[i]) * (f.area.width - 1) * kSub)),
                       int(std::lround((1 - y.unit(series.y[i])) * (f.area.height - 1) * kSub)));
    };
    auto finite = [&](size_t i) {
      return i < series.x.size() && std::isfinite(series.x[i]) && std::isfinite(series.y[i]);
    };
    for (size_t i = 0; i < series.x.size(); ++i) {
      if (!finite(i)) continue;
      const bool prev = i > 0 && finite(i - 1), next = finite(i + 1);
      if (next) cv::line(area, point(i), point(i + 1), colour, 2, cv::LINE_AA, kShift);
      if (!prev && !next)
        cv::circle(area, point(i), 3 << kShift, colour, cv::FILLED, cv::LINE_AA, kShift);
    }
  }
  draw_box(canvas, f);
  return detail::to_image(canvas);
}

void write_line_chart(const LineChart& chart, const std::filesystem::path& png, int width,
                      int height) {
  write_png(render_line_chart(chart, width, height), png);
}

Image render_bar_chart(const BarChart& chart, int width, int height) {
  const size_t groups = chart.groups.size(), variants = chart.variants.size();
  if (chart.bars.size() != variants)
    throw std::invalid_argument("bar chart '" + chart.title +
                                "': " + std::to_string(chart.bars.size()) + " rows of bars for " +
                                std::to_string(variants) + " variants");
  double lo = 0, hi = 0;
  for (size_t v = 0; v < variants; ++v) {
    if (chart.bars[v].size() != groups)
      throw std::invalid_argument("bar chart '" + chart.title + "': variant '" + chart.variants[v] +
                                  "' has " + std::to_string(chart.bars[v].size()) + " bars for " +
                                  std::to_string(groups) + " groups");
    for (const Bar& b : chart.bars[v]) {
      extend(b.value, lo, hi);
      if (std::isfinite(b.value)) extend(b.lo, lo, hi), extend(b.hi, lo, hi);
    }
  }
  if (hi == lo) hi = lo + 1;
  if (!std::isfinite(chart.y_max)) hi += (hi - lo) * 0.1;  // room for value labels
  if (std::isfinite(chart.y_min)) lo = chart.y_min;
  if (std::isfinite(chart.y_max)) hi = chart.y_max;
  if (!(hi > lo)) throw std::invalid_argument("bar chart '" + chart.title + "': empty y range");
  Axis y{lo, hi, false};
  const Ticks yt = make_ticks(y, std::max(3, height / 70));
  const int left = kMargin + (chart.y_label.empty() ? 0 : kLabelBand) + max_label_width(yt) + 10;
  const int right = kMargin + 6;
  const int bottom = kMargin + kTickBand + 6;

  int label_w = 0;
  for (const auto& g : chart.groups)
    label_w = std::max(label_w, detail::text_size(g, kTickScale).width);
  int bar_w = 26;
  int group_w = std::max(int(variants) * bar_w + 20, std::min(label_w, 200) + 12);
  if (width <= 0) {
    width = left + int(std::max<size_t>(groups, 1)) * group_w + right;
    width = std::max(width, 420);
    width = std::max(width, left + detail::text_size(chart.title, kTitleScale).width + right);
  } else if (groups > 0) {
    group_w = (width - left - right) / int(groups);
    bar_w = std::clamp((group_w - 12) / std::max(1, int(variants)), 2, 26);
  }
  if (width < 200 || height < 150)
    throw std::invalid_argument("bar chart '" + chart.title + "': size " + std::to_string(width) +
                                "x" + std::to_string(height) + " is below 200x150");

  cv::Mat canvas(height, width, CV_8UC3, detail::kBackground);
  const int top = draw_header(canvas, chart.title, chart.variants, left);
  Frame f{cv::Rect(left, top, width - left - right, height - top - bottom)};
  if (f.area.width < 20 || f.area.height < 20)
    throw std::invalid_argument("bar chart '" + chart.title + "': " + std::to_string(width) + "x" +
                                std::to_string(height) + " leaves no room for the bars");
  draw_y_axis(canvas, f, y, yt, chart.y_label);
  if (groups > 0) group_w = f.area.width / int(groups);

  const int base = f.y_of(y, std::clamp(0.0, lo, hi));
  auto clamp_y = [&](double v) { return f.y_of(y, std::clamp(v, lo, hi)); };
  for (size_t g = 0; g < groups; ++g) {
    const int gx = f.area.x + int(g) * group_w;
    const int x0 = gx + (group_w - int(variants) * bar_w) / 2;
    detail::put_text_fit(canvas, chart.groups[g],
                         cv::Rect(gx, f.area.y + f.area.height + 2, group_w, kTickBand),
                         kTickScale);
    for (size_t v = 0; v < variants; ++v) {
      const Bar& b = chart.bars[v][g];
      const int bx = x0 + int(v) * bar_w;
      const int cx = bx + bar_w / 2;
      if (!std::isfinite(b.value)) {
        detail::put_text(canvas, "n/a", cx, base - 8, 0.33, Align::kCentre);
        continue;
      }
      const int top_y = clamp_y(b.value);
      cv::Rect rect(cv::Point(bx + 1, std::min(top_y, base)),
                    cv::Point(bx + bar_w - 1, std::max(top_y, base) + 1));
      cv::rectangle(canvas, rect, detail::colour_of(v), cv::FILLED);
      int label_y = top_y;
      if (std::isfinite(b.lo) && std::isfinite(b.hi)) {
        const int y_lo = clamp_y(b.lo), y_hi = clamp_y(b.hi);
        const int cap = std::max(2, bar_w / 4);
        cv::line(canvas, {cx, y_lo}, {cx, y_hi}, kAxis, 1);
        cv::line(canvas, {cx - cap, y_lo}, {cx + cap, y_lo}, kAxis, 1);
        cv::line(canvas, {cx - cap, y_hi}, {cx + cap, y_hi}, kAxis, 1);
        label_y = std::min(label_y, y_hi);
      }
      if (chart.value_labels && bar_w >= 14) {
        char buf[32];
        std::snprintf(buf, sizeof buf, std::abs(b.value) < 10 ? "%.2f" : "%.3g", b.value);
        detail::put_text(canvas, buf, cx, std::max(f.area.y + 6, label_y - 8), 0.33,
                         Align::kCentre);
      }
    }
  }
  cv::line(canvas, {f.area.x, base}, {f.area.x + f.area.width - 1, base}, kAxis, 1);
  draw_box(canvas, f);
  return detail::to_image(canvas);
}

void write_bar_chart(const BarChart& chart, const std::filesystem::path& png, int width,
                     int height) {
  write_png(render_bar_chart(chart, width, height), png);
}

}  // namespace pmp::plot
