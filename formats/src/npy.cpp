// NumPy .npy reading and writing (format 1.0 written; 1.0, 2.0 and 3.0 read).
// https://numpy.org/doc/stable/reference/generated/numpy.lib.format.html
#include "pmp/formats/npy.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <bit>
#include <cctype>
#include <cstring>
#include <limits>
#include <optional>
#include <string>
#include <string_view>

#include "file_io.hpp"
#include "pmp/core/text.hpp"

namespace pmp::formats {

namespace fs = std::filesystem;

// Data is copied to and from disk as it lies in memory, and .npy files pmp writes say '<'.
static_assert(std::endian::native == std::endian::little, "pmp assumes a little-endian host");

namespace {

constexpr char kMagic[6] = {'\x93', 'N', 'U', 'M', 'P', 'Y'};
constexpr size_t kAlignment = 64;            // data starts at a multiple of this
constexpr size_t kMaxHeaderBytes = 1 << 20;  // far above any real header; bounds a bad file

/// The NumPy type string of a dtype: byte order, kind, size.
std::string_view npy_descr(DType dtype) {
  switch (dtype) {
    case DType::kUInt8:
      return "|u1";
    case DType::kUInt16:
      return "<u2";
    case DType::kInt16:
      return "<i2";
    case DType::kInt32:
      return "<i4";
    case DType::kInt64:
      return "<i8";
    case DType::kFloat16:
      return "<f2";
    case DType::kFloat32:
      return "<f4";
    case DType::kFloat64:
      return "<f8";
  }
  return "?";
}


/// The parsed header dictionary.
struct Header {
  std::string descr;
  bool fortran_order = false;
  std::vector<int64_t> shape;
};

/// Parses the restricted Python literal NumPy writes as the header: a dict with the keys
/// 'descr' (string), 'fortran_order' (bool) and 'shape' (tuple of ints), nothing else.
class HeaderParser {
 public:
  explicit HeaderParser(std::string_view text) : text_(text) {}

  /// Empty on success, else what is wrong.
  std::string parse(Header& out) {
    bool has_descr = false, has_order = false, has_shape = false;
    skip_space();
    if (!eat('{')) return "header is not a dict";
    for (;;) {
      skip_space();
      if (eat('}')) break;
      auto key = string_literal();
      if (!key) return "header dict key is not a string";
      skip_space();
      if (!eat(':')) return "expected ':' after '" + *key + "'";
      skip_space();
      if (*key == "descr") {
        auto v = string_literal();
        if (!v || has_descr) return "bad or repeated 'descr'";
        out.descr = *v;
        has_descr = true;
      } else if (*key == "fortran_order") {
        if (has_order) return "repeated 'fortran_order'";
        if (word("True")) {
          out.fortran_order = true;
        } else if (word("False")) {
          out.fortran_order = false;
        } else {
          return "'fortran_order' is not True or False";
        }
        has_order = true;
      } else if (*key == "shape") {
        if (has_shape || !tuple(out.shape)) return "bad or repeated 'shape'";
        has_shape = true;
      } else {
        return "unexpected header key '" + *key + "'";
      }
      skip_space();
      if (eat(',')) continue;
      skip_space();
      if (eat('}')) break;
      return "expected ',' or '}' in header dict";
    }
    skip_space();
    if (pos_ != text_.size()) return "text after the header dict";
    if (!has_descr || !has_order || !has_shape)
      return "header lacks one of 'descr', 'fortran_order', 'shape'";
    return {};
  }

