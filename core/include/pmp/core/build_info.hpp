// The vocabulary of `pmp info`: which library versions each pmp library was built against.
#pragma once

#include <string>
#include <utility>
#include <vector>

namespace pmp {

/// (library name, version string) pairs, e.g. ("zstd", "1.5.4").
using DependencyVersions = std::vector<std::pair<std::string, std::string>>;

}  // namespace pmp
