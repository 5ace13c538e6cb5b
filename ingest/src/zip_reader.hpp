// A small, defensive reader for ZIP archives held in memory (NumPy's .npz files): the central
// directory, ZIP64 records, stored and deflated members, CRC-32 checked. Every size and offset
// read from the archive is bounds-checked before use, so a truncated or corrupt archive gives
// an error, never a crash or an unbounded allocation.
// https://pkware.cachefly.net/webdocs/casestudies/APPNOTE.TXT (sections 4.3, 4.4, 4.5.3)
#pragma once

#include <cstdint>
#include <filesystem>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "pmp/core/status.hpp"

namespace pmp::ingest {

/// One member of an archive, as its central directory entry describes it.
struct ZipMember {
  std::string name;
  uint16_t method = 0;           ///< 0 stored, 8 deflated (others are refused on extract)
  uint16_t flags = 0;            ///< general purpose bit flags
  uint32_t crc32 = 0;            ///< of the uncompressed bytes
  uint64_t compressed_size = 0;  ///< bytes
  uint64_t size = 0;             ///< uncompressed bytes
  uint64_t local_header_offset = 0;
};

/// A parsed archive over bytes the caller keeps alive (the archive does not copy them).
class ZipArchive {
 public:
  /// Parses the central directory of `bytes`. `origin` (a file name) prefixes every error.
  static pmp::Result<ZipArchive> parse(std::span<const uint8_t> bytes, std::string origin);

  const std::vector<ZipMember>& members() const { return members_; }
  /// The member called `name`, or nullptr.
  const ZipMember* find(std::string_view name) const;
  /// Decompresses a member into `out` (resized to its size) and checks its CRC-32. Members
  /// larger than `max_size` bytes are refused, which bounds memory on a hostile archive.
  pmp::Status extract(const ZipMember& member, std::vector<uint8_t>& out,
                      uint64_t max_size = uint64_t{1} << 32) const;
  /// Comma-separated member names, for messages.
  std::string member_list() const;
  const std::string& origin() const { return origin_; }

 private:
  ZipArchive(std::span<const uint8_t> bytes, std::string origin)
      : bytes_(bytes), origin_(std::move(origin)) {}
  pmp::Status parse_directory();

  std::span<const uint8_t> bytes_;
  std::string origin_;
  std::vector<ZipMember> members_;
};

/// Reads a whole file into `out`; errors name the file. Files above `max_bytes` are refused.
pmp::Status read_file_bytes(const std::filesystem::path& path, std::vector<uint8_t>& out,
                            uint64_t max_bytes = uint64_t{1} << 34);

}  // namespace pmp::ingest
