// ZIP reading for .npz files (zip_reader.hpp).
#include "zip_reader.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <limits>

namespace pmp::ingest {

namespace {

constexpr uint32_t kLocalHeaderSig = 0x04034b50;
constexpr uint32_t kCentralSig = 0x02014b50;
constexpr uint32_t kEndSig = 0x06054b50;
constexpr uint32_t kZip64EndSig = 0x06064b50;
constexpr uint32_t kZip64LocatorSig = 0x07064b50;
constexpr size_t kEndBytes = 22, kCentralBytes = 46, kLocalBytes = 30;
constexpr size_t kZip64EndBytes = 56, kZip64LocatorBytes = 20;
constexpr uint16_t kZip64ExtraId = 0x0001;

uint16_t le16(const uint8_t* p) { return static_cast<uint16_t>(p[0] | (p[1] << 8)); }
uint32_t le32(const uint8_t* p) {
  return uint32_t{p[0]} | (uint32_t{p[1]} << 8) | (uint32_t{p[2]} << 16) | (uint32_t{p[3]} << 24);
}
uint64_t le64(const uint8_t* p) { return uint64_t{le32(p)} | (uint64_t{le32(p + 4)} << 32); }

/// True if [offset, offset + length) lies inside a buffer of `size` bytes (no overflow).
bool fits(uint64_t offset, uint64_t length, uint64_t size) {
  return offset <= size && length <= size - offset;
}

}  // namespace

Status read_file_bytes(const std::filesystem::path& path, std::vector<uint8_t>& out,
                       uint64_t max_bytes) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0)
    return make_error(errno == ENOENT ? StatusCode::kNotFound : StatusCode::kIoError,
                      path.string() + ": cannot open: " + std::strerror(errno));
  struct stat st {};
  if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
    ::close(fd);
    return make_error(StatusCode::kIoError, path.string() + ": not a regular file");
  }
  if (static_cast<uint64_t>(st.st_size) > max_bytes) {
    ::close(fd);
    return make_error(StatusCode::kCorrupt, path.string() + ": " + std::to_string(st.st_size) +
                                                " bytes, more than the limit of " +
                                                std::to_string(max_bytes));
  }
  out.resize(static_cast<size_t>(st.st_size));
  size_t done = 0;
  while (done < out.size()) {
    const ssize_t n = ::read(fd, out.data() + done, out.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const std::string why = n < 0 ? std::strerror(errno) : "file shrank while reading";
      ::close(fd);
      return make_error(StatusCode::kIoError, path.string() + ": read failed: " + why);
    }
    done += static_cast<size_t>(n);
  }
  ::close(fd);
  return OkStatus();
}

Result<ZipArchive> ZipArchive::parse(std::span<const uint8_t> bytes, std::string origin) {
  ZipArchive archive(bytes, std::move(origin));
  PMP_RETURN_IF_ERROR(archive.parse_directory());
  return archive;
}