 private:
  void skip_space() {
    while (pos_ < text_.size() && std::isspace(static_cast<unsigned char>(text_[pos_]))) ++pos_;
  }
  bool eat(char c) {
    if (pos_ < text_.size() && text_[pos_] == c) {
      ++pos_;
      return true;
    }
    return false;
  }
  bool word(std::string_view w) {
    if (text_.substr(pos_, w.size()) != w) return false;
    pos_ += w.size();
    return true;
  }
  /// 'text' or "text"; escapes do not occur in valid headers, so none are accepted.
  std::optional<std::string> string_literal() {
    if (pos_ >= text_.size() || (text_[pos_] != '\'' && text_[pos_] != '"')) return std::nullopt;
    const char quote = text_[pos_++];
    const size_t end = text_.find(quote, pos_);
    if (end == std::string_view::npos) return std::nullopt;
    std::string s(text_.substr(pos_, end - pos_));
    if (s.find('\\') != std::string::npos) return std::nullopt;
    pos_ = end + 1;
    return s;
  }
  /// (), (N,), (A, B, ...) with an optional trailing comma; non-negative integers only.
  bool tuple(std::vector<int64_t>& out) {
    out.clear();
    if (!eat('(')) return false;
    for (;;) {
      skip_space();
      if (eat(')')) return true;
      if (pos_ >= text_.size() || !std::isdigit(static_cast<unsigned char>(text_[pos_])))
        return false;
      int64_t v = 0;
      while (pos_ < text_.size() && std::isdigit(static_cast<unsigned char>(text_[pos_]))) {
        if (v > (std::numeric_limits<int64_t>::max() - 9) / 10) return false;
        v = v * 10 + (text_[pos_++] - '0');
      }
      if (pos_ < text_.size() && text_[pos_] == 'L') ++pos_;  // Python 2 long literals
      out.push_back(v);
      skip_space();
      if (eat(',')) continue;
      // "(5)" is the integer 5 in Python, not a tuple: one element needs its comma.
      return out.size() != 1 && eat(')');
    }
  }

  std::string_view text_;
  size_t pos_ = 0;
};

/// The pmp dtype of a NumPy type string, or nullopt.
std::optional<DType> dtype_of_descr(std::string_view descr) {
  for (DType d : {DType::kUInt8, DType::kUInt16, DType::kInt16, DType::kInt32, DType::kInt64,
                  DType::kFloat16, DType::kFloat32, DType::kFloat64}) {
    const std::string_view want = npy_descr(d);
    if (descr == want) return d;
    // Byte order does not apply to one-byte types; NumPy may say '<', '=' or '|'.
    if (want[0] == '|' && descr.size() == 3 && (descr[0] == '<' || descr[0] == '=') &&
        descr.substr(1) == want.substr(1))
      return d;
  }
  return std::nullopt;
}

}  // namespace

Status write_npy(const fs::path& path, const Array& array) {
  const std::string where = "npy file " + path.string();
  int64_t elements = 1;
  for (int64_t d : array.shape) {
    if (d < 0) return make_error(StatusCode::kInvalidArgument, where + ": negative dimension");
    elements *= d;
  }
  if (uint64_t(elements) * dtype_size(array.dtype) != array.bytes.size())
    return make_error(StatusCode::kInvalidArgument,
                      where + ": " + std::to_string(array.bytes.size()) + " bytes do not hold " +
                          std::string(dtype_name(array.dtype)) + " " + shape_text(array.shape, ShapeStyle::kPython));

  std::string header = "{'descr': '" + std::string(npy_descr(array.dtype)) +
                       "', 'fortran_order': False, 'shape': " + shape_text(array.shape, ShapeStyle::kPython) + ", }";
  // Preamble (magic, version, length) + header + '\n' ends on the alignment boundary.
  const size_t preamble = sizeof kMagic + 2 + 2;
  const size_t total = (preamble + header.size() + 1 + kAlignment - 1) / kAlignment * kAlignment;
  header.append(total - preamble - header.size() - 1, ' ');
  header.push_back('\n');
  if (header.size() > std::numeric_limits<uint16_t>::max())
    return make_error(StatusCode::kInvalidArgument, where + ": shape too long for npy 1.0");
  std::string head(kMagic, sizeof kMagic);
  head.push_back('\x01');
  head.push_back('\x00');
  head.push_back(static_cast<char>(header.size() & 0xff));
  head.push_back(static_cast<char>(header.size() >> 8));
  head += header;

  // Temporary file beside the target, renamed over it, so no reader sees half a file. Written
  // here rather than with write_file_atomic to avoid copying the data into one string.
  const fs::path target = fs::absolute(path);
  const fs::path tmp =
      target.parent_path() / ("." + target.filename().string() + ".tmp-" + pmp::random_hex(8));
  {
    pmp::Fd fd(::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644));
    if (!fd) return pmp::errno_error("cannot create", tmp);
    Status s = pmp::write_all(fd.get(), head.data(), head.size(), tmp);
    if (s.ok()) s = pmp::write_all(fd.get(), array.bytes.data(), array.bytes.size(), tmp);
    if (s.ok() && ::fsync(fd.get()) != 0) s = pmp::errno_error("cannot fsync", tmp);
    if (!s.ok()) {
      ::unlink(tmp.c_str());
      return s;
    }
  }
  if (::rename(tmp.c_str(), target.c_str()) != 0) {
    Status s = pmp::errno_error("cannot rename to " + path.string() + " from", tmp);
    ::unlink(tmp.c_str());
    return s;
  }
  return pmp::fsync_path(target.parent_path());
}

