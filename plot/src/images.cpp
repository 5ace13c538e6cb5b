// Picture grids (rollout frames per camera view) and animated GIFs.
#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "canvas.hpp"
#include "pmp/core/file.hpp"

namespace pmp::plot {

namespace {

constexpr int kPad = 4;
constexpr int kBand = 20;

/// `image` scaled to `height` pixels, aspect kept; nearest neighbour so pixels stay visible.
cv::Mat scale_to_height(const Image& image, int height) {
  cv::Mat mat = detail::to_mat(image);
  if (image.height == height || image.height == 0) return mat;
  const int width = std::max(1, int(std::lround(double(image.width) * height / image.height)));
  cv::Mat out;
  cv::resize(mat, out, cv::Size(width, height), 0, 0,
             height > image.height ? cv::INTER_NEAREST : cv::INTER_AREA);
  return out;
}

}  // namespace

Image render_image_grid(const ImageGrid& grid) {
  if (grid.tile_height < 8 || grid.tile_height > 4096)
    throw std::invalid_argument("image grid '" + grid.title + "': tile height " +
                                std::to_string(grid.tile_height) + " outside [8, 4096]");
  const int th = grid.tile_height;
  std::vector<std::vector<cv::Mat>> tiles(grid.rows.size());
  std::vector<int> col_w;
  for (size_t r = 0; r < grid.rows.size(); ++r) {
    for (size_t c = 0; c < grid.rows[r].size(); ++c) {
      const Image& image = grid.rows[r][c];
      cv::Mat tile;
      try {
        tile = image.width > 0 && image.height > 0 ? scale_to_height(image, th) : cv::Mat();
      } catch (const std::invalid_argument& e) {
        throw std::invalid_argument("image grid '" + grid.title + "': row " + std::to_string(r) +
                                    " column " + std::to_string(c) + ": " + e.what());
      }
      if (col_w.size() <= c) col_w.resize(c + 1, th);
      if (!tile.empty()) col_w[c] = std::max(col_w[c], tile.cols);
      tiles[r].push_back(std::move(tile));
    }
  }
  for (size_t c = 0; c < grid.column_labels.size() && c < col_w.size(); ++c)
    col_w[c] = std::max(col_w[c], detail::text_size(grid.column_labels[c], 0.4).width + 6);

  int label_w = 0;
  for (const auto& l : grid.row_labels)
    label_w = std::max(label_w, std::min(240, detail::text_size(l, detail::kTickScale).width + 12));
  const int title_h = grid.title.empty() ? 0 : 28;
  const int header_h = grid.column_labels.empty() ? 0 : kBand;
  int width = label_w + kPad;
  for (int w : col_w) width += w + kPad;
  width = std::max(width, detail::text_size(grid.title, detail::kTitleScale).width + 2 * kPad);
  const int height = title_h + header_h + kPad + int(grid.rows.size()) * (th + kPad);

  cv::Mat canvas(std::max(height, 1), std::max(width, 1), CV_8UC3, detail::kBackground);
  if (!grid.title.empty())
    detail::put_text(canvas, grid.title, width / 2, title_h / 2, detail::kTitleScale,
                     detail::Align::kCentre);
  int x = label_w + kPad;
  for (size_t c = 0; c < col_w.size(); ++c) {
    if (c < grid.column_labels.size())
      detail::put_text_fit(canvas, grid.column_labels[c], cv::Rect(x, title_h, col_w[c], kBand),
                           0.4);
    x += col_w[c] + kPad;
  }
  int y = title_h + header_h + kPad;
  for (size_t r = 0; r < tiles.size(); ++r) {
    if (r < grid.row_labels.size())
      detail::put_text_fit(canvas, grid.row_labels[r], cv::Rect(0, y, label_w, th),
                           detail::kTickScale);
    x = label_w + kPad;
    for (size_t c = 0; c < tiles[r].size(); ++c) {
      const cv::Mat& tile = tiles[r][c];
      if (tile.empty()) {
        cv::rectangle(canvas, cv::Rect(x, y, col_w[c], th), cv::Scalar(200, 200, 200), cv::FILLED);
      } else {
        tile.copyTo(canvas(cv::Rect(x + (col_w[c] - tile.cols) / 2, y, tile.cols, tile.rows)));
      }
      x += col_w[c] + kPad;
    }
    y += th + kPad;
  }
  return detail::to_image(canvas);
}

void write_image_grid(const ImageGrid& grid, const std::filesystem::path& png) {
  write_png(render_image_grid(grid), png);
}

namespace {

// GIF (89a) encoding: a fixed 6x7x6 colour cube as the global palette and variable-width
// LZW codes (9 to 12 bits, as the format defines), packed LSB first into 255-byte sub-blocks.
constexpr int kLevelsR = 6, kLevelsG = 7, kLevelsB = 6;

uint8_t palette_index(const uint8_t* rgb) {
  const int r = (rgb[0] * (kLevelsR - 1) + 127) / 255;
  const int g = (rgb[1] * (kLevelsG - 1) + 127) / 255;
  const int b = (rgb[2] * (kLevelsB - 1) + 127) / 255;
  return static_cast<uint8_t>((r * kLevelsG + g) * kLevelsB + b);
}

class BitWriter {
 public:
  explicit BitWriter(std::vector<uint8_t>& out) : out_(out) {}
  void put(int code, int bits) {
    acc_ |= uint32_t(code) << nbits_;
    nbits_ += bits;
    while (nbits_ >= 8) {
      byte(uint8_t(acc_ & 0xff));
      acc_ >>= 8;
      nbits_ -= 8;
    }
  }
  void finish() {
    if (nbits_ > 0) byte(uint8_t(acc_ & 0xff));
    flush_block();
    out_.push_back(0);  // block terminator
  }

