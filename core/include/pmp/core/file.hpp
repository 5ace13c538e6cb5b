// Files with errors as Status: whole-file reads, atomic whole-file writes and the POSIX pieces
// they are made of. Every small file pmp writes beside a dataset or run (manifests,
// checkpoints, metrics, configurations, reports, PNGs) goes through write_file_atomic, so a
// crash leaves either the old file or the new one, never a torn one.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>

#include "pmp/core/status.hpp"

namespace pmp {

/// Writes `bytes` to `path` atomically: a uniquely named temporary file in the same
/// directory, fsync, rename over `path`, fsync of the directory. On failure the temporary file
/// is removed and the error names the path.
Status write_file_atomic(const std::filesystem::path& path, std::string_view bytes);

/// write_file_atomic for the exception tier: throws pmp::Error "cannot write <path>: <why>".
void write_file_atomic_or_throw(const std::filesystem::path& path, std::string_view bytes);

/// Reads a whole file; kNotFound if it does not exist.
Result<std::string> read_file(const std::filesystem::path& path);

/// read_file for the exception tier: throws pmp::Error with the path and the reason.
std::string read_file_or_throw(const std::filesystem::path& path);

/// Owns a POSIX file descriptor (closed on destruction).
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

/// "<what> <path>: <strerror(errno)>", kNotFound for ENOENT and kIoError otherwise.
Status errno_error(const std::string& what, const std::filesystem::path& path);
/// Reads exactly `size` bytes at `offset`; fewer available is a kCorrupt "truncated" error.
Status pread_exact(int fd, void* out, uint64_t size, uint64_t offset, const std::string& what);
/// Writes all bytes.
Status write_all(int fd, const void* data, uint64_t size, const std::filesystem::path& path);
/// fsync of a file or directory.
Status fsync_path(const std::filesystem::path& path);
/// A random lowercase hex string of n characters (for temporary and session names; reseeded
/// after fork so a child never repeats its parent's names).
std::string random_hex(int n);

}  // namespace pmp
