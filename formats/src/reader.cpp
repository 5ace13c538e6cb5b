// Dataset: the read side. Opens one committed version and serves step ranges of streams.
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cstring>
#include <list>
#include <mutex>
#include <set>
#include <unordered_map>

#include "file_io.hpp"
#include "layout.hpp"
#include "pmp/formats/codec.hpp"
#include "pmp/formats/dataset.hpp"
#include "storage.hpp"

namespace pmp::formats {

namespace fs = std::filesystem;

int64_t Array::elements() const {
  int64_t n = 1;
  for (int64_t d : shape) n *= d;
  return n;
}

std::vector<float> Array::to_float32(double scale) const {
  std::vector<float> out(static_cast<size_t>(elements()));
  auto convert = [&](auto tag) {
    using T = decltype(tag);
    auto v = as<T>();
    const size_t n = std::min(out.size(), v.size());
    for (size_t i = 0; i < n; ++i) out[i] = static_cast<float>(v[i] * scale);
  };
  switch (dtype) {
    case DType::kFloat32: {
      auto v = as<float>();
      std::copy(v.begin(), v.begin() + std::min(out.size(), v.size()), out.begin());
      break;
    }
    case DType::kFloat16: {
      auto v = as<uint16_t>();
      for (size_t i = 0; i < out.size() && i < v.size(); ++i) out[i] = half_to_float(v[i]);
      break;
    }
    case DType::kFloat64: {
      auto v = as<double>();
      for (size_t i = 0; i < out.size() && i < v.size(); ++i) out[i] = static_cast<float>(v[i]);
      break;
    }
    case DType::kUInt8:
      convert(uint8_t{});
      break;
    case DType::kUInt16:
      convert(uint16_t{});
      break;
    case DType::kInt16:
      convert(int16_t{});
      break;
    case DType::kInt32:
      convert(int32_t{});
      break;
    case DType::kInt64:
      convert(int64_t{});
      break;
  }
  return out;
}

double depth_metres_per_unit(const StreamSpec& spec) {
  if (spec.dtype != DType::kUInt16) return 1.0;
  auto it = spec.attrs.find("depth_scale");
  if (it != spec.attrs.end() && it->is_number() && it->get<double>() > 0) return it->get<double>();
  return 1.0;
}

struct Dataset::Impl {
  fs::path path;
  Manifest manifest;
  OpenOptions options;

  // Data files, opened on first use. A missing or foreign file is reported when first read.
  struct DataFile {
    std::once_flag opened;
    pmp::Fd fd;
    uint64_t size = 0;
    Status status;
  };
  std::vector<std::unique_ptr<DataFile>> files;

  // LRU cache of decoded blocks, keyed by the block's position in the manifest.
  struct CacheKey {
    int64_t episode;
    const BlockRef* block;
    bool operator==(const CacheKey& o) const { return block == o.block; }
  };
  struct CacheKeyHash {
    size_t operator()(const CacheKey& k) const { return std::hash<const void*>()(k.block); }
  };
  using CacheEntry = std::pair<CacheKey, std::shared_ptr<const std::vector<uint8_t>>>;
  mutable std::mutex cache_mutex;
  mutable std::list<CacheEntry> lru;
  mutable std::unordered_map<CacheKey, std::list<CacheEntry>::iterator, CacheKeyHash> cache_index;
  mutable size_t cache_used = 0;

  std::string describe(int64_t episode, std::string_view stream, const BlockRef& b) const {
    const auto& e = manifest.episodes[static_cast<size_t>(episode)];
    return episode_context(path, episode, e.key) + ", stream '" + std::string(stream) +
           "', chunk steps [" + std::to_string(b.begin) + ", " + std::to_string(b.end) +
           ") in data/" + manifest.files[b.file] + " at offset " + std::to_string(b.offset);
  }

