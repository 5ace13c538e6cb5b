// Text for messages and tables: shapes, byte sizes and numbers written one way everywhere.
#pragma once

#include <cstdint>
#include <span>
#include <string>

namespace pmp {

enum class ShapeStyle {
  kBrackets,  ///< "[2,3]": pmp's messages and tables
  kPython,    ///< "(2, 3)", "(5,)", "()": a Python tuple as NumPy writes it (.npy headers)
};

/// A tensor or array shape as text, e.g. shape_text({2, 3}) == "[2,3]".
std::string shape_text(std::span<const int64_t> shape, ShapeStyle style = ShapeStyle::kBrackets);

/// A byte count for people: "512 B", "1.5 KiB", "3.2 GiB" (binary units, one decimal).
std::string human_bytes(uint64_t bytes);

/// `v` with `significant` significant digits ("%.*g"); "nan" for NaN and no "-0".
std::string number_text(double v, int significant);

}  // namespace pmp
