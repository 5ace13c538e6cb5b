// NumPy .npy arrays: files pmp writes and reads (write_npy, read_npy), and arrays parsed from
// memory (members of an .npz archive, small files, pickled arrays) with the cases read_npy does
// not take: Fortran order, big-endian data, bool, object arrays (whose data is a pickle) and
// conversion to the dtype pmp stores. One header parser serves both.
// https://numpy.org/doc/stable/reference/generated/numpy.lib.format.html
#pragma once

#include <cstdint>
#include <filesystem>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "pmp/formats/dataset.hpp"

namespace pmp::formats {

/// Writes `array` as a C-order .npy file with the matching little-endian dtype ('<f4', '|u1',
/// '<f2', ...), atomically.
Status write_npy(const std::filesystem::path& path, const Array& array);
/// Reads a C-order little-endian .npy file (format 1.0, 2.0, 3.0) of a dtype pmp stores (u1
/// u2 i2 i4 i8 f2 f4 f8); other dtypes, big-endian data and Fortran order are kUnsupported.
/// Errors start with "npy file <path>".
Result<Array> read_npy(const std::filesystem::path& path);

/// A parsed .npy header and a view of its data (inside the caller's buffer).
struct NpyView {
  std::string descr;  ///< as written, e.g. "<f4", "|u1", "|O"
  char kind = 0;      ///< 'b' bool, 'u' unsigned, 'i' signed, 'f' float, 'O' object
  int itemsize = 0;   ///< bytes per element (8 for object references)
  bool big_endian = false;
  bool fortran_order = false;
  std::vector<int64_t> shape;
  int64_t elements = 0;  ///< product of shape
  /// The data: elements * itemsize bytes, or for object arrays the pickle that follows.
  std::span<const uint8_t> data;

  /// "float64 (200, 200)" style description for messages.
  std::string describe() const;
};

/// Parses the header of an .npy file in `bytes` (format 1.0, 2.0, 3.0). Checks that the data
/// holds exactly the elements the header promises (object arrays excepted). Errors start with
/// "<origin>: npy: ".
Result<NpyView> parse_npy(std::span<const uint8_t> bytes, const std::string& origin);

/// A view of `data` holding elements of NumPy type `descr` ("<f4", "|u1", "|O", ...) in
/// `shape`, checked as parse_npy checks a file's header (object arrays: data is not checked).
Result<NpyView> make_npy_view(std::string descr, std::vector<int64_t> shape, bool fortran_order,
                              std::span<const uint8_t> data, const std::string& origin);

/// Copies the elements of `view` in C order, little-endian, as `target` into `out`, which must
/// hold view.elements * dtype_size(target) bytes. Conversions: any float to float32 or float64
/// (float64 -> float32 rounds to nearest); bool and integers to any integer type when every
/// value fits; the same dtype copies bits. Anything else (e.g. float to integer) is an error.
Status npy_convert(const NpyView& view, DType target, void* out, size_t out_bytes,
                   const std::string& origin);

/// The pmp dtype with the same kind and size as the view's elements, if any.
std::optional<DType> npy_native_dtype(const NpyView& view);

}  // namespace pmp::formats
