// Finding and removing what an interrupted writer left behind.
#include <fcntl.h>
#include <sys/file.h>

#include <algorithm>
#include <set>

#include "file_io.hpp"
#include "layout.hpp"
#include "pmp/formats/dataset.hpp"

namespace pmp::formats {

namespace fs = std::filesystem;

namespace {

/// Data files referenced by any readable committed manifest.
std::set<std::string> referenced_data_files(const fs::path& path) {
  std::set<std::string> names;
  for (int64_t v : list_versions(path)) {
    auto bytes = detail::read_file(layout::manifest_path(path, v));
    if (!bytes.is_ok()) continue;
    auto m = parse_manifest(*bytes, layout::manifest_name(v));
    if (!m.is_ok()) continue;
    names.insert(m->files.begin(), m->files.end());
  }
  return names;
}

}  // namespace

std::vector<fs::path> uncommitted_files(const fs::path& path) {
  std::vector<fs::path> out;
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator(path / layout::kVersionsDir, ec)) {
    const auto name = entry.path().filename().string();
    if (entry.is_regular_file(ec) && !layout::parse_manifest_name(name)) out.push_back(entry.path());
  }
  const auto referenced = referenced_data_files(path);
  for (const auto& entry : fs::directory_iterator(path / layout::kDataDir, ec)) {
    if (entry.is_regular_file(ec) && !referenced.count(entry.path().filename().string()))
      out.push_back(entry.path());
  }
  std::sort(out.begin(), out.end());
  return out;
}

Status repair_dataset(const fs::path& path, const std::function<void(const std::string&)>& action) {
  std::error_code ec;
  if (!fs::is_directory(path / layout::kVersionsDir, ec))
    return make_error(StatusCode::kNotFound, "dataset " + path.string() + ": not a pmp dataset");
  const fs::path lock_path = path / layout::kLockFile;
  detail::Fd lock(::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644));
  if (!lock) return detail::errno_error("cannot open lock file", lock_path);
  if (::flock(lock.get(), LOCK_EX | LOCK_NB) != 0)
    return make_error(StatusCode::kBusy, "dataset " + path.string() +
                                             ": a writer is running (it holds LOCK); not repairing");

  // Newest manifests that do not parse are set aside (never deleted) until one opens.
  bool set_aside = false;
  for (auto versions = list_versions(path); !versions.empty(); versions.pop_back()) {
    const int64_t v = versions.back();
    auto opened = Dataset::open(path, {.version = v, .cache_bytes = 0});
    if (opened.is_ok() || opened.status().code != StatusCode::kCorrupt) break;
    const fs::path corrupt_dir = path / layout::kVersionsDir / layout::kCorruptDir;
    fs::create_directories(corrupt_dir, ec);
    const fs::path from = layout::manifest_path(path, v);
    const fs::path to = corrupt_dir / layout::manifest_name(v);
    fs::rename(from, to, ec);
    if (ec) return make_error(StatusCode::kIoError, "cannot move " + from.string() + ": " + ec.message());
    action("moved unreadable manifest " + from.string() + " to " + to.string() + " (" +
           opened.status().message + ")");
    set_aside = true;
  }
  (void)detail::fsync_path(path / layout::kVersionsDir);

  for (const auto& file : uncommitted_files(path)) {
    const bool is_data = file.parent_path().filename() == layout::kDataDir;
    if (is_data && set_aside) {
      action("kept " + file.string() +
             " (a manifest was set aside and may reference it; run repair again to remove it)");
      continue;
    }
    fs::remove(file, ec);
    if (ec) return make_error(StatusCode::kIoError, "cannot remove " + file.string() + ": " + ec.message());
    action("removed uncommitted " + file.string());
  }
  (void)detail::fsync_path(path / layout::kDataDir);
  return Status::ok();
}

}  // namespace pmp::formats
