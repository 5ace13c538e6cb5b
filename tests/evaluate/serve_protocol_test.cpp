// The wire format (evaluate/src/serve_protocol.cpp): prefix checks, array layout validation,
// observation and chunk round trips.
#include "pmp/evaluate/serve_protocol.hpp"

#include <gtest/gtest.h>

#include <cstring>

namespace pmp::evaluate::wire {
namespace {

std::vector<uint8_t> flatten(const OutFrame& f) {
  std::vector<uint8_t> out;
  for (const auto& p : f.payload) out.insert(out.end(), p.begin(), p.end());
  return out;
}

std::optional<ProtocolError> check_prefix(const std::array<uint8_t, kPrefixBytes>& b,
                                          uint64_t max = 1 << 20) {
  Prefix p;
  return decode_prefix(b, max, p);
}

TEST(ServeProtocolTest, PrefixRoundTrips) {
  const auto b = encode_prefix({1, 2, 300, 123456789012ull});
  EXPECT_EQ(std::memcmp(b.data(), "PMPS", 4), 0);
  Prefix p;
  EXPECT_FALSE(decode_prefix(b, uint64_t(1) << 40, p).has_value());
  EXPECT_EQ(p.version, 1);
  EXPECT_EQ(p.kind, 2);
  EXPECT_EQ(p.header_bytes, 300u);
  EXPECT_EQ(p.payload_bytes, 123456789012ull);
}

TEST(ServeProtocolTest, PrefixRejectsBadMagicVersionReservedAndOversize) {
  auto b = encode_prefix({1, 1, 2, 0});
  b[0] = 'X';
  EXPECT_EQ(check_prefix(b)->code, code::kBadFrame);
  EXPECT_EQ(check_prefix(encode_prefix({2, 1, 2, 0}))->code, code::kUnsupportedVersion);
  b = encode_prefix({1, 1, 2, 0});
  b[15] = 1;
  EXPECT_EQ(check_prefix(b)->code, code::kBadFrame);
  EXPECT_EQ(check_prefix(encode_prefix({1, 1, kMaxHeaderBytes + 1, 0}), 1ull << 40)->code,
            code::kTooLarge);
  // The frame limit counts prefix + header + payload, without overflow at the extremes.
  EXPECT_FALSE(check_prefix(encode_prefix({1, 2, 1000, (1 << 20) - 1024}), 1 << 20).has_value());
  EXPECT_EQ(check_prefix(encode_prefix({1, 2, 1000, (1 << 20) - 1023}), 1 << 20)->code,
            code::kTooLarge);
  EXPECT_EQ(check_prefix(encode_prefix({1, 2, 10, ~uint64_t(0)}))->code, code::kTooLarge);
  const auto e = check_prefix(encode_prefix({1, 2, 10, ~uint64_t(0)}));
  EXPECT_TRUE(e->fatal);
}

TEST(ServeProtocolTest, ArraysArePaddedToEightBytesAndMustFillThePayload) {
  const uint8_t rgb[5 * 3] = {};
  const float state[3] = {1, 2, 3};
  const auto f =
      make_frame(MessageKind::kActRequest, {{"id", 1}},
                 {{"rgb/a", ArrayView::of(rgb, {5, 3})}, {"state", ArrayView::of(state, {3})}});
  EXPECT_EQ(f.payload_bytes, 16u + 16u);  // 15 -> 16, 12 -> 16
  const auto header = nlohmann::json::parse(f.header);
  const auto arrays = parse_arrays(header, f.payload_bytes);
  ASSERT_EQ(arrays.size(), 2u);
  EXPECT_EQ(arrays[1].offset, 16u);
  EXPECT_EQ(arrays[1].bytes, 12u);
  EXPECT_EQ(arrays[1].dtype, formats::DType::kFloat32);
  EXPECT_THROW(parse_arrays(header, f.payload_bytes + 8), ObservationError);
  EXPECT_THROW(parse_arrays(header, f.payload_bytes - 8), ObservationError);

  const auto fails = [](const char* json, uint64_t payload, const std::string& needle) {
    try {
      parse_arrays(nlohmann::json::parse(json), payload);
      ADD_FAILURE() << json << " accepted";
    } catch (const ObservationError& e) {
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    }
  };
  fails(R"({"arrays": 3})", 0, "'arrays' must be an array");
  fails(R"({"arrays": [{"name": "x", "dtype": "float32"}]})", 0, "arrays[0]");
  fails(R"({"arrays": [{"name": "x", "dtype": "bfloat16", "shape": [1]}]})", 8, "unknown dtype");
  fails(R"({"arrays": [{"name": "x", "dtype": "uint8", "shape": [-1]}]})", 8, ">= 0");
  fails(R"({"arrays": [{"name": "x", "dtype": "uint8", "shape": [1.5]}]})", 8, ">= 0");
  fails(R"({"arrays": [{"name": "x", "dtype": "uint8", "shape": [1]},
                       {"name": "x", "dtype": "uint8", "shape": [1]}]})",
        16, "given twice");
  // Shapes whose product overflows 64 bits are caught before multiplying past the payload.
  fails(R"({"arrays": [{"name": "x", "dtype": "float64",
                        "shape": [4294967296, 4294967296, 4294967296]}]})",
        64, "larger than");
  fails(R"({"arrays": [{"name": "x", "dtype": "uint8", "shape": [1,1,1,1,1,1,1,1,1]}]})", 8,
        "dimensions");
  fails(R"({"arrays": [{"name": "x", "dtype": "uint8", "shape": [9]}]})", 8, "larger than");
  fails(R"({"arrays": [{"name": "x", "dtype": "uint8", "shape": [8]},
                       {"name": "y", "dtype": "uint8", "shape": [4]}]})",
        8, "'y' (uint8 [4], 4 bytes) runs past");
  // No arrays and no payload is valid (metadata, ping).
  EXPECT_TRUE(parse_arrays(nlohmann::json::object(), 0).empty());
}

