// The `pmp view` web server: a read-only HTTP server over the sources of a catalog (datasets,
// training runs, evaluation outputs) and the page that shows them, all embedded in the binary.
// The HTTP API is documented in view/README.md.
//
//   auto server = pmp::view::ViewServer::start({.root = "out/demo", .port = 0});
//   if (!server.ok()) return server.status();
//   std::cout << (*server)->url() << "\n";
//   (*server)->wait();
#pragma once

#include <cstddef>
#include <filesystem>
#include <memory>
#include <string>

#include "pmp/core/status.hpp"
#include "pmp/view/catalog.hpp"

namespace pmp::view {

struct ViewOptions {
  std::filesystem::path root;      ///< a dataset, a run, an eval output, or a folder of them
  std::string host = "127.0.0.1";  ///< a non-loopback address needs a token
  int port = 8765;                 ///< 0: any free port (ViewServer::port() says which)
  /// When set, every /api request must carry it (?token=, or the X-Pmp-Token header); the
  /// printed URL includes it.
  std::string token;
  int threads = 32;  ///< connection threads (a keep-alive connection holds one)
  /// Requests that decode data at once; others wait, so fast scrubbing from many tabs queues
  /// instead of oversubscribing the CPU. 0: one per core.
  int decode_slots = 0;
  size_t cache_bytes = 64u << 20;  ///< encoded frames and clouds kept for repeated requests
  int max_points = 250000;         ///< most points one cloud response returns
  CatalogOptions catalog;
};

/// True for 127.0.0.0/8, ::1 and "localhost".
bool is_loopback_host(const std::string& host);

class ViewServer {
 public:
  /// Finds the sources, binds the port and starts serving on a background thread. Fails with
  /// kInvalidArgument for a non-loopback host without a token or a bad option, kNotFound when
  /// the root holds nothing to show, kIoError when the port cannot be bound.
  static Result<std::unique_ptr<ViewServer>> start(ViewOptions options);
  ~ViewServer();  ///< stops the server
  ViewServer(const ViewServer&) = delete;
  ViewServer& operator=(const ViewServer&) = delete;

  int port() const;
  /// "http://HOST:PORT/" (with "?token=..." when a token is set).
  std::string url() const;
  const std::vector<Source>& sources() const;
  /// Blocks until stop() is called (from another thread or a signal handler's thread).
  void wait();
  /// Stops accepting and returns once the listening thread ended. Idempotent.
  void stop();

  struct Impl;

 private:
  explicit ViewServer(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace pmp::view
