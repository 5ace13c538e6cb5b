#include "pmp/core/text.hpp"

#include <cinttypes>
#include <cmath>
#include <cstdio>

namespace pmp {

std::string shape_text(std::span<const int64_t> shape, ShapeStyle style) {
  const bool python = style == ShapeStyle::kPython;
  std::string s = python ? "(" : "[";
  for (size_t i = 0; i < shape.size(); ++i)
    s += (i ? (python ? ", " : ",") : "") + std::to_string(shape[i]);
  if (python && shape.size() == 1) s += ",";
  return s + (python ? ")" : "]");
}

std::string human_bytes(uint64_t bytes) {
  const char* units[] = {"B", "KiB", "MiB", "GiB", "TiB"};
  double v = double(bytes);
  int u = 0;
  while (v >= 1024 && u < 4) {
    v /= 1024;
    ++u;
  }
  char buf[32];
  if (u == 0)
    std::snprintf(buf, sizeof buf, "%" PRIu64 " B", bytes);
  else
    std::snprintf(buf, sizeof buf, "%.1f %s", v, units[u]);
  return buf;
}

std::string number_text(double v, int significant) {
  if (std::isnan(v)) return "nan";
  if (v == 0) v = 0;  // no "-0"
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.*g", significant, v);
  return buf;
}

}  // namespace pmp