  const DataFile& data_file(uint32_t index) const {
    DataFile& f = *files[index];
    std::call_once(f.opened, [&] {
      const fs::path p = path / layout::kDataDir / manifest.files[index];
      f.fd = pmp::Fd(::open(p.c_str(), O_RDONLY | O_CLOEXEC));
      if (!f.fd) {
        f.status = errno == ENOENT
                       ? make_error(StatusCode::kNotFound,
                                    "data file data/" + manifest.files[index] + " is missing")
                       : pmp::errno_error("cannot open data file", p);
        return;
      }
      struct stat st {};
      if (::fstat(f.fd.get(), &st) != 0) {
        f.status = pmp::errno_error("cannot stat", p);
        return;
      }
      f.size = static_cast<uint64_t>(st.st_size);
      char header[layout::kDataHeaderBytes] = {};
      if (f.size < layout::kDataHeaderBytes ||
          !pmp::pread_exact(f.fd.get(), header, sizeof header, 0, p.string()).ok() ||
          std::memcmp(header, layout::kDataMagic, sizeof layout::kDataMagic) != 0 ||
          header[8] < 1 || header[8] > kDataFormatVersion ||
          std::any_of(header + 9, header + sizeof header, [](char c) { return c != 0; })) {
        f.status = make_error(StatusCode::kCorrupt,
                              "data file data/" + manifest.files[index] + " has no pmp header");
      }
    });
    return f;
  }

  /// Reads the stored bytes of a block, checks the checksum, decodes into `out`.
  Status decode(int64_t episode, std::string_view stream, const StreamSpec& spec, const BlockRef& b,
                std::span<uint8_t> out) const {
    const DataFile& f = data_file(b.file);
    auto fail = [&](StatusCode code, const std::string& why) {
      return make_error(code, describe(episode, stream, b) + ": " + why);
    };
    if (!f.status.ok()) return fail(f.status.code, f.status.message);
    if (b.offset < layout::kDataHeaderBytes || b.offset + b.size > f.size)
      return fail(StatusCode::kCorrupt, "block of " + std::to_string(b.size) +
                                            " bytes lies past the end of the " +
                                            std::to_string(f.size) + "-byte file (truncated)");
    static thread_local std::vector<uint8_t> stored;
    stored.resize(b.size);
    Status s = pmp::pread_exact(f.fd.get(), stored.data(), b.size, b.offset, "read");
    if (!s.ok()) return fail(s.code, s.message);
    const uint32_t crc = crc32c(stored.data(), stored.size());
    if (crc != b.crc32c) {
      char msg[96];
      std::snprintf(msg, sizeof msg, "checksum mismatch (manifest %08x, stored bytes %08x)",
                    b.crc32c, crc);
      return fail(StatusCode::kCorrupt, msg);
    }
    s = decode_block(spec, stored, b.end - b.begin, out);
    if (!s.ok()) return fail(s.code, s.message);
    return OkStatus();
  }