TEST(ServeProtocolTest, ActRequestRoundTripsTheObservation) {
  std::vector<uint8_t> rgb(4 * 6 * 3);
  for (size_t i = 0; i < rgb.size(); ++i) rgb[i] = uint8_t(i);
  std::vector<uint16_t> depth(4 * 6, 1234);
  std::vector<float> state = {0.5f, -1.25f};
  std::vector<float> cloud(10 * 3, 2.0f);
  RawObservation obs;
  auto& c = obs.cameras["wrist"];
  c.rgb = ArrayView::of(rgb.data(), {4, 6, 3});
  c.depth = ArrayView::of(depth.data(), {4, 6});
  c.depth_scale = 0.00025f;
  formats::Intrinsics k;
  k.fx = 100.1;
  k.fy = 99.9;
  k.cx = 2.5;
  k.cy = 1.75;
  k.convention = "opengl";
  c.intrinsics = k;
  c.camera_to_world = std::array<double, 16>{1, 0, 0, 0.1, 0, 1, 0, 0.2, 0, 0, 1, 0.3, 0, 0, 0, 1};
  obs.state = ArrayView::of(state.data(), {2});
  obs.instruction = "open the drawer";
  obs.extra["pointcloud"] = ArrayView::of(cloud.data(), {10, 3});

  const auto f = encode_act_request(obs, 12345678901234567890ull, "tok", 7);
  const auto payload = flatten(f);
  ASSERT_EQ(payload.size(), f.payload_bytes);
  const auto header = nlohmann::json::parse(f.header);
  EXPECT_EQ(header["token"], "tok");
  EXPECT_EQ(request_seed(header), 12345678901234567890ull);
  const auto arrays = parse_arrays(header, payload.size());
  const auto back = decode_observation(header, arrays, payload);
  const auto& w = back.cameras.at("wrist");
  EXPECT_EQ(w.rgb.shape, (std::vector<int64_t>{4, 6, 3}));
  EXPECT_EQ(std::memcmp(w.rgb.data, rgb.data(), rgb.size()), 0);
  EXPECT_EQ(w.depth.dtype, formats::DType::kUInt16);
  EXPECT_EQ(std::memcmp(w.depth.data, depth.data(), depth.size() * 2), 0);
  EXPECT_FLOAT_EQ(w.depth_scale, 0.00025f);
  ASSERT_TRUE(w.intrinsics);
  EXPECT_EQ(w.intrinsics->fx, 100.1);  // doubles survive JSON exactly
  EXPECT_EQ(w.intrinsics->cy, 1.75);
  EXPECT_EQ(w.intrinsics->width, 6);
  EXPECT_EQ(w.intrinsics->height, 4);
  EXPECT_EQ(w.intrinsics->convention, "opengl");
  EXPECT_EQ(*w.camera_to_world, *c.camera_to_world);
  EXPECT_EQ(back.instruction, "open the drawer");
  EXPECT_EQ(std::memcmp(back.state.data, state.data(), 8), 0);
  EXPECT_EQ(back.extra.at("pointcloud").shape, (std::vector<int64_t>{10, 3}));
  // Every array starts 8-aligned within the payload.
  for (const auto& a : arrays) EXPECT_EQ(a.offset % 8, 0u) << a.name;
}