 private:
  void byte(uint8_t b) {
    block_.push_back(b);
    if (block_.size() == 255) flush_block();
  }
  void flush_block() {
    if (block_.empty()) return;
    out_.push_back(uint8_t(block_.size()));
    out_.insert(out_.end(), block_.begin(), block_.end());
    block_.clear();
  }
  std::vector<uint8_t>& out_;
  std::vector<uint8_t> block_;
  uint32_t acc_ = 0;
  int nbits_ = 0;
};

void lzw_encode(const std::vector<uint8_t>& indices, std::vector<uint8_t>& out) {
  constexpr int kMinBits = 8, kClear = 1 << kMinBits, kEnd = kClear + 1, kMaxCode = 4095;
  out.push_back(kMinBits);
  BitWriter bits(out);
  // next[code * 256 + byte]: the code of string(code) + byte, 0 if not in the table yet.
  std::vector<uint16_t> next(size_t(kMaxCode + 1) * 256, 0);
  int width = kMinBits + 1, last = kEnd;
  bits.put(kClear, width);
  int current = -1;
  for (uint8_t k : indices) {
    if (current < 0) {
      current = k;
      continue;
    }
    const size_t slot = size_t(current) * 256 + k;
    if (next[slot]) {
      current = next[slot];
      continue;
    }
    bits.put(current, width);
    next[slot] = uint16_t(++last);
    if (last >= (1 << width)) ++width;
    if (last == kMaxCode) {  // table full: start over
      bits.put(kClear, width);
      std::fill(next.begin(), next.end(), 0);
      width = kMinBits + 1;
      last = kEnd;
    }
    current = k;
  }
  if (current >= 0) bits.put(current, width);
  bits.put(kEnd, width);
  bits.finish();
}

void put16(std::vector<uint8_t>& out, int v) {
  out.push_back(uint8_t(v & 0xff));
  out.push_back(uint8_t((v >> 8) & 0xff));
}

}  // namespace

void write_gif(const std::vector<Image>& frames, const std::filesystem::path& gif, double delay_s) {
  if (frames.empty()) throw std::invalid_argument("cannot write " + gif.string() + ": no frames");
  const int w = frames[0].width, h = frames[0].height;
  if (w <= 0 || h <= 0 || w > 65535 || h > 65535)
    throw std::invalid_argument("cannot write " + gif.string() + ": frame size " +
                                std::to_string(w) + "x" + std::to_string(h));
  std::vector<uint8_t> out = {'G', 'I', 'F', '8', '9', 'a'};
  put16(out, w);
  put16(out, h);
  out.insert(out.end(), {0xF7, 0, 0});  // global table of 256 colours, 8 bits per primary
  for (int i = 0; i < 256; ++i) {
    const int r = i / (kLevelsG * kLevelsB), g = (i / kLevelsB) % kLevelsG, b = i % kLevelsB;
    const bool used = r < kLevelsR;
    out.push_back(used ? uint8_t(r * 255 / (kLevelsR - 1)) : 0);
    out.push_back(used ? uint8_t(g * 255 / (kLevelsG - 1)) : 0);
    out.push_back(used ? uint8_t(b * 255 / (kLevelsB - 1)) : 0);
  }
  // Loop forever (the NETSCAPE2.0 application extension).
  out.insert(out.end(), {0x21, 0xFF, 0x0B, 'N', 'E', 'T', 'S', 'C', 'A', 'P', 'E', '2', '.', '0',
                         0x03, 0x01, 0x00, 0x00, 0x00});
  const int delay = std::clamp(int(std::lround(delay_s * 100)), 1, 65535);
  std::vector<uint8_t> indices(size_t(w) * size_t(h));
  for (size_t f = 0; f < frames.size(); ++f) {
    const Image& frame = frames[f];
    if (frame.width != w || frame.height != h || frame.rgb.size() != indices.size() * 3)
      throw std::invalid_argument("cannot write " + gif.string() + ": frame " + std::to_string(f) +
                                  " is " + std::to_string(frame.width) + "x" +
                                  std::to_string(frame.height) + ", frame 0 is " +
                                  std::to_string(w) + "x" + std::to_string(h));
    for (size_t i = 0; i < indices.size(); ++i) indices[i] = palette_index(&frame.rgb[i * 3]);
    out.insert(out.end(), {0x21, 0xF9, 0x04, 0x00});  // graphic control: delay, no transparency
    put16(out, delay);
    out.insert(out.end(), {0x00, 0x00});
    out.push_back(0x2C);  // image descriptor: full frame, no local palette
    put16(out, 0);
    put16(out, 0);
    put16(out, w);
    put16(out, h);
    out.push_back(0);
    lzw_encode(indices, out);
  }
  out.push_back(0x3B);
  pmp::write_file_atomic_or_throw(
      gif, std::string_view(reinterpret_cast<const char*>(out.data()), out.size()));
}

}  // namespace pmp::plot
