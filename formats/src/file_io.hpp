// The dataset writer lock. Private to pmp_formats (the file helpers are in pmp/core/file.hpp).
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>

#include "pmp/core/file.hpp"

namespace pmp::formats::detail {

/// Takes the dataset's writer lock (an exclusive flock on <root>/LOCK, created if absent);
/// kBusy naming `doing` if another process holds it. The lock lasts as long as the Fd.
Result<Fd> lock_dataset(const std::filesystem::path& root, const std::string& doing);

}  // namespace pmp::formats::detail
