#include "pmp/core/file.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <random>

#include "pmp/core/error.hpp"

namespace pmp {

Fd::~Fd() {
  if (fd_ >= 0) ::close(fd_);
}

Fd& Fd::operator=(Fd&& o) noexcept {
  if (this != &o) {
    if (fd_ >= 0) ::close(fd_);
    fd_ = o.release();
  }
  return *this;
}

Status errno_error(const std::string& what, const std::filesystem::path& path) {
  const int e = errno;
  return make_error(e == ENOENT ? StatusCode::kNotFound : StatusCode::kIoError,
                    what + " " + path.string() + ": " + std::strerror(e));
}

Result<std::string> read_file(const std::filesystem::path& path) {
  Fd fd(::open(path.c_str(), O_RDONLY | O_CLOEXEC));
  if (!fd) return errno_error("cannot open", path);
  struct stat st {};
  if (::fstat(fd.get(), &st) != 0) return errno_error("cannot stat", path);
  std::string bytes(static_cast<size_t>(st.st_size), '\0');
  PMP_RETURN_IF_ERROR(pread_exact(fd.get(), bytes.data(), bytes.size(), 0, path.string()));
  return bytes;
}

std::string read_file_or_throw(const std::filesystem::path& path) {
  return value_or_throw(read_file(path));
}

Status pread_exact(int fd, void* out, uint64_t size, uint64_t offset, const std::string& what) {
  auto* p = static_cast<char*>(out);
  uint64_t done = 0;
  while (done < size) {
    const ssize_t n = ::pread(fd, p + done, size - done, static_cast<off_t>(offset + done));
    if (n < 0) {
      if (errno == EINTR) continue;
      return make_error(StatusCode::kIoError, what + ": read failed: " + std::strerror(errno));
    }
    if (n == 0)
      return make_error(StatusCode::kCorrupt, what + ": truncated (wanted " + std::to_string(size) +
                                                  " bytes at offset " + std::to_string(offset) +
                                                  ", file ends after " +
                                                  std::to_string(offset + done) + ")");
    done += static_cast<uint64_t>(n);
  }
  return OkStatus();
}

Status write_all(int fd, const void* data, uint64_t size, const std::filesystem::path& path) {
  const auto* p = static_cast<const char*>(data);
  uint64_t done = 0;
  while (done < size) {
    const ssize_t n = ::write(fd, p + done, size - done);
    if (n < 0) {
      if (errno == EINTR) continue;
      return errno_error("cannot write", path);
    }
    done += static_cast<uint64_t>(n);
  }
  return OkStatus();
}

Status fsync_path(const std::filesystem::path& path) {
  Fd fd(::open(path.c_str(), O_RDONLY | O_CLOEXEC));
  if (!fd) return errno_error("cannot open for fsync", path);
  if (::fsync(fd.get()) != 0) return errno_error("cannot fsync", path);
  return OkStatus();
}

std::string random_hex(int n) {
  // Reseeded when the pid changes: a forked child must not repeat its parent's names.
  static thread_local pid_t seeded_for = -1;
  static thread_local std::mt19937_64 rng;
  if (seeded_for != ::getpid()) {
    seeded_for = ::getpid();
    std::random_device rd;
    rng.seed((uint64_t(rd()) << 32) ^ rd() ^ (uint64_t(seeded_for) << 16) ^
             uint64_t(std::chrono::steady_clock::now().time_since_epoch().count()));
  }
  static const char* digits = "0123456789abcdef";
  std::string s(static_cast<size_t>(n), '0');
  for (auto& c : s) c = digits[rng() & 15];
  return s;
}

Status write_file_atomic(const std::filesystem::path& path, std::string_view bytes) {
  const auto dir = path.has_parent_path() ? path.parent_path() : std::filesystem::path(".");
  const auto tmp = dir / ("." + path.filename().string() + ".tmp-" + random_hex(8));
  {
    Fd fd(::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644));
    if (!fd) return errno_error("cannot create", tmp);
    PMP_RETURN_IF_ERROR(write_all(fd.get(), bytes.data(), bytes.size(), tmp));
    if (::fsync(fd.get()) != 0) return errno_error("cannot fsync", tmp);
  }
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    Status s = errno_error("cannot rename to " + path.string() + " from", tmp);
    ::unlink(tmp.c_str());
    return s;
  }
  return fsync_path(dir);
}

void write_file_atomic_or_throw(const std::filesystem::path& path, std::string_view bytes) {
  const Status s = write_file_atomic(path, bytes);
  if (!s.ok()) throw Error(s.code, "cannot write " + path.string() + ": " + s.message);
}

}  // namespace pmp
