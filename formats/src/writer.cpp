// DatasetWriter and EpisodeWriter: the write side. Blocks go to append-only data files; a
// commit makes them visible by writing a new manifest version atomically.
#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstring>
#include <mutex>
#include <set>

#include "checkpoint.hpp"
#include "file_io.hpp"
#include "layout.hpp"
#include "pmp/core/file.hpp"
#include "pmp/core/time.hpp"
#include "pmp/formats/codec.hpp"
#include "pmp/formats/dataset.hpp"
#include "storage.hpp"
#include "upgrade.hpp"

namespace pmp::formats {

namespace fs = std::filesystem;

namespace {

bool same_layout(const StreamSpec& a, const StreamSpec& b) {
  return a.dtype == b.dtype && a.shape == b.shape;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
struct DatasetWriter::Impl {
  fs::path path;
  WriterOptions options;
  pmp::Fd lock;
  Manifest manifest;  // committed state plus finished episodes
  int64_t committed_version = 0;
  bool dirty = false;
  int finished_since_commit = 0;
  std::chrono::steady_clock::time_point last_commit = std::chrono::steady_clock::now();
  // Format 2: what the next log record holds, and how far the log runs past the checkpoint.
  detail::CommitDelta delta;
  // Statistics as of the last commit; the manifest's are these merged with delta.stats, the
  // same sum a reader's replay computes.
  std::map<std::string, StreamStats> committed_stats;
  int64_t commits_since_checkpoint = 0;
  uint64_t tail_bytes = 0;
  std::set<std::string> keys;
  // Episodes being written now (any number, from any threads): new keys and extended indices.
  std::set<std::string> open_keys;
  std::set<int64_t> open_extends;
  // Guards everything above and below: episode writers encode blocks in parallel and take the
  // lock only to append a block to the data file and to publish a finished episode.
  std::mutex mutex;

  // The data file blocks are appended to; files of this session not yet fsynced.
  pmp::Fd data_fd;
  uint32_t data_index = 0;
  uint64_t data_size = 0;
  std::string session = pmp::random_hex(8);
  int data_seq = 0;
  std::vector<pmp::Fd> unsynced;

  std::string where() const { return "dataset " + path.string(); }

  Status open_data_file() {
    if (data_fd) unsynced.push_back(std::move(data_fd));
    char name[64];
    fs::path p;
    for (int attempt = 0; !data_fd && attempt < 8; ++attempt) {
      if (attempt > 0) session = pmp::random_hex(8);  // a name taken by a crashed writer
      std::snprintf(name, sizeof name, "v%08lld-%s-%04d.pmpd",
                    static_cast<long long>(committed_version + 1), session.c_str(), data_seq);
      p = path / layout::kDataDir / name;
      data_fd = pmp::Fd(::open(p.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644));
      if (!data_fd && errno != EEXIST) break;
    }
    if (!data_fd) return pmp::errno_error("cannot create data file", p);
    ++data_seq;
    char header[layout::kDataHeaderBytes] = {};
    std::memcpy(header, layout::kDataMagic, sizeof layout::kDataMagic);
    header[8] = static_cast<char>(kDataFormatVersion);
    PMP_RETURN_IF_ERROR(pmp::write_all(data_fd.get(), header, sizeof header, p));
    data_size = sizeof header;
    data_index = static_cast<uint32_t>(manifest.files.size());
    manifest.files.emplace_back(name);
    dirty = true;
    return OkStatus();
  }

  /// Appends stored bytes to the current data file; fills file, offset, size, crc of `ref`.
  Status write_block(std::span<const uint8_t> bytes, BlockRef& ref) {
    const uint32_t crc = crc32c(bytes.data(), bytes.size());  // outside the lock
    std::lock_guard guard(mutex);
    if (!data_fd || data_size + bytes.size() > options.data_file_bytes) {
      PMP_RETURN_IF_ERROR(open_data_file());
    }
    const fs::path p = path / layout::kDataDir / manifest.files[data_index];
    PMP_RETURN_IF_ERROR(pmp::write_all(data_fd.get(), bytes.data(), bytes.size(), p));
    ref.file = data_index;
    ref.offset = data_size;
    ref.size = bytes.size();
    ref.crc32c = crc;
    data_size += bytes.size();
    return OkStatus();
  }

  /// Call with `mutex` held.
  Status commit_locked() {
    if (!dirty) return OkStatus();
    // 1. Data first: every byte a commit will reference is on disk before the commit.
    if (data_fd && ::fsync(data_fd.get()) != 0)
      return pmp::errno_error("cannot fsync data file in", path);
    for (auto& fd : unsynced)
      if (::fsync(fd.get()) != 0) return pmp::errno_error("cannot fsync data file in", path);
    unsynced.clear();
    PMP_RETURN_IF_ERROR(pmp::fsync_path(path / layout::kDataDir));
    // 2. The commit, atomically (temporary name, fsync, rename, fsync of the directory):
    // format 2 writes only what changed; format 1 rewrites the whole manifest.
    const int64_t version = committed_version + 1;
    const std::string created = pmp::utc_now();
    const int64_t previous_version = manifest.version;
    const std::string previous_created = manifest.created_utc, previous_writer = manifest.writer;
    manifest.version = version;
    manifest.created_utc = created;
    manifest.writer = options.writer;
    Status written;
    if (options.format_version == 1) {
      written =
          write_file_atomic(layout::manifest_path(path, version), serialize_manifest(manifest));
    } else {
      const std::string record = detail::serialize_log_record(manifest, delta);
      written = write_file_atomic(layout::log_path(path, version), record);
      tail_bytes += record.size();
    }
    if (!written.ok()) {  // nothing was published: the next commit retries the same version
      manifest.version = previous_version;
      manifest.created_utc = previous_created;
      manifest.writer = previous_writer;
      return written;
    }
    committed_version = version;
    dirty = false;
    finished_since_commit = 0;
    last_commit = std::chrono::steady_clock::now();
    delta = {manifest.files.size(), manifest.episodes.size(), {}, {}, {}, false};
    committed_stats = manifest.stats;
    if (options.format_version == 1) {
      prune_versions();
      return OkStatus();
    }
    if (++commits_since_checkpoint >= std::max(1, options.checkpoint_every_commits) ||
        tail_bytes >= options.checkpoint_every_bytes)
      return checkpoint_locked();
    return OkStatus();
  }

  /// Folds the log into a checkpoint of the committed version, then maps it as the base of
  /// the writer's own table (so the next checkpoint copies rows instead of re-encoding).
  /// Call with `mutex` held and nothing uncommitted.
  Status checkpoint_locked() {
    PMP_RETURN_IF_ERROR(detail::write_checkpoint(path, manifest));
    commits_since_checkpoint = 0;
    tail_bytes = 0;
    detail::prune_storage(path, options.keep_versions);
    // Open episode writers hold copies and indices, never references into the table, so the
    // table can be swapped under them.
    const fs::path file = layout::checkpoint_path(path, manifest.version);
    auto index =
        detail::CheckpointIndex::open(file, where() + ": checkpoint " + file.filename().string());
    if (!index.ok()) return index.status();
    manifest.episodes = EpisodeTable(std::move(index).value());
    return OkStatus();
  }

  /// Format 1: keeps the newest `keep_versions` manifests. Data is never deleted here, so
  /// readers that hold an older version in memory keep reading it.
  void prune_versions() {
    if (options.keep_versions <= 0) return;
    auto versions = list_versions(path);
    const auto keep = static_cast<size_t>(options.keep_versions);
    for (size_t i = 0; i + keep < versions.size(); ++i) {
      std::error_code ec;
      fs::remove(layout::manifest_path(path, versions[i]), ec);
    }
  }
};

// ---------------------------------------------------------------------------------------------
struct EpisodeWriter::Impl {
  DatasetWriter::Impl* writer = nullptr;
  bool extend = false;  // adding streams to an existing episode
  bool finished = false;
  EpisodeInfo info;  // for extend: a copy of the existing episode
  int64_t chunk_steps = 1;
  int64_t flushed = 0;  // steps written out as chunks

  struct Column {
    const StreamSpec* spec;
    std::vector<uint8_t> buffer;  // raw steps from `consumed` on are [flushed, appended)
    size_t consumed = 0;          // bytes at the front already flushed (compacted lazily)
    int64_t appended = 0;         // steps appended so far
    StatsAccumulator stats;
    std::vector<BlockRef> blocks;
  };
  std::vector<Column> columns;
  std::map<std::string, size_t, std::less<>> column_index;

  std::string where(std::string_view stream = {}) const {
    std::string s = writer->where() + ": episode '" + info.key + "'";
    if (!stream.empty()) s += ", stream '" + std::string(stream) + "'";
    return s;
  }

  Status flush(int64_t steps) {
    for (auto& c : columns) {
      const auto bytes = static_cast<size_t>(steps * c.spec->step_bytes());
      auto encoded = encode_block(*c.spec, {c.buffer.data() + c.consumed, bytes}, steps);
      if (!encoded.ok())
        return make_error(encoded.status().code,
                          where(c.spec->name) + ": " + encoded.status().message);
      BlockRef ref;
      ref.begin = flushed;
      ref.end = flushed + steps;
      ref.raw_size = bytes;
      PMP_RETURN_IF_ERROR(writer->write_block(*encoded, ref));
      c.blocks.push_back(ref);
      c.consumed += bytes;
      if (c.consumed * 2 >= c.buffer.size()) {  // compact rarely: moves less than it keeps
        c.buffer.erase(c.buffer.begin(),
                       c.buffer.begin() + static_cast<std::ptrdiff_t>(c.consumed));
        c.consumed = 0;
      }
    }
    flushed += steps;
    return OkStatus();
  }

  Status flush_full_chunks() {
    int64_t ready = INT64_MAX;
    for (const auto& c : columns) ready = std::min(ready, c.appended);
    while (ready - flushed >= chunk_steps) PMP_RETURN_IF_ERROR(flush(chunk_steps));
    return OkStatus();
  }
};

EpisodeWriter::EpisodeWriter(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

EpisodeWriter::~EpisodeWriter() {
  if (!impl_ || impl_->finished) return;
  DatasetWriter::Impl& d = *impl_->writer;
  std::lock_guard guard(d.mutex);
  if (impl_->extend)
    d.open_extends.erase(impl_->info.index);
  else
    d.open_keys.erase(impl_->info.key);
}

Status EpisodeWriter::append(std::string_view stream, const void* data, size_t bytes) {
  Impl& w = *impl_;
  if (w.finished) return make_error(StatusCode::kInvalidArgument, w.where() + ": already finished");
  auto it = w.column_index.find(stream);
  if (it == w.column_index.end())
    return make_error(StatusCode::kInvalidArgument,
                      w.where(stream) + ": not one of the streams this episode was begun with");
  auto& c = w.columns[it->second];
  const auto step_bytes = static_cast<size_t>(c.spec->step_bytes());
  if (bytes % step_bytes != 0)
    return make_error(
        StatusCode::kInvalidArgument,
        w.where(stream) + ": " + std::to_string(bytes) + " bytes is not a whole number of " +
            std::to_string(step_bytes) + "-byte steps (" + std::string(dtype_name(c.spec->dtype)) +
            " shape [" +
            [&] {
              std::string s;
              for (size_t i = 0; i < c.spec->shape.size(); ++i)
                s += (i ? "," : "") + std::to_string(c.spec->shape[i]);
              return s;
            }() +
            "])");
  const auto steps = static_cast<int64_t>(bytes / step_bytes);
  if (w.extend && c.appended + steps > w.info.num_steps)
    return make_error(
        StatusCode::kInvalidArgument,
        w.where(stream) + ": more steps than the episode's " + std::to_string(w.info.num_steps));
  const auto* p = static_cast<const uint8_t*>(data);
  c.buffer.insert(c.buffer.end(), p, p + bytes);
  c.stats.add(data, steps);
  c.appended += steps;
  return w.flush_full_chunks();
}

void EpisodeWriter::set_language(std::vector<LanguageSegment> segments) {
  impl_->info.language = std::move(segments);
}
void EpisodeWriter::set_metadata(nlohmann::json metadata) {
  impl_->info.metadata = std::move(metadata);
}
void EpisodeWriter::set_camera(const std::string& name, const Intrinsics& intrinsics) {
  impl_->info.cameras[name] = intrinsics;
}

Status EpisodeWriter::finish() {
  Impl& w = *impl_;
  if (w.finished) return make_error(StatusCode::kInvalidArgument, w.where() + ": already finished");
  const int64_t steps = w.columns.empty() ? w.info.num_steps : w.columns.front().appended;
  for (const auto& c : w.columns) {
    const int64_t expected = w.extend ? w.info.num_steps : steps;
    if (c.appended != expected)
      return make_error(StatusCode::kInvalidArgument,
                        w.where(c.spec->name) + ": has " + std::to_string(c.appended) +
                            " steps, the episode has " + std::to_string(expected));
  }
  if (!w.info.metadata.is_object())
    return make_error(StatusCode::kInvalidArgument, w.where() + ": metadata must be a JSON object");
  for (const auto& l : w.info.language)
    if (l.start < 0 || l.end < l.start || l.end > steps)
      return make_error(StatusCode::kInvalidArgument,
                        w.where() + ": language segment '" + l.text + "' [" +
                            std::to_string(l.start) + ", " + std::to_string(l.end) +
                            ") outside the episode's " + std::to_string(steps) + " steps");
  for (const auto& [name, c] : w.info.cameras)
    if (c.width <= 0 || c.height <= 0)
      return make_error(StatusCode::kInvalidArgument,
                        w.where() + ": camera '" + name + "' has no size");
  if (steps > w.flushed) PMP_RETURN_IF_ERROR(w.flush(steps - w.flushed));

  DatasetWriter::Impl& d = *w.writer;
  std::lock_guard guard(d.mutex);
  EpisodeInfo* target = nullptr;
  if (w.extend) {
    target = &d.manifest.episodes.mutable_at(static_cast<size_t>(w.info.index));
    target->cameras.insert(w.info.cameras.begin(), w.info.cameras.end());
    if (size_t(w.info.index) < d.delta.first_episode)  // else the record holds it whole
      for (auto& c : w.columns) d.delta.extended[w.info.index].insert(c.spec->name);
  } else {
    w.info.index = static_cast<int64_t>(d.manifest.episodes.size());
    w.info.num_steps = steps;
    d.manifest.episodes.push_back(w.info);
    d.keys.insert(w.info.key);
    target = &d.manifest.episodes.mutable_at(d.manifest.episodes.size() - 1);
  }
  for (auto& c : w.columns) {
    const std::string& name = c.spec->name;
    target->blocks[name] = std::move(c.blocks);
    d.delta.stats[name].merge(c.stats.finish());
    StreamStats total = d.committed_stats[name];
    total.merge(d.delta.stats[name]);
    d.manifest.stats[name] = std::move(total);
  }
  w.finished = true;
  if (w.extend)
    d.open_extends.erase(w.info.index);
  else
    d.open_keys.erase(w.info.key);
  d.dirty = true;
  const double since_commit =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - d.last_commit).count();
  if (++d.finished_since_commit >= std::max(1, d.options.commit_every_episodes) ||
      (d.options.commit_every_seconds > 0 && since_commit >= d.options.commit_every_seconds))
    return d.commit_locked();
  return OkStatus();
}

// ---------------------------------------------------------------------------------------------
DatasetWriter::DatasetWriter(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

DatasetWriter::~DatasetWriter() {
  if (!impl_) return;
  std::lock_guard guard(impl_->mutex);
  (void)impl_->commit_locked();
}

Result<std::unique_ptr<DatasetWriter>> DatasetWriter::open(const fs::path& path,
                                                           WriterOptions options) {
  auto impl = std::make_unique<Impl>();
  impl->path = path;
  impl->options = options;
  std::error_code ec;
  fs::create_directories(path / layout::kDataDir, ec);
  if (options.format_version == 1) {
    fs::create_directories(path / layout::kVersionsDir, ec);
  } else {
    fs::create_directories(path / layout::kLogDir, ec);
    if (!ec) fs::create_directories(path / layout::kCheckpointsDir, ec);
  }
  if (ec)
    return make_error(StatusCode::kIoError,
                      "dataset " + path.string() + ": cannot create: " + ec.message());
  auto lock = detail::lock_dataset(path, "opening a second writer");
  if (!lock.ok()) return lock.status();
  impl->lock = std::move(lock).value();
  if (options.format_version != 1 && options.format_version != kFormatVersion)
    return make_error(
        StatusCode::kInvalidArgument,
        impl->where() + ": cannot write format version " + std::to_string(options.format_version));
  detail::Listing listing = detail::list_storage(path);
  if (listing.format() == 1 && options.format_version != 1) {
    auto upgraded = detail::upgrade_locked(path);  // we hold LOCK
    if (!upgraded.ok()) return upgraded.status();
    listing = detail::list_storage(path);
  } else if (listing.format() == 2 && options.format_version == 1) {
    return make_error(StatusCode::kInvalidArgument,
                      impl->where() + ": is format 2; it cannot be written as format 1");
  }
  if (listing.format() != 0) {
    auto dataset = Dataset::open(path, {.version = -1, .cache_bytes = 0});
    if (!dataset.ok()) return dataset.status();
    impl->manifest = (*dataset)->manifest();
    impl->committed_version = impl->manifest.version;
    const EpisodeTable& table = impl->manifest.episodes;
    for (size_t i = 0; i < table.size(); ++i) impl->keys.emplace(table.key(i));
    const StorageInfo info = storage_info(path);
    impl->commits_since_checkpoint = info.tail_records;
    impl->tail_bytes = info.tail_bytes;
  }
  impl->delta = {impl->manifest.files.size(), impl->manifest.episodes.size(), {}, {}, {}, false};
  impl->committed_stats = impl->manifest.stats;
  (void)pmp::fsync_path(path);
  return std::unique_ptr<DatasetWriter>(new DatasetWriter(std::move(impl)));
}

const Manifest& DatasetWriter::manifest() const { return impl_->manifest; }

bool DatasetWriter::has_episode(std::string_view key) const {
  std::lock_guard guard(impl_->mutex);
  return impl_->keys.count(std::string(key)) > 0;
}

Status DatasetWriter::declare_stream(const StreamSpec& spec) {
  if (auto why = validate_stream_spec(spec); !why.empty())
    return make_error(StatusCode::kInvalidArgument, impl_->where() + ": " + why);
  std::lock_guard guard(impl_->mutex);
  auto& streams = impl_->manifest.streams;
  auto it = streams.find(spec.name);
  if (it == streams.end()) {
    streams[spec.name] = spec;
    impl_->delta.streams.insert(spec.name);
    impl_->dirty = true;
    return OkStatus();
  }
  if (!same_layout(it->second, spec))
    return make_error(StatusCode::kInvalidArgument,
                      impl_->where() + ": stream '" + spec.name + "' exists as " +
                          std::string(dtype_name(it->second.dtype)) + " with another shape");
  return OkStatus();
}

namespace {
Result<std::unique_ptr<EpisodeWriter::Impl>> make_columns(DatasetWriter::Impl& d,
                                                          const std::vector<std::string>& streams,
                                                          std::unique_ptr<EpisodeWriter::Impl> w) {
  int64_t step_bytes = 0;
  for (const auto& name : streams) {
    auto it = d.manifest.streams.find(name);
    if (it == d.manifest.streams.end())
      return make_error(StatusCode::kInvalidArgument,
                        d.where() + ": stream '" + name + "' is not declared");
    if (w->column_index.count(name))
      return make_error(StatusCode::kInvalidArgument, d.where() + ": stream '" + name + "' twice");
    w->column_index.emplace(name, w->columns.size());
    w->columns.push_back({&it->second, {}, 0, 0, StatsAccumulator(it->second), {}});
    step_bytes += it->second.step_bytes();
  }
  w->chunk_steps =
      std::max<int64_t>(1, int64_t(d.options.chunk_bytes) / std::max<int64_t>(1, step_bytes));
  return w;
}
}  // namespace

Result<std::unique_ptr<EpisodeWriter>> DatasetWriter::begin_episode(
    const std::string& key, const std::vector<std::string>& streams) {
  Impl& d = *impl_;
  if (key.empty())
    return make_error(StatusCode::kInvalidArgument, d.where() + ": empty episode key");
  std::lock_guard guard(d.mutex);
  if (d.keys.count(key))
    return make_error(StatusCode::kAlreadyExists, d.where() + ": episode '" + key + "' exists");
  if (d.open_keys.count(key))
    return make_error(StatusCode::kAlreadyExists,
                      d.where() + ": episode '" + key + "' is being written already");
  auto w = std::make_unique<EpisodeWriter::Impl>();
  w->writer = &d;
  w->info.key = key;
  auto made = make_columns(d, streams, std::move(w));
  if (!made.ok()) return made.status();
  d.open_keys.insert(key);
  return std::unique_ptr<EpisodeWriter>(new EpisodeWriter(std::move(made).value()));
}

Result<std::unique_ptr<EpisodeWriter>> DatasetWriter::extend_episode(
    int64_t episode, const std::vector<std::string>& streams) {
  Impl& d = *impl_;
  std::lock_guard guard(d.mutex);
  if (d.open_extends.count(episode))
    return make_error(StatusCode::kInvalidArgument,
                      d.where() + ": episode " + std::to_string(episode) + " is being extended");
  if (episode < 0 || episode >= int64_t(d.manifest.episodes.size()))
    return make_error(StatusCode::kNotFound,
                      d.where() + ": episode " + std::to_string(episode) + " does not exist");
  const EpisodeInfo& e = d.manifest.episodes[static_cast<size_t>(episode)];
  for (const auto& name : streams)
    if (e.has_stream(name))
      return make_error(StatusCode::kAlreadyExists,
                        d.where() + ": episode '" + e.key + "' already has stream '" + name + "'");
  auto w = std::make_unique<EpisodeWriter::Impl>();
  w->writer = &d;
  w->extend = true;
  w->info.index = e.index;
  w->info.key = e.key;
  w->info.num_steps = e.num_steps;
  auto made = make_columns(d, streams, std::move(w));
  if (!made.ok()) return made.status();
  d.open_extends.insert(episode);
  return std::unique_ptr<EpisodeWriter>(new EpisodeWriter(std::move(made).value()));
}

void DatasetWriter::set_attrs(nlohmann::json attrs) {
  std::lock_guard guard(impl_->mutex);
  impl_->manifest.attrs = std::move(attrs);
  impl_->delta.attrs = true;
  impl_->dirty = true;
}

Status DatasetWriter::commit() {
  std::lock_guard guard(impl_->mutex);
  return impl_->commit_locked();
}

Status DatasetWriter::close() {
  std::lock_guard guard(impl_->mutex);
  Status s = impl_->commit_locked();
  impl_->data_fd = {};
  impl_->lock = {};  // closing releases the flock
  return s;
}

}  // namespace pmp::formats
