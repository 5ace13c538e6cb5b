// `pmp ingest aloha DIR OUT`: ALOHA / ACT episode files, DIR/episode_<i>.hdf5 (numeric order).
//
// Each file: observations/qpos (T,14), observations/qvel (T,14), observations/effort (T,14),
// observations/images/<cam> and action (T,14); optionally base_action (T,2) (Mobile ALOHA).
// Images are raw (T,H,W,3) uint8, or with the root attribute compress=True JPEG bytes padded
// to a fixed length (T,L) uint8 with /compress_len (n_cams,T) giving each frame's length (rows
// in the order of `camera_order`). Writes:
//   rgb/<cam>         uint8 [H,W,3]    (JPEG decoded with OpenCV)
//   extrinsics/<cam>  float32 [4,4]    only for cameras the camera file gives camera_to_world
//   actions           float32 [A]      action (the leader arms' joints: the command)
//   state             float32 [S]      observations/qpos (the follower arms)
//   qvel, effort      float32 [S]      where the first episode has them
//   base_action       float32 [2]      where the first episode has it
//   timestamp         int64 [] ns      step / rate (ALOHA stores no times)
// Intrinsics where the camera file gives K or fovy_deg.
#pragma once

#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "pmp/ingest/cameras.hpp"
#include "pmp/ingest/driver.hpp"

namespace pmp::ingest {

struct AlohaOptions {
  std::filesystem::path dir;  ///< folder of episode_*.hdf5
  double rate_hz = 50;        ///< control rate, Hz (ALOHA records at 50 Hz)
  /// Camera parameters (`--cameras FILE`, ingest/CAMERAS.md).
  CameraFile cameras;
  /// Channel order of the arrays the recorder passed to cv2.imencode. ALOHA's and ACT's
  /// recorders encode their RGB arrays as they are, so cv::imdecode's "BGR" output is RGB
  /// already ("rgb", the default); "bgr" for recorders that converted to BGR first (their
  /// JPEGs show true colours in a viewer), swapped after decoding.
  std::string jpeg_channels = "rgb";
  /// Camera names in the row order of /compress_len. Empty: the order libhdf5 lists
  /// observations/images in (by name), which is ALOHA's camera_names order for its usual
  /// names (cam_high, cam_left_wrist, cam_low, cam_right_wrist).
  std::vector<std::string> camera_order;
};

/// An ALOHA source. Fails if DIR holds no episode_*.hdf5.
pmp::Result<std::unique_ptr<Source>> make_aloha_source(const AlohaOptions& options);

}  // namespace pmp::ingest
