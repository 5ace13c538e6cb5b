// What a policy is asked with and what it answers, as raw sensor data: the types shared by
// in-process inference (inference.hpp), the policy server (server.hpp) and its clients
// (client.hpp, clients/python). Torch-free, so simulators and clients include it cheaply.
//
//   RawObservation obs;
//   obs.cameras["static"] = {.rgb = ArrayView::of(rgb, {128, 128, 3}),
//                            .depth = ArrayView::of(depth_mm, {128, 128}), .depth_scale = 1e-3f,
//                            .intrinsics = k, .camera_to_world = pose};
//   obs.state = ArrayView::of(state, {8});
//   obs.instruction = "open the drawer";
//   ActionChunk chunk = policy.act(obs, /*seed=*/42);   // chunk.actions: {H, A}
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <vector>

#include "pmp/core/geometry.hpp"
#include "pmp/formats/identity.hpp"
#include "pmp/formats/types.hpp"

namespace pmp::evaluate {

/// A non-owning view of a dense row-major (C-order) array. The caller keeps `data` alive for
/// as long as the view is used (one act() call).
struct ArrayView {
  formats::DType dtype = formats::DType::kUInt8;
  std::vector<int64_t> shape;  ///< e.g. {H, W, 3}
  const void* data = nullptr;  ///< null: not given

  bool empty() const { return data == nullptr; }
  int64_t elements() const;
  size_t bytes() const;  ///< elements() * element size

  template <class T>
  static ArrayView of(const T* data, std::vector<int64_t> shape);
};

/// One camera's frame. Send rgb and either depth with intrinsics and camera_to_world (the
/// policy side computes the point map exactly as training did), or a ready point map.
struct CameraObservation {
  ArrayView rgb;               ///< uint8 {H, W, 3}
  ArrayView depth;             ///< {H, W}: float32 metres, or uint16 in units of depth_scale metres
  float depth_scale = 0.001f;  ///< metres per unit for uint16 depth (ignored for float32)
  /// float32 {H, W, 3} metres in the world frame, invalid pixels (0, 0, 0); replaces the
  /// unprojection of depth.
  ArrayView pointmap;
  /// Pinhole intrinsics, pixels (fx, fy, cx, cy; width/height must equal the image's) and the
  /// axis convention of the camera frame ("opencv": x right, y down, z forward; "opengl").
  std::optional<formats::Intrinsics> intrinsics;
  /// The camera pose, row-major 4x4: p_world = camera_to_world * p_camera, metres.
  std::optional<Pose> camera_to_world;
};

/// One observation of every camera, the robot state and the instruction (batch of one).
struct RawObservation {
  std::map<std::string, CameraObservation> cameras;  ///< by camera name (rgb/<name>, ...)
  ArrayView state;               ///< float32 (or float64) {state_dim}, dataset units
  std::string instruction;       ///< language: the instruction text
  ArrayView language_embedding;  ///< language: float32 {dim}, for a stored-embedding policy
  /// Other observation keys as the dataset names them, e.g. "pointcloud" float32 {N, 3 or 6},
  /// "patches" {P, K, 3}, "patch_centers" {P, 3}.
  std::map<std::string, ArrayView> extra;
};

/// Where the time of one act() went, milliseconds. Fields a path does not measure stay 0.
struct ActTiming {
  double receive_ms = 0;     ///< server: first byte of the request to its last byte
  double decode_ms = 0;      ///< server: frame header, JSON and array views
  double prepare_ms = 0;     ///< point maps, normalisation, tensors
  double queue_ms = 0;       ///< waiting for the model (another request was running)
  double model_ms = 0;       ///< encoders + DDIM steps + un-normalisation: the model's own time
  double server_ms = 0;      ///< server: request received to reply written
  double round_trip_ms = 0;  ///< client: request sent to reply decoded

  nlohmann::json to_json() const;
  static ActTiming from_json(const nlohmann::json& json);
};

/// A denormalised action chunk.
struct ActionChunk {
  int64_t horizon = 0;         ///< H
  int64_t action_dim = 0;      ///< A
  std::vector<float> actions;  ///< {H, A} row-major, dataset units (what the robot executes)
  uint64_t seed = 0;           ///< the DDIM noise seed used (pass it again to reproduce)
  int64_t checkpoint_step = 0;
  ActTiming timing;
  /// In-process policies with an object-state probe (train::ObjectStateProbe): its estimate
  /// of the object state from this observation, {D} in the dataset's units; empty otherwise
  /// (and never sent by `pmp serve`).
  std::vector<float> object_state_estimate;

