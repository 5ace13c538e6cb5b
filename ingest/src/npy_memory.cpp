// .npy parsing from memory (npy_memory.hpp).
#include "npy_memory.hpp"

#include <algorithm>
#include <bit>
#include <cctype>
#include <cmath>
#include <cstring>
#include <limits>
#include <optional>
#include <string_view>

namespace pmp::ingest {

using formats::DType;

static_assert(std::endian::native == std::endian::little, "pmp assumes a little-endian host");

namespace {

constexpr uint8_t kMagic[6] = {0x93, 'N', 'U', 'M', 'P', 'Y'};

/// Reads the Python literal NumPy writes as the header: {'descr': str, 'fortran_order': bool,
/// 'shape': tuple of ints}, any key order, optional trailing comma.
class HeaderReader {
 public:
  explicit HeaderReader(std::string_view text) : t_(text) {}

  std::string read(NpyView& out) {
    bool descr = false, order = false, shape = false;
    space();
    if (!eat('{')) return "header is not a dict";
    for (;;) {
      space();
      if (eat('}')) break;
      std::string key;
      if (!quoted(key)) return "header key is not a string";
      space();
      if (!eat(':')) return "expected ':' after '" + key + "'";
      space();
      if (key == "descr" && !descr) {
        if (!quoted(out.descr)) return "'descr' is not a string (structured dtypes are refused)";
        descr = true;
      } else if (key == "fortran_order" && !order) {
        if (word("True")) {
          out.fortran_order = true;
        } else if (word("False")) {
          out.fortran_order = false;
        } else {
          return "'fortran_order' is neither True nor False";
        }
        order = true;
      } else if (key == "shape" && !shape) {
        if (!tuple(out.shape)) return "'shape' is not a tuple of non-negative integers";
        shape = true;
      } else {
        return "unexpected or repeated header key '" + key + "'";
      }
      space();
      if (eat(',')) continue;
      space();
      if (eat('}')) break;
      return "expected ',' or '}' in the header";
    }
    space();
    if (p_ != t_.size()) return "text after the header dict";
    if (!descr || !order || !shape) return "header lacks 'descr', 'fortran_order' or 'shape'";
    return {};
  }

 private:
  void space() {
    while (p_ < t_.size() && std::isspace(static_cast<unsigned char>(t_[p_]))) ++p_;
  }
  bool eat(char c) {
    if (p_ < t_.size() && t_[p_] == c) return ++p_, true;
    return false;
  }
  bool word(std::string_view w) {
    if (t_.substr(p_, w.size()) != w) return false;
    p_ += w.size();
    return true;
  }
  bool quoted(std::string& out) {
    if (p_ >= t_.size() || (t_[p_] != '\'' && t_[p_] != '"')) return false;
    const char q = t_[p_];
    const size_t end = t_.find(q, p_ + 1);
    if (end == std::string_view::npos) return false;
    out.assign(t_.substr(p_ + 1, end - p_ - 1));
    p_ = end + 1;
    return out.find('\\') == std::string::npos;
  }
  bool tuple(std::vector<int64_t>& out) {
    out.clear();
    if (!eat('(')) return false;
    for (;;) {
      space();
      if (eat(')')) return true;
      if (p_ >= t_.size() || !std::isdigit(static_cast<unsigned char>(t_[p_]))) return false;
      int64_t v = 0;
      while (p_ < t_.size() && std::isdigit(static_cast<unsigned char>(t_[p_]))) {
        if (v > (std::numeric_limits<int64_t>::max() - 9) / 10) return false;
        v = v * 10 + (t_[p_++] - '0');
      }
      if (p_ < t_.size() && t_[p_] == 'L') ++p_;  // Python 2 long literal
      out.push_back(v);
      space();
      if (eat(',')) continue;
      return out.size() != 1 && eat(')');  // "(5)" is not a tuple
    }
  }

