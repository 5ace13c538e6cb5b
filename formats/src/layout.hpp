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

inline constexpr const char* kVersionsDir = "versions";
inline constexpr const char* kDataDir = "data";
inline constexpr const char* kLockFile = "LOCK";
inline constexpr const char* kCorruptDir = "corrupt";  ///< under versions/, set aside by repair

/// Every data file starts with these 16 bytes: magic, little-endian format version, zeros.
inline constexpr char kDataMagic[8] = {'P', 'M', 'P', 'D', 'A', 'T', 'A', '\0'};
inline constexpr uint64_t kDataHeaderBytes = 16;

/// "v00000042.pmpm" for version 42.
inline std::string manifest_name(int64_t version) {
  char name[32];
  std::snprintf(name, sizeof name, "v%08lld.pmpm", static_cast<long long>(version));
  return name;
}

/// The version of a committed manifest file name, or nullopt for anything else (temporary
/// files start with '.').
inline std::optional<int64_t> parse_manifest_name(std::string_view name) {
  if (name.size() != 14 || name[0] != 'v' || name.substr(9) != ".pmpm") return std::nullopt;
  int64_t v = 0;
  for (char c : name.substr(1, 8)) {
    if (c < '0' || c > '9') return std::nullopt;
    v = v * 10 + (c - '0');
  }
  return v;
}

inline std::filesystem::path manifest_path(const std::filesystem::path& root, int64_t version) {
  return root / kVersionsDir / manifest_name(version);
}

}  // namespace pmp::formats::layout
