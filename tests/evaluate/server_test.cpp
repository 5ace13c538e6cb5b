// The policy server and C++ client (evaluate/src/server.cpp, client.cpp): served chunks equal
// in-process ones for the same seed, several clients at once, and every malformed, truncated,
// oversized, stalled, unauthorised or excess request gets an error or a closed connection
// while the server keeps serving others and holds nothing for them afterwards.
#include "pmp/evaluate/server.hpp"

#include <gtest/gtest.h>
#include <sys/socket.h>

#include <cstdlib>
#include <fstream>
#include <random>
#include <thread>

#include "pmp/evaluate/client.hpp"
#include "pmp/evaluate/serve_protocol.hpp"
#include "serve_fixtures.hpp"
#include "socket.hpp"

namespace pmp::evaluate {
namespace {

using testing::ServeEnvironment;
namespace wire = evaluate::wire;

class ServerTest : public ::testing::Test {
 protected:
  void SetUp() override { start({}); }

  void start(ServerOptions o) {
    server_.reset();
    o.frame_timeout_s = o.frame_timeout_s == 10 ? 2 : o.frame_timeout_s;
    server_ = std::make_unique<PolicyServer>(runner_, o);
    server_->start();
  }

  ClientOptions client_options() const { return {"127.0.0.1", server_->port(), "", 10}; }

  // Waits (up to 5 s) until the server has accepted `accepted` connections in all and every
  // connection thread has finished.
  void expect_no_connections(int64_t accepted = 0) {
    for (int i = 0; i < 500 && (server_->stats().connections_open > 0 ||
                                server_->stats().connections_total < accepted);
         ++i)
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    EXPECT_GE(server_->stats().connections_total, accepted);
    EXPECT_EQ(server_->stats().connections_open, 0);
    EXPECT_EQ(server_->stats().buffered_bytes, 0);
  }

  // A good request on a new connection still gets the in-process chunk.
  void expect_still_serving() {
    PolicyClient c(client_options());
    const auto frame = ServeEnvironment::get().frame(0, 1);
    EXPECT_TRUE(testing::same_actions(c.act(frame.obs, 3), runner_.act(frame.obs, 3)));
  }

