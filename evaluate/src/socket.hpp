// POSIX socket plumbing shared by the policy server and client: an owning descriptor, TCP
// connect/listen, and deadline-bounded frame reads and writes that a stop descriptor can
// interrupt. Internal to pmp::evaluate.
#pragma once

#include <chrono>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "pmp/evaluate/serve_protocol.hpp"

namespace pmp::evaluate::net {

using Clock = std::chrono::steady_clock;

/// An owned file descriptor, closed on destruction.
class Fd {
 public:
  Fd() = default;
  explicit Fd(int fd) : fd_(fd) {}
  ~Fd() { reset(); }
  Fd(Fd&& o) noexcept : fd_(o.release()) {}
  Fd& operator=(Fd&& o) noexcept {
    if (this != &o) {
      reset();
      fd_ = o.release();
    }
    return *this;
  }
  int get() const { return fd_; }
  explicit operator bool() const { return fd_ >= 0; }
  int release() {
    const int f = fd_;
    fd_ = -1;
    return f;
  }
  void reset();

 private:
  int fd_ = -1;
};

/// A TCP connection to host:port with TCP_NODELAY. Throws std::runtime_error naming the address.
Fd connect_tcp(const std::string& host, uint16_t port, double timeout_s);
/// A listening TCP socket bound to host:port (0: any free port). Throws std::runtime_error.
Fd listen_tcp(const std::string& host, uint16_t port, int backlog);
/// The local port of a bound socket.
uint16_t local_port(int fd);
/// TCP_NODELAY: a reply goes out at once instead of waiting for Nagle's algorithm.
void set_nodelay(int fd);

enum class IoResult {
  kOk,
  kClosed,   ///< the peer closed the connection (0 bytes at a frame boundary, or mid-frame)
  kTimeout,  ///< the deadline passed
  kStopped,  ///< the stop descriptor became readable
  kError,    ///< a socket error
};

/// Reads exactly out.size() bytes before `deadline`. `stop_fd` (-1: none) interrupts.
IoResult read_exact(int fd, std::span<uint8_t> out, Clock::time_point deadline, int stop_fd);
/// Waits until `fd` is readable (a request begins), `stop_fd` is readable, or `timeout_s`
/// passes (<= 0: forever).
IoResult wait_readable(int fd, double timeout_s, int stop_fd);
/// Writes prefix, header and payload pieces with writev before `deadline`.
IoResult write_frame(int fd, const wire::OutFrame& frame, Clock::time_point deadline, int stop_fd);

/// Closes after a reply the peer must still read: shuts down the sending side, then discards
/// what the peer sends (at most `max_bytes`, for at most `max_s` seconds) until it closes.
/// Closing with unread input would reset the connection, and the peer could lose the reply.
void linger_close(Fd& fd, double max_s, size_t max_bytes);

/// A received frame.
struct InFrame {
  wire::Prefix prefix;
  std::string header;
  std::vector<uint8_t> payload;
};

/// Reads the header and payload of a frame whose prefix is decoded, growing `payload` at
/// most 1 MiB ahead of the data received (a client that announces a large payload and sends
/// nothing holds no memory).
IoResult read_body(int fd, InFrame& frame, Clock::time_point deadline, int stop_fd);

}  // namespace pmp::evaluate::net
