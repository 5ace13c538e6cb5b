// `pmp ingest robomimic FILE.hdf5 OUT`: robomimic / RoboCasa HDF5 dumps (MuJoCo simulation).
//
// Reads data/demo_N (numeric order; or the demos of mask/<filter>) with attrs num_samples,
// model_file, ep_meta (RoboCasa: JSON with "lang"); datasets actions (N,A), states (N,D),
// rewards (N), dones (N) and obs/<key>. Writes, per demo:
//   rgb/<cam>         uint8 [H,W,3]    from obs/<cam>_image (N,H,W,3)
//   depth/<cam>       float32 [H,W] m  from obs/<cam>_depth (N,H,W,1) or (N,H,W)
//   extrinsics/<cam>  float32 [4,4]    camera-to-world, OpenCV axes; only for cameras the
//                                      camera file gives a pose or an extrinsics_key for
//   actions           float32 [A]
//   state             float32 [S]      see RobomimicOptions::state_keys
//   sim_state         float64 [D]      `states` as stored (MuJoCo state, for replay)
//   obs/<key>         float32 or float64, every other non-image obs key, dtype as stored
//   rewards float32 [], dones uint8 [], timestamp int64 [] ns (step / rate)
// Intrinsics where the camera file gives fovy or K (f = 0.5 H / tan(fovy/2), centre
// (W/2, H/2)); RGB and depth of cameras without parameters are still ingested.
#pragma once

#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "pmp/ingest/cameras.hpp"
#include "pmp/ingest/driver.hpp"

namespace pmp::ingest {

struct RobomimicOptions {
  std::filesystem::path file;  ///< the .hdf5 dump
  /// Name under mask/ whose demo list is converted ("50_demos"); empty: every data/demo_N.
  std::string filter_key;
  /// obs keys concatenated (in this order) into `state`. Empty: "auto" — robomimic's
  /// proprioception keys robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos when the first
  /// demo has all three, else the flattened simulator state `states`. The single entry
  /// "states" always selects `states`.
  std::vector<std::string> state_keys;
  /// How obs/<cam>_depth is stored: a MuJoCo normalised z-buffer d in [0, 1], converted with
  /// near = znear * extent, far = zfar * extent, depth = near / (1 - d (1 - near / far)); or
  /// metres already (robomimic >= 0.3 and RoboCasa convert before saving).
  enum class DepthUnits { kZBuffer, kMeters } depth_units = DepthUnits::kZBuffer;
  /// Clip planes as fractions of the model extent (MuJoCo <visual><map znear zfar>) and the
  /// extent (model.stat.extent, metres). Unset: read per demo from model_file
  /// (<map znear= zfar=>, <statistic extent=>), with MuJoCo's defaults 0.01 and 50 for the
  /// planes; the extent has no default, so z-buffer depth needs it from one or the other.
  std::optional<double> znear, zfar, extent;
  /// Vertical flip of RGB and depth together. kAuto: no flip. robomimic's and RoboCasa's
  /// observation extractors already flip MuJoCo's bottom-up renders (`[::-1]`), and the file
  /// records nothing that tells otherwise, so a file of raw robosuite renders needs kYes.
  enum class Flip { kAuto, kYes, kNo } flip = Flip::kAuto;
  /// Control rate for the timestamp stream, Hz; unset: env_args.env_kwargs.control_freq, else
  /// robosuite's default 20.
  std::optional<double> rate_hz;
  /// Camera parameters (`--cameras FILE`, ingest/CAMERAS.md); cameras not in it get no
  /// intrinsics and no extrinsics stream.
  CameraFile cameras;
  /// Axes of the per-step poses named by a camera's extrinsics_key: "opengl" (MuJoCo's camera
  /// frame, as data.cam_xmat gives it) or "opencv".
  std::string extrinsics_convention = "opengl";
};

/// A robomimic/RoboCasa source. Fails if the file does not open, has no data group or the
/// filter key is unknown; per-demo problems surface from convert, naming file, demo and field.
pmp::Result<std::unique_ptr<Source>> make_robomimic_source(const RobomimicOptions& options);

/// Metric depth of a MuJoCo normalised z-buffer value d in [0, 1]:
/// near / (1 - d (1 - near / far)), near and far in metres.
double mujoco_zbuffer_to_metres(double d, double near, double far);

}  // namespace pmp::ingest
