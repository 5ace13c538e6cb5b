// Internals of Env shared by env.cpp (scene, physics), the task files (tasks/), expert.cpp and
// dump.cpp.
#pragma once

#include <mujoco/mujoco.h>

#include <array>
#include <cmath>
#include <functional>
#include <string>
#include <vector>

#include "pmp/sim/env.hpp"
#include "pmp/sim/render.hpp"

namespace pmp::sim {

enum class Shape { kBox, kCylinder, kSphere, kHexPrism, kTriPrism };

/// A movable object (free joint) of the scene.
struct SceneObject {
  std::string name;  ///< body name
  std::string word;  ///< how instructions call it: "block", "cylinder", ...
  Shape shape;
  double half_height;  ///< centre above the table when resting upright, m
  double grip_half;    ///< half the width the gripper closes on, m
  double yaw_period;   ///< rotational symmetry about z the grasp can use (0: any yaw)
  int body = -1, geom = -1, qpos = -1, dof = -1;
  bool active = false;             ///< on the table this episode (else parked, invisible)
  int colour = -1;                 ///< palette index
  std::array<double, 7> parked{};  ///< qpos while inactive
};

/// A static fixture placed per episode (pad, button, cabinet): body pose set in the model.
struct Fixture {
  std::string name;
  int body = -1;
  std::vector<int> geoms;  ///< the coloured geoms
  int joint_qpos = -1;     ///< buttons: the cap's slide joint; cabinet: the drawer's
  bool active = false;
  int colour = -1;
};

struct Palette {
  const char* name;
  float rgb[3];
};
extern const std::array<Palette, 6> kPalette;

struct TaskDef;

struct Env::Impl {
  TaskInfo info;
  const TaskDef* def = nullptr;  ///< the task's scene, randomisation, success and expert
  EnvOptions opt;
  mjModel* m = nullptr;
  mjData* d = nullptr;
  mjData* scratch = nullptr;        ///< inverse and forward kinematics off the live state
  RayRenderer* renderer = nullptr;  ///< owned
  std::string xml;                  ///< the MJCF the model was compiled from

  std::vector<SceneObject> objects;
  std::vector<Fixture> pads, buttons;
  Fixture cabinet;
  int target = -1;  ///< objects index (picking), buttons index (press), -1 for drawers
  int goal = -1;    ///< objects index (stack: the large block) or pads index (place)
  std::array<bool, 2> pressed{};  ///< button latches since reset

  int tcp_site = -1;
  std::array<int, 3> cams{};
  std::array<std::array<double, 7>, 2> cam_default{};  ///< static cameras: pos, quat
  std::array<int, kArmJoints> arm_qpos{}, arm_dof{};
  std::array<int, 2> finger_qpos{}, finger_dof{}, finger_body{};
  std::array<double, kArmJoints> home{};  ///< joint angles with the TCP above the table

  std::string instruction;
  uint64_t seed = 0;
  int step = 0;
  std::array<double, kArmJoints + 1> command{};  ///< last joint targets + gripper width
  std::array<double, 7> ee_target{};             ///< end-effector delta mode: pos + quat

  Impl(const std::string& task, EnvOptions options);
  ~Impl();

  void reset(uint64_t seed);
  /// One control step with joint targets + gripper width; `substep` is called after each
  /// physics step with its index (0..substeps-1).
  void step_joints(const std::array<double, kArmJoints + 1>& cmd,
                   const std::function<void(int)>& substep = {});
  /// A command clamped as step_joints applies it: joint limits, gripper width in [0, 0.08].
  static std::array<double, kArmJoints + 1> clamped(const std::array<double, kArmJoints + 1>& cmd);
  static constexpr int kSubsteps = static_cast<int>(1.0 / (kControlHz * kPhysicsDt) + 0.5);
  bool success() const;
  void update_latches();
  std::vector<float> state() const;
  std::vector<float> object_state() const;
  double gripper_width() const;
  std::array<double, 7> site_pose(int site) const;
  /// Damped least squares IK of the TCP to (pos, quat wxyz) from `q` (updated in place).
  /// Returns the final position error, m.
  double solve_ik(const double pos[3], const double quat[4], std::array<double, kArmJoints>& q,
                  int iterations = 40) const;
  /// Renders camera i (kCameraNames order) into a CameraView of the options' size.
  CameraView view(int i, bool images = true) const;
  /// The wrist camera's pose in the TCP frame (OpenCV axes), 4x4 row-major.
  std::array<double, 16> hand_eye() const;
  bool finger_touches(int geom) const;
  int joint_qpos(const std::string& joint) const;
};

/// Yaw (rad) about z of a body quaternion (w, x, y, z) that only turns about z.
inline double body_yaw(const mjtNum* quat) { return 2 * std::atan2(quat[3], quat[0]); }
/// The yaw of period `period` equivalent to `yaw` that is nearest to `reference` (period 0:
/// `reference`, any yaw will do).
inline double nearest_yaw(double yaw, double period, double reference) {
  if (period <= 0) return reference;
  const double k = std::round((reference - yaw) / period);
  return yaw + k * period;
}

/// Quaternion (w, x, y, z) of a TCP pointing down (z towards -z of the world) with yaw `yaw`.
std::array<double, 4> down_quat(double yaw);

}  // namespace pmp::sim
