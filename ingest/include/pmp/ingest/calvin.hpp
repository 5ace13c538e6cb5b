// CALVIN split folders (`training/`, `validation/`) as a pmp ingest source:
// `pmp ingest calvin SPLIT_DIR OUT`. What the folder holds and its traps are in
// ../shared/design/SOURCES.md ("CALVIN"); README.md shows the command.
//
// Per 30 Hz frame one `episode_<id>.npz` (read with pmp's own zip and .npy readers); episodes
// from `ep_start_end_ids.npy` (inclusive ends, made exclusive here); language windows from
// `lang_annotations/auto_lang_ann.npy` (a NumPy pickle, read with pmp's safe pickle reader)
// as language segments with their embeddings. Streams per step:
//   rgb/static uint8 [H,W,3], rgb/gripper uint8 [h,w,3]       (png, lossless)
//   depth/static float32 [H,W], depth/gripper float32 [h,w]    (metres, planar z)
//   extrinsics/static, extrinsics/gripper float32 [4,4]        (camera-to-world, OpenCV axes)
//   actions float32 [7] (absolute), rel_actions float32 [7], state float32 [15] (robot_obs),
//   scene_obs float32 [24], timestamp int64 (ns, frame id / rate)
// with the sizes taken from the first frame. float64 arrays are rounded to float32.
#pragma once

#include <filesystem>
#include <memory>
#include <optional>
#include <string>

#include "pmp/core/status.hpp"
#include "pmp/formats/types.hpp"
#include "pmp/ingest/cameras.hpp"
#include "pmp/ingest/driver.hpp"
#include "pmp/ingest/pose.hpp"

namespace pmp::ingest {

/// CALVIN's static camera (calvin_env conf/cameras/static.yaml, SOURCES.md): world frame,
/// metres; OpenGL look-at parameters.
struct CalvinStaticCamera {
  double fov_deg = 10;  ///< vertical field of view, degrees
  Vec3 look_from{2.871459, -2.166602, 2.555160};
  Vec3 look_at{-0.026242, -0.030233, 0.392000};
  Vec3 up{0.404140, 0.226298, 0.886262};
};

/// CALVIN's wrist camera: rigid to the gripper, pose per step from robot_obs.
struct CalvinGripperCamera {
  double fov_deg = 75;  ///< vertical field of view, degrees
  /// Camera pose in the TCP frame (OpenCV axes); nullopt: derived from CALVIN's robot
  /// description (calvin_gripper_hand_eye()).
  std::optional<Pose> hand_eye;
};

struct CalvinOptions {
  std::filesystem::path split_dir;  ///< the folder holding episode_*.npz
  /// Global frame ids [first, last) to take; episodes are clipped to it. -1: unbounded.
  int64_t frames_begin = -1, frames_end = -1;
  /// One pmp episode per language window (the window's frames, its annotation as one segment
  /// over the whole episode) instead of one per ep_start_end_ids row. Overlapping windows
  /// share frames, as CALVIN's language-conditioned training uses them.
  bool annotated_only = false;
  /// The annotation file; empty: <split_dir>/lang_annotations/auto_lang_ann.npy, used if
  /// present (without it episodes have no language, and annotated_only is an error).
  std::filesystem::path annotations;
  double rate_hz = 30;   ///< timestamp = frame id / rate
  bool tactile = false;  ///< also store rgb_tactile / depth_tactile as tactile_rgb, tactile_depth
  CalvinStaticCamera static_camera;
  CalvinGripperCamera gripper_camera;
  /// `--cameras FILE` contents ("static", "gripper"): fovy_deg or K, camera_to_world for
  /// static, hand_eye for gripper (in the TCP frame). Overrides the fields above.
  CameraFile camera_file;
};

/// Makes the source; checks the split folder and options, not the frames.
pmp::Result<std::unique_ptr<Source>> make_calvin_source(const CalvinOptions& options);

/// Intrinsics of a CALVIN camera of vertical fov `fov_deg` on a width x height image:
/// f = height / (2 tan(fov / 2)) for both axes, centre (width / 2, height / 2) in integer
/// division as CALVIN's own projection code uses.
formats::Intrinsics calvin_intrinsics(double fov_deg, int width, int height);

/// Camera-to-world pose (OpenCV axes) of the static camera.
Pose calvin_static_pose(const CalvinStaticCamera& camera);

/// The wrist camera's pose in the TCP frame, OpenCV axes, from calvin_env's
/// panda_longer_finger.urdf: gripper_cam fixed to panda_hand at xyz (-0.1, 0, 0), rpy
/// (1.3, 0, -1.57); tcp fixed to panda_hand at (0, 0, 0.14); the camera looks along the
/// link's +y with up -z, so R_cam = [-R_link[:,0], R_link[:,2], R_link[:,1]].
Pose calvin_gripper_hand_eye();

/// Camera-to-world pose of the wrist camera for robot_obs' TCP position (metres) and fixed-axis
/// XYZ Euler angles (radians): T_world_tcp * hand_eye.
Pose calvin_gripper_pose(const Vec3& tcp_position, const Vec3& tcp_euler_xyz, const Pose& hand_eye);

}  // namespace pmp::ingest