  /// Action `t` of the chunk, {A}.
  const float* at(int64_t t) const { return actions.data() + t * action_dim; }
};

/// Which checkpoint answered: what evaluation results and the server's metadata record.
struct CheckpointRef {
  std::string run_dir;  ///< the run directory evaluated (absolute); "" for a file or a server
  std::string file;     ///< the checkpoint file read; "" when unknown
  std::optional<int64_t> step;  ///< optimiser steps when the checkpoint was written
  std::string variant;          ///< the policy variant ("pmp", "rgb", ...); "" when unknown
  std::string server;           ///< HOST:PORT of the `pmp serve` that ran it; "" in-process
  std::optional<formats::DatasetIdentity> dataset;  ///< the training dataset
};
/// {"run_dir", "file", "step", "variant", "server", "dataset"}: the parts that are set.
nlohmann::json to_json(const CheckpointRef& checkpoint);
/// The inverse of to_json; null gives an empty record. Throws std::invalid_argument naming
/// `where` and the field when one has the wrong type.
CheckpointRef checkpoint_ref_from_json(const nlohmann::json& json, const std::string& where);

/// What the policy expects; the server's metadata reply (SERVE_PROTOCOL.md).
struct PolicyMetadata {
  struct Camera {
    std::string name;
    int height = 0, width = 0;  ///< pixels the policy was trained at
    bool rgb = false;           ///< rgb/<name> is read
    bool pointmap = false;      ///< pointmap/<name> is read (from depth or ready)
    bool depth = false;         ///< depth/<name> is read as an image (depth variant)
  };
  std::vector<Camera> cameras;
  std::vector<std::string> observation_keys;  ///< the training reader's observation keys
  std::string action_key = "actions";
  std::string state_key;  ///< the reader key that is the state ("state"); empty: no state
  int64_t action_dim = 0, horizon = 0, state_dim = 0;
  std::string language = "none";  ///< "none", "stored", "vocabulary" or "torchscript"
  int64_t language_dim = 0;
  std::vector<std::string> vocabulary;  ///< language == "vocabulary": accepted instructions
  std::vector<std::string> extra_keys;  ///< point-cloud inputs ("pointcloud", "patches")
  float min_depth = 0;                  ///< metres: point maps mask depth outside this range
  float max_depth = 0;                  ///< metres (infinity: no bound)
  int sampling_steps = 0;               ///< DDIM steps per chunk
  std::string variant;
  nlohmann::json normalization;  ///< datasets::Normalization JSON
  nlohmann::json policy_config;  ///< train::PolicyConfig JSON
  CheckpointRef checkpoint;      ///< file, step and training dataset

  nlohmann::json to_json() const;
  static PolicyMetadata from_json(const nlohmann::json& json);  ///< throws std::invalid_argument
  const Camera* camera(const std::string& name) const;
};

/// A request the policy cannot answer (a missing camera, a wrong shape or dtype): the message
/// names the field, e.g. "camera 'static': rgb: expected uint8 [64,64,3], got uint8 [64,3]".
struct ObservationError : std::invalid_argument {
  using std::invalid_argument::invalid_argument;
};

/// Anything that answers observations with action chunks: the in-process PolicyRunner and the
/// PolicyClient of a remote server, so closed-loop evaluation runs through either.
class ActionSource {
 public:
  virtual ~ActionSource() = default;
  virtual const PolicyMetadata& metadata() const = 0;
  /// The chunk for `obs`. `seed` fixes the DDIM noise (same seed, same observation: the same
  /// chunk on the same build and threads); nullopt takes the source's next seed.
  virtual ActionChunk act(const RawObservation& obs, std::optional<uint64_t> seed) = 0;
};

/// "uint8 {64, 64, 3}".
std::string describe(formats::DType dtype, const std::vector<int64_t>& shape);

// ---------------------------------------------------------------------------------------------

template <class T>
ArrayView ArrayView::of(const T* data, std::vector<int64_t> shape) {
  formats::DType d;
  if constexpr (std::is_same_v<T, uint8_t>)
    d = formats::DType::kUInt8;
  else if constexpr (std::is_same_v<T, uint16_t>)
    d = formats::DType::kUInt16;
  else if constexpr (std::is_same_v<T, int16_t>)
    d = formats::DType::kInt16;
  else if constexpr (std::is_same_v<T, int32_t>)
    d = formats::DType::kInt32;
  else if constexpr (std::is_same_v<T, int64_t>)
    d = formats::DType::kInt64;
  else if constexpr (std::is_same_v<T, float>)
    d = formats::DType::kFloat32;
  else
    static_assert(std::is_same_v<T, double>, "unsupported element type");
  if constexpr (std::is_same_v<T, double>) d = formats::DType::kFloat64;
  return {d, std::move(shape), data};
}

}  // namespace pmp::evaluate
