// Names and fixed bytes of the dataset directory layout (formats/SPEC.md, "Layout").
// Private to pmp_formats.
#pragma once

#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <optional>
#include <string>
#include <string_view>

namespace pmp::formats::layout {

inline constexpr const char* kVersionsDir = "versions";        ///< format 1 manifests
inline constexpr const char* kLogDir = "log";                  ///< format 2 commit records
inline constexpr const char* kCheckpointsDir = "checkpoints";  ///< format 2 checkpoints
inline constexpr const char* kDataDir = "data";
inline constexpr const char* kLockFile = "LOCK";
inline constexpr const char* kCorruptDir = "corrupt";  ///< under versions/, set aside by repair

/// Every data file starts with these 16 bytes: magic, little-endian format version, zeros.
inline constexpr char kDataMagic[8] = {'P', 'M', 'P', 'D', 'A', 'T', 'A', '\0'};
inline constexpr uint64_t kDataHeaderBytes = 16;

/// "v00000042.pmpm" for version 42 and extension ".pmpm" (manifest), ".pmpl" (log record),
/// ".pmpc" (checkpoint).
inline std::string version_file_name(int64_t version, std::string_view ext) {
  char name[48];
  std::snprintf(name, sizeof name, "v%08lld%.*s", static_cast<long long>(version), int(ext.size()),
                ext.data());
  return name;
}

/// The version of a committed file name with extension `ext`, or nullopt for anything else
/// (temporary files start with '.').
inline std::optional<int64_t> parse_version_file_name(std::string_view name, std::string_view ext) {
  if (name.size() != 9 + ext.size() || name[0] != 'v' || name.substr(9) != ext) return std::nullopt;
  int64_t v = 0;
  for (char c : name.substr(1, 8)) {
    if (c < '0' || c > '9') return std::nullopt;
    v = v * 10 + (c - '0');
  }
  return v;
}

inline std::string manifest_name(int64_t version) { return version_file_name(version, ".pmpm"); }
inline std::optional<int64_t> parse_manifest_name(std::string_view name) {
  return parse_version_file_name(name, ".pmpm");
}
inline std::filesystem::path manifest_path(const std::filesystem::path& root, int64_t version) {
  return root / kVersionsDir / manifest_name(version);
}
inline std::filesystem::path log_path(const std::filesystem::path& root, int64_t version) {
  return root / kLogDir / version_file_name(version, ".pmpl");
}
inline std::filesystem::path checkpoint_path(const std::filesystem::path& root, int64_t version) {
  return root / kCheckpointsDir / version_file_name(version, ".pmpc");
}

}  // namespace pmp::formats::layout
