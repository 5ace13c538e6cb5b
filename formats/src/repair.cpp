// Finding and removing what an interrupted writer left behind.
#include <algorithm>
#include <set>

#include "checkpoint.hpp"
#include "file_io.hpp"
#include "layout.hpp"
#include "pmp/formats/dataset.hpp"
#include "storage.hpp"

namespace pmp::formats {

namespace fs = std::filesystem;

namespace {

/// Data files referenced by a committed version, or nullopt if none can be loaded (then no
/// data file may be called uncommitted).
std::optional<std::set<std::string>> referenced_data_files(const fs::path& path) {
  const detail::Listing listing = detail::list_storage(path);
  std::set<std::string> names;
  if (listing.format() == 1) {
    for (int64_t v : listing.manifests) {
      auto bytes = pmp::read_file(layout::manifest_path(path, v));
      if (!bytes.ok()) continue;
      auto m = parse_manifest(*bytes, layout::manifest_name(v));
      if (!m.ok()) continue;
      names.insert(m->files.begin(), m->files.end());
    }
    return names;
  }
  if (listing.format() == 0) return names;
  // Format 2: the file list only grows, so the latest version names every older one's files.
  auto m = detail::load_version(path, -1);
  if (!m.ok()) return std::nullopt;
  names.insert(m->files.begin(), m->files.end());
  return names;
}

Status set_aside(const fs::path& from, const std::function<void(const std::string&)>& action,
                 const std::string& why) {
  std::error_code ec;
  const fs::path dir = from.parent_path() / layout::kCorruptDir;
  fs::create_directories(dir, ec);
  const fs::path to = dir / from.filename();
  fs::rename(from, to, ec);
  if (ec)
    return make_error(StatusCode::kIoError, "cannot move " + from.string() + ": " + ec.message());
  action("moved unreadable " + from.string() + " to " + to.string() + " (" + why + ")");
  (void)pmp::fsync_path(from.parent_path());
  return OkStatus();
}

}  // namespace

std::vector<fs::path> uncommitted_files(const fs::path& path) {
  std::vector<fs::path> out;
  std::error_code ec;
  const std::pair<const char*, const char*> index_dirs[] = {{layout::kVersionsDir, ".pmpm"},
                                                            {layout::kLogDir, ".pmpl"},
                                                            {layout::kCheckpointsDir, ".pmpc"}};
  for (const auto& [dir, ext] : index_dirs)
    for (const auto& entry : fs::directory_iterator(path / dir, ec)) {
      const auto name = entry.path().filename().string();
      if (entry.is_regular_file(ec) && !layout::parse_version_file_name(name, ext))
        out.push_back(entry.path());
    }
  if (const auto referenced = referenced_data_files(path)) {
    for (const auto& entry : fs::directory_iterator(path / layout::kDataDir, ec)) {
      if (entry.is_regular_file(ec) && !referenced->count(entry.path().filename().string()))
        out.push_back(entry.path());
    }
  }
  std::sort(out.begin(), out.end());
  return out;
}

Status repair_dataset(const fs::path& path, const std::function<void(const std::string&)>& action) {
  std::error_code ec;
  if (!fs::is_directory(path / layout::kVersionsDir, ec) &&
      !fs::is_directory(path / layout::kLogDir, ec) &&
      !fs::is_directory(path / layout::kCheckpointsDir, ec))
    return make_error(StatusCode::kNotFound, "dataset " + path.string() + ": not a pmp dataset");
  auto lock = detail::lock_dataset(path, "repairing");
  if (!lock.ok()) return lock.status();

  bool moved = false;
  const detail::Listing listing = detail::list_storage(path);
  if (listing.format() == 1) {
    // Newest manifests that do not parse are set aside (never deleted) until one opens.
    for (auto versions = listing.manifests; !versions.empty(); versions.pop_back()) {
      auto opened = Dataset::open(path, {.version = versions.back(), .cache_bytes = 0});
      if (opened.ok() || opened.status().code != StatusCode::kCorrupt) break;
      PMP_RETURN_IF_ERROR(
          set_aside(layout::manifest_path(path, versions.back()), action, opened.status().message));
      moved = true;
    }
  } else if (listing.format() == 2) {
    // Checkpoints are derived: an unreadable one is set aside when the log can replace it.
    for (int64_t c : listing.checkpoints) {
      const fs::path file = layout::checkpoint_path(path, c);
      auto index = detail::CheckpointIndex::open(file, file.string());
      if (index.ok() || index.status().code != StatusCode::kCorrupt) continue;
      PMP_RETURN_IF_ERROR(set_aside(file, action, index.status().message));
      moved = true;
    }
    // Then the newest log records that do not apply, until the latest version opens.
    for (auto log = detail::list_storage(path).log; !log.empty(); log.pop_back()) {
      auto opened = Dataset::open(path, {.version = -1, .cache_bytes = 0});
      if (opened.ok() || opened.status().code != StatusCode::kCorrupt) break;
      PMP_RETURN_IF_ERROR(
          set_aside(layout::log_path(path, log.back()), action, opened.status().message));
      moved = true;
    }
  }

  for (const auto& file : uncommitted_files(path)) {
    const bool is_data = file.parent_path().filename() == layout::kDataDir;
    if (is_data && moved) {
      action("kept " + file.string() +
             " (a commit was set aside and may reference it; run repair again to remove it)");
      continue;
    }
    fs::remove(file, ec);
    if (ec)
      return make_error(StatusCode::kIoError,
                        "cannot remove " + file.string() + ": " + ec.message());
    action("removed uncommitted " + file.string());
  }
  (void)pmp::fsync_path(path / layout::kDataDir);
  return OkStatus();
}

}  // namespace pmp::formats
