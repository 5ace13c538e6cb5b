// Versions of the libraries each pmp library was built against, for `pmp info`.
#pragma once

#include <string>
#include <utility>
#include <vector>

namespace pmp {

/// (library name, version string) pairs, e.g. ("zstd", "1.5.4").
using DependencyVersions = std::vector<std::pair<std::string, std::string>>;

namespace formats {
/// zstd, lz4, OpenCV and nlohmann-json as linked into pmp_formats (runtime versions where the
/// library reports one).
DependencyVersions dependency_versions();
}  // namespace formats

}  // namespace pmp