Status ZipArchive::parse_directory() {
  auto corrupt = [&](const std::string& what) {
    return make_error(StatusCode::kCorrupt, origin_ + ": zip: " + what);
  };
  const uint8_t* b = bytes_.data();
  const uint64_t size = bytes_.size();
  if (size < kEndBytes) return corrupt("too short for a zip archive (truncated?)");

  // The end record sits at the end, followed only by a comment of at most 64 KiB.
  uint64_t end = std::numeric_limits<uint64_t>::max();
  const uint64_t lowest = size - kEndBytes > 0xFFFF ? size - kEndBytes - 0xFFFF : 0;
  for (uint64_t pos = size - kEndBytes + 1; pos-- > lowest;) {
    if (le32(b + pos) == kEndSig && pos + kEndBytes + le16(b + pos + 20) <= size) {
      end = pos;
      break;
    }
  }
  if (end == std::numeric_limits<uint64_t>::max())
    return corrupt("end of central directory not found (truncated or not a zip file)");
  if (le16(b + end + 4) != 0 || le16(b + end + 6) != 0)
    return corrupt("multi-disk archives are not supported");
  uint64_t entries = le16(b + end + 10);
  uint64_t dir_size = le32(b + end + 12);
  uint64_t dir_offset = le32(b + end + 16);

  // ZIP64: a locator right before the end record points at the 64-bit end record.
  if (end >= kZip64LocatorBytes && le32(b + end - kZip64LocatorBytes) == kZip64LocatorSig) {
    const uint64_t z64 = le64(b + end - kZip64LocatorBytes + 8);
    if (!fits(z64, kZip64EndBytes, size) || le32(b + z64) != kZip64EndSig)
      return corrupt("ZIP64 end of central directory record missing or out of bounds");
    if (le32(b + z64 + 16) != 0 || le32(b + z64 + 20) != 0)
      return corrupt("multi-disk archives are not supported");
    entries = le64(b + z64 + 32);
    dir_size = le64(b + z64 + 40);
    dir_offset = le64(b + z64 + 48);
  } else if (entries == 0xFFFF || dir_size == 0xFFFFFFFF || dir_offset == 0xFFFFFFFF) {
    return corrupt("ZIP64 sizes announced but no ZIP64 locator found");
  }
  if (!fits(dir_offset, dir_size, size))
    return corrupt("central directory (offset " + std::to_string(dir_offset) + ", " +
                   std::to_string(dir_size) + " bytes) lies outside the file (truncated?)");
  if (entries > dir_size / kCentralBytes)
    return corrupt("central directory claims " + std::to_string(entries) +
                   " entries, more than fit in it");

  members_.clear();
  members_.reserve(static_cast<size_t>(entries));
  uint64_t pos = dir_offset;
  const uint64_t dir_end = dir_offset + dir_size;
  for (uint64_t i = 0; i < entries; ++i) {
    if (!fits(pos, kCentralBytes, dir_end) || le32(b + pos) != kCentralSig)
      return corrupt("central directory entry " + std::to_string(i) + " is damaged");
    ZipMember m;
    m.flags = le16(b + pos + 8);
    m.method = le16(b + pos + 10);
    m.crc32 = le32(b + pos + 16);
    m.compressed_size = le32(b + pos + 20);
    m.size = le32(b + pos + 24);
    const uint16_t name_len = le16(b + pos + 28), extra_len = le16(b + pos + 30),
                   comment_len = le16(b + pos + 32);
    const uint16_t disk = le16(b + pos + 34);
    m.local_header_offset = le32(b + pos + 42);
    const uint64_t var = uint64_t{name_len} + extra_len + comment_len;
    if (!fits(pos + kCentralBytes, var, dir_end))
      return corrupt("central directory entry " + std::to_string(i) + " runs past the directory");
    const uint8_t* name = b + pos + kCentralBytes;
    m.name.assign(reinterpret_cast<const char*>(name), name_len);

    // ZIP64 extra field: 64-bit values for exactly the fields set to all ones, in this order.
    const bool need_size = m.size == 0xFFFFFFFF, need_csize = m.compressed_size == 0xFFFFFFFF,
               need_offset = m.local_header_offset == 0xFFFFFFFF;
    const uint8_t* extra = name + name_len;
    bool found64 = false;
    for (uint64_t e = 0; e + 4 <= extra_len;) {
      const uint16_t id = le16(extra + e), len = le16(extra + e + 2);
      if (e + 4 + len > extra_len) return corrupt("member '" + m.name + "': bad extra field");
      if (id == kZip64ExtraId) {
        const uint8_t* v = extra + e + 4;
        uint64_t left = len;
        auto take = [&](uint64_t& field) {
          if (left < 8) return false;
          field = le64(v);
          v += 8;
          left -= 8;
          return true;
        };
        if ((need_size && !take(m.size)) || (need_csize && !take(m.compressed_size)) ||
            (need_offset && !take(m.local_header_offset)))
          return corrupt("member '" + m.name + "': ZIP64 extra field too short");
        found64 = true;
      }
      e += 4 + uint64_t{len};
    }
    if ((need_size || need_csize || need_offset) && !found64)
      return corrupt("member '" + m.name + "': ZIP64 sizes announced but no ZIP64 extra field");
    if (disk != 0 && disk != 0xFFFF) return corrupt("multi-disk archives are not supported");
    members_.push_back(std::move(m));
    pos += kCentralBytes + var;
  }
  return OkStatus();
}

const ZipMember* ZipArchive::find(std::string_view name) const {
  for (const auto& m : members_)
    if (m.name == name) return &m;
  return nullptr;
}

std::string ZipArchive::member_list() const {
  std::string s;
  for (const auto& m : members_) s += (s.empty() ? "" : ", ") + m.name;
  return s.empty() ? "none" : s;
}

