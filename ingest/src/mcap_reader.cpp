#include "mcap_reader.hpp"

#include <fcntl.h>
#include <lz4frame.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zlib.h>
#include <zstd.h>

#include <algorithm>
#include <cstring>
#include <fstream>
#include <new>

#include "pmp/core/file.hpp"

namespace pmp::ingest::mcap {

namespace {

constexpr uint8_t kMagic[8] = {0x89, 'M', 'C', 'A', 'P', '0', '\r', '\n'};

enum class Op : uint8_t {
  kHeader = 0x01,
  kFooter = 0x02,
  kSchema = 0x03,
  kChannel = 0x04,
  kMessage = 0x05,
  kChunk = 0x06,
  kDataEnd = 0x0F,
};

uint32_t crc32_of(std::span<const uint8_t> bytes) {
  uLong crc = crc32(0L, Z_NULL, 0);
  // zlib takes uInt lengths: feed large buffers in pieces.
  size_t done = 0;
  while (done < bytes.size()) {
    const size_t n = std::min<size_t>(bytes.size() - done, size_t{1} << 30);
    crc = crc32(crc, bytes.data() + done, static_cast<uInt>(n));
    done += n;
  }
  return static_cast<uint32_t>(crc);
}

/// Little-endian field reader over one record's content; a read past the end sets `bad`.
struct Cursor {
  std::span<const uint8_t> bytes;
  size_t pos = 0;
  bool bad = false;

