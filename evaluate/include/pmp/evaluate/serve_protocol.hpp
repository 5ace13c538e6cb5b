// The policy server's wire protocol, version 1 (evaluate/SERVE_PROTOCOL.md): length-prefixed
// frames of a fixed 24-byte prefix, a JSON header and a payload of raw little-endian arrays.
// Encoding and validation only; sockets live in server.cpp and client.cpp. Torch-free.
//
// Frame layout (all integers little-endian):
//   1. magic "PMPS" (4 bytes)
//   2. version uint16 (kProtocolVersion)
//   3. kind uint16 (MessageKind)
//   4. header_bytes uint32: length of the JSON header, <= kMaxHeaderBytes
//   5. reserved uint32, zero
//   6. payload_bytes uint64
//   7. header: a UTF-8 JSON object
//   8. payload: the arrays the header's "arrays" lists, in order, each padded with zero bytes
//      to a multiple of 8 bytes
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "pmp/evaluate/observation.hpp"

namespace pmp::evaluate::wire {

inline constexpr uint16_t kProtocolVersion = 1;
inline constexpr size_t kPrefixBytes = 24;
inline constexpr std::array<uint8_t, 4> kMagic = {'P', 'M', 'P', 'S'};
inline constexpr uint32_t kMaxHeaderBytes = 1u << 20;  ///< 1 MiB of JSON is plenty
inline constexpr size_t kAlignment = 8;                ///< payload arrays start 8-aligned

enum class MessageKind : uint16_t {
  kMetadataRequest = 1,  ///< -> kMetadata
  kActRequest = 2,       ///< observation -> kActions
  kPing = 3,             ///< -> kPong (transport round trip without the model)
  kMetadata = 0x81,
  kActions = 0x82,
  kPong = 0x83,
  kError = 0xFF,
};
std::string_view kind_name(uint16_t kind);

/// Error codes of an error reply ("code"). `fatal` errors close the connection after the reply.
namespace code {
inline constexpr const char* kBadFrame = "bad_frame";  ///< magic, reserved bits (fatal)
inline constexpr const char* kUnsupportedVersion = "unsupported_version";  ///< fatal
inline constexpr const char* kTooLarge = "too_large";    ///< header or frame over the limit (fatal)
inline constexpr const char* kBadHeader = "bad_header";  ///< header is not a JSON object
inline constexpr const char* kBadRequest = "bad_request";  ///< arrays or observation invalid
inline constexpr const char* kUnknownKind = "unknown_kind";
inline constexpr const char* kUnauthorized = "unauthorized";  ///< wrong token (fatal)
inline constexpr const char* kBusy = "busy";                  ///< too many clients (fatal)
inline constexpr const char* kTimeout = "timeout";  ///< a frame did not complete in time (fatal)
inline constexpr const char* kInternal = "internal";
}  // namespace code

struct Prefix {
  uint16_t version = kProtocolVersion;
  uint16_t kind = 0;
  uint32_t header_bytes = 0;
  uint64_t payload_bytes = 0;
};

/// The 24 prefix bytes of a frame.
std::array<uint8_t, kPrefixBytes> encode_prefix(const Prefix& prefix);

/// A protocol violation: the error reply's code and message.
struct ProtocolError {
  std::string code;
  std::string message;
  bool fatal = false;
};

/// Parses and checks a prefix: magic, reserved zero, version, header size and the frame size
/// (prefix + header + payload <= max_frame_bytes). The prefix fields are filled even when a
/// check fails (to answer in the client's version).
std::optional<ProtocolError> decode_prefix(std::span<const uint8_t, kPrefixBytes> bytes,
                                           uint64_t max_frame_bytes, Prefix& prefix);

/// One array of a payload, as the header's "arrays" entry {"name", "dtype", "shape"} describes.
struct ArraySpec {
  std::string name;
  formats::DType dtype = formats::DType::kUInt8;
  std::vector<int64_t> shape;
  size_t offset = 0;  ///< bytes from the start of the payload
  size_t bytes = 0;   ///< unpadded
};

/// Bytes `n` takes in a payload (padded to kAlignment).
inline size_t padded(size_t n) { return (n + kAlignment - 1) / kAlignment * kAlignment; }

/// Reads the header's "arrays" (absent: none) and checks that the padded arrays fill exactly
/// `payload_bytes`: names unique and non-empty, known dtypes, shapes of at most 8 non-negative
/// dimensions without overflow. Throws ObservationError naming the array.
std::vector<ArraySpec> parse_arrays(const nlohmann::json& header, uint64_t payload_bytes);

/// A frame ready to send: prefix, header and the pieces of the payload (views of the caller's
/// arrays and padding), so a sender can write it with one writev without copying arrays.
struct OutFrame {
  std::array<uint8_t, kPrefixBytes> prefix{};
  std::string header;
  std::vector<std::span<const uint8_t>> payload;  ///< in order; padding points at zero bytes
  uint64_t payload_bytes = 0;
};

/// Builds a frame of `kind` whose header is `header` plus "arrays" describing `arrays` (name,
/// view) in order. The views must stay alive until the frame is sent.
OutFrame make_frame(MessageKind kind, nlohmann::json header,
                    const std::vector<std::pair<std::string, ArrayView>>& arrays = {});

/// An error reply.
OutFrame make_error(const ProtocolError& error, const nlohmann::json& id = nullptr);

/// The act request for `obs`: the header's "cameras" (intrinsics as a 3x3 "K", "camera_to_world",
/// "convention", "depth_scale"), "instruction", optional "seed", and arrays rgb/<cam>,
/// depth/<cam>, pointmap/<cam>, state, language_embedding and the extra keys. `token` empty:
/// none sent.
OutFrame encode_act_request(const RawObservation& obs, std::optional<uint64_t> seed,
                            const std::string& token, const nlohmann::json& id = nullptr);

/// The observation of an act request whose arrays lie in `payload` (views into it, which must
/// outlive the observation). Throws ObservationError naming the field.
RawObservation decode_observation(const nlohmann::json& header,
                                  const std::vector<ArraySpec>& arrays,
                                  std::span<const uint8_t> payload);

/// The optional "seed" of a request (a non-negative integer < 2^64). Throws ObservationError.
std::optional<uint64_t> request_seed(const nlohmann::json& header);

/// The actions reply for `chunk`.
OutFrame encode_actions(const ActionChunk& chunk, const nlohmann::json& id);
/// The chunk of an actions reply. Throws std::runtime_error on a malformed reply.
ActionChunk decode_actions(const nlohmann::json& header, const std::vector<ArraySpec>& arrays,
                           std::span<const uint8_t> payload);

/// Constant-time comparison for the shared token.
bool token_equal(std::string_view a, std::string_view b);

}  // namespace pmp::evaluate::wire
