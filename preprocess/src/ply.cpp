// Binary little-endian PLY writer (preprocess/ply.hpp).
#include "pmp/preprocess/ply.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <bit>
#include <cerrno>
#include <cstring>
#include <random>
#include <string>
#include <vector>

namespace pmp::preprocess {

namespace {

Status io_error(const std::filesystem::path& path, const char* what) {
  return make_error(StatusCode::kIoError, "cannot " + std::string(what) + " " + path.string() +
                                              ": " + std::strerror(errno));
}

Status write_all(int fd, const void* data, size_t size, const std::filesystem::path& path) {
  const auto* p = static_cast<const uint8_t*>(data);
  while (size > 0) {
    const ssize_t n = ::write(fd, p, size);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return io_error(path, "write");
    p += n;
    size -= static_cast<size_t>(n);
  }
  return OkStatus();
}

}  // namespace

Status write_ply(const std::filesystem::path& path, std::span<const float> xyz,
                 std::span<const uint8_t> rgb) {
  static_assert(std::endian::native == std::endian::little, "the PLY body is written as is");
  if (xyz.size() % 3 != 0)
    return make_error(StatusCode::kInvalidArgument, "write_ply: xyz is not [M,3]");
  const size_t m = xyz.size() / 3;
  const bool color = !rgb.empty();
  if (color && rgb.size() != xyz.size())
    return make_error(StatusCode::kInvalidArgument, "write_ply: rgb is not [M,3] like xyz");

  std::string header = "ply\nformat binary_little_endian 1.0\ncomment written by pmp\n";
  header += "element vertex " + std::to_string(m) + "\n";
  header += "property float x\nproperty float y\nproperty float z\n";
  if (color) header += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
  header += "end_header\n";

  const size_t row = 12 + (color ? 3 : 0);
  std::vector<uint8_t> body(m * row);
  for (size_t i = 0; i < m; ++i) {
    std::memcpy(body.data() + i * row, xyz.data() + 3 * i, 12);
    if (color) std::memcpy(body.data() + i * row + 12, rgb.data() + 3 * i, 3);
  }

  // A unique temporary name beside the target, so the rename is atomic (same file system).
  std::random_device rd;
  const std::filesystem::path tmp =
      path.parent_path() / ("." + path.filename().string() + ".tmp-" + std::to_string(rd()));
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  if (fd < 0) return io_error(tmp, "create");
  Status s = write_all(fd, header.data(), header.size(), tmp);
  if (s.ok()) s = write_all(fd, body.data(), body.size(), tmp);
  if (s.ok() && ::fsync(fd) != 0) s = io_error(tmp, "fsync");
  if (::close(fd) != 0 && s.ok()) s = io_error(tmp, "close");
  if (s.ok() && std::rename(tmp.c_str(), path.c_str()) != 0) s = io_error(path, "rename onto");
  if (!s.ok()) ::unlink(tmp.c_str());
  return s;
}

}  // namespace pmp::preprocess
