#include "file_io.hpp"

#include <fcntl.h>
#include <sys/file.h>

#include "layout.hpp"

namespace pmp::formats::detail {

Result<Fd> lock_dataset(const std::filesystem::path& root, const std::string& doing) {
  const std::filesystem::path lock_path = root / layout::kLockFile;
  Fd lock(::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644));
  if (!lock) return errno_error("cannot open lock file", lock_path);
  if (::flock(lock.get(), LOCK_EX | LOCK_NB) != 0)
    return make_error(StatusCode::kBusy, "dataset " + root.string() + ": another writer holds " +
                                             lock_path.string() + "; not " + doing);
  return lock;
}

}  // namespace pmp::formats::detail
