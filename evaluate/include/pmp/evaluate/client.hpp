// The C++ client of the policy server (SERVE_PROTOCOL.md), an ActionSource like the
// in-process PolicyRunner, so closed-loop evaluation runs through either (`pmp eval --server`).
// Torch-free.
//
//   PolicyClient client({.host = "127.0.0.1", .port = 7321});
//   const auto& meta = client.metadata();        // cameras, sizes, action dim, chunk, ...
//   ActionChunk chunk = client.act(obs, 42);     // chunk.actions {H, A}, chunk.timing
#pragma once

#include <cstdint>
#include <memory>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "pmp/evaluate/observation.hpp"
#include "pmp/evaluate/serve_protocol.hpp"

namespace pmp::evaluate {

struct ClientOptions {
  std::string host = "127.0.0.1";
  uint16_t port = 0;
  std::string token;      ///< sent with every request when non-empty
  double timeout_s = 60;  ///< connect, and each request's round trip
};

/// An error reply of the server: its code (wire::code) and message. `fatal`: the server
/// closed the connection (the client reconnects on the next request).
struct ServerError : std::runtime_error {
  ServerError(std::string code, const std::string& message, bool fatal)
      : std::runtime_error(code + ": " + message), code(std::move(code)), fatal(fatal) {}
  std::string code;
  bool fatal;
};

/// "host:port", "[v6addr]:port" or ":port" (127.0.0.1) -> (host, port). Throws
/// std::invalid_argument.
std::pair<std::string, uint16_t> parse_host_port(const std::string& address);

class PolicyClient : public ActionSource {
 public:
  /// Connects and fetches the metadata. Throws std::runtime_error (cannot connect) or
  /// ServerError (e.g. unauthorized, busy).
  explicit PolicyClient(ClientOptions options);
  ~PolicyClient() override;
  PolicyClient(const PolicyClient&) = delete;
  PolicyClient& operator=(const PolicyClient&) = delete;

  const PolicyMetadata& metadata() const override;
  /// Sends `obs` and returns the server's chunk with timing.round_trip_ms measured here.
  /// Throws ServerError for an error reply, std::runtime_error when the connection fails.
  ActionChunk act(const RawObservation& obs, std::optional<uint64_t> seed) override;
  /// One ping round trip, milliseconds (the transport alone).
  double ping();
  /// The metadata reply's "server" object (max_frame_bytes, max_clients, token_required).
  const nlohmann::json& server_info() const;

  /// One received frame.
  struct Reply {
    uint16_t kind = 0;
    nlohmann::json header;
    std::vector<uint8_t> payload;
  };
  /// Sends `frame` and reads one reply (an error reply is returned, not thrown): for tests
  /// and tools that speak the protocol directly.
  Reply exchange(const wire::OutFrame& frame);

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

}  // namespace pmp::evaluate
