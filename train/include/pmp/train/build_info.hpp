// Versions of the libraries pmp_train links, for `pmp info`.
#pragma once

#include "pmp/formats/build_info.hpp"

namespace pmp::train {
/// (library, version) pairs as reported by the linked libraries at run time.
DependencyVersions dependency_versions();
}  // namespace pmp::train
