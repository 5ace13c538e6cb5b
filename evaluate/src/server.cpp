// The policy server (server.hpp): an accept loop and one thread per connection, each reading
// frames, answering them with the ActionSource and writing the reply.
#include "pmp/evaluate/server.hpp"

#include <fcntl.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <list>
#include <mutex>
#include <thread>

#include "pmp/core/time.hpp"
#include "pmp/evaluate/serve_protocol.hpp"
#include "socket.hpp"

namespace pmp::evaluate {
namespace {

using net::Clock;
using net::IoResult;

Clock::duration seconds(double s) {
  return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
}

}  // namespace

struct PolicyServer::Impl {
  ActionSource& policy;
  ServerOptions options;
  net::Fd listener;
  int wake[2] = {-1, -1};  // stop(): written once, never read, so it stays readable for all
  std::atomic<bool> stopping{false};
  std::thread acceptor;
  std::mutex stop_mutex;

  struct Connection {
    net::Fd fd;
    std::thread thread;
    std::atomic<bool> done{false};
  };
  std::mutex mutex;  // connections
  std::list<std::unique_ptr<Connection>> connections;

  std::atomic<int64_t> open{0}, total{0}, busy{0}, requests{0}, actions{0}, errors{0}, buffered{0};

  Impl(ActionSource& p, ServerOptions o) : policy(p), options(std::move(o)) {}

  void log(const std::string& line) const {
    if (options.log) options.log(line);
  }
  Clock::time_point deadline() const { return Clock::now() + seconds(options.frame_timeout_s); }

