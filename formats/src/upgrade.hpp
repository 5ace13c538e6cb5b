// Format upgrades and compaction. Private to pmp_formats.
#pragma once

#include <filesystem>

#include "pmp/formats/dataset.hpp"

namespace pmp::formats::detail {

/// upgrade_dataset() for a caller that holds the writer lock already.
Result<UpgradeReport> upgrade_locked(const std::filesystem::path& path);

}  // namespace pmp::formats::detail