  PolicyRunner runner_{ServeEnvironment::get().policy()};
  std::unique_ptr<PolicyServer> server_;
};

// A raw connection for malformed traffic.
struct Raw {
  net::Fd fd;
  explicit Raw(uint16_t port) : fd(net::connect_tcp("127.0.0.1", port, 5)) {}
  void send(const void* data, size_t n) {
    ASSERT_EQ(::send(fd.get(), data, n, MSG_NOSIGNAL), ssize_t(n));
  }
  void send(const std::string& s) { send(s.data(), s.size()); }
  void send(const wire::OutFrame& f) {
    ASSERT_EQ(net::write_frame(fd.get(), f, net::Clock::now() + std::chrono::seconds(5), -1),
              net::IoResult::kOk);
  }
  // The next reply's header, or null if the server closed the connection.
  nlohmann::json reply(double timeout_s = 5) {
    std::array<uint8_t, wire::kPrefixBytes> prefix;
    const auto deadline = net::Clock::now() + std::chrono::milliseconds(int(timeout_s * 1000));
    if (net::read_exact(fd.get(), prefix, deadline, -1) != net::IoResult::kOk) return nullptr;
    net::InFrame in;
    EXPECT_FALSE(wire::decode_prefix(prefix, 1u << 30, in.prefix).has_value());
    EXPECT_EQ(net::read_body(fd.get(), in, deadline, -1), net::IoResult::kOk);
    auto h = nlohmann::json::parse(in.header);
    h["kind"] = in.prefix.kind;
    return h;
  }
  // True once the server has closed the connection (reads EOF).
  bool closed(double timeout_s = 5) {
    uint8_t b;
    const auto deadline = net::Clock::now() + std::chrono::milliseconds(int(timeout_s * 1000));
    return net::read_exact(fd.get(), {&b, 1}, deadline, -1) == net::IoResult::kClosed;
  }
};

std::string prefix_bytes(uint16_t version, uint16_t kind, uint32_t header, uint64_t payload) {
  const auto p = wire::encode_prefix({version, kind, header, payload});
  return std::string(p.begin(), p.end());
}

TEST_F(ServerTest, MetadataDescribesThePolicy) {
  PolicyClient c(client_options());
  EXPECT_EQ(c.metadata().to_json(), runner_.metadata().to_json());
  EXPECT_EQ(c.server_info().value("token_required", true), false);
  EXPECT_GT(c.ping(), 0.0);
}

TEST_F(ServerTest, ServedChunksEqualInProcessChunksForTheSameSeed) {
  PolicyClient c(client_options());
  for (const auto& [episode, step, seed] :
       std::vector<std::tuple<int, int, uint64_t>>{{0, 0, 0}, {1, 4, 9}, {1, 2, 1ull << 63}}) {
    const auto frame = ServeEnvironment::get().frame(episode, step);
    const auto served = c.act(frame.obs, seed);
    const auto local = runner_.act(frame.obs, seed);
    EXPECT_TRUE(testing::same_actions(served, local)) << episode << "/" << step;
    EXPECT_EQ(served.seed, seed);
    EXPECT_EQ(served.checkpoint_step, 7);
    EXPECT_GT(served.timing.model_ms, 0);
    EXPECT_GE(served.timing.round_trip_ms, served.timing.server_ms);
  }
  // Unseeded: the server picks and reports a seed that replays the chunk.
  const auto frame = ServeEnvironment::get().frame(0, 3);
  const auto unseeded = c.act(frame.obs, std::nullopt);
  EXPECT_TRUE(testing::same_actions(unseeded, runner_.act(frame.obs, unseeded.seed)));
}

TEST_F(ServerTest, SeveralClientsAtOnce) {
  constexpr int kClients = 4, kRequests = 3;
  std::vector<std::vector<ActionChunk>> got(kClients);
  std::vector<std::thread> threads;
  std::atomic<int> failures{0};
  for (int i = 0; i < kClients; ++i)
    threads.emplace_back([&, i] {
      try {
        PolicyClient c(client_options());
        for (int r = 0; r < kRequests; ++r) {
          const auto frame = ServeEnvironment::get().frame(i % 2, r);
          got[size_t(i)].push_back(c.act(frame.obs, uint64_t(10 * i + r)));
        }
      } catch (const std::exception& e) {
        ++failures;
        ADD_FAILURE() << e.what();
      }
    });
  for (auto& t : threads) t.join();
  ASSERT_EQ(failures, 0);
  for (int i = 0; i < kClients; ++i)
    for (int r = 0; r < kRequests; ++r) {
      const auto frame = ServeEnvironment::get().frame(i % 2, r);
      EXPECT_TRUE(testing::same_actions(got[size_t(i)][size_t(r)],
                                        runner_.act(frame.obs, uint64_t(10 * i + r))))
          << "client " << i << " request " << r;
    }
  EXPECT_EQ(server_->stats().actions, kClients * kRequests);
  expect_no_connections();
}

TEST_F(ServerTest, BadFramesGetAnErrorAndACloseWhileOthersAreServed) {
  PolicyClient bystander(client_options());  // stays connected throughout
  const auto frame = ServeEnvironment::get().frame(0, 0);
  const struct {
    const char* what;
    std::string bytes;
    const char* code;
  } cases[] = {
      {"bad magic", "GET / HTTP/1.1\r\nHost: x\r\n\r\n", wire::code::kBadFrame},
      {"version 2", prefix_bytes(2, 1, 2, 0) + "{}", wire::code::kUnsupportedVersion},
      {"reserved bytes",
       [] {
         auto p = prefix_bytes(1, 1, 2, 0);
         p[13] = 1;
         return p + "{}";
       }(),
       wire::code::kBadFrame},
      {"oversized payload", prefix_bytes(1, 2, 2, 1ull << 40) + "{}", wire::code::kTooLarge},
      {"oversized header", prefix_bytes(1, 2, wire::kMaxHeaderBytes + 1, 0), wire::code::kTooLarge},
  };
  for (const auto& c : cases) {
    Raw raw(server_->port());
    raw.send(c.bytes);
    const auto r = raw.reply();
    ASSERT_TRUE(r.is_object()) << c.what;
    EXPECT_EQ(r["kind"], uint16_t(wire::MessageKind::kError)) << c.what;
    EXPECT_EQ(r["code"], c.code) << c.what << ": " << r.dump();
    EXPECT_EQ(r["fatal"], true) << c.what;
    EXPECT_TRUE(raw.closed()) << c.what;
    EXPECT_TRUE(testing::same_actions(bystander.act(frame.obs, 1), runner_.act(frame.obs, 1)))
        << "after " << c.what;
  }
  // An announced 1 TiB payload never allocated anything.
  EXPECT_LT(server_->stats().buffered_bytes, int64_t(4) << 20);
  expect_still_serving();
}

TEST_F(ServerTest, BadRequestsGetAnErrorAndTheConnectionStaysUsable) {
  Raw raw(server_->port());
  const auto frame = ServeEnvironment::get().frame(1, 1);
  const auto good = wire::encode_act_request(frame.obs, 4, "");
  // Each bad request, then a good one on the same connection.
  const auto check = [&](const std::string& what, const nlohmann::json& r, const char* code,
                         const std::string& needle) {
    ASSERT_TRUE(r.is_object()) << what << ": connection closed";
    EXPECT_EQ(r["code"], code) << what << ": " << r.dump();
    EXPECT_EQ(r["fatal"], false) << what;
    EXPECT_NE(r.value("message", "").find(needle), std::string::npos) << what << ": " << r.dump();
    raw.send(good);
    EXPECT_EQ(raw.reply()["kind"], uint16_t(wire::MessageKind::kActions)) << "after " << what;
  };

  raw.send(prefix_bytes(1, 2, 9, 0) + "not json!");
  check("header not JSON", raw.reply(), wire::code::kBadHeader, "JSON");

  raw.send(prefix_bytes(1, 2, 2, 0) + "[]");
  check("header not an object", raw.reply(), wire::code::kBadHeader, "JSON object");

  // Arrays that do not fill the payload (8 stray bytes).
  const std::string h = R"({"arrays":[]})";
  raw.send(prefix_bytes(1, 2, uint32_t(h.size()), 8) + h + std::string(8, '\0'));
  check("payload mismatch", raw.reply(), wire::code::kBadRequest, "payload is 8 bytes");

  const auto with_header = [&](nlohmann::json header) {
    const std::string s = header.dump();
    std::string out = prefix_bytes(1, 2, uint32_t(s.size()), good.payload_bytes) + s;
    for (const auto& p : good.payload)
      out.append(reinterpret_cast<const char*>(p.data()), p.size());
    return out;
  };
  auto header = nlohmann::json::parse(good.header);
  auto bad = header;
  bad["arrays"][0]["dtype"] = "complex64";
  raw.send(with_header(bad));
  check("unknown dtype", raw.reply(), wire::code::kBadRequest, "unknown dtype 'complex64'");

  bad = header;
  bad["arrays"][0]["shape"] = {1000000, 1000000, 1000000};
  raw.send(with_header(bad));
  check("huge shape", raw.reply(), wire::code::kBadRequest, "larger than");

  bad = header;
  bad["cameras"]["static"]["K"] = {1, 2, 3};
  raw.send(with_header(bad));
  check("short K", raw.reply(), wire::code::kBadRequest, "camera 'static': K");

  bad = header;
  bad["seed"] = -3;
  raw.send(with_header(bad));
  check("negative seed", raw.reply(), wire::code::kBadRequest, "seed");

  // A wrong image shape (the arrays are consistent with the payload, the policy's size is not).
  RawObservation wrong = frame.obs;
  wrong.cameras["static"].rgb.shape = {testing::kWidth, testing::kHeight, 3};
  raw.send(wire::encode_act_request(wrong, 1, ""));
  check("wrong rgb shape", raw.reply(), wire::code::kBadRequest, "camera 'static': rgb");

  RawObservation missing = frame.obs;
  missing.cameras.erase("gripper");
  raw.send(wire::encode_act_request(missing, 1, ""));
  check("missing camera", raw.reply(), wire::code::kBadRequest, "camera 'gripper' is missing");

  raw.send(wire::make_frame(wire::MessageKind::kActions, {{"id", 1}}));
  check("reply kind sent as a request", raw.reply(), wire::code::kUnknownKind, "kind 130");

  EXPECT_GE(server_->stats().errors, 10);
}

TEST_F(ServerTest, TruncatedRequestsAndDisconnectsLeaveNothingBehind) {
  const auto frame = ServeEnvironment::get().frame(0, 2);
  const auto good = wire::encode_act_request(frame.obs, 4, "");
  std::string bytes(good.prefix.begin(), good.prefix.end());
  bytes += good.header;
  for (const auto& p : good.payload)
    bytes.append(reinterpret_cast<const char*>(p.data()), p.size());
  const int64_t errors_before = server_->stats().errors;
  // Cut inside the prefix, the header and the payload, then hang up.
  for (const size_t cut : {size_t(10), wire::kPrefixBytes + 5, bytes.size() - 100}) {
    Raw raw(server_->port());
    raw.send(bytes.data(), cut);
    raw.fd.reset();
  }
  expect_no_connections(3);
  EXPECT_EQ(server_->stats().errors, errors_before + 3);
  EXPECT_EQ(server_->stats().actions, 0);
  // A client that connects and leaves without a word is no error.
  { Raw idle(server_->port()); }
  expect_no_connections(4);
  EXPECT_EQ(server_->stats().errors, errors_before + 3);
  expect_still_serving();
}

TEST_F(ServerTest, StalledFramesTimeOut) {
  start({.frame_timeout_s = 0.3});
  Raw raw(server_->port());
  raw.send(prefix_bytes(1, 2, 2, 64) + "{}");  // promises 64 payload bytes, sends none
  const auto r = raw.reply();
  ASSERT_TRUE(r.is_object());
  EXPECT_EQ(r["code"], wire::code::kTimeout);
  EXPECT_TRUE(raw.closed());
  expect_no_connections();
  expect_still_serving();
}

TEST_F(ServerTest, RandomBytesNeverStopTheServer) {
  std::mt19937_64 rng(5);
  for (int i = 0; i < 30; ++i) {
    Raw raw(server_->port());
    std::string junk(size_t(rng() % 200), '\0');
    for (auto& ch : junk) ch = char(rng());
    // Half of them start like a frame, to get past the magic.
    if (i % 2 && junk.size() >= 8) std::memcpy(junk.data(), "PMPS\x01\x00\x02\x00", 8);
    raw.send(junk);
    raw.fd.reset();
  }
  expect_no_connections(30);
  expect_still_serving();
}

TEST_F(ServerTest, TokenIsRequiredWhenSet) {
  start({.token = "s3cret"});
  ClientOptions o = client_options();
  try {
    PolicyClient c(o);
    ADD_FAILURE() << "connected without the token";
  } catch (const ServerError& e) {
    EXPECT_EQ(e.code, wire::code::kUnauthorized);
    EXPECT_TRUE(e.fatal);
  }
  o.token = "s3creT";
  EXPECT_THROW(PolicyClient{o}, ServerError);
  o.token = "s3cret";
  PolicyClient c(o);
  EXPECT_EQ(c.server_info().value("token_required", false), true);
  const auto frame = ServeEnvironment::get().frame(0, 0);
  EXPECT_TRUE(testing::same_actions(c.act(frame.obs, 2), runner_.act(frame.obs, 2)));
  // A request without the token on an authorised connection is refused too: every request
  // carries it.
  Raw raw(server_->port());
  raw.send(wire::make_frame(wire::MessageKind::kPing, {{"id", 1}}));
  EXPECT_EQ(raw.reply()["code"], wire::code::kUnauthorized);
  EXPECT_TRUE(raw.closed());
}

TEST_F(ServerTest, ClientsBeyondTheLimitAreToldBusy) {
  start({.max_clients = 2});
  PolicyClient a(client_options()), b(client_options());
  try {
    PolicyClient c(client_options());
    ADD_FAILURE() << "a third client was served";
  } catch (const ServerError& e) {
    EXPECT_EQ(e.code, wire::code::kBusy);
  }
  EXPECT_EQ(server_->stats().rejected_busy, 1);
  const auto frame = ServeEnvironment::get().frame(1, 0);
  EXPECT_TRUE(testing::same_actions(a.act(frame.obs, 8), runner_.act(frame.obs, 8)));
}

TEST_F(ServerTest, StopClosesIdleConnectionsPromptly) {
  PolicyClient a(client_options());
  Raw half(server_->port());
  half.send(prefix_bytes(1, 2, 2, 64) + "{}");  // mid-frame when the server stops
  const auto t0 = std::chrono::steady_clock::now();
  server_->stop();
  EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(2));
  EXPECT_EQ(server_->stats().connections_open, 0);
  EXPECT_THROW(a.ping(), std::runtime_error);
}

TEST(ClientTest, ParsesHostAndPort) {
  EXPECT_EQ(parse_host_port("10.0.0.2:7321"),
            std::make_pair(std::string("10.0.0.2"), uint16_t(7321)));
  EXPECT_EQ(parse_host_port(":80"), std::make_pair(std::string("127.0.0.1"), uint16_t(80)));
  EXPECT_EQ(parse_host_port("[::1]:9000"), std::make_pair(std::string("::1"), uint16_t(9000)));
  EXPECT_THROW(parse_host_port("localhost"), std::invalid_argument);
  EXPECT_THROW(parse_host_port("localhost:0"), std::invalid_argument);
  EXPECT_THROW(parse_host_port("localhost:70000"), std::invalid_argument);
  EXPECT_THROW(PolicyClient({"127.0.0.1", 1, "", 1}), std::runtime_error);  // nothing listens
}

// The Python client (standard library + NumPy) against this server: metadata, chunks equal to
// in-process ones for the same seeds, its error handling, and the example robot loop.
TEST_F(ServerTest, PythonClientGetsTheSameChunks) {
  if (std::system("/usr/bin/python3 -c 'import numpy' > /dev/null 2>&1") != 0)
    GTEST_SKIP() << "/usr/bin/python3 with numpy is not available";
  pmp::testing::TempDir dir;
  // The observation of three steps as raw files the script reads.
  nlohmann::json spec = nlohmann::json::array();
  std::vector<std::tuple<int, int, uint64_t>> steps = {{0, 0, 3}, {1, 2, 77}, {0, 4, 5}};
  for (size_t i = 0; i < steps.size(); ++i) {
    const auto frame = ServeEnvironment::get().frame(std::get<0>(steps[i]), std::get<1>(steps[i]));
    nlohmann::json s = {{"seed", std::get<2>(steps[i])}, {"instruction", frame.obs.instruction}};
    const auto dump = [&](const std::string& name, const ArrayView& v) {
      const auto file =
          "obs" + std::to_string(i) + "_" + std::to_string(s["arrays"].size()) + ".bin";
      std::ofstream(dir / file, std::ios::binary)
          .write(static_cast<const char*>(v.data), std::streamsize(v.bytes()));
      s["arrays"].push_back({{"name", name},
                             {"file", file},
                             {"dtype", std::string(formats::dtype_name(v.dtype))},
                             {"shape", v.shape}});
    };
    for (const auto& [cam, c] : frame.obs.cameras) {
      dump("rgb/" + cam, c.rgb);
      dump("depth/" + cam, c.depth);
      const auto& k = *c.intrinsics;
      s["cameras"][cam] = {{"K", {k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0}},
                           {"camera_to_world", *c.camera_to_world}};
    }
    dump("state", frame.obs.state);
    spec.push_back(s);
  }
  std::ofstream(dir / "spec.json") << spec.dump();
  const std::string src = PMP_SOURCE_DIR;
  const std::string cmd =
      "/usr/bin/python3 " + src + "/tests/evaluate/python_client_check.py --port " +
      std::to_string(server_->port()) + " --dir " + dir.path().string() + " --client-dir " + src +
      "/evaluate/clients/python > " + (dir / "log.txt").string() + " 2>&1";
  const int rc = std::system(cmd.c_str());
  std::ifstream log_file(dir / "log.txt");
  const std::string log((std::istreambuf_iterator<char>(log_file)), {});
  ASSERT_EQ(rc, 0) << log;
  for (size_t i = 0; i < steps.size(); ++i) {
    const auto frame = ServeEnvironment::get().frame(std::get<0>(steps[i]), std::get<1>(steps[i]));
    const auto local = runner_.act(frame.obs, std::get<2>(steps[i]));
    std::ifstream in(dir / ("actions" + std::to_string(i) + ".bin"), std::ios::binary);
    std::vector<float> got(local.actions.size() + 1);
    in.read(reinterpret_cast<char*>(got.data()), std::streamsize(got.size() * sizeof(float)));
    ASSERT_EQ(size_t(in.gcount()), local.actions.size() * sizeof(float)) << "chunk " << i;
    got.pop_back();
    EXPECT_EQ(got, local.actions) << "chunk " << i;
  }
  expect_no_connections();
}

}  // namespace
}  // namespace pmp::evaluate
