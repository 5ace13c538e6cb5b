// JSON forms of the format's records and the framing of JSON files (a one-line header with
// format version, body bytes and CRC32C), shared by v1 manifests, v2 log records and v2
// checkpoints. Private to pmp_formats.
#pragma once

#include <cstdint>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <string_view>

#include "pmp/formats/dataset.hpp"

namespace pmp::formats::detail {

/// "<magic> <format_version> <body bytes> <crc32c 8 hex>\n" + body. `magic` is 4 letters.
std::string frame(std::string_view magic, int format_version, std::string body);
/// Checks the header of a framed file and returns its body. Errors (kCorrupt, or
/// kUnsupported for a newer format) start with `where`. `format_version` receives the version.
Result<std::string_view> unframe(std::string_view bytes, std::string_view magic, int newest_version,
                                 const std::string& where, int* format_version);

nlohmann::json stream_to_json(const StreamSpec& s);
StreamSpec stream_from_json(const std::string& name, const nlohmann::json& j,
                            const std::string& path);

// intrinsics_to_json is public (pmp/formats/types.hpp).
Intrinsics intrinsics_from_json(const nlohmann::json& j, const std::string& path);

/// {"metadata", "cameras", "language"}: what an episode holds besides key, steps and blocks.
nlohmann::json episode_aux_to_json(const EpisodeInfo& e);
/// Fills metadata, cameras and language of `e` (whose num_steps is set) from episode_aux_to_json.
void episode_aux_from_json(const nlohmann::json& j, EpisodeInfo& e, const std::string& path);

/// One stream's blocks as [[file, offset, size, raw_size, begin, end, crc32c], ...].
nlohmann::json blocks_to_json(const std::vector<BlockRef>& blocks);
/// Parses and checks one stream's blocks: file index < `file_count`, steps [0, num_steps)
/// covered in order without gaps, raw sizes matching the declaration.
std::vector<BlockRef> blocks_from_json(const nlohmann::json& list, const StreamSpec& spec,
                                       size_t file_count, int64_t num_steps,
                                       const std::string& path);

/// An episode in full (v1 manifests, v2 log records).
nlohmann::json episode_to_json(const EpisodeInfo& e);
EpisodeInfo episode_from_json(const nlohmann::json& j, int64_t index,
                              const std::map<std::string, StreamSpec>& streams, size_t file_count,
                              const std::string& path);

/// One stream's statistics, checked against its declaration in `streams`.
StreamStats stats_from_json(const std::string& name, const nlohmann::json& j,
                            const std::map<std::string, StreamSpec>& streams,
                            const std::string& path);

/// Copies everything but the episodes (version, time, writer, attrs, files, streams, stats).
void copy_header(const Manifest& from, Manifest& to);

/// Checks a data file name as listed in a manifest (no directories, not hidden).
std::string checked_file_name(const nlohmann::json& j, const std::string& path);

}  // namespace pmp::formats::detail
