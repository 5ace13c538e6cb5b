// The camera file (`--cameras FILE`) every source that accepts one reads the same way:
// ingest/CAMERAS.md documents it.
#pragma once

#include <filesystem>
#include <map>
#include <nlohmann/json_fwd.hpp>
#include <optional>
#include <string>

#include "pmp/core/status.hpp"
#include "pmp/formats/types.hpp"
#include "pmp/ingest/pose.hpp"

namespace pmp::ingest {

/// One camera's parameters from a camera file. Every field is optional; a source uses what
/// it needs and reports a missing one by camera and field name.
struct CameraParams {
  std::optional<int> width, height;                  ///< pixels
  std::optional<std::array<double, 4>> fx_fy_cx_cy;  ///< from "K" (pixels)
  std::optional<double> fovy_deg;                    ///< vertical field of view, degrees
  std::string distortion_model = "none";             ///< "plumb_bob": OpenCV k1 k2 p1 p2 [k3..]
  std::vector<double> distortion;
  /// Static camera pose: camera-to-world (or camera-to-base for real robots), always
  /// converted to OpenCV camera axes here, whatever "convention" the file states.
  std::optional<Pose> camera_to_world;
  /// Wrist camera: the camera's pose in the end-effector frame (hand–eye calibration), OpenCV
  /// camera axes. The per-step pose is end_effector_to_world * hand_eye.
  std::optional<Pose> hand_eye;
  /// Source-specific name of per-step extrinsics inside the input (robomimic: an HDF5 dataset
  /// under each demo holding [T, 4, 4] camera-to-world poses).
  std::optional<std::string> extrinsics_key;
  std::optional<double> depth_scale;  ///< metres per unit of integer depth images
};

/// Camera name -> parameters.
using CameraFile = std::map<std::string, CameraParams>;

/// Reads a camera file. Errors name the file, the camera and the field.
pmp::Result<CameraFile> load_camera_file(const std::filesystem::path& path);
/// Same, from parsed JSON; `origin` names it in errors.
pmp::Result<CameraFile> parse_camera_file(const nlohmann::json& json, const std::string& origin);

/// Pinhole intrinsics of a width x height image with vertical field of view `fovy_deg`:
/// fy = fx = 0.5 height / tan(fovy / 2), principal point (cx, cy).
formats::Intrinsics intrinsics_from_fovy(double fovy_deg, int width, int height, double cx,
                                         double cy);

/// The intrinsics a camera file gives for `camera` at width x height (the image's size): from
/// K (scaled if the file's width/height differ from the image's) or from fovy with the
/// centre (width / 2, height / 2). nullopt if the file gives neither.
pmp::Result<std::optional<formats::Intrinsics>> intrinsics_for(const CameraParams& params,
                                                               const std::string& camera, int width,
                                                               int height);

}  // namespace pmp::ingest