  bool need(size_t n) {
    if (bad || bytes.size() - pos < n) return bad = true, false;
    return true;
  }
  template <class T>
  T get() {
    T v{};
    if (!need(sizeof(T))) return v;
    std::memcpy(&v, bytes.data() + pos, sizeof(T));  // MCAP is little-endian, as the hosts
    pos += sizeof(T);
    return v;
  }
  std::string str() {
    const uint32_t n = get<uint32_t>();
    if (!need(n)) return {};
    std::string s(reinterpret_cast<const char*>(bytes.data() + pos), n);
    pos += n;
    return s;
  }
  std::span<const uint8_t> blob(uint64_t n) {
    if (!need(n)) return {};
    auto s = bytes.subspan(pos, n);
    pos += n;
    return s;
  }
};

std::string hex(uint8_t v) {
  char b[8];
  std::snprintf(b, sizeof b, "0x%02x", v);
  return b;
}

}  // namespace

File::~File() {
  if (data_ && size_ > 0) munmap(const_cast<uint8_t*>(data_), size_);
}

bool has_magic(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  char b[8] = {};
  in.read(b, 8);
  return in && std::memcmp(b, kMagic, 8) == 0;
}

Result<std::unique_ptr<File>> File::open(const std::filesystem::path& path) {
  Fd fd(::open(path.c_str(), O_RDONLY | O_CLOEXEC));
  if (!fd) return errno_error("cannot open", path);
  struct stat st {};
  if (fstat(fd.get(), &st) != 0) return errno_error("cannot stat", path);
  std::unique_ptr<File> file(new File());
  file->path_ = path;
  file->size_ = static_cast<uint64_t>(st.st_size);
  if (file->size_ > 0) {
    void* p = mmap(nullptr, file->size_, PROT_READ, MAP_PRIVATE, fd.get(), 0);
    if (p == MAP_FAILED) return errno_error("cannot map", path);
    madvise(p, file->size_, MADV_SEQUENTIAL);
    file->data_ = static_cast<const uint8_t*>(p);
  }
  if (file->size_ < 8 || std::memcmp(file->data_, kMagic, 8) != 0)
    return make_error(StatusCode::kCorrupt,
                      path.string() + ": not an MCAP file (no \\x89MCAP0 magic at the start)");
  return file;
}

Result<ScanStats> File::scan(const std::function<Status(const Message&)>& on_message) {
  ScanStats stats;
  const std::string where = path_.string() + ": ";
  auto after = [&] {
    return stats.messages == 0 ? std::string(" (before the first message)")
                               : " (after message #" + std::to_string(stats.messages - 1) + ")";
  };
  // Records of the data section, or of one chunk's uncompressed bytes (chunk != kNoChunk).
  std::function<Status(std::span<const uint8_t>, uint64_t, uint64_t)> records;
  bool data_end = false;
  uint64_t data_end_at = 0;
  uint32_t data_crc = 0;
  records = [&](std::span<const uint8_t> bytes, uint64_t base, uint64_t chunk) -> Status {
    size_t pos = 0;
    const bool top = chunk == Location::kNoChunk;
    while (pos < bytes.size()) {
      const uint64_t at = base + pos;
      const std::string in_chunk =
          top ? "" : " in the chunk at byte " + std::to_string(chunk) + " (uncompressed)";
      if (bytes.size() - pos < 9)
        return make_error(StatusCode::kCorrupt, where +
                                                    "truncated: the file ends inside a record "
                                                    "header at byte " +
                                                    std::to_string(at) + in_chunk + after());
      const uint8_t op = bytes[pos];
      uint64_t length = 0;
      std::memcpy(&length, bytes.data() + pos + 1, 8);
      if (length > bytes.size() - pos - 9)
        return make_error(StatusCode::kCorrupt, where + "truncated: record " + hex(op) +
                                                    " at byte " + std::to_string(at) + in_chunk +
                                                    " says " + std::to_string(length) + " bytes, " +
                                                    std::to_string(bytes.size() - pos - 9) +
                                                    " remain" + after());
      Cursor c{bytes.subspan(pos + 9, length)};
      const uint64_t content_at = pos + 9;
      pos += 9 + length;
      auto bad = [&](const std::string& record) {
        return make_error(StatusCode::kCorrupt, where + record + " record at byte " +
                                                    std::to_string(at) + in_chunk +
                                                    " is shorter than its fields" + after());
      };
      switch (static_cast<Op>(op)) {
        case Op::kSchema: {
          Schema s;
          s.id = c.get<uint16_t>();
          s.name = c.str();
          s.encoding = c.str();
          const uint32_t n = c.get<uint32_t>();
          auto d = c.blob(n);
          if (c.bad) return bad("Schema");
          s.data.assign(reinterpret_cast<const char*>(d.data()), d.size());
          schemas_[s.id] = std::move(s);
          break;
        }
        case Op::kChannel: {
          Channel ch;
          ch.id = c.get<uint16_t>();
          ch.schema_id = c.get<uint16_t>();
          ch.topic = c.str();
          ch.message_encoding = c.str();
          const uint32_t meta = c.get<uint32_t>();
          c.blob(meta);
          if (c.bad) return bad("Channel");
          channels_[ch.id] = std::move(ch);
          break;
        }
        case Op::kMessage: {
          Message m;
          m.channel = c.get<uint16_t>();
          m.sequence = c.get<uint32_t>();
          m.log_time_ns = c.get<uint64_t>();
          m.publish_time_ns = c.get<uint64_t>();
          if (c.bad) return bad("Message");
          if (!channels_.count(m.channel))
            return make_error(StatusCode::kCorrupt,
                              where + "message #" + std::to_string(stats.messages) + " at byte " +
                                  std::to_string(at) + in_chunk + " uses channel " +
                                  std::to_string(m.channel) + ", which no Channel record defines");
          m.data = c.bytes.subspan(c.pos);
          if (m.data.size() > UINT32_MAX)
            return make_error(
                StatusCode::kUnsupported,
                where + "message #" + std::to_string(stats.messages) + " is larger than 4 GiB");
          m.where = {chunk, top ? base + content_at + c.pos : content_at + c.pos,
                     static_cast<uint32_t>(m.data.size())};
          m.index = stats.messages++;
          stats.bytes_uncompressed += m.data.size();
          PMP_RETURN_IF_ERROR(on_message(m));
          break;
        }
        case Op::kChunk: {
          if (!top)
            return make_error(
                StatusCode::kCorrupt,
                where + "a Chunk record inside a chunk at byte " + std::to_string(at));
          c.get<uint64_t>();  // message start/end times: the messages carry their own
          c.get<uint64_t>();
          c.get<uint64_t>();  // uncompressed size: chunk_records checks it
          c.get<uint32_t>();
          c.str();
          if (c.bad) return bad("Chunk");
          auto inner = chunk_records(at);
          if (!inner.ok()) return make_error(inner.status().code, inner.status().message + after());
          ++stats.chunks;
          PMP_RETURN_IF_ERROR(records(*inner, 0, at));
          break;
        }
        case Op::kDataEnd:
          if (!top)
            return make_error(StatusCode::kCorrupt, where + "a Data End record inside a chunk");
          data_crc = c.get<uint32_t>();
          data_end = true;
          data_end_at = at;
          return OkStatus();
        case Op::kFooter:
          return make_error(StatusCode::kCorrupt, where + "Footer at byte " + std::to_string(at) +
                                                      " before any Data End record");
        default:
          break;  // header, indexes, attachments, metadata, statistics: not needed to read
      }
    }
    return OkStatus();
  };
  PMP_RETURN_IF_ERROR(records(std::span(data_, size_).subspan(8), 8, Location::kNoChunk));
  if (!data_end)
    return make_error(StatusCode::kCorrupt,
                      where + "truncated: the file ends at byte " + std::to_string(size_) +
                          " without a Data End record (a recording that was cut off; " +
                          "`ros2 bag reindex` or `mcap recover` may rescue it)" + after());
  if (data_crc != 0) {
    const uint32_t actual = crc32_of(std::span(data_, data_end_at));
    if (actual != data_crc)
      return make_error(StatusCode::kCorrupt, where + "data section CRC mismatch (Data End says " +
                                                  std::to_string(data_crc) + ", the bytes give " +
                                                  std::to_string(actual) + ")");
    stats.data_crc_checked = true;
  }
  // The footer and closing magic: their absence means the file was cut after Data End.
  if (size_ < data_end_at + 13 + 8 + 29 || std::memcmp(data_ + size_ - 8, kMagic, 8) != 0 ||
      data_[size_ - 8 - 29] != 0x02)
    return make_error(StatusCode::kCorrupt,
                      where + "truncated: no Footer and closing magic after the Data End record");
  uint64_t summary_start = 0;
  uint32_t summary_crc = 0;
  std::memcpy(&summary_start, data_ + size_ - 8 - 20, 8);
  std::memcpy(&summary_crc, data_ + size_ - 8 - 4, 4);
  stats.has_summary = summary_start != 0;
  if (stats.has_summary) {
    if (summary_start < data_end_at || summary_start > size_ - 8 - 29)
      return make_error(StatusCode::kCorrupt, where + "the Footer's summary start " +
                                                  std::to_string(summary_start) +
                                                  " lies outside the file's summary section");
    // From the summary's start through the footer's field before the CRC.
    if (summary_crc != 0) {
      const uint32_t actual =
          crc32_of(std::span(data_ + summary_start, size_ - 8 - 4 - summary_start));
      if (actual != summary_crc)
        return make_error(StatusCode::kCorrupt, where + "summary CRC mismatch (Footer says " +
                                                    std::to_string(summary_crc) +
                                                    ", the bytes give " + std::to_string(actual) +
                                                    ")");
      stats.summary_crc_checked = true;
    }
  }
  return stats;
}

Result<std::span<const uint8_t>> File::chunk_records(uint64_t at) {
  for (auto& c : cache_)
    if (c.offset == at) {
      c.used = ++clock_;
      return std::span<const uint8_t>(c.bytes.get(), c.size);
    }
  const std::string where = path_.string() + ": chunk at byte " + std::to_string(at) + ": ";
  if (at + 9 > size_ || data_[at] != static_cast<uint8_t>(Op::kChunk))
    return make_error(StatusCode::kCorrupt, where + "no Chunk record there");
  uint64_t length = 0;
  std::memcpy(&length, data_ + at + 1, 8);
  if (length > size_ - at - 9) return make_error(StatusCode::kCorrupt, where + "truncated");
  Cursor c{std::span(data_ + at + 9, length)};
  c.get<uint64_t>();
  c.get<uint64_t>();
  const uint64_t uncompressed_size = c.get<uint64_t>();
  const uint32_t crc = c.get<uint32_t>();
  const std::string compression = c.str();
  const uint64_t n = c.get<uint64_t>();
  auto compressed = c.blob(n);
  if (c.bad) return make_error(StatusCode::kCorrupt, where + "shorter than its fields");
  // rosbag2 writes chunks of a few MiB; a size beyond 4 GiB is a corrupt field, not a chunk.
  if (uncompressed_size > (uint64_t{1} << 32))
    return make_error(StatusCode::kCorrupt, where + "claims " + std::to_string(uncompressed_size) +
                                                " uncompressed bytes");
  // The least recently used of 4 buffers is reused (its allocation too, if large enough).
  if (cache_.size() < 4) cache_.emplace_back();
  Cached& entry =
      *std::min_element(cache_.begin(), cache_.end(),
                        [](const Cached& a, const Cached& b) { return a.used < b.used; });
  entry.offset = ~uint64_t{0};  // invalid until filled
  entry.used = ++clock_;
  if (entry.capacity < uncompressed_size) {
    entry.bytes.reset();
    entry.capacity = 0;
    entry.bytes.reset(new (std::nothrow) uint8_t[uncompressed_size]);
    if (!entry.bytes)
      return make_error(StatusCode::kOutOfMemory,
                        where + "cannot allocate " + std::to_string(uncompressed_size) + " bytes");
    entry.capacity = uncompressed_size;
  }
  entry.size = uncompressed_size;
  uint8_t* out = entry.bytes.get();
  if (compression.empty()) {
    if (compressed.size() != uncompressed_size)
      return make_error(StatusCode::kCorrupt,
                        where + "uncompressed records of " + std::to_string(compressed.size()) +
                            " bytes, the chunk says " + std::to_string(uncompressed_size));
    if (uncompressed_size > 0) std::memcpy(out, compressed.data(), uncompressed_size);
  } else if (compression == "zstd") {
    const size_t got =
        ZSTD_decompress(out, uncompressed_size, compressed.data(), compressed.size());
    if (ZSTD_isError(got))
      return make_error(StatusCode::kCorrupt, where + "zstd: " + ZSTD_getErrorName(got));
    if (got != uncompressed_size)
      return make_error(StatusCode::kCorrupt, where + "zstd gave " + std::to_string(got) +
                                                  " bytes, the chunk says " +
                                                  std::to_string(uncompressed_size));
  } else if (compression == "lz4") {
    LZ4F_dctx* dctx = nullptr;
    if (LZ4F_isError(LZ4F_createDecompressionContext(&dctx, LZ4F_VERSION)))
      return make_error(StatusCode::kOutOfMemory, where + "lz4: no decompression context");
    size_t dst_size = uncompressed_size, src_size = compressed.size();
    size_t ret = LZ4F_decompress(dctx, out, &dst_size, compressed.data(), &src_size, nullptr);
    LZ4F_freeDecompressionContext(dctx);
    if (LZ4F_isError(ret))
      return make_error(StatusCode::kCorrupt, where + "lz4: " + LZ4F_getErrorName(ret));
    if (dst_size != uncompressed_size || ret != 0)
      return make_error(StatusCode::kCorrupt, where + "lz4 frame gave " + std::to_string(dst_size) +
                                                  " bytes, the chunk says " +
                                                  std::to_string(uncompressed_size));
  } else {
    return make_error(StatusCode::kUnsupported,
                      where + "compression '" + compression + "' (pmp reads none, lz4, zstd)");
  }
  const std::span<const uint8_t> records(out, uncompressed_size);
  // A chunk read again after the scan was checked then.
  if (crc != 0 && !verified_.count(at)) {
    const uint32_t actual = crc32_of(records);
    if (actual != crc)
      return make_error(StatusCode::kCorrupt, where +
                                                  "CRC mismatch of the uncompressed records "
                                                  "(chunk says " +
                                                  std::to_string(crc) + ", the bytes give " +
                                                  std::to_string(actual) + ")");
  }
  verified_.insert(at);
  entry.offset = at;
  return records;
}

Result<std::span<const uint8_t>> File::read(const Location& where) {
  std::span<const uint8_t> base;
  if (where.chunk == Location::kNoChunk) {
    base = std::span(data_, size_);
  } else {
    auto records = chunk_records(where.chunk);
    if (!records.ok()) return records.status();
    base = *records;
  }
  if (where.offset > base.size() || where.size > base.size() - where.offset)
    return make_error(StatusCode::kCorrupt, path_.string() + ": message at offset " +
                                                std::to_string(where.offset) +
                                                " lies outside its chunk");
  return base.subspan(where.offset, where.size);
}

}  // namespace pmp::ingest::mcap
