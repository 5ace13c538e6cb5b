// Small POSIX file helpers with errors as Status. Private to pmp_formats.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>

#include "pmp/formats/status.hpp"

namespace pmp::formats::detail {

/// Owns a file descriptor.
class Fd {
 public:
  Fd() = default;
  explicit Fd(int fd) : fd_(fd) {}
  ~Fd();
  Fd(Fd&& o) noexcept : fd_(o.release()) {}
  Fd& operator=(Fd&& o) noexcept;
  int get() const { return fd_; }
  int release() {
    int f = fd_;
    fd_ = -1;
    return f;
  }
  explicit operator bool() const { return fd_ >= 0; }

 private:
  int fd_ = -1;
};

/// "<what> <path>: <strerror(errno)>"
Status errno_error(const std::string& what, const std::filesystem::path& path);

/// Reads a whole file.
Result<std::string> read_file(const std::filesystem::path& path);
/// Reads exactly `size` bytes at `offset`; fewer available is a kCorrupt "truncated" error.
Status pread_exact(int fd, void* out, uint64_t size, uint64_t offset, const std::string& what);
/// Writes all bytes.
Status write_all(int fd, const void* data, uint64_t size, const std::filesystem::path& path);
/// fsync of a file or directory.
Status fsync_path(const std::filesystem::path& path);
/// The current time as ISO 8601 UTC, e.g. "2026-12-13T08:31:19Z".
std::string utc_now();
/// Takes the dataset's writer lock (an exclusive flock on <root>/LOCK, created if absent);
/// kBusy naming `doing` if another process holds it. The lock lasts as long as the Fd.
Result<Fd> lock_dataset(const std::filesystem::path& root, const std::string& doing);
/// A random lowercase hex string of n characters.
std::string random_hex(int n);

}  // namespace pmp::formats::detail
