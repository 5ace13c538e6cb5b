// `pmp ingest gello DIR OUT`: GELLO teleoperation recordings (github.com/wuphilipp/gello_software):
// per episode a folder of per-step pickles named by their capture time
// (`2024-01-05T10:22:33.123456.pkl`, as GELLO's save_frame writes them, or `<t_ns>.pkl`), each a
// dict of NumPy arrays: joint_positions, joint_velocities, ee_pos_quat, gripper_position,
// control (the leader's command), <camera>_rgb (H,W,3 uint8) and <camera>_depth (H,W[,1]
// uint16 units or float metres). Read with pmp's safe pickle reader (nothing is executed).
// Layout and streams: ingest/ROSBAG2.md, "GELLO".
#pragma once

#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <string>

#include "pmp/core/status.hpp"
#include "pmp/formats/types.hpp"
#include "pmp/ingest/driver.hpp"
#include "pmp/ingest/teleop.hpp"

namespace pmp::ingest {

struct GelloOptions {
  std::filesystem::path dir;  ///< a folder of episode folders, or one episode folder
  /// The camera file (ingest/CAMERAS.md): GELLO stores no calibration, so each camera needs
  /// K (or fovy_deg) and camera_to_world or hand_eye (composed with ee_pos_quat) here.
  std::filesystem::path cameras_file;
  /// Unset: one step per pickle (GELLO samples every stream together). Else resampled, Hz.
  std::optional<double> rate_hz;
  std::string reference_camera;  ///< one step per (non-duplicate) frame of this camera
  bool latest_frame = false;
  int64_t tolerance_ns = 50'000'000;
  bool keep_violations = false;
  /// Order of the quaternion in ee_pos_quat[3:7]: "xyzw" (SciPy's, GELLO's) or "wxyz".
  std::string quaternion_order = "xyzw";
  double depth_scale = 0.001;  ///< metres per unit of integer depth (RealSense: 1 mm)
  formats::Codec rgb_codec = formats::Codec::kPng;
};

/// The GELLO source; totals() as for teleop logs.
class GelloSource : public Source {
 public:
  ~GelloSource() override;
  virtual std::map<std::string, TeleopCameraTotals> totals() const = 0;
};

/// Checks the options and the camera file; episodes are read by list_episodes / convert.
pmp::Result<std::unique_ptr<GelloSource>> make_gello_source(const GelloOptions& options);

/// Nanoseconds since the Unix epoch of a GELLO step file name: ISO date-time
/// "YYYY-MM-DDTHH:MM:SS[.ffffff]" (read as UTC) or an integer of nanoseconds. nullopt if
/// neither.
std::optional<int64_t> gello_time_from_name(const std::string& stem);

}  // namespace pmp::ingest
