// Versions of the libraries pmp_sim links, for `pmp info`.
#pragma once

#include "pmp/core/build_info.hpp"

namespace pmp::sim {
/// (library, version) pairs as reported by the linked libraries at run time.
DependencyVersions dependency_versions();
}  // namespace pmp::sim