TEST(ServeProtocolTest, CameraFieldsAreChecked) {
  const auto fails = [](const nlohmann::json& cameras, const std::string& needle) {
    try {
      decode_observation({{"cameras", cameras}}, {}, {});
      ADD_FAILURE() << cameras.dump() << " accepted";
    } catch (const ObservationError& e) {
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    }
  };
  fails({{"a", {{"K", {1, 0, 2, 0, 1, 2, 0, 0}}}}}, "camera 'a': K: expected 9 numbers");
  fails({{"a", {{"K", {1, 0.5, 2, 0, 1, 2, 0, 0, 1}}}}}, "no skew");
  fails({{"a", {{"K", {1, 0, 2, 0, 1, 2, 0, 0, 1}}, {"convention", "ros"}}}}, "convention");
  fails({{"a", {{"camera_to_world", {1, 2, 3}}}}}, "camera_to_world");
  fails({{"a", {{"camera_to_world", std::vector<std::string>(16, "x")}}}}, "finite numbers");
  fails({{"a", {{"depth_scale", -1}}}}, "depth_scale");
  fails({{"a", 3}}, "expected an object");
  fails(3, "'cameras' must be an object");
  // Nested 3x3 K and 4x4 pose are accepted (NumPy's tolist()).
  const auto obs = decode_observation(
      {{"cameras",
        {{"a",
          {{"K", {{5, 0, 1}, {0, 6, 2}, {0, 0, 1}}},
           {"camera_to_world", {{1, 0, 0, 0}, {0, 1, 0, 0}, {0, 0, 1, 0}, {0, 0, 0, 1}}}}}}}},
      {}, {});
  EXPECT_EQ(obs.cameras.at("a").intrinsics->fy, 6);
}

TEST(ServeProtocolTest, ActionsRoundTrip) {
  ActionChunk c;
  c.horizon = 3;
  c.action_dim = 2;
  c.actions = {1, 2, 3, 4, 5, 6.5f};
  c.seed = 99;
  c.checkpoint_step = 1000;
  c.timing.model_ms = 4.5;
  const auto f = encode_actions(c, "req");
  const auto payload = flatten(f);
  const auto header = nlohmann::json::parse(f.header);
  EXPECT_EQ(header["id"], "req");
  const auto back = decode_actions(header, parse_arrays(header, payload.size()), payload);
  EXPECT_EQ(back.actions, c.actions);
  EXPECT_EQ(back.horizon, 3);
  EXPECT_EQ(back.seed, 99u);
  EXPECT_EQ(back.checkpoint_step, 1000);
  EXPECT_EQ(back.timing.model_ms, 4.5);
}

TEST(ServeProtocolTest, TokensCompareExactly) {
  EXPECT_TRUE(token_equal("abc", "abc"));
  EXPECT_FALSE(token_equal("abc", "abd"));
  EXPECT_FALSE(token_equal("abc", "abcd"));
  EXPECT_FALSE(token_equal("", "a"));
}

}  // namespace
}  // namespace pmp::evaluate::wire
