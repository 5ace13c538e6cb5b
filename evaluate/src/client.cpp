// The C++ policy-server client (client.hpp).
#include "pmp/evaluate/client.hpp"

#include <charconv>
#include <mutex>

#include "pmp/core/time.hpp"
#include "socket.hpp"

namespace pmp::evaluate {
namespace {

using net::Clock;
using net::IoResult;

std::string io_message(IoResult r) {
  switch (r) {
    case IoResult::kClosed:
      return "the server closed the connection";
    case IoResult::kTimeout:
      return "timed out";
    default:
      return "socket error";
  }
}

}  // namespace

std::pair<std::string, uint16_t> parse_host_port(const std::string& address) {
  const auto colon = address.rfind(':');
  if (colon == std::string::npos)
    throw std::invalid_argument("expected HOST:PORT, got \"" + address + "\"");
  std::string host = address.substr(0, colon);
  if (host.size() >= 2 && host.front() == '[' && host.back() == ']')
    host = host.substr(1, host.size() - 2);
  if (host.empty()) host = "127.0.0.1";
  const std::string p = address.substr(colon + 1);
  unsigned port = 0;
  const auto [end, ec] = std::from_chars(p.data(), p.data() + p.size(), port);
  if (ec != std::errc() || end != p.data() + p.size() || port == 0 || port > 65535)
    throw std::invalid_argument("expected a port in 1..65535 in \"" + address + "\"");
  return {host, uint16_t(port)};
}

struct PolicyClient::Impl {
  ClientOptions options;
  net::Fd fd;
  PolicyMetadata metadata;
  nlohmann::json server;
  std::mutex mutex;  // one request at a time on the connection
  uint64_t next_id = 1;

  void connect() { fd = net::connect_tcp(options.host, options.port, options.timeout_s); }

  Reply exchange(const wire::OutFrame& f) {
    if (!fd) connect();
    const auto deadline =
        Clock::now() + std::chrono::microseconds(int64_t(options.timeout_s * 1e6));
    IoResult r = net::write_frame(fd.get(), f, deadline, -1);
    Reply reply;
    net::InFrame in;
    std::array<uint8_t, wire::kPrefixBytes> prefix;
    // A server that rejects the request may close before reading it all: its reply can still
    // be waiting, so read even when the write failed.
    const IoResult rr = net::read_exact(fd.get(), prefix, deadline, -1);
    if (rr != IoResult::kOk) {
      fd.reset();
      throw std::runtime_error("policy server " + options.host + ":" +
                               std::to_string(options.port) + ": " +
                               io_message(r != IoResult::kOk ? r : rr));
    }
    if (auto e = wire::decode_prefix(prefix, uint64_t(1) << 40, in.prefix)) {
      fd.reset();
      throw std::runtime_error("policy server sent a malformed reply: " + e->message);
    }
    r = net::read_body(fd.get(), in, deadline, -1);
    if (r != IoResult::kOk) {
      fd.reset();
      throw std::runtime_error("policy server reply: " + io_message(r));
    }
    reply.kind = in.prefix.kind;
    reply.header = nlohmann::json::parse(in.header, nullptr, false);
    if (reply.header.is_discarded() || !reply.header.is_object()) {
      fd.reset();
      throw std::runtime_error("policy server reply header is not a JSON object");
    }
    reply.payload = std::move(in.payload);
    if (reply.kind == uint16_t(wire::MessageKind::kError) && reply.header.value("fatal", false))
      fd.reset();
    return reply;
  }

  // exchange(), then an error reply thrown as ServerError and a kind check.
  Reply request(const wire::OutFrame& f, wire::MessageKind expected) {
    Reply r = exchange(f);
    if (r.kind == uint16_t(wire::MessageKind::kError))
      throw ServerError(r.header.value("code", std::string("unknown")),
                        r.header.value("message", std::string()), r.header.value("fatal", false));
    if (r.kind != uint16_t(expected))
      throw std::runtime_error("policy server answered " + std::string(wire::kind_name(r.kind)) +
                               ", expected " + std::string(wire::kind_name(uint16_t(expected))));
    return r;
  }

  nlohmann::json base_header() {
    nlohmann::json h = {{"id", next_id++}};
    if (!options.token.empty()) h["token"] = options.token;
    return h;
  }
};

PolicyClient::PolicyClient(ClientOptions options) : impl_(std::make_unique<Impl>()) {
  impl_->options = std::move(options);
  impl_->connect();
  const Reply r =
      impl_->request(wire::make_frame(wire::MessageKind::kMetadataRequest, impl_->base_header()),
                     wire::MessageKind::kMetadata);
  if (r.header.value("protocol", 0) != wire::kProtocolVersion)
    throw std::runtime_error("policy server speaks protocol " +
                             r.header.value("protocol", nlohmann::json()).dump() +
                             ", this client " + std::to_string(wire::kProtocolVersion));
  impl_->metadata = PolicyMetadata::from_json(r.header.at("metadata"));
  impl_->server = r.header.value("server", nlohmann::json::object());
}

PolicyClient::~PolicyClient() = default;

const PolicyMetadata& PolicyClient::metadata() const { return impl_->metadata; }
const nlohmann::json& PolicyClient::server_info() const { return impl_->server; }

PolicyClient::Reply PolicyClient::exchange(const wire::OutFrame& frame) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return impl_->exchange(frame);
}

ActionChunk PolicyClient::act(const RawObservation& obs, std::optional<uint64_t> seed) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  const auto t0 = Clock::now();
  const auto id = impl_->next_id++;
  const auto frame = wire::encode_act_request(obs, seed, impl_->options.token, id);
  const Reply r = impl_->request(frame, wire::MessageKind::kActions);
  const auto arrays = wire::parse_arrays(r.header, r.payload.size());
  ActionChunk chunk = wire::decode_actions(r.header, arrays, r.payload);
  chunk.timing.round_trip_ms = ms_between(t0);
  return chunk;
}

double PolicyClient::ping() {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  const auto t0 = Clock::now();
  impl_->request(wire::make_frame(wire::MessageKind::kPing, impl_->base_header()),
                 wire::MessageKind::kPong);
  return ms_between(t0);
}

}  // namespace pmp::evaluate
