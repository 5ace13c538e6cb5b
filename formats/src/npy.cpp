// NumPy .npy reading and writing (format 1.0 written; 1.0, 2.0 and 3.0 read), from files and
// from memory, through one header parser.
// https://numpy.org/doc/stable/reference/generated/numpy.lib.format.html
#include "pmp/formats/npy.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <bit>
#include <cctype>
#include <cmath>
#include <cstring>
#include <limits>
#include <optional>
#include <span>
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

/// Parses the restricted Python literal NumPy writes as the header into `out`'s descr,
/// fortran_order and shape: a dict with the keys 'descr' (string), 'fortran_order' (bool) and
/// 'shape' (tuple of ints) in any order, an optional trailing comma, nothing else.
class HeaderParser {
 public:
  explicit HeaderParser(std::string_view text) : text_(text) {}

  /// Empty on success, else what is wrong.
  std::string parse(NpyView& out) {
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
      if (*key == "descr" && !has_descr) {
        auto v = string_literal();
        if (!v) return "'descr' is not a string (structured dtypes are refused)";
        out.descr = *v;
        has_descr = true;
      } else if (*key == "fortran_order" && !has_order) {
        if (word("True")) {
          out.fortran_order = true;
        } else if (word("False")) {
          out.fortran_order = false;
        } else {
          return "'fortran_order' is not True or False";
        }
        has_order = true;
      } else if (*key == "shape" && !has_shape) {
        if (!tuple(out.shape)) return "'shape' is not a tuple of non-negative integers";
        has_shape = true;
      } else {
        return "unexpected or repeated header key '" + *key + "'";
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

/// Where an .npy file's header dict lies.
struct NpyPreamble {
  uint64_t header_offset = 0;  ///< bytes before the dict (magic, version, length)
  uint64_t header_bytes = 0;   ///< the dict with its padding and newline
};

/// Reads magic, version and header length from `first`, the first min(12, file_size) bytes of
/// an .npy file of `file_size` bytes. The error message says what is wrong, without origin.
Result<NpyPreamble> read_preamble(std::span<const uint8_t> first, uint64_t file_size) {
  auto corrupt = [](const std::string& why) { return make_error(StatusCode::kCorrupt, why); };
  if (first.size() < 10) return corrupt("too short for an npy header");
  if (std::memcmp(first.data(), kMagic, sizeof kMagic) != 0) return corrupt("no \\x93NUMPY magic");
  const int major = first[6];
  NpyPreamble p;
  if (major == 1) {
    p.header_bytes = first[8] | (uint64_t(first[9]) << 8);
    p.header_offset = 10;
  } else if (major == 2 || major == 3) {  // same layout with a 4-byte header length
    if (first.size() < 12) return corrupt("too short for an npy header");
    p.header_bytes = first[8] | (uint64_t(first[9]) << 8) | (uint64_t(first[10]) << 16) |
                     (uint64_t(first[11]) << 24);
    p.header_offset = 12;
  } else {
    return make_error(StatusCode::kUnsupported, "format version " + std::to_string(major) + "." +
                                                    std::to_string(first[7]) + " is not supported");
  }
  if (p.header_bytes > kMaxHeaderBytes || p.header_offset + p.header_bytes > file_size)
    return corrupt("header of " + std::to_string(p.header_bytes) + " bytes does not fit the " +
                   std::to_string(file_size) + "-byte file");
  return p;
}

/// Parses the header dict `text` (as the file holds it, ending in a newline) into `out`.
Status parse_header_text(std::string_view text, NpyView& out) {
  if (text.empty() || text.back() != '\n')
    return make_error(StatusCode::kCorrupt, "header does not end with a newline");
  if (auto why = HeaderParser(text).parse(out); !why.empty())
    return make_error(StatusCode::kCorrupt, why);
  return OkStatus();
}

std::string kind_name(char kind, int itemsize) {
  switch (kind) {
    case 'b':
      return "bool";
    case 'u':
      return "uint" + std::to_string(8 * itemsize);
    case 'i':
      return "int" + std::to_string(8 * itemsize);
    case 'f':
      return "float" + std::to_string(8 * itemsize);
    case 'O':
      return "object";
  }
  return "?";
}

/// Fills kind, itemsize, big_endian and elements of `v` from its descr and shape. The error
/// message says what is wrong, without origin: kUnsupported for a dtype pmp does not take,
/// kCorrupt for a bad shape.
Status check_descr_and_shape(NpyView& v) {
  // descr: byte order, kind, size ("<f4", "|u1", "|b1", "|O").
  const std::string& d = v.descr;
  const Status unsupported =
      make_error(StatusCode::kUnsupported, "dtype '" + d + "' is not supported");
  if (d.size() < 2 || std::string_view("<>|=").find(d[0]) == std::string_view::npos)
    return unsupported;
  v.big_endian = d[0] == '>';
  v.kind = d[1];
  if (v.kind == 'O' && (d.size() == 2 || d.substr(2) == "8")) {
    v.itemsize = 8;
  } else if (d.size() == 3 && std::isdigit(static_cast<unsigned char>(d[2]))) {
    v.itemsize = d[2] - '0';
    const bool ok = (v.kind == 'b' && v.itemsize == 1) ||
                    ((v.kind == 'u' || v.kind == 'i') &&
                     (v.itemsize == 1 || v.itemsize == 2 || v.itemsize == 4 || v.itemsize == 8)) ||
                    (v.kind == 'f' && (v.itemsize == 2 || v.itemsize == 4 || v.itemsize == 8));
    if (!ok) return unsupported;
  } else {
    return unsupported;
  }

  uint64_t elements = 1;
  for (int64_t n : v.shape) {
    if (n < 0)
      return make_error(StatusCode::kCorrupt,
                        "negative dimension in shape " + shape_text(v.shape, ShapeStyle::kPython));
    // Bounded so that elements * itemsize cannot overflow either.
    if (n != 0 && elements > std::numeric_limits<uint64_t>::max() / 8 / uint64_t(n))
      return make_error(StatusCode::kCorrupt,
                        "shape " + shape_text(v.shape, ShapeStyle::kPython) + " is too large");
    elements *= uint64_t(n);
  }
  v.elements = static_cast<int64_t>(elements);
  return OkStatus();
}

/// `s` with `prefix` before its message.
Status prefixed(const Status& s, const std::string& prefix) {
  return make_error(s.code, prefix + s.message);
}

/// Element i of the C-order little-endian buffer `p` of the view's kind, as int64 (integers)
/// or double (floats); `is_int` says which.
struct NpyScalar {
  bool is_int = true;
  int64_t i = 0;
  uint64_t u = 0;  ///< for uint64 values above int64's range
  bool big = false;
  double f = 0;
};

NpyScalar load_scalar(const uint8_t* p, char kind, int size) {
  NpyScalar s;
  if (kind == 'f') {
    s.is_int = false;
    if (size == 4) {
      float v;
      std::memcpy(&v, p, 4);
      s.f = v;
    } else if (size == 8) {
      std::memcpy(&s.f, p, 8);
    } else {  // binary16
      uint16_t h;
      std::memcpy(&h, p, 2);
      const int e = (h >> 10) & 0x1f, m = h & 0x3ff;
      const double sign = (h & 0x8000) ? -1 : 1;
      s.f = e == 0    ? sign * std::ldexp(m, -24)
            : e == 31 ? (m ? std::nan("") : sign * INFINITY)
                      : sign * std::ldexp(m + 1024, e - 25);
    }
    return s;
  }
  uint64_t raw = 0;
  std::memcpy(&raw, p, static_cast<size_t>(size));
  if (kind == 'i' && size < 8 && (raw >> (8 * size - 1)) & 1) raw |= ~uint64_t{0} << (8 * size);
  if (kind == 'u' && size == 8 && raw > uint64_t(std::numeric_limits<int64_t>::max())) {
    s.big = true;
    s.u = raw;
  }
  s.i = static_cast<int64_t>(raw);
  return s;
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
                          std::string(dtype_name(array.dtype)) + " " +
                          shape_text(array.shape, ShapeStyle::kPython));

  std::string header =
      "{'descr': '" + std::string(npy_descr(array.dtype)) +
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

  // The header is read on its own, so that the data is read once, straight into the Array.
  uint8_t first[12] = {};
  const size_t first_bytes = static_cast<size_t>(std::min<uint64_t>(file_size, sizeof first));
  PMP_RETURN_IF_ERROR(pmp::pread_exact(fd.get(), first, first_bytes, 0, where));
  auto pre = read_preamble(std::span<const uint8_t>(first, first_bytes), file_size);
  if (!pre.ok()) return prefixed(pre.status(), where + ": ");
  std::string text(pre->header_bytes, '\0');
  PMP_RETURN_IF_ERROR(
      pmp::pread_exact(fd.get(), text.data(), pre->header_bytes, pre->header_offset, where));
  NpyView h;
  if (Status s = parse_header_text(text, h); !s.ok()) return prefixed(s, where + ": ");

  // The parser takes more than pmp stores; read_npy takes the dtypes it stores as they lie.
  const Status checked = check_descr_and_shape(h);
  const std::optional<DType> dtype = checked.ok() ? npy_native_dtype(h) : std::nullopt;
  if (checked.code == StatusCode::kUnsupported ||
      (checked.ok() && (!dtype || h.kind == 'b' || (h.big_endian && h.itemsize > 1))))
    return make_error(
        StatusCode::kUnsupported,
        where + ": dtype '" + h.descr + "' is not one pmp reads (|u1 <u2 <i2 <i4 <i8 <f2 <f4 <f8)");
  if (!checked.ok()) return prefixed(checked, where + ": ");
  // Fortran order changes the element order only when two or more axes are longer than 1.
  int long_axes = 0;
  for (int64_t d : h.shape) long_axes += d > 1;
  if (h.fortran_order && long_axes > 1)
    return make_error(StatusCode::kUnsupported, where + ": Fortran-order arrays are not read");

  const uint64_t data_bytes = uint64_t(h.elements) * uint64_t(h.itemsize);
  const uint64_t data_offset = pre->header_offset + pre->header_bytes;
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
  PMP_RETURN_IF_ERROR(pmp::pread_exact(fd.get(), a.bytes.data(), data_bytes, data_offset, where));
  return a;
}

// --- From memory ------------------------------------------------------------------------------

std::string NpyView::describe() const {
  return kind_name(kind, itemsize) + " " + shape_text(shape, ShapeStyle::kPython) +
         (fortran_order ? " (Fortran order)" : "");
}

std::optional<DType> npy_native_dtype(const NpyView& v) {
  switch (v.kind) {
    case 'b':
    case 'u':
      if (v.itemsize == 1) return DType::kUInt8;
      if (v.itemsize == 2) return DType::kUInt16;
      return std::nullopt;
    case 'i':
      if (v.itemsize == 2) return DType::kInt16;
      if (v.itemsize == 4) return DType::kInt32;
      if (v.itemsize == 8) return DType::kInt64;
      return std::nullopt;
    case 'f':
      if (v.itemsize == 2) return DType::kFloat16;
      if (v.itemsize == 4) return DType::kFloat32;
      if (v.itemsize == 8) return DType::kFloat64;
  }
  return std::nullopt;
}

Result<NpyView> parse_npy(std::span<const uint8_t> bytes, const std::string& origin) {
  const std::string prefix = origin + ": npy: ";
  auto pre = read_preamble(bytes.first(std::min<size_t>(bytes.size(), 12)), bytes.size());
  if (!pre.ok()) return prefixed(pre.status(), prefix);
  NpyView v;
  const std::string_view text(reinterpret_cast<const char*>(bytes.data() + pre->header_offset),
                              static_cast<size_t>(pre->header_bytes));
  if (Status s = parse_header_text(text, v); !s.ok()) return prefixed(s, prefix);
  return make_npy_view(std::move(v.descr), std::move(v.shape), v.fortran_order,
                       bytes.subspan(static_cast<size_t>(pre->header_offset + pre->header_bytes)),
                       origin);
}

Result<NpyView> make_npy_view(std::string descr, std::vector<int64_t> shape, bool fortran_order,
                              std::span<const uint8_t> data, const std::string& origin) {
  NpyView v;
  v.descr = std::move(descr);
  v.shape = std::move(shape);
  v.fortran_order = fortran_order;
  if (Status s = check_descr_and_shape(v); !s.ok()) return prefixed(s, origin + ": npy: ");
  v.data = data;
  if (v.kind != 'O') {
    const uint64_t need = uint64_t(v.elements) * uint64_t(v.itemsize);
    if (v.data.size() != need)
      return make_error(StatusCode::kCorrupt, origin + ": npy: " + v.describe() + " needs " +
                                                  std::to_string(need) + " data bytes, found " +
                                                  std::to_string(v.data.size()) +
                                                  (v.data.size() < need ? " (truncated)" : ""));
  }
  return v;
}

Status npy_convert(const NpyView& v, DType target, void* out, size_t out_bytes,
                   const std::string& origin) {
  const size_t tsize = dtype_size(target);
  if (v.kind == 'O')
    return make_error(StatusCode::kUnsupported, origin + ": object arrays hold no numbers");
  if (out_bytes != uint64_t(v.elements) * tsize)
    return make_error(StatusCode::kInvalidArgument,
                      origin + ": output holds " + std::to_string(out_bytes) + " bytes, not " +
                          std::to_string(uint64_t(v.elements) * tsize));
  const bool float_src = v.kind == 'f', float_dst = dtype_is_float(target);
  if (float_src != float_dst || target == DType::kFloat16)
    return make_error(StatusCode::kInvalidArgument, origin + ": " + kind_name(v.kind, v.itemsize) +
                                                        " cannot be stored as " +
                                                        std::string(dtype_name(target)));

  // 1. C order, native byte order, in the source dtype. The common case (C order,
  // little-endian) reads the caller's buffer in place.
  const size_t isize = static_cast<size_t>(v.itemsize);
  std::vector<uint8_t> scratch;
  const uint8_t* src = v.data.data();
  if (v.fortran_order || (v.big_endian && isize > 1)) {
    scratch.resize(v.data.size());
    const size_t rank = v.shape.size();
    if (v.fortran_order && rank > 1 && v.elements > 0) {
      // Walk C order with an odometer; the Fortran offset of index (i0..in) is
      // i0 + d0 (i1 + d1 (i2 + ...)).
      std::vector<uint64_t> stride(rank, 1), index(rank, 0);
      for (size_t k = 1; k < rank; ++k) stride[k] = stride[k - 1] * uint64_t(v.shape[k - 1]);
      uint64_t f = 0;
      for (int64_t c = 0; c < v.elements; ++c) {
        std::memcpy(scratch.data() + size_t(c) * isize, src + f * isize, isize);
        for (size_t k = rank; k-- > 0;) {  // increment the last axis first
          f += stride[k];
          if (++index[k] < uint64_t(v.shape[k])) break;
          f -= stride[k] * index[k];
          index[k] = 0;
        }
      }
    } else {
      std::memcpy(scratch.data(), src, v.data.size());
    }
    if (v.big_endian && isize > 1)
      for (size_t e = 0; e < scratch.size(); e += isize)
        std::reverse(scratch.begin() + e, scratch.begin() + e + isize);
    src = scratch.data();
  }

  // 2. To the target dtype.
  const auto same = npy_native_dtype(v);
  if (same && *same == target && v.kind != 'b') {
    std::memcpy(out, src, out_bytes);
    return OkStatus();
  }
  auto* dst = static_cast<uint8_t*>(out);
  for (int64_t e = 0; e < v.elements; ++e) {
    const NpyScalar s = load_scalar(src + size_t(e) * isize, v.kind, v.itemsize);
    uint8_t* o = dst + size_t(e) * tsize;
    if (!s.is_int) {
      if (target == DType::kFloat32) {
        const float f = static_cast<float>(s.f);  // round to nearest (IEEE default)
        std::memcpy(o, &f, 4);
      } else {
        std::memcpy(o, &s.f, 8);
      }
      continue;
    }
    int64_t lo = 0;
    uint64_t hi = 0;
    switch (target) {
      case DType::kUInt8:
        hi = 0xFF;
        break;
      case DType::kUInt16:
        hi = 0xFFFF;
        break;
      case DType::kInt16:
        lo = -32768, hi = 32767;
        break;
      case DType::kInt32:
        lo = std::numeric_limits<int32_t>::min(), hi = std::numeric_limits<int32_t>::max();
        break;
      default:
        lo = std::numeric_limits<int64_t>::min(), hi = std::numeric_limits<int64_t>::max();
    }
    if (s.big || s.i < lo || (s.i > 0 && uint64_t(s.i) > hi))
      return make_error(StatusCode::kInvalidArgument,
                        origin + ": value " + (s.big ? std::to_string(s.u) : std::to_string(s.i)) +
                            " does not fit " + std::string(dtype_name(target)));
    std::memcpy(o, &s.i, tsize);  // little-endian: the low bytes
  }
  return OkStatus();
}

}  // namespace pmp::formats