Result<Array> read_npy(const fs::path& path) {
  const std::string where = "npy file " + path.string();
  auto corrupt = [&](const std::string& why) {
    return make_error(StatusCode::kCorrupt, where + ": " + why);
  };
  pmp::Fd fd(::open(path.c_str(), O_RDONLY | O_CLOEXEC));
  if (!fd) return pmp::errno_error("cannot open", path);
  struct stat st {};
  if (::fstat(fd.get(), &st) != 0) return pmp::errno_error("cannot stat", path);
  if (!S_ISREG(st.st_mode)) return make_error(StatusCode::kInvalidArgument, where + ": not a file");
  const auto file_size = static_cast<uint64_t>(st.st_size);

  unsigned char pre[12] = {};
  if (file_size < 10) return corrupt("too short for an npy header");
  PMP_RETURN_IF_ERROR(pmp::pread_exact(fd.get(), pre, 10, 0, where));
  if (std::memcmp(pre, kMagic, sizeof kMagic) != 0) return corrupt("no \\x93NUMPY magic");
  const int major = pre[6];
  uint64_t header_bytes = 0, header_offset = 0;
  if (major == 1) {
    header_bytes = pre[8] | (uint64_t(pre[9]) << 8);
    header_offset = 10;
  } else if (major == 2 || major == 3) {  // same layout with a 4-byte header length
    if (file_size < 12) return corrupt("too short for an npy header");
    PMP_RETURN_IF_ERROR(pmp::pread_exact(fd.get(), pre, 12, 0, where));
    header_bytes =
        pre[8] | (uint64_t(pre[9]) << 8) | (uint64_t(pre[10]) << 16) | (uint64_t(pre[11]) << 24);
    header_offset = 12;
  } else {
    return make_error(StatusCode::kUnsupported, where + ": npy format version " +
                                                    std::to_string(major) + "." +
                                                    std::to_string(pre[7]) + " is not supported");
  }
  if (header_bytes > kMaxHeaderBytes || header_offset + header_bytes > file_size)
    return corrupt("header of " + std::to_string(header_bytes) + " bytes does not fit the " +
                   std::to_string(file_size) + "-byte file");
  std::string text(header_bytes, '\0');
  PMP_RETURN_IF_ERROR(
      pmp::pread_exact(fd.get(), text.data(), header_bytes, header_offset, where));
  if (text.empty() || text.back() != '\n') return corrupt("header does not end with a newline");

  Header h;
  if (auto why = HeaderParser(text).parse(h); !why.empty()) return corrupt(why);
  const auto dtype = dtype_of_descr(h.descr);
  if (!dtype)
    return make_error(
        StatusCode::kUnsupported,
        where + ": dtype '" + h.descr + "' is not one pmp reads (|u1 <u2 <i2 <i4 <i8 <f2 <f4 <f8)");
  // Fortran order changes the element order only when two or more axes are longer than 1.
  int long_axes = 0;
  for (int64_t d : h.shape) long_axes += d > 1;
  if (h.fortran_order && long_axes > 1)
    return make_error(StatusCode::kUnsupported, where + ": Fortran-order arrays are not read");

  const uint64_t limit = std::numeric_limits<uint64_t>::max() / 8;
  uint64_t elements = 1;
  for (int64_t d : h.shape) {
    if (d != 0 && elements > limit / uint64_t(d)) return corrupt("shape overflows");
    elements *= uint64_t(d);
  }
  const uint64_t data_bytes = elements * dtype_size(*dtype);
  const uint64_t data_offset = header_offset + header_bytes;
  if (file_size - data_offset < data_bytes)
    return corrupt("truncated: shape " + shape_text(h.shape, ShapeStyle::kPython) + " needs " +
                   std::to_string(data_bytes) + " data bytes, the file holds " +
                   std::to_string(file_size - data_offset));
  if (file_size - data_offset > data_bytes)
    return corrupt(std::to_string(file_size - data_offset - data_bytes) + " bytes after the data");

  Array a;
  a.dtype = *dtype;
  a.shape = std::move(h.shape);
  a.bytes.resize(static_cast<size_t>(data_bytes));
  PMP_RETURN_IF_ERROR(
      pmp::pread_exact(fd.get(), a.bytes.data(), data_bytes, data_offset, where));
  return a;
}

}  // namespace pmp::formats