Status ZipArchive::extract(const ZipMember& m, std::vector<uint8_t>& out, uint64_t max_size) const {
  auto corrupt = [&](const std::string& what) {
    return make_error(StatusCode::kCorrupt, origin_ + ": zip member '" + m.name + "': " + what);
  };
  const uint8_t* b = bytes_.data();
  const uint64_t size = bytes_.size();
  if (m.flags & 0x1) return corrupt("encrypted members are not supported");
  if (m.method != 0 && m.method != 8)
    return make_error(StatusCode::kUnsupported,
                      origin_ + ": zip member '" + m.name + "': compression method " +
                          std::to_string(m.method) + " (only stored and deflate are supported)");
  if (m.size > max_size)
    return corrupt(std::to_string(m.size) + " bytes uncompressed, more than the limit of " +
                   std::to_string(max_size));
  const uint64_t at = m.local_header_offset;
  if (!fits(at, kLocalBytes, size) || le32(b + at) != kLocalHeaderSig)
    return corrupt("local header missing or out of bounds (truncated?)");
  const uint16_t name_len = le16(b + at + 26);
  const uint64_t data = at + kLocalBytes + name_len + le16(b + at + 28);
  if (le16(b + at + 8) != m.method)
    return corrupt("local header and central directory disagree on the compression method");
  if (name_len != m.name.size() || !fits(at + kLocalBytes, name_len, size) ||
      std::memcmp(b + at + kLocalBytes, m.name.data(), name_len) != 0)
    return corrupt("local header and central directory disagree on the name");
  if (!fits(data, m.compressed_size, size))
    return corrupt("data (" + std::to_string(m.compressed_size) + " bytes at offset " +
                   std::to_string(data) + ") runs past the end of the file (truncated?)");
  if (m.method == 0 && m.compressed_size != m.size)
    return corrupt("stored member with different compressed and uncompressed sizes");
  // Deflate expands at most ~1032:1, so a larger claimed size is a corrupt directory; checking
  // before allocating keeps a flipped size byte from costing gigabytes.
  if (m.method == 8 && m.size / 1032 > m.compressed_size + 1)
    return corrupt("claims " + std::to_string(m.size) + " bytes from " +
                   std::to_string(m.compressed_size) + " compressed, more than deflate can expand");

  out.resize(static_cast<size_t>(m.size));
  if (m.method == 0) {
    if (m.size) std::memcpy(out.data(), b + data, static_cast<size_t>(m.size));
  } else {
    z_stream z{};
    if (inflateInit2(&z, -MAX_WBITS) != Z_OK) return corrupt("zlib inflateInit2 failed");
    uint8_t scratch = 0;  // zlib wants a valid output pointer even for empty members
    const uint8_t* in = b + data;
    uint64_t in_left = m.compressed_size;
    uint8_t* dst = out.empty() ? &scratch : out.data();
    uint64_t out_left = m.size;
    int rc = Z_OK;
    // Feed and drain in pieces of at most 1 GiB: avail_in/avail_out are 32-bit.
    constexpr uint64_t kPiece = uint64_t{1} << 30;
    while (rc == Z_OK) {
      if (z.avail_in == 0 && in_left > 0) {
        z.next_in = const_cast<Bytef*>(in);
        z.avail_in = static_cast<uInt>(std::min(in_left, kPiece));
        in += z.avail_in;
        in_left -= z.avail_in;
      }
      if (z.avail_out == 0 && out_left > 0) {
        z.next_out = dst;
        z.avail_out = static_cast<uInt>(std::min(out_left, kPiece));
        dst += z.avail_out;
        out_left -= z.avail_out;
      }
      const uInt before_in = z.avail_in, before_out = z.avail_out;
      rc = inflate(&z, Z_NO_FLUSH);
      if (rc == Z_BUF_ERROR ||
          (rc == Z_OK && z.avail_in == before_in && z.avail_out == before_out)) {
        // No progress: either the input ran out or the output is full.
        const bool output_full = z.avail_out == 0 && out_left == 0;
        inflateEnd(&z);
        return corrupt(output_full ? "inflates to more than the declared " +
                                         std::to_string(m.size) + " bytes"
                                   : "deflate stream ends early (truncated or corrupt)");
      }
    }
    const uint64_t produced = z.total_out;
    const std::string message = z.msg ? z.msg : "";
    inflateEnd(&z);
    if (rc != Z_STREAM_END) return corrupt("corrupt deflate stream: " + message);
    if (produced != m.size)
      return corrupt("inflates to " + std::to_string(produced) + " bytes, the directory says " +
                     std::to_string(m.size));
  }
  // crc32 takes a 32-bit length: checksum in pieces.
  uLong crc = crc32(0L, Z_NULL, 0);
  for (size_t done = 0; done < out.size();) {
    const size_t n = std::min<size_t>(out.size() - done, size_t{1} << 30);
    crc = crc32(crc, out.data() + done, static_cast<uInt>(n));
    done += n;
  }
  if (static_cast<uint32_t>(crc) != m.crc32) {
    char buf[64];
    std::snprintf(buf, sizeof buf, "CRC-32 mismatch (directory %08x, data %08x)", m.crc32,
                  static_cast<uint32_t>(crc));
    return corrupt(buf);
  }
  return OkStatus();
}

}  // namespace pmp::ingest