  Result<std::shared_ptr<const std::vector<uint8_t>>> decoded_block(int64_t episode,
                                                                    std::string_view stream,
                                                                    const StreamSpec& spec,
                                                                    const BlockRef& b) const {
    const CacheKey key{episode, &b};
    if (options.cache_bytes > 0) {
      std::lock_guard lock(cache_mutex);
      if (auto it = cache_index.find(key); it != cache_index.end()) {
        lru.splice(lru.begin(), lru, it->second);
        return it->second->second;
      }
    }
    auto buffer = std::make_shared<std::vector<uint8_t>>(b.raw_size);
    PMP_RETURN_IF_ERROR(decode(episode, stream, spec, b, *buffer));
    if (options.cache_bytes > 0 && b.raw_size <= options.cache_bytes / 2) {
      std::lock_guard lock(cache_mutex);
      if (!cache_index.count(key)) {
        lru.emplace_front(key, buffer);
        cache_index[key] = lru.begin();
        cache_used += b.raw_size;
        while (cache_used > options.cache_bytes && !lru.empty()) {
          cache_used -= lru.back().second->size();
          cache_index.erase(lru.back().first);
          lru.pop_back();
        }
      }
    }
    return std::shared_ptr<const std::vector<uint8_t>>(std::move(buffer));
  }
};

Dataset::Dataset(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Dataset::~Dataset() = default;

Result<std::shared_ptr<Dataset>> Dataset::open(const fs::path& path, OpenOptions options) {
  std::error_code ec;
  if (!fs::is_directory(path, ec))
    return make_error(StatusCode::kNotFound, "dataset " + path.string() + ": no such directory");
  auto manifest = detail::load_version(path, options.version);
  if (!manifest.ok()) return manifest.status();
  auto impl = std::make_unique<Impl>();
  impl->path = path;
  impl->manifest = std::move(manifest).value();
  impl->options = options;
  for (size_t i = 0; i < impl->manifest.files.size(); ++i)
    impl->files.push_back(std::make_unique<Impl::DataFile>());
  return std::shared_ptr<Dataset>(new Dataset(std::move(impl)));
}

const fs::path& Dataset::path() const { return impl_->path; }
const Manifest& Dataset::manifest() const { return impl_->manifest; }

int64_t Dataset::total_steps() const {
  int64_t n = 0;
  const EpisodeTable& table = episodes();
  for (size_t i = 0; i < table.size(); ++i) n += table.num_steps(i);
  return n;
}

const StreamSpec* Dataset::stream(std::string_view name) const {
  auto it = impl_->manifest.streams.find(std::string(name));
  return it == impl_->manifest.streams.end() ? nullptr : &it->second;
}

std::vector<std::string> Dataset::cameras() const {
  std::set<std::string> names;
  for (const auto& e : episodes())
    for (const auto& [name, _] : e.cameras) names.insert(name);
  for (const auto& [name, _] : impl_->manifest.streams) {
    const auto slash = name.find('/');
    if (slash == std::string::npos) continue;
    const auto kind = name.substr(0, slash);
    if (kind == "rgb" || kind == "depth" || kind == "pointmap" || kind == "extrinsics")
      names.insert(name.substr(slash + 1));
  }
  return {names.begin(), names.end()};
}

std::string episode_label(int64_t index, std::string_view key) {
  return "episode " + std::to_string(index) + " ('" + std::string(key) + "')";
}

std::string episode_label(const EpisodeInfo& episode) {
  return episode_label(episode.index, episode.key);
}

std::string episode_context(const fs::path& dataset, int64_t index, std::string_view key) {
  return "dataset " + dataset.string() + ": " + episode_label(index, key);
}

std::string episode_context(const Dataset& dataset, const EpisodeInfo& episode) {
  return episode_context(dataset.path(), episode.index, episode.key);
}

Status Dataset::read(int64_t episode, std::string_view stream, int64_t begin, int64_t end,
                     void* out, size_t out_bytes) const {
  const Manifest& m = impl_->manifest;
  // Built only on failure: read() is on the training hot path.
  auto who = [&] {
    return "dataset " + impl_->path.string() + ": episode " + std::to_string(episode);
  };
  if (episode < 0 || episode >= int64_t(m.episodes.size()))
    return make_error(StatusCode::kNotFound, who() + " does not exist (" +
                                                 std::to_string(m.episodes.size()) + " episodes)");
  const EpisodeInfo& e = m.episodes[static_cast<size_t>(episode)];
  auto blocks_it = e.blocks.find(stream);
  if (blocks_it == e.blocks.end())
    return make_error(StatusCode::kNotFound, episode_context(impl_->path, episode, e.key) +
                                                 " has no stream '" + std::string(stream) + "'");
  const StreamSpec& spec = m.streams.at(blocks_it->first);
  if (begin < 0 || end < begin || end > e.num_steps)
    return make_error(StatusCode::kInvalidArgument,
                      episode_context(impl_->path, episode, e.key) + ", stream '" +
                          std::string(stream) + "': steps [" + std::to_string(begin) + ", " +
                          std::to_string(end) + ") outside [0, " + std::to_string(e.num_steps) +
                          ")");
  const auto step_bytes = static_cast<uint64_t>(spec.step_bytes());
  if (out_bytes != uint64_t(end - begin) * step_bytes)
    return make_error(StatusCode::kInvalidArgument,
                      episode_context(impl_->path, episode, e.key) + ", stream '" +
                          std::string(stream) + "': buffer of " + std::to_string(out_bytes) +
                          " bytes for " + std::to_string(end - begin) + " steps of " +
                          std::to_string(step_bytes) + " bytes");
  if (begin == end) return OkStatus();  // `out` may be null for an empty range
  const auto& blocks = blocks_it->second;
  // First block whose end is past `begin`.
  auto it = std::upper_bound(blocks.begin(), blocks.end(), begin,
                             [](int64_t step, const BlockRef& b) { return step < b.end; });
  auto* dst = static_cast<uint8_t*>(out);
  for (; it != blocks.end() && it->begin < end; ++it) {
    const BlockRef& b = *it;
    const int64_t lo = std::max(begin, b.begin), hi = std::min(end, b.end);
    uint8_t* target = dst + uint64_t(lo - begin) * step_bytes;
    if (lo == b.begin && hi == b.end) {  // whole block: decode straight into the caller's buffer
      PMP_RETURN_IF_ERROR(
          impl_->decode(episode, stream, spec, b, {target, static_cast<size_t>(b.raw_size)}));
      continue;
    }
    auto decoded = impl_->decoded_block(episode, stream, spec, b);
    if (!decoded.ok()) return decoded.status();
    std::memcpy(target, (*decoded)->data() + uint64_t(lo - b.begin) * step_bytes,
                uint64_t(hi - lo) * step_bytes);
  }
  return OkStatus();
}

Result<Array> Dataset::read_array(int64_t episode, std::string_view stream, int64_t begin,
                                  int64_t end) const {
  const StreamSpec* spec = this->stream(stream);
  if (!spec)
    return make_error(StatusCode::kNotFound, "dataset " + impl_->path.string() + ": no stream '" +
                                                 std::string(stream) + "'");
  if (end < begin) return make_error(StatusCode::kInvalidArgument, "end < begin");
  Array a;
  a.dtype = spec->dtype;
  a.shape.push_back(end - begin);
  a.shape.insert(a.shape.end(), spec->shape.begin(), spec->shape.end());
  a.bytes.resize(static_cast<size_t>((end - begin) * spec->step_bytes()));
  PMP_RETURN_IF_ERROR(read(episode, stream, begin, end, a.bytes.data(), a.bytes.size()));
  return a;
}

Result<Array> Dataset::read_array(int64_t episode, std::string_view stream) const {
  if (episode < 0 || episode >= int64_t(episodes().size()))
    return make_error(StatusCode::kNotFound, "dataset " + impl_->path.string() + ": episode " +
                                                 std::to_string(episode) + " does not exist");
  return read_array(episode, stream, 0, episodes()[static_cast<size_t>(episode)].num_steps);
}

std::vector<ChunkView> Dataset::chunks_in_storage_order() const {
  // Blocks of one episode sharing a step range form a chunk.
  std::map<std::tuple<int64_t, int64_t, int64_t>, ChunkView> chunks;
  for (const auto& e : episodes()) {
    for (const auto& [stream, blocks] : e.blocks) {
      for (const auto& b : blocks) {
        auto& c = chunks[{e.index, b.begin, b.end}];
        c.episode = e.index;
        c.begin = b.begin;
        c.end = b.end;
        c.blocks.emplace_back(stream, &b);
      }
    }
  }
  std::vector<ChunkView> out;
  out.reserve(chunks.size());
  for (auto& [_, c] : chunks) out.push_back(std::move(c));
  auto first = [](const ChunkView& c) {
    const BlockRef* best = c.blocks.front().second;
    for (const auto& [_, b] : c.blocks)
      if (std::tie(b->file, b->offset) < std::tie(best->file, best->offset)) best = b;
    return std::make_pair(best->file, best->offset);
  };
  std::stable_sort(out.begin(), out.end(),
                   [&](const ChunkView& a, const ChunkView& b) { return first(a) < first(b); });
  return out;
}

int64_t Dataset::verify(const std::function<void(const std::string&)>& problem,
                        const std::function<void(size_t, size_t)>& progress) const {
  int64_t problems = 0;
  std::vector<uint8_t> buffer;
  const auto chunks = chunks_in_storage_order();
  for (size_t i = 0; i < chunks.size(); ++i) {
    const ChunkView& chunk = chunks[i];
    for (const auto& [stream, b] : chunk.blocks) {
      buffer.resize(b->raw_size);
      Status s =
          impl_->decode(chunk.episode, stream, impl_->manifest.streams.at(stream), *b, buffer);
      if (!s.ok()) {
        ++problems;
        problem(s.message);
      }
    }
    if (progress) progress(i + 1, chunks.size());
  }
  return problems;
}

}  // namespace pmp::formats
