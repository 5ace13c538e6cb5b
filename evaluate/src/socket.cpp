// POSIX sockets for the policy server and client (socket.hpp).
#include "socket.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/uio.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <climits>
#include <cstring>
#include <stdexcept>

namespace pmp::evaluate::net {
namespace {

std::string address(const std::string& host, uint16_t port) {
  return (host.find(':') != std::string::npos ? "[" + host + "]" : host) + ":" +
         std::to_string(port);
}

struct AddrInfo {
  addrinfo* list = nullptr;
  ~AddrInfo() {
    if (list) freeaddrinfo(list);
  }
};

void resolve(const std::string& host, uint16_t port, bool passive, AddrInfo& out) {
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  hints.ai_flags = passive ? AI_PASSIVE : 0;
  const std::string service = std::to_string(port);
  const int rc =
      getaddrinfo(host.empty() ? nullptr : host.c_str(), service.c_str(), &hints, &out.list);
  if (rc != 0)
    throw std::runtime_error("cannot resolve " + address(host, port) + ": " + gai_strerror(rc));
}

int remaining_ms(Clock::time_point deadline) {
  const auto left =
      std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now()).count();
  return int(std::clamp<int64_t>(left, 0, 1 << 30));
}

// Waits for `events` on fd (or stop_fd readable) until the deadline.
IoResult wait_for(int fd, short events, Clock::time_point deadline, int stop_fd) {
  for (;;) {
    pollfd p[2] = {{fd, events, 0}, {stop_fd, POLLIN, 0}};
    const int ms = remaining_ms(deadline);
    const int rc = ::poll(p, stop_fd >= 0 ? 2 : 1, ms);
    if (rc < 0) {
      if (errno == EINTR) continue;
      return IoResult::kError;
    }
    if (stop_fd >= 0 && (p[1].revents & POLLIN)) return IoResult::kStopped;
    if (rc == 0) {
      if (Clock::now() >= deadline) return IoResult::kTimeout;
      continue;  // poll's millisecond clamp ended before the deadline
    }
    if (p[0].revents & (events | POLLHUP | POLLERR)) return IoResult::kOk;
  }
}

}  // namespace

void Fd::reset() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
}

void set_nodelay(int fd) {
  const int one = 1;
  ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
}

namespace {

// Resolves host:port and tries each address in turn: a socket, then `use` (connect, or bind
// and listen), which returns an empty string on success or why it failed. Throws
// "cannot <verb> <host:port>: <the last address's reason>" when none worked.
template <class Use>
Fd first_usable_address(const std::string& host, uint16_t port, bool passive,
                        const std::string& verb, Use use) {
  AddrInfo ai;
  resolve(host, port, passive, ai);
  std::string last = "no address";
  for (addrinfo* a = ai.list; a; a = a->ai_next) {
    Fd fd(::socket(a->ai_family, a->ai_socktype | SOCK_CLOEXEC, a->ai_protocol));
    if (!fd) {
      last = std::strerror(errno);
      continue;
    }
    last = use(fd, a);
    if (last.empty()) return fd;
  }
  throw std::runtime_error("cannot " + verb + " " + address(host, port) + ": " + last);
}

}  // namespace

Fd connect_tcp(const std::string& host, uint16_t port, double timeout_s) {
  return first_usable_address(host, port, false, "connect to", [&](Fd& fd, addrinfo* a) {
    // Non-blocking connect bounded by the timeout, then back to blocking.
    const int flags = ::fcntl(fd.get(), F_GETFL);
    ::fcntl(fd.get(), F_SETFL, flags | O_NONBLOCK);
    int rc = ::connect(fd.get(), a->ai_addr, a->ai_addrlen);
    if (rc != 0 && errno == EINPROGRESS) {
      const auto deadline =
          Clock::now() + std::chrono::microseconds(int64_t(std::max(0.001, timeout_s) * 1e6));
      if (wait_for(fd.get(), POLLOUT, deadline, -1) != IoResult::kOk)
        return std::string("timed out");
      int err = 0;
      socklen_t len = sizeof err;
      ::getsockopt(fd.get(), SOL_SOCKET, SO_ERROR, &err, &len);
      rc = err == 0 ? 0 : -1;
      errno = err;
    }
    if (rc != 0) return std::string(std::strerror(errno));
    ::fcntl(fd.get(), F_SETFL, flags);
    set_nodelay(fd.get());
    return std::string();
  });
}

