// Whole-file atomic writes: every small file pmp writes beside a dataset or run (manifests,
// checkpoints, metrics, configurations, reports, PNGs) goes through here, so a crash leaves
// either the old file or the new one, never a torn one.
#pragma once

#include <filesystem>
#include <string_view>

#include "pmp/formats/status.hpp"

namespace pmp::formats {

/// Writes `bytes` to `path` atomically: a uniquely named temporary file in the same
/// directory, fsync, rename over `path`, fsync of the directory. On failure the temporary file
/// is removed and the error names the path.
Status write_file_atomic(const std::filesystem::path& path, std::string_view bytes);

/// write_file_atomic for callers that report errors as exceptions (trainer, plots, reports):
/// throws std::runtime_error "cannot write <path>: <why>".
void write_file_atomic_or_throw(const std::filesystem::path& path, std::string_view bytes);

}  // namespace pmp::formats