  void accept_loop();
  void reap(bool all);
  void serve_connection(Connection& c, uint64_t number);
  // Returns false when the connection must close after the reply.
  bool answer(int fd, const net::InFrame& in, Clock::time_point first_byte,
              Clock::time_point received, uint64_t number);
  bool send(int fd, const wire::OutFrame& f) {
    return net::write_frame(fd, f, deadline(), wake[0]) == IoResult::kOk;
  }
  bool send_error(int fd, const wire::ProtocolError& e, const nlohmann::json& id, uint64_t number) {
    ++errors;
    log("connection " + std::to_string(number) + ": " + e.code + ": " + e.message);
    return send(fd, wire::make_error(e, id)) && !e.fatal;
  }
};

PolicyServer::PolicyServer(ActionSource& policy, ServerOptions options)
    : impl_(std::make_unique<Impl>(policy, std::move(options))) {
  auto& s = *impl_;
  if (s.options.max_clients < 1) throw std::invalid_argument("max_clients must be >= 1");
  if (s.options.max_frame_bytes < 4096)
    throw std::invalid_argument("max_frame_bytes must be >= 4096");
  if (::pipe2(s.wake, O_CLOEXEC) != 0) throw std::runtime_error("pipe2 failed");
  s.listener = net::listen_tcp(s.options.host, s.options.port, 64);
  s.options.port = net::local_port(s.listener.get());
}

PolicyServer::~PolicyServer() {
  stop();
  for (int fd : impl_->wake)
    if (fd >= 0) ::close(fd);
}

uint16_t PolicyServer::port() const { return impl_->options.port; }
const ServerOptions& PolicyServer::options() const { return impl_->options; }

void PolicyServer::start() {
  std::lock_guard<std::mutex> lock(impl_->stop_mutex);
  if (impl_->acceptor.joinable() || impl_->stopping) return;
  impl_->acceptor = std::thread([this] { impl_->accept_loop(); });
}

void PolicyServer::serve() { impl_->accept_loop(); }

void PolicyServer::stop() {
  auto& s = *impl_;
  std::lock_guard<std::mutex> lock(s.stop_mutex);
  if (!s.stopping.exchange(true)) {
    const char one = 1;
    [[maybe_unused]] const auto n = ::write(s.wake[1], &one, 1);
  }
  if (s.acceptor.joinable() && s.acceptor.get_id() != std::this_thread::get_id()) s.acceptor.join();
  {
    // Wake connections blocked in the kernel; their threads see `wake` and finish.
    std::lock_guard<std::mutex> c(s.mutex);
    for (auto& conn : s.connections)
      if (conn->fd) ::shutdown(conn->fd.get(), SHUT_RDWR);
  }
  s.reap(true);
}

ServerStats PolicyServer::stats() const {
  const auto& s = *impl_;
  return {s.open, s.total, s.busy, s.requests, s.actions, s.errors, s.buffered};
}

void PolicyServer::Impl::reap(bool all) {
  std::list<std::unique_ptr<Connection>> finished;
  {
    std::lock_guard<std::mutex> lock(mutex);
    for (auto it = connections.begin(); it != connections.end();) {
      if (all || (*it)->done) {
        finished.push_back(std::move(*it));
        it = connections.erase(it);
      } else {
        ++it;
      }
    }
  }
  for (auto& c : finished)
    if (c->thread.joinable()) c->thread.join();
}

void PolicyServer::Impl::accept_loop() {
  uint64_t number = 0;
  while (!stopping) {
    // Wake at least once a second to join finished connection threads.
    const IoResult r = net::wait_readable(listener.get(), 1.0, wake[0]);
    reap(false);
    if (r == IoResult::kStopped) break;
    if (r != IoResult::kOk) continue;
    net::Fd fd(::accept4(listener.get(), nullptr, nullptr, SOCK_CLOEXEC));
    if (!fd) continue;
    net::set_nodelay(fd.get());
    ++number;
    if (open >= options.max_clients) {
      ++busy;
      ++errors;
      log("connection " + std::to_string(number) + ": busy (" +
          std::to_string(options.max_clients) + " clients connected)");
      net::write_frame(
          fd.get(),
          wire::make_error({wire::code::kBusy,
                            "the server is serving " + std::to_string(options.max_clients) +
                                " clients (its --max-clients); try again later",
                            true}),
          Clock::now() + std::chrono::milliseconds(200), wake[0]);
      net::linger_close(fd, 0.05, 1u << 16);
      continue;
    }
    ++open;
    ++total;
    auto conn = std::make_unique<Connection>();
    conn->fd = std::move(fd);
    Connection* c = conn.get();
    {
      std::lock_guard<std::mutex> lock(mutex);
      connections.push_back(std::move(conn));
    }
    c->thread = std::thread([this, c, number] {
      serve_connection(*c, number);
      --open;
      c->done = true;
    });
  }
  listener.reset();  // new connections are refused from now on
  reap(true);        // serve() returns with every connection closed
}

void PolicyServer::Impl::serve_connection(Connection& c, uint64_t number) {
  const int fd = c.fd.get();
  log("connection " + std::to_string(number) + ": open");
  net::InFrame in;
  int64_t held = 0;  // bytes of `in` counted in `buffered`
  const auto account = [&] {
    const auto now = int64_t(in.payload.capacity() + in.header.capacity());
    buffered += now - held;
    held = now;
  };
  std::string why = "closed by the client";
  bool linger = false;  // a reply the client must still read before the close
  while (!stopping) {
    const IoResult idle = net::wait_readable(fd, options.idle_timeout_s, wake[0]);
    if (idle == IoResult::kTimeout) {
      why = "idle for " + std::to_string(options.idle_timeout_s) + " s";
      break;
    }
    if (idle != IoResult::kOk) break;
    uint8_t first;
    if (::recv(fd, &first, 1, MSG_PEEK | MSG_DONTWAIT) == 0) break;  // closed between requests
    const auto first_byte = Clock::now();
    const auto frame_deadline = deadline();
    std::array<uint8_t, wire::kPrefixBytes> prefix;
    IoResult r = net::read_exact(fd, prefix, frame_deadline, wake[0]);
    if (r == IoResult::kOk) {
      if (auto e = wire::decode_prefix(prefix, options.max_frame_bytes, in.prefix)) {
        send_error(fd, *e, nullptr, number);
        why = e->code;
        linger = true;
        break;
      }
      r = net::read_body(fd, in, frame_deadline, wake[0]);
      account();
    }
    if (r == IoResult::kTimeout) {
      send_error(
          fd,
          {wire::code::kTimeout,
           "the frame did not arrive within " + std::to_string(options.frame_timeout_s) + " s",
           true},
          nullptr, number);
      why = "timeout";
      linger = true;
      break;
    }
    if (r != IoResult::kOk) {
      // A truncated frame (the client went away mid-request) or a socket error: drop it.
      if (r != IoResult::kStopped) {
        ++errors;
        why = "the connection ended inside a frame";
      }
      break;
    }
    ++requests;
    if (!answer(fd, in, first_byte, Clock::now(), number)) {
      why = "closed after a fatal error";
      linger = true;
      break;
    }
    // Keep a typical request's buffer; give back what one unusually large frame took.
    if (in.payload.capacity() > (16u << 20)) std::vector<uint8_t>().swap(in.payload);
    account();
  }
  std::string().swap(in.header);
  std::vector<uint8_t>().swap(in.payload);
  buffered -= held;
  log("connection " + std::to_string(number) + ": " + why);
  net::Fd own;
  {
    std::lock_guard<std::mutex> lock(mutex);  // stop() may be shutting this descriptor down
    own = std::move(c.fd);
  }
  if (linger && !stopping) net::linger_close(own, 0.2, 1u << 20);
}

bool PolicyServer::Impl::answer(int fd, const net::InFrame& in, Clock::time_point first_byte,
                                Clock::time_point received, uint64_t number) {
  auto header = nlohmann::json::parse(in.header, nullptr, /*allow_exceptions=*/false);
  if (header.is_discarded() || !header.is_object())
    return send_error(fd, {wire::code::kBadHeader, "the header is not a JSON object", false},
                      nullptr, number);
  const nlohmann::json id = header.contains("id") ? header["id"] : nlohmann::json();
  if (!options.token.empty()) {
    const auto it = header.find("token");
    if (it == header.end() || !it->is_string() ||
        !wire::token_equal(it->get_ref<const std::string&>(), options.token))
      return send_error(fd, {wire::code::kUnauthorized, "missing or wrong token", true}, id,
                        number);
  }
  using wire::MessageKind;
  try {
    switch (MessageKind(in.prefix.kind)) {
      case MessageKind::kMetadataRequest:
        return send(fd, wire::make_frame(MessageKind::kMetadata,
                                         {{"id", id},
                                          {"protocol", wire::kProtocolVersion},
                                          {"server",
                                           {{"max_frame_bytes", options.max_frame_bytes},
                                            {"max_clients", options.max_clients},
                                            {"token_required", !options.token.empty()}}},
                                          {"metadata", policy.metadata().to_json()}}));
      case MessageKind::kPing:
        return send(fd, wire::make_frame(MessageKind::kPong, {{"id", id}}));
      case MessageKind::kActRequest: {
        const auto arrays = wire::parse_arrays(header, in.prefix.payload_bytes);
        const RawObservation obs = wire::decode_observation(header, arrays, in.payload);
        const auto seed = wire::request_seed(header);
        const auto decoded = Clock::now();
        ActionChunk chunk = policy.act(obs, seed);
        chunk.timing.receive_ms = ms_between(first_byte, received);
        chunk.timing.decode_ms = ms_between(received, decoded);
        chunk.timing.server_ms = ms_between(received, Clock::now());
        ++actions;
        return send(fd, wire::encode_actions(chunk, id));
      }
      default:
        return send_error(fd,
                          {wire::code::kUnknownKind,
                           "message kind " + std::to_string(in.prefix.kind) + " (" +
                               std::string(wire::kind_name(in.prefix.kind)) +
                               ") is not a request this server answers",
                           false},
                          id, number);
    }
  } catch (const ObservationError& e) {
    return send_error(fd, {wire::code::kBadRequest, e.what(), false}, id, number);
  } catch (const std::exception& e) {
    return send_error(fd, {wire::code::kInternal, e.what(), false}, id, number);
  }
}

}  // namespace pmp::evaluate
