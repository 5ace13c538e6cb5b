// The wire protocol (serve_protocol.hpp, SERVE_PROTOCOL.md): prefix, arrays, observations and
// action chunks to and from frames.
#include "pmp/evaluate/serve_protocol.hpp"

#include <bit>
#include <cmath>
#include <cstring>
#include <set>

namespace pmp::evaluate::wire {
namespace {

static_assert(std::endian::native == std::endian::little,
              "the wire format is little-endian; a big-endian host needs byte swaps here");

constexpr uint8_t kZeros[kAlignment] = {};
constexpr int kMaxDims = 8;

template <class T>
void put(uint8_t* at, T v) {
  std::memcpy(at, &v, sizeof v);
}
template <class T>
T get(const uint8_t* at) {
  T v;
  std::memcpy(&v, at, sizeof v);
  return v;
}

[[noreturn]] void fail(const std::string& message) { throw ObservationError(message); }

// A flat list of `n` finite numbers, from [a, b, ...] or nested rows [[a, b], ...].
std::vector<double> numbers(const nlohmann::json& j, size_t n, const std::string& what) {
  std::vector<double> out;
  const auto take = [&](const nlohmann::json& v) {
    if (!v.is_number() || !std::isfinite(v.get<double>()))
      fail(what + ": expected " + std::to_string(n) + " finite numbers");
    out.push_back(v.get<double>());
  };
  if (!j.is_array()) fail(what + ": expected an array of " + std::to_string(n) + " numbers");
  for (const auto& row : j) {
    if (row.is_array())
      for (const auto& v : row) take(v);
    else
      take(row);
  }
  if (out.size() != n)
    fail(what + ": expected " + std::to_string(n) + " numbers, got " + std::to_string(out.size()));
  return out;
}

// Splits "rgb/static" into ("rgb", "static"); no slash: ("", name).
std::pair<std::string, std::string> split_key(const std::string& name) {
  const auto slash = name.find('/');
  if (slash == std::string::npos) return {"", name};
  return {name.substr(0, slash), name.substr(slash + 1)};
}

}  // namespace

std::string_view kind_name(uint16_t kind) {
  switch (MessageKind(kind)) {
    case MessageKind::kMetadataRequest:
      return "metadata_request";
    case MessageKind::kActRequest:
      return "act_request";
    case MessageKind::kPing:
      return "ping";
    case MessageKind::kMetadata:
      return "metadata";
    case MessageKind::kActions:
      return "actions";
    case MessageKind::kPong:
      return "pong";
    case MessageKind::kError:
      return "error";
  }
  return "unknown";
}

std::array<uint8_t, kPrefixBytes> encode_prefix(const Prefix& p) {
  std::array<uint8_t, kPrefixBytes> b{};
  std::memcpy(b.data(), kMagic.data(), 4);
  put<uint16_t>(b.data() + 4, p.version);
  put<uint16_t>(b.data() + 6, p.kind);
  put<uint32_t>(b.data() + 8, p.header_bytes);
  put<uint32_t>(b.data() + 12, 0);
  put<uint64_t>(b.data() + 16, p.payload_bytes);
  return b;
}

std::optional<ProtocolError> decode_prefix(std::span<const uint8_t, kPrefixBytes> b,
                                           uint64_t max_frame_bytes, Prefix& p) {
  p.version = get<uint16_t>(b.data() + 4);
  p.kind = get<uint16_t>(b.data() + 6);
  p.header_bytes = get<uint32_t>(b.data() + 8);
  p.payload_bytes = get<uint64_t>(b.data() + 16);
  if (std::memcmp(b.data(), kMagic.data(), 4) != 0)
    return ProtocolError{code::kBadFrame, "not a pmp serve frame (magic is not \"PMPS\")", true};
  if (p.version != kProtocolVersion)
    return ProtocolError{code::kUnsupportedVersion,
                         "protocol version " + std::to_string(p.version) +
                             " is not supported; this server speaks version " +
                             std::to_string(kProtocolVersion),
                         true};
  if (get<uint32_t>(b.data() + 12) != 0)
    return ProtocolError{code::kBadFrame, "reserved prefix bytes 12..15 must be zero", true};
  if (p.header_bytes > kMaxHeaderBytes)
    return ProtocolError{code::kTooLarge,
                         "header of " + std::to_string(p.header_bytes) + " bytes exceeds " +
                             std::to_string(kMaxHeaderBytes),
                         true};
  const uint64_t rest = max_frame_bytes - std::min<uint64_t>(max_frame_bytes, kPrefixBytes);
  if (p.header_bytes > rest || p.payload_bytes > rest - p.header_bytes)
    return ProtocolError{code::kTooLarge,
                         "frame of " + std::to_string(kPrefixBytes + p.header_bytes) + " + " +
                             std::to_string(p.payload_bytes) +
                             " bytes exceeds the server's limit of " +
                             std::to_string(max_frame_bytes) + " bytes",
                         true};
  return std::nullopt;
}

std::vector<ArraySpec> parse_arrays(const nlohmann::json& header, uint64_t payload_bytes) {
  std::vector<ArraySpec> out;
  const auto it = header.find("arrays");
  uint64_t at = 0;
  if (it != header.end()) {
    if (!it->is_array()) fail("'arrays' must be an array of {name, dtype, shape}");
    std::set<std::string> names;
    for (size_t i = 0; i < it->size(); ++i) {
      const auto& a = (*it)[i];
      const std::string where = "arrays[" + std::to_string(i) + "]";
      if (!a.is_object() || !a.contains("name") || !a["name"].is_string() || !a.contains("dtype") ||
          !a["dtype"].is_string() || !a.contains("shape") || !a["shape"].is_array())
        fail(where + ": expected {\"name\": str, \"dtype\": str, \"shape\": [int...]}");
      ArraySpec s;
      s.name = a["name"].get<std::string>();
      if (s.name.empty()) fail(where + ": empty name");
      if (!names.insert(s.name).second) fail(where + ": array '" + s.name + "' given twice");
      const auto dtype = formats::dtype_from_name(a["dtype"].get<std::string>());
      if (!dtype)
        fail("array '" + s.name + "': unknown dtype '" + a["dtype"].get<std::string>() + "'");
      s.dtype = *dtype;
      if (a["shape"].size() > kMaxDims)
        fail("array '" + s.name + "': more than " + std::to_string(kMaxDims) + " dimensions");
      uint64_t bytes = formats::dtype_size(s.dtype);
      for (const auto& d : a["shape"]) {
        if (!d.is_number_integer() || d.get<int64_t>() < 0)
          fail("array '" + s.name + "': shape entries must be integers >= 0");
        const auto n = uint64_t(d.get<int64_t>());
        if (n != 0 && bytes > payload_bytes / n)
          fail("array '" + s.name + "': shape " + a["shape"].dump() + " is larger than the " +
               std::to_string(payload_bytes) + "-byte payload");
        bytes *= n;
        s.shape.push_back(int64_t(n));
      }
      s.offset = size_t(at);
      s.bytes = size_t(bytes);
      if (padded(s.bytes) > payload_bytes - at)
        fail("array '" + s.name + "' (" + describe(s.dtype, s.shape) + ", " +
             std::to_string(s.bytes) + " bytes) runs past the end of the " +
             std::to_string(payload_bytes) + "-byte payload");
      at += padded(s.bytes);
      out.push_back(std::move(s));
    }
  }
  if (at != payload_bytes)
    fail("payload is " + std::to_string(payload_bytes) + " bytes but the arrays take " +
         std::to_string(at) + " (each padded to a multiple of 8)");
  return out;
}

OutFrame make_frame(MessageKind kind, nlohmann::json header,
                    const std::vector<std::pair<std::string, ArrayView>>& arrays) {
  OutFrame f;
  if (!arrays.empty()) {
    nlohmann::json list = nlohmann::json::array();
    for (const auto& [name, view] : arrays) {
      list.push_back({{"name", name},
                      {"dtype", std::string(formats::dtype_name(view.dtype))},
                      {"shape", view.shape}});
      const size_t n = view.bytes();
      if (n > 0) f.payload.emplace_back(static_cast<const uint8_t*>(view.data), n);
      if (padded(n) > n) f.payload.emplace_back(kZeros, padded(n) - n);
      f.payload_bytes += padded(n);
    }
    header["arrays"] = std::move(list);
  }
  f.header = header.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  f.prefix =
      encode_prefix({kProtocolVersion, uint16_t(kind), uint32_t(f.header.size()), f.payload_bytes});
  return f;
}

OutFrame make_error(const ProtocolError& e, const nlohmann::json& id) {
  return make_frame(MessageKind::kError,
                    {{"id", id}, {"code", e.code}, {"message", e.message}, {"fatal", e.fatal}});
}

OutFrame encode_act_request(const RawObservation& obs, std::optional<uint64_t> seed,
                            const std::string& token, const nlohmann::json& id) {
  nlohmann::json h = {{"id", id}};
  if (seed) h["seed"] = *seed;
  if (!token.empty()) h["token"] = token;
  if (!obs.instruction.empty()) h["instruction"] = obs.instruction;
  std::vector<std::pair<std::string, ArrayView>> arrays;
  nlohmann::json cams = nlohmann::json::object();
  for (const auto& [name, c] : obs.cameras) {
    nlohmann::json cj = nlohmann::json::object();
    if (c.intrinsics) {
      const auto& k = *c.intrinsics;
      cj["K"] = {k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0};
      cj["convention"] = k.convention;
    }
    if (c.camera_to_world) cj["camera_to_world"] = *c.camera_to_world;
    if (!c.depth.empty() && c.depth.dtype == formats::DType::kUInt16)
      cj["depth_scale"] = c.depth_scale;
    cams[name] = std::move(cj);
    if (!c.rgb.empty()) arrays.emplace_back("rgb/" + name, c.rgb);
    if (!c.depth.empty()) arrays.emplace_back("depth/" + name, c.depth);
    if (!c.pointmap.empty()) arrays.emplace_back("pointmap/" + name, c.pointmap);
  }
  h["cameras"] = std::move(cams);
  if (!obs.state.empty()) arrays.emplace_back("state", obs.state);
  if (!obs.language_embedding.empty())
    arrays.emplace_back("language_embedding", obs.language_embedding);
  for (const auto& [name, view] : obs.extra)
    if (!view.empty()) arrays.emplace_back(name, view);
  return make_frame(MessageKind::kActRequest, std::move(h), arrays);
}

RawObservation decode_observation(const nlohmann::json& header,
                                  const std::vector<ArraySpec>& arrays,
                                  std::span<const uint8_t> payload) {
  RawObservation obs;
  for (const auto& a : arrays) {
    const ArrayView view{a.dtype, a.shape, payload.data() + a.offset};
    const auto [kind, cam] = split_key(a.name);
    if ((kind == "rgb" || kind == "depth" || kind == "pointmap") && !cam.empty()) {
      auto& c = obs.cameras[cam];
      (kind == "rgb" ? c.rgb : kind == "depth" ? c.depth : c.pointmap) = view;
    } else if (a.name == "state") {
      obs.state = view;
    } else if (a.name == "language_embedding") {
      obs.language_embedding = view;
    } else {
      obs.extra[a.name] = view;
    }
  }
  if (const auto it = header.find("instruction"); it != header.end() && !it->is_null()) {
    if (!it->is_string()) fail("'instruction' must be a string");
    obs.instruction = it->get<std::string>();
  }
  const auto cams = header.find("cameras");
  if (cams == header.end() || cams->is_null()) return obs;
  if (!cams->is_object()) fail("'cameras' must be an object {name: {K, camera_to_world, ...}}");
  for (const auto& [name, cj] : cams->items()) {
    const std::string where = "camera '" + name + "'";
    if (!cj.is_object()) fail(where + ": expected an object");
    auto& c = obs.cameras[name];
    if (cj.contains("K")) {
      const auto k = numbers(cj["K"], 9, where + ": K");
      if (k[1] != 0 || k[3] != 0 || k[6] != 0 || k[7] != 0 || k[8] != 1)
        fail(where + ": K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)");
      formats::Intrinsics in;
      in.fx = k[0];
      in.cx = k[2];
      in.fy = k[4];
      in.cy = k[5];
      in.convention = "opencv";
      if (cj.contains("convention")) {
        if (!cj["convention"].is_string()) fail(where + ": convention must be a string");
        in.convention = cj["convention"].get<std::string>();
      }
      if (in.convention != "opencv" && in.convention != "opengl")
        fail(where + ": convention must be \"opencv\" or \"opengl\", got \"" + in.convention +
             "\"");
      // The image size comes from the frame itself.
      const ArrayView& image = !c.depth.empty() ? c.depth : c.rgb;
      if (image.shape.size() >= 2) {
        in.height = int(image.shape[0]);
        in.width = int(image.shape[1]);
      }
      c.intrinsics = in;
    }
    if (cj.contains("camera_to_world")) {
      const auto m = numbers(cj["camera_to_world"], 16, where + ": camera_to_world");
      std::array<double, 16> pose;
      std::copy(m.begin(), m.end(), pose.begin());
      c.camera_to_world = pose;
    }
    if (cj.contains("depth_scale")) {
      const auto& s = cj["depth_scale"];
      if (!s.is_number() || !(s.get<double>() > 0) || !std::isfinite(s.get<double>()))
        fail(where + ": depth_scale must be a number > 0 (metres per depth unit)");
      c.depth_scale = s.get<float>();
    }
  }
  return obs;
}

std::optional<uint64_t> request_seed(const nlohmann::json& header) {
  const auto it = header.find("seed");
  if (it == header.end() || it->is_null()) return std::nullopt;
  if (it->is_number_unsigned()) return it->get<uint64_t>();
  if (it->is_number_integer() && it->get<int64_t>() >= 0) return uint64_t(it->get<int64_t>());
  fail("'seed' must be an integer in [0, 2^64)");
}

OutFrame encode_actions(const ActionChunk& chunk, const nlohmann::json& id) {
  return make_frame(
      MessageKind::kActions,
      {{"id", id},
       {"seed", chunk.seed},
       {"checkpoint_step", chunk.checkpoint_step},
       {"timing", chunk.timing.to_json()}},
      {{"actions", ArrayView::of(chunk.actions.data(), {chunk.horizon, chunk.action_dim})}});
}

ActionChunk decode_actions(const nlohmann::json& header, const std::vector<ArraySpec>& arrays,
                           std::span<const uint8_t> payload) {
  ActionChunk c;
  const ArraySpec* a = nullptr;
  for (const auto& s : arrays)
    if (s.name == "actions") a = &s;
  if (!a || a->dtype != formats::DType::kFloat32 || a->shape.size() != 2)
    throw std::runtime_error("actions reply without a float32 {H, A} array 'actions'");
  c.horizon = a->shape[0];
  c.action_dim = a->shape[1];
  c.actions.resize(size_t(c.horizon * c.action_dim));
  if (a->bytes) std::memcpy(c.actions.data(), payload.data() + a->offset, a->bytes);
  c.seed = header.value("seed", uint64_t(0));
  c.checkpoint_step = header.value("checkpoint_step", int64_t(0));
  c.timing = ActTiming::from_json(header.value("timing", nlohmann::json::object()));
  return c;
}

bool token_equal(std::string_view a, std::string_view b) {
  // Length is not secret; the comparison of equal-length tokens takes the same time whatever
  // the first differing byte.
  if (a.size() != b.size()) return false;
  unsigned char diff = 0;
  for (size_t i = 0; i < a.size(); ++i) diff |= static_cast<unsigned char>(a[i] ^ b[i]);
  return diff == 0;
}

}  // namespace pmp::evaluate::wire
