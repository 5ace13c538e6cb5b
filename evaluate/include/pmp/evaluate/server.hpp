// The policy server behind `pmp serve`: answers SERVE_PROTOCOL.md requests over TCP with an
// ActionSource (normally a PolicyRunner). One thread per connection up to max_clients; the
// model runs one request at a time (PolicyRunner's lock) while other connections receive,
// decode and prepare theirs. Torch-free header.
//
//   PolicyRunner runner(train::load_policy(run_dir));
//   PolicyServer server(runner, {.port = 7321});
//   server.start();          // accepts in a background thread
//   ...
//   server.stop();           // closes every connection and joins
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include "pmp/evaluate/observation.hpp"

namespace pmp::evaluate {

struct ServerOptions {
  std::string host = "127.0.0.1";  ///< bind address; "0.0.0.0" or "::" to accept other hosts
  uint16_t port = 0;               ///< 0: any free port (see PolicyServer::port())
  /// Shared secret: when non-empty every request's header must carry "token" equal to it
  /// (wrong or missing: an "unauthorized" error, and the connection is closed).
  std::string token;
  int max_clients = 16;  ///< connections served at once; more are answered "busy" and closed
  /// Largest frame accepted (prefix + header + payload), bytes. Memory stays below
  /// max_clients x max_frame_bytes plus the model's own.
  uint64_t max_frame_bytes = 64ull << 20;
  double frame_timeout_s = 10;  ///< a frame must arrive within this once it has begun
  double idle_timeout_s = 0;    ///< close connections idle this long between requests; 0: never
  /// One line per connection event and error (nullptr: silent).
  std::function<void(const std::string&)> log;
};

/// Counters since the server started.
struct ServerStats {
  int64_t connections_open = 0;   ///< connections being served now
  int64_t connections_total = 0;  ///< accepted and served
  int64_t rejected_busy = 0;      ///< refused because max_clients were open
  int64_t requests = 0;           ///< complete frames received
  int64_t actions = 0;            ///< action chunks returned
  int64_t errors = 0;             ///< error replies and broken connections
  int64_t buffered_bytes = 0;     ///< request buffers held by open connections now
};

class PolicyServer {
 public:
  /// Binds and listens (throws std::runtime_error naming the address on failure); serves
  /// nothing until start() or serve(). `policy` must outlive the server.
  PolicyServer(ActionSource& policy, ServerOptions options);
  ~PolicyServer();  ///< stop()
  PolicyServer(const PolicyServer&) = delete;
  PolicyServer& operator=(const PolicyServer&) = delete;

  uint16_t port() const;                 ///< the bound port
  const ServerOptions& options() const;  ///< as given (port as bound)
  /// Accepts connections in a background thread.
  void start();
  /// Accepts connections in the calling thread until stop().
  void serve();
  /// Stops accepting, closes every connection (a request in the model finishes first) and
  /// joins the threads. Thread-safe; idempotent.
  void stop();
  ServerStats stats() const;

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

}  // namespace pmp::evaluate