  std::string_view t_;
  size_t p_ = 0;
};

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

/// Element i of the C-order little-endian buffer `p` of the view's kind, as int64 (integers)
/// or double (floats); `is_int` says which.
struct Scalar {
  bool is_int = true;
  int64_t i = 0;
  uint64_t u = 0;  ///< for uint64 values above int64's range
  bool big = false;
  double f = 0;
};

Scalar load(const uint8_t* p, char kind, int size) {
  Scalar s;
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
  auto corrupt = [&](const std::string& what) {
    return make_error(StatusCode::kCorrupt, origin + ": npy: " + what);
  };
  if (bytes.size() < 10 || std::memcmp(bytes.data(), kMagic, sizeof kMagic) != 0)
    return corrupt("no \\x93NUMPY magic (not an .npy array, or truncated)");
  const uint8_t major = bytes[6];
  size_t header_len = 0, header_at = 0;
  if (major == 1) {
    header_len = bytes[8] | (size_t{bytes[9]} << 8);
    header_at = 10;
  } else if (major == 2 || major == 3) {
    if (bytes.size() < 12) return corrupt("truncated header");
    header_len =
        bytes[8] | (size_t{bytes[9]} << 8) | (size_t{bytes[10]} << 16) | (size_t{bytes[11]} << 24);
    header_at = 12;
  } else {
    return corrupt("format version " + std::to_string(major) + " is not supported");
  }
  if (header_len > bytes.size() - header_at) return corrupt("header runs past the data");
  NpyView v;
  const std::string_view text(reinterpret_cast<const char*>(bytes.data() + header_at), header_len);
  if (auto why = HeaderReader(text).read(v); !why.empty()) return corrupt(why);

  return make_npy_view(std::move(v.descr), std::move(v.shape), v.fortran_order,
                       bytes.subspan(header_at + header_len), origin);
}

Result<NpyView> make_npy_view(std::string descr, std::vector<int64_t> shape, bool fortran_order,
                              std::span<const uint8_t> data, const std::string& origin) {
  auto corrupt = [&](const std::string& what) {
    return make_error(StatusCode::kCorrupt, origin + ": npy: " + what);
  };
  NpyView v;
  v.descr = std::move(descr);
  v.shape = std::move(shape);
  v.fortran_order = fortran_order;
  // descr: byte order, kind, size ("<f4", "|u1", "|b1", "|O").
  const std::string& d = v.descr;
  if (d.size() < 2 || std::string_view("<>|=").find(d[0]) == std::string_view::npos)
    return corrupt("dtype '" + d + "' is not supported");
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
    if (!ok) return corrupt("dtype '" + d + "' is not supported");
  } else {
    return corrupt("dtype '" + d + "' is not supported");
  }

  uint64_t elements = 1;
  for (int64_t n : v.shape) {
    if (n < 0) return corrupt("negative dimension in shape " + shape_text(v.shape, ShapeStyle::kPython));
    if (n != 0 && elements > std::numeric_limits<uint64_t>::max() / 8 / uint64_t(n))
      return corrupt("shape " + shape_text(v.shape, ShapeStyle::kPython) + " is too large");
    elements *= uint64_t(n);
  }
  v.elements = static_cast<int64_t>(elements);
  v.data = data;
  if (v.kind != 'O') {
    const uint64_t need = elements * uint64_t(v.itemsize);
    if (v.data.size() != need)
      return corrupt(v.describe() + " needs " + std::to_string(need) + " data bytes, found " +
                     std::to_string(v.data.size()) + (v.data.size() < need ? " (truncated)" : ""));
  }
  return v;
}

Status npy_convert(const NpyView& v, DType target, void* out, size_t out_bytes,
                   const std::string& origin) {
  const size_t tsize = formats::dtype_size(target);
  if (v.kind == 'O')
    return make_error(StatusCode::kUnsupported, origin + ": object arrays hold no numbers");
  if (out_bytes != uint64_t(v.elements) * tsize)
    return make_error(StatusCode::kInvalidArgument,
                      origin + ": output holds " + std::to_string(out_bytes) + " bytes, not " +
                          std::to_string(uint64_t(v.elements) * tsize));
  const bool float_src = v.kind == 'f', float_dst = formats::dtype_is_float(target);
  if (float_src != float_dst || target == DType::kFloat16)
    return make_error(StatusCode::kInvalidArgument, origin + ": " + kind_name(v.kind, v.itemsize) +
                                                        " cannot be stored as " +
                                                        std::string(formats::dtype_name(target)));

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
    const Scalar s = load(src + size_t(e) * isize, v.kind, v.itemsize);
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
                            " does not fit " + std::string(formats::dtype_name(target)));
    std::memcpy(o, &s.i, tsize);  // little-endian: the low bytes
  }
  return OkStatus();
}


}  // namespace pmp::ingest
