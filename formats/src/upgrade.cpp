// upgrade_dataset (format 1 -> 2) and compact_dataset: both write one checkpoint of the latest
// version and remove what it replaces; neither touches a data file.
#include "upgrade.hpp"

#include "checkpoint.hpp"
#include "file_io.hpp"
#include "layout.hpp"
#include "storage.hpp"

namespace pmp::formats {

namespace fs = std::filesystem;

namespace detail {

Result<UpgradeReport> upgrade_locked(const fs::path& path) {
  UpgradeReport report;
  Listing listing = list_storage(path);
  report.from_format = listing.format();
  report.to_format = kFormatVersion;
  if (listing.format() == 0)
    return make_error(StatusCode::kNotFound, "dataset " + path.string() + ": no committed version");
  // A crash after the checkpoint was published but before the manifests were removed leaves
  // both; format 2 wins, so only the removal is left to do.
  if (listing.format() == 1) {
    auto m = load_version(path, -1);
    if (!m.ok()) return m.status();
    m->format_version = kFormatVersion;
    PMP_RETURN_IF_ERROR(write_checkpoint(path, *m));
    PMP_RETURN_IF_ERROR(fsync_path(path));
  }
  const auto state = load_version(path, -1);  // proves the checkpoint opens before removing
  if (!state.ok()) return state.status();
  report.version = state->version;
  report.episodes = int64_t(state->episodes.size());
  std::error_code ec;
  for (int64_t v : listing.manifests) {
    fs::remove(layout::manifest_path(path, v), ec);
    if (ec)
      return make_error(StatusCode::kIoError, "dataset " + path.string() + ": cannot remove " +
                                                  layout::manifest_name(v) + ": " + ec.message());
    ++report.manifests_removed;
  }
  if (!listing.manifests.empty()) (void)fsync_path(path / layout::kVersionsDir);
  return report;
}

}  // namespace detail

namespace {

/// The writer lock of an existing dataset directory.
Result<pmp::Fd> lock_existing(const fs::path& path, const std::string& doing) {
  std::error_code ec;
  if (!fs::is_directory(path, ec))
    return make_error(StatusCode::kNotFound, "dataset " + path.string() + ": no such directory");
  return detail::lock_dataset(path, doing);
}

}  // namespace

Result<UpgradeReport> upgrade_dataset(const fs::path& path) {
  auto lock = lock_existing(path, "upgrading");
  if (!lock.ok()) return lock.status();
  return detail::upgrade_locked(path);
}

Result<StorageInfo> compact_dataset(const fs::path& path) {
  auto lock = lock_existing(path, "compacting");
  if (!lock.ok()) return lock.status();
  if (detail::list_storage(path).format() == 1) {
    auto upgraded = detail::upgrade_locked(path);
    if (!upgraded.ok()) return upgraded.status();
  }
  const detail::Listing listing = detail::list_storage(path);
  if (listing.format() == 0)
    return make_error(StatusCode::kNotFound, "dataset " + path.string() + ": no committed version");
  if (listing.checkpoints.empty() || listing.checkpoints.back() != listing.latest()) {
    auto m = detail::load_version(path, -1);
    if (!m.ok()) return m.status();
    PMP_RETURN_IF_ERROR(detail::write_checkpoint(path, *m));
  }
  detail::prune_storage(path, WriterOptions{}.keep_versions);
  return storage_info(path);
}

}  // namespace pmp::formats
