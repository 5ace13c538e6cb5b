// Binary checkpoints: building, writing, mapping and checking them (formats/SPEC.md,
// "Checkpoints").
#include "checkpoint.hpp"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <bit>
#include <cstring>
#include <stdexcept>

#include "file_io.hpp"
#include "layout.hpp"
#include "manifest_json.hpp"
#include "pmp/core/file.hpp"
#include "pmp/core/json_reader.hpp"
#include "pmp/formats/codec.hpp"

namespace pmp::formats::detail {

static_assert(std::endian::native == std::endian::little,
              "checkpoint rows are little-endian and read in place");

namespace fs = std::filesystem;
using fields::FieldError;
using fields::get;
using fields::get_array;
using fields::get_as;
using fields::get_object;
using nlohmann::json;

namespace {

enum Section { kMeta = 0, kEpisodes = 1, kBlocks = 2, kKeyIndex = 3, kHeap = 4 };

json header_to_json(const Manifest& m, const std::vector<std::string>& stream_order) {
  json streams = json::object();
  for (const auto& [name, s] : m.streams) streams[name] = stream_to_json(s);
  json stats = json::object();
  for (const auto& [name, s] : m.stats) stats[name] = s.to_json();
  return {{"format", "pmp-dataset"}, {"format_version", kFormatVersion},
          {"version", m.version},    {"created_utc", m.created_utc},
          {"writer", m.writer},      {"attrs", m.attrs},
          {"files", m.files},        {"streams", streams},
          {"stats", stats},          {"stream_order", stream_order}};
}

}  // namespace

// --- Builder ----------------------------------------------------------------------------------

CheckpointBuilder::CheckpointBuilder(const Manifest& header) {
  copy_header(header, header_);
  for (const auto& [name, _] : header_.streams) {
    stream_index_.emplace(name, uint32_t(stream_order_.size()));
    stream_order_.push_back(name);
  }
}

uint64_t CheckpointBuilder::add_heap(std::string_view bytes) {
  const uint64_t offset = heap_.size();
  heap_.append(bytes);
  return offset;
}

void CheckpointBuilder::add(const EpisodeInfo& e, uint32_t file_offset) {
  EpisodeRow row{};
  row.key_offset = add_heap(e.key);
  row.key_size = uint32_t(e.key.size());
  const std::string aux = episode_aux_to_json(e).dump();
  row.aux_offset = add_heap(aux);
  row.aux_size = uint32_t(aux.size());
  row.num_steps = e.num_steps;
  row.first_block = blocks_.size();
  for (const auto& [stream, refs] : e.blocks) {  // std::map: stream name order
    const uint32_t s = stream_index_.at(stream);
    for (const auto& b : refs)
      blocks_.push_back({s, b.file + file_offset, b.offset, b.size, b.begin, b.end, b.crc32c, 0});
  }
  row.block_count = blocks_.size() - row.first_block;
  episodes_.push_back(row);
}

void CheckpointBuilder::add_from(const CheckpointIndex& base, size_t i, uint32_t file_offset) {
  EpisodeRow row{};
  const std::string_view key = base.key(i), aux = base.aux(i);
  row.key_offset = add_heap(key);
  row.key_size = uint32_t(key.size());
  row.aux_offset = add_heap(aux);
  row.aux_size = uint32_t(aux.size());
  row.num_steps = base.num_steps(i);
  row.first_block = blocks_.size();
  // Stream indices differ once streams were declared after the base was written; both orders
  // are by name, so the rows stay grouped by stream in name order.
  std::vector<uint32_t> remap(base.stream_order().size());
  for (size_t s = 0; s < remap.size(); ++s) remap[s] = stream_index_.at(base.stream_order()[s]);
  for (BlockRow b : base.blocks(i)) {
    b.stream = remap[b.stream];
    b.file += file_offset;
    blocks_.push_back(b);
  }
  row.block_count = blocks_.size() - row.first_block;
  episodes_.push_back(row);
}

void CheckpointBuilder::add_table(const EpisodeTable& table, uint32_t file_offset) {
  episodes_.reserve(episodes_.size() + table.size());
  for (size_t i = 0; i < table.size(); ++i) {
    if (i < table.base_count() && !table.changed(i))
      add_from(*table.base(), i, file_offset);
    else
      add(table[i], file_offset);
  }
}

std::string CheckpointBuilder::finish() {
  // Key index: episode indices sorted by key, for find() by binary search.
  std::vector<uint64_t> order(episodes_.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  auto key_of = [&](uint64_t i) {
    return std::string_view(heap_).substr(episodes_[i].key_offset, episodes_[i].key_size);
  };
  std::sort(order.begin(), order.end(),
            [&](uint64_t a, uint64_t b) { return key_of(a) < key_of(b); });

  std::string meta = header_to_json(header_, stream_order_).dump();
  CheckpointHeader h{};
  std::memcpy(h.magic, kCheckpointMagic, sizeof h.magic);
  h.format_version = kFormatVersion;
  h.section_count = kCheckpointSections;
  h.version = header_.version;
  h.episode_count = episodes_.size();
  h.block_count = blocks_.size();
  // An empty table's data() may be null, which memcpy and the CRC must not see.
  auto bytes_of = [](const void* data, size_t size) {
    return size ? std::string_view(static_cast<const char*>(data), size) : std::string_view("", 0);
  };
  const std::string_view parts[kCheckpointSections] = {
      meta, bytes_of(episodes_.data(), episodes_.size() * sizeof(EpisodeRow)),
      bytes_of(blocks_.data(), blocks_.size() * sizeof(BlockRow)),
      bytes_of(order.data(), order.size() * sizeof(uint64_t)),
      bytes_of(heap_.data(), heap_.size())};
  std::string out(sizeof h, '\0');
  for (int s = 0; s < kCheckpointSections; ++s) {
    while (out.size() % 8) out.push_back('\0');  // rows stay 8-byte aligned in the mapping
    h.sections[s].offset = out.size();
    h.sections[s].size = parts[s].size();
    h.sections[s].crc32c = crc32c(parts[s].data(), parts[s].size());
    out.append(parts[s]);
  }
  h.header_crc32c = crc32c(&h, offsetof(CheckpointHeader, header_crc32c));
  std::memcpy(out.data(), &h, sizeof h);
  return out;
}

Status write_checkpoint(const fs::path& dataset, const Manifest& manifest) {
  CheckpointBuilder builder(manifest);
  builder.add_table(manifest.episodes);
  std::error_code ec;
  std::filesystem::create_directories(dataset / layout::kCheckpointsDir, ec);
  return write_file_atomic(layout::checkpoint_path(dataset, manifest.version), builder.finish());
}

// --- Index ------------------------------------------------------------------------------------

CheckpointIndex::~CheckpointIndex() {
  if (data_) ::munmap(const_cast<uint8_t*>(data_), size_);
}

Result<std::shared_ptr<const CheckpointIndex>> CheckpointIndex::open(const fs::path& file,
                                                                     const std::string& where) {
  auto corrupt = [&](const std::string& why) {
    return make_error(StatusCode::kCorrupt, where + ": " + why);
  };
  Fd fd(::open(file.c_str(), O_RDONLY | O_CLOEXEC));
  if (!fd) return errno_error("cannot open checkpoint", file);
  struct stat st {};
  if (::fstat(fd.get(), &st) != 0) return errno_error("cannot stat", file);
  std::shared_ptr<CheckpointIndex> index(new CheckpointIndex());
  index->where_ = where;
  index->size_ = uint64_t(st.st_size);
  if (index->size_ < sizeof(CheckpointHeader)) return corrupt("truncated (no header)");
  void* map = ::mmap(nullptr, index->size_, PROT_READ, MAP_PRIVATE, fd.get(), 0);
  if (map == MAP_FAILED) return errno_error("cannot map checkpoint", file);
  index->data_ = static_cast<const uint8_t*>(map);

  CheckpointHeader h;
  std::memcpy(&h, index->data_, sizeof h);
  if (std::memcmp(h.magic, kCheckpointMagic, sizeof h.magic) != 0)
    return corrupt("not a pmp checkpoint (bad magic)");
  if (h.header_crc32c != crc32c(&h, offsetof(CheckpointHeader, header_crc32c)))
    return corrupt("header checksum mismatch");
  if (int(h.format_version) > kFormatVersion)
    return make_error(StatusCode::kUnsupported,
                      where + ": written by a newer pmp (format version " +
                          std::to_string(h.format_version) + "; this pmp reads up to " +
                          std::to_string(kFormatVersion) + ")");
  if (h.format_version != 2 || h.section_count != kCheckpointSections)
    return corrupt("format version " + std::to_string(h.format_version));
  const char* names[kCheckpointSections] = {"meta", "episode table", "block table", "key index",
                                            "heap"};
  std::string_view part[kCheckpointSections];
  for (int s = 0; s < kCheckpointSections; ++s) {
    const auto& sec = h.sections[s];
    if (sec.offset % 8 || sec.offset > index->size_ || sec.size > index->size_ - sec.offset)
      return corrupt(std::string(names[s]) + " lies past the end of the " +
                     std::to_string(index->size_) + "-byte file (truncated)");
    part[s] = {reinterpret_cast<const char*>(index->data_ + sec.offset), size_t(sec.size)};
    if (crc32c(part[s].data(), part[s].size()) != sec.crc32c)
      return corrupt(std::string(names[s]) + " checksum mismatch");
  }
  // Sections follow each other with only zero padding to 8 bytes between them, and the file
  // ends with the last: so every byte of the file is covered by a checksum or checked here.
  uint64_t expect = sizeof(CheckpointHeader);
  for (int s = 0; s < kCheckpointSections; ++s) {
    const auto& sec = h.sections[s];
    if (sec.offset < expect || sec.offset - expect >= 8)
      return corrupt(std::string(names[s]) + " is not where the previous section ends");
    for (uint64_t b = expect; b < sec.offset; ++b)
      if (index->data_[b] != 0)
        return corrupt("non-zero padding before the " + std::string(names[s]));
    expect = sec.offset + sec.size;
  }
  if (expect != index->size_)
    return corrupt("the file is " + std::to_string(index->size_) + " bytes, its sections end at " +
                   std::to_string(expect) + " (appended to)");
  if (part[kEpisodes].size() != h.episode_count * sizeof(EpisodeRow) ||
      part[kBlocks].size() != h.block_count * sizeof(BlockRow) ||
      part[kKeyIndex].size() != h.episode_count * sizeof(uint64_t))
    return corrupt("table sizes disagree with the header's counts");
  index->episodes_ = {reinterpret_cast<const EpisodeRow*>(part[kEpisodes].data()),
                      size_t(h.episode_count)};
  index->block_rows_ = {reinterpret_cast<const BlockRow*>(part[kBlocks].data()),
                        size_t(h.block_count)};
  index->key_index_ = {reinterpret_cast<const uint64_t*>(part[kKeyIndex].data()),
                       size_t(h.episode_count)};
  index->heap_ = part[kHeap];

  Manifest& m = index->header_;
  try {
    const json j = json::parse(part[kMeta]);
    const std::string p = "checkpoint";
    if (get<std::string>(j, "format", p) != "pmp-dataset")
      throw FieldError("checkpoint.format: not 'pmp-dataset'");
    m.format_version = get<int>(j, "format_version", p);
    m.version = get<int64_t>(j, "version", p);
    if (m.version != h.version) throw FieldError("checkpoint.version: differs from the header");
    m.created_utc = get<std::string>(j, "created_utc", p);
    m.writer = get<std::string>(j, "writer", p);
    m.attrs = get_object(j, "attrs", p);
    for (const auto& f : get_array(j, "files", p))
      m.files.push_back(checked_file_name(f, p + ".files[]"));
    for (const auto& [name, s] : get_object(j, "streams", p).items())
      m.streams[name] = stream_from_json(name, s, p + ".streams." + name);
    for (const auto& [name, s] : get_object(j, "stats", p).items())
      m.stats[name] = stats_from_json(name, s, m.streams, p + ".stats." + name);
    for (const auto& s : get_array(j, "stream_order", p)) {
      auto name = get_as<std::string>(s, p + ".stream_order[]");
      auto it = m.streams.find(name);
      if (it == m.streams.end())
        throw FieldError(p + ".stream_order: '" + name + "' is not declared");
      index->stream_order_.push_back(name);
      index->stream_specs_.push_back(&it->second);
    }
  } catch (const std::exception& e) {
    return corrupt(e.what());
  }

  // Rows: every reference in range, blocks cover each stream's steps in order, keys unique.
  const uint64_t heap = index->heap_.size();
  const size_t streams = index->stream_order_.size();
  for (size_t i = 0; i < index->episodes_.size(); ++i) {
    const EpisodeRow& e = index->episodes_[i];
    auto bad = [&](const std::string& why) {
      return corrupt("episode " + std::to_string(i) + ": " + why);
    };
    if (e.key_offset > heap || e.key_size > heap - e.key_offset || e.key_size == 0 ||
        e.aux_offset > heap || e.aux_size > heap - e.aux_offset)
      return bad("key or metadata outside the heap");
    if (e.num_steps < 0) return bad("negative step count");
    if (e.first_block > h.block_count || e.block_count > h.block_count - e.first_block)
      return bad("blocks outside the block table");
    int64_t next = 0;
    int64_t stream = -1;
    for (uint64_t r = e.first_block; r < e.first_block + e.block_count; ++r) {
      const BlockRow& b = index->block_rows_[r];
      if (b.stream >= streams || b.file >= m.files.size())
        return bad("stream or file index out of range");
      if (int64_t(b.stream) != stream) {
        if (int64_t(b.stream) < stream || (stream >= 0 && next != e.num_steps))
          return bad("blocks must cover each stream's steps in order without gaps");
        stream = b.stream;
        next = 0;
      }
      if (b.begin != next || b.end <= b.begin || b.offset > (uint64_t(1) << 50) ||
          b.size > (uint64_t(1) << 40))
        return bad("blocks must cover each stream's steps in order without gaps");
      next = b.end;
    }
    if (stream >= 0 && next != e.num_steps)
      return bad("blocks must cover each stream's steps in order without gaps");
  }
  std::vector<bool> seen(index->episodes_.size());
  for (size_t k = 0; k < index->key_index_.size(); ++k) {
    const uint64_t i = index->key_index_[k];
    if (i >= seen.size() || seen[i]) return corrupt("key index is not a permutation");
    seen[i] = true;
    if (k > 0 && !(index->key(index->key_index_[k - 1]) < index->key(i)))
      return corrupt("episode keys are not unique and sorted in the key index");
  }
  // Checking touched every page; hand them back, so that resident memory grows only with what
  // is read from here on (the pages stay in the page cache and fault back in on access).
  ::madvise(const_cast<uint8_t*>(index->data_), index->size_, MADV_DONTNEED);
  return std::shared_ptr<const CheckpointIndex>(std::move(index));
}

std::string_view CheckpointIndex::key(size_t i) const {
  return heap_.substr(episodes_[i].key_offset, episodes_[i].key_size);
}

std::string_view CheckpointIndex::aux(size_t i) const {
  return heap_.substr(episodes_[i].aux_offset, episodes_[i].aux_size);
}

std::span<const BlockRow> CheckpointIndex::blocks(size_t i) const {
  return block_rows_.subspan(episodes_[i].first_block, episodes_[i].block_count);
}

std::optional<size_t> CheckpointIndex::find(std::string_view k) const {
  auto it = std::lower_bound(key_index_.begin(), key_index_.end(), k,
                             [&](uint64_t i, std::string_view want) { return key(i) < want; });
  if (it == key_index_.end() || key(*it) != k) return std::nullopt;
  return size_t(*it);
}

EpisodeInfo CheckpointIndex::decode(size_t i) const {
  EpisodeInfo e;
  e.index = int64_t(i);
  e.key = std::string(key(i));
  e.num_steps = num_steps(i);
  const std::string path = where_ + ": episode " + std::to_string(i);
  try {
    episode_aux_from_json(json::parse(aux(i)), e, path);
  } catch (const std::exception& x) {
    throw std::runtime_error(path + ": " + x.what());
  }
  for (const BlockRow& b : blocks(i)) e.blocks[stream_order_[b.stream]].push_back(block_ref(b));
  return e;
}

BlockRef CheckpointIndex::block_ref(const BlockRow& b) const {
  const StreamSpec& spec = *stream_specs_[b.stream];
  return {b.file,  b.offset, b.size,  uint64_t(b.end - b.begin) * uint64_t(spec.step_bytes()),
          b.begin, b.end,    b.crc32c};
}

}  // namespace pmp::formats::detail
