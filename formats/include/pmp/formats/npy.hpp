// NumPy .npy files (format version 1.0), so any tool can check what pmp stored.
#pragma once

#include <filesystem>

#include "pmp/formats/dataset.hpp"

namespace pmp::formats {

/// Writes `array` as a C-order .npy file with the matching little-endian dtype ('<f4', '|u1',
/// '<f2', ...), atomically.
Status write_npy(const std::filesystem::path& path, const Array& array);
/// Reads a C-order little-endian .npy file of a dtype pmp knows.
Result<Array> read_npy(const std::filesystem::path& path);

}  // namespace pmp::formats
