// Versions of the libraries each pmp library was built against, for `pmp info`.
#pragma once

#include "pmp/core/build_info.hpp"

namespace pmp::formats {
/// zstd, lz4, OpenCV and nlohmann-json as linked into pmp_formats (runtime versions where the
/// library reports one).
DependencyVersions dependency_versions();

}  // namespace pmp::formats