Fd listen_tcp(const std::string& host, uint16_t port, int backlog) {
  return first_usable_address(host, port, true, "listen on", [&](Fd& fd, addrinfo* a) {
    const int one = 1;
    ::setsockopt(fd.get(), SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    if (::bind(fd.get(), a->ai_addr, a->ai_addrlen) != 0 || ::listen(fd.get(), backlog) != 0)
      return std::string(std::strerror(errno));
    return std::string();
  });
}

uint16_t local_port(int fd) {
  sockaddr_storage s{};
  socklen_t len = sizeof s;
  if (::getsockname(fd, reinterpret_cast<sockaddr*>(&s), &len) != 0) return 0;
  if (s.ss_family == AF_INET) return ntohs(reinterpret_cast<sockaddr_in*>(&s)->sin_port);
  if (s.ss_family == AF_INET6) return ntohs(reinterpret_cast<sockaddr_in6*>(&s)->sin6_port);
  return 0;
}

IoResult wait_readable(int fd, double timeout_s, int stop_fd) {
  const auto deadline = timeout_s > 0
                            ? Clock::now() + std::chrono::microseconds(int64_t(timeout_s * 1e6))
                            : Clock::time_point::max();
  return wait_for(fd, POLLIN, deadline, stop_fd);
}

IoResult read_exact(int fd, std::span<uint8_t> out, Clock::time_point deadline, int stop_fd) {
  size_t got = 0;
  while (got < out.size()) {
    // Try first: on a busy connection the data is usually there, and poll costs a syscall.
    const ssize_t n = ::recv(fd, out.data() + got, out.size() - got, MSG_DONTWAIT);
    if (n > 0) {
      got += size_t(n);
      continue;
    }
    if (n == 0) return IoResult::kClosed;
    if (errno == EINTR) continue;
    if (errno != EAGAIN && errno != EWOULDBLOCK)
      return errno == ECONNRESET ? IoResult::kClosed : IoResult::kError;
    const IoResult w = wait_for(fd, POLLIN, deadline, stop_fd);
    if (w != IoResult::kOk) return w;
  }
  return IoResult::kOk;
}

IoResult write_frame(int fd, const wire::OutFrame& f, Clock::time_point deadline, int stop_fd) {
  std::vector<iovec> iov;
  iov.reserve(2 + f.payload.size());
  iov.push_back({const_cast<uint8_t*>(f.prefix.data()), f.prefix.size()});
  if (!f.header.empty()) iov.push_back({const_cast<char*>(f.header.data()), f.header.size()});
  for (const auto& p : f.payload)
    if (!p.empty()) iov.push_back({const_cast<uint8_t*>(p.data()), p.size()});
  size_t first = 0;
  while (first < iov.size()) {
    msghdr msg{};
    msg.msg_iov = iov.data() + first;
    msg.msg_iovlen = std::min<size_t>(iov.size() - first, IOV_MAX);
    const ssize_t n = ::sendmsg(fd, &msg, MSG_NOSIGNAL | MSG_DONTWAIT);
    if (n < 0) {
      if (errno == EINTR) continue;
      if (errno != EAGAIN && errno != EWOULDBLOCK)
        return errno == EPIPE || errno == ECONNRESET ? IoResult::kClosed : IoResult::kError;
      const IoResult w = wait_for(fd, POLLOUT, deadline, stop_fd);
      if (w != IoResult::kOk) return w;
      continue;
    }
    auto left = size_t(n);
    while (first < iov.size() && left >= iov[first].iov_len) left -= iov[first++].iov_len;
    if (left > 0) {
      iov[first].iov_base = static_cast<uint8_t*>(iov[first].iov_base) + left;
      iov[first].iov_len -= left;
    }
  }
  return IoResult::kOk;
}

void linger_close(Fd& fd, double max_s, size_t max_bytes) {
  if (!fd) return;
  ::shutdown(fd.get(), SHUT_WR);
  const auto deadline = Clock::now() + std::chrono::microseconds(int64_t(max_s * 1e6));
  uint8_t scratch[16384];
  size_t drained = 0;
  while (drained < max_bytes && wait_for(fd.get(), POLLIN, deadline, -1) == IoResult::kOk) {
    const ssize_t n = ::recv(fd.get(), scratch, sizeof scratch, MSG_DONTWAIT);
    if (n == 0 || (n < 0 && errno != EINTR && errno != EAGAIN && errno != EWOULDBLOCK)) break;
    if (n > 0) drained += size_t(n);
  }
  fd.reset();
}

IoResult read_body(int fd, InFrame& f, Clock::time_point deadline, int stop_fd) {
  f.header.resize(f.prefix.header_bytes);
  IoResult r = read_exact(fd, {reinterpret_cast<uint8_t*>(f.header.data()), f.header.size()},
                          deadline, stop_fd);
  if (r != IoResult::kOk) return r;
  constexpr size_t kStep = 1u << 20;
  const auto n = size_t(f.prefix.payload_bytes);
  f.payload.clear();
  size_t got = 0;
  while (got < n) {
    const size_t want = std::min(kStep, n - got);
    f.payload.resize(got + want);
    r = read_exact(fd, {f.payload.data() + got, want}, deadline, stop_fd);
    if (r != IoResult::kOk) return r;
    got += want;
  }
  return IoResult::kOk;
}

}  // namespace pmp::evaluate::net
