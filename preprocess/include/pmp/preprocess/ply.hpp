// Writing point clouds as PLY files (binary little-endian), for viewing in MeshLab, Blender,
// CloudCompare or Open3D.
#pragma once

#include <cstdint>
#include <filesystem>
#include <span>

#include "pmp/core/status.hpp"

namespace pmp::preprocess {

/// Writes `xyz` ([M,3] floats) with colours `rgb` ([M,3] uint8, or empty for none) as a binary
/// little-endian PLY: one `vertex` element with properties `float x, y, z` and, with colours,
/// `uchar red, green, blue`. Written to a temporary file in the same directory, fsynced and
/// renamed, so `path` is either the old file or the complete new one.
pmp::Status write_ply(const std::filesystem::path& path, std::span<const float> xyz,
                      std::span<const uint8_t> rgb = {});

}  // namespace pmp::preprocess
