// The built-in MuJoCo task suite: a tabletop with a 7-joint Panda-like arm, a
// parallel gripper, objects, a drawer, buttons and target pads; language-conditioned tasks
// with success checks; RGB-D cameras rendered by ray casting (no GPU); a scripted expert per
// task. See sim/README.md.
//
// Frames and units: the world frame is the robot base frame (z up, the table top at z = 0,
// the arm's base at the origin, facing +x). Metres, radians, seconds.
//
// State (8 floats): follower joints joint1..joint7 (rad, measured) + gripper width (m, the
// distance between the finger pads, 0..0.08).
// Action, ActionMode::kJointPositions (8 floats, the default): joint targets joint1..joint7
// (rad) + gripper width command (m). These equal `pmp ingest teleop` of a `pmp sim demos`
// dump: `actions` = leader joints + leader gripper width, `state` = follower joints + follower
// gripper width.
// Action, ActionMode::kEndEffectorDelta (7 floats): TCP translation dx, dy, dz (m, world
// frame), rotation drx, dry, drz (rad, axis-angle in the world frame) + gripper width (m).
// Action, ActionMode::kEndEffectorPose (10 floats): the TCP target x, y, z (m, world frame),
// its orientation as the first two columns of the rotation matrix (r11, r21, r31, r12, r22,
// r32: the continuous "6-D" representation; re-orthonormalised) + gripper width (m); solved by
// inverse kinematics each step. `pmp sim demos` records the expert's in this layout as the
// stream kPoseCommandStream, so a policy can be trained on it and evaluated in this mode.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "pmp/core/geometry.hpp"

namespace pmp::sim {

/// What a task needs to be solved: seeing colour, seeing geometry (shape, size), or operating
/// an articulated object.
enum class TaskCategory { kColour, kGeometry, kArticulated };
const char* category_name(TaskCategory c);  ///< "colour", "geometry", "articulated"

struct TaskInfo {
  std::string name;         ///< e.g. "pick_color"
  TaskCategory category;    ///< what the task needs
  std::string description;  ///< one line for people
  std::string example;      ///< an example instruction
  int max_steps;            ///< control steps a rollout may take
};

/// Every task of the suite, in a fixed order.
const std::vector<TaskInfo>& tasks();
/// The task named `name`; throws std::invalid_argument listing the known names.
const TaskInfo& task_info(const std::string& name);

/// The region every task acts in, world frame (x forward from the robot base, z up from the
/// table top), metres: the object area, the cabinet and buttons, and up to where the gripper
/// lifts. A point-map policy's loader.workspace for these tasks.
Box3 task_workspace();

/// Camera names, in observation order: two static cameras and the wrist camera.
inline const std::array<const char*, 3> kCameraNames = {"front", "side", "wrist"};
inline constexpr int kArmJoints = 7;
inline constexpr int kStateDim = 8;
/// Privileged object state (Observation::object_state), task-relative so that it also
/// resolves which object the instruction names:
///   [0..2] the target's position (m): the named object, the drawer handle, the named button;
///   [3]    the target's grasp yaw (rad) reduced by its symmetry period to (-period/2,
///          period/2] (blocks: 90 degrees; the drawer: the handle's approach yaw; else 0);
///   [4..6] where it must go (m): the large block (stack_blocks), the named pad
///          (place_on_pad); zeros for the other tasks;
///   [7]    the articulation (m): drawer opening, or the named button's cap travel (<= 0).
/// It is what a perfect perception and grounding module would hand the policy: the
/// privileged-state lane of `pmp demo` measures the policy without perception.
inline constexpr int kObjectStateDim = 8;
inline const std::array<const char*, kObjectStateDim> kObjectStateNames = {
    "target_x", "target_y", "target_z", "target_yaw", "goal_x", "goal_y", "goal_z", "articulation"};
/// The positions among them (metres): the target's and the goal's x, y, z.
inline constexpr std::array<int, 6> kObjectStatePositionIndices = {0, 1, 2, 4, 5, 6};
inline constexpr double kControlHz = 10.0;        ///< control steps per second
inline constexpr double kPhysicsDt = 0.004;       ///< MuJoCo timestep, s
inline constexpr double kMaxGripperWidth = 0.08;  ///< m

enum class ActionMode { kJointPositions, kEndEffectorDelta, kEndEffectorPose };
inline constexpr int kPoseActionDim = 10;
/// The dataset stream of the expert's TCP pose commands (kEndEffectorPose layout). A policy
/// trained with it as its action stream is evaluated in ActionMode::kEndEffectorPose.
inline constexpr const char* kPoseCommandStream = "ee_command";
inline const std::array<const char*, kPoseActionDim> kPoseCommandNames = {
    "x", "y", "z", "r11", "r21", "r31", "r12", "r22", "r32", "width"};

struct EnvOptions {
  int width = 96, height = 96;     ///< image size of every camera, pixels
  bool randomize_cameras = false;  ///< perturb the static cameras' poses per episode
  ActionMode action_mode = ActionMode::kJointPositions;
  bool render = true;  ///< false: observe() returns no images (state-only rollouts, tests)
};

/// One camera's view at the current step.
struct CameraView {
  std::string name;           ///< "front", "side" or "wrist"
  int width = 0, height = 0;  ///< pixels
  std::vector<uint8_t> rgb;   ///< uint8 [H,W,3], row-major, top row first
  std::vector<float> depth;   ///< float32 [H,W] z-depth along the optical axis, m; 0 = no hit
  std::array<double, 4> K{};  ///< fx, fy, cx, cy (pixels; pixel centres at integers)
  std::array<double, 16>
      camera_to_world{};  ///< 4x4 row-major, OpenCV axes (x right, y down, z fwd)
  double fovy_deg = 0;    ///< vertical field of view
  bool wrist = false;     ///< moves with the hand
};

struct Observation {
  std::vector<CameraView> cameras;  ///< kCameraNames order; empty when EnvOptions::render is false
  std::vector<float> state;         ///< [8], see the top of this file
  std::vector<float> object_state;  ///< [kObjectStateDim] privileged, see kObjectStateDim
  std::string instruction;          ///< e.g. "pick up the red block"
  std::string task;                 ///< task name
  int step = 0;                     ///< control steps taken since reset
};

/// One task environment. Not thread-safe; use one Env per thread.
class Env {
 public:
  /// Builds the task's scene (MJCF compiled by MuJoCo, meshes through assimp). Throws
  /// std::invalid_argument for an unknown task or bad options, std::runtime_error if the
  /// model does not compile.
  explicit Env(const std::string& task, EnvOptions options = {});
  ~Env();
  Env(Env&&) noexcept;
  Env& operator=(Env&&) noexcept;

  /// Starts an episode: object poses, colours, distractors, the instruction, the initial arm
  /// pose (and camera poses with randomize_cameras) drawn from `seed`. Deterministic.
  void reset(uint64_t seed);
  /// Images of every camera (if rendering), state and instruction at the current step.
  Observation observe() const;
  /// The state vector [8] alone.
  std::vector<float> state() const;
  /// The privileged object state [kObjectStateDim] (see kObjectStateDim).
  std::vector<float> object_state() const;
  /// Applies one control step (1 / kControlHz s of physics). `action` has action_dim()
  /// values (see the top of this file); joint targets are clamped to the joint limits and the
  /// gripper width to [0, 0.08]. Throws std::invalid_argument on a wrong size or a non-finite
  /// value.
  void step(std::span<const float> action);
  /// Whether the task's success condition holds now (press_button: the right button has been
  /// pressed, and the other not, since reset).
  bool success() const;
  int max_steps() const;
  int steps_taken() const;
  int action_dim() const;  ///< 8 (joint positions) or 7 (end-effector deltas)
  const std::string& instruction() const;
  const TaskInfo& task() const;
  const EnvOptions& options() const;
  uint64_t seed() const;

  /// TCP (between the fingertips) pose in the world: x, y, z (m), qw, qx, qy, qz.
  std::array<double, 7> tcp_pose() const;
  /// Where `actions` (each action_dim() values, executed in order from now) command the TCP,
  /// metres, world frame: joint targets through forward kinematics, pose targets as they are,
  /// deltas accumulated from the current TCP target. Does not change the simulation. For
  /// drawing a policy's predicted chunk.
  std::vector<std::array<double, 3>> commanded_tcp_positions(
      const std::vector<std::vector<float>>& actions) const;

  // --- Hand-made states (tests, debugging) ------------------------------------------------
  /// Names of the movable objects of the scene ("block_0", "cylinder", "small", ...), and of
  /// the joints (arm "joint1".."joint7", "finger_left", "finger_right", "drawer",
  /// "button_0", ...).
  std::vector<std::string> object_names() const;
  /// Position (m) and orientation (qw, qx, qy, qz) of object `name`.
  std::array<double, 7> object_pose(const std::string& name) const;
  /// Places object `name` (and zeroes its velocity); then call settle() or step().
  void set_object_pose(const std::string& name, const std::array<double, 7>& pose);
  void set_joint(const std::string& joint, double value);
  double joint(const std::string& joint) const;
  /// The object the instruction refers to ("" for the drawer tasks), and for placing tasks
  /// where it must go ("" if none).
  std::string target_object() const;
  std::string goal_object() const;
  /// Recomputes positions and the success latches from the current joint values.
  void forward();
  /// Runs `seconds` of physics holding the current joint targets (lets objects come to rest).
  void settle(double seconds);

  struct Impl;
  Impl& impl() { return *impl_; }
  const Impl& impl() const { return *impl_; }

 private:
  std::unique_ptr<Impl> impl_;
};

/// The scripted expert: waypoints in the task space (from the true object poses) followed
/// with damped-least-squares inverse kinematics, with noise so that demonstrations differ.
/// Acts in the Env's action mode.
class Expert {
 public:
  /// `seed` draws the expert's noise; `noise` scales it (0: none).
  explicit Expert(uint64_t seed = 0, double noise = 1.0);
  ~Expert();
  Expert(Expert&&) noexcept;
  Expert& operator=(Expert&&) noexcept;
  /// Forget the plan; call after Env::reset (act() also replans when the env's episode seed
  /// changes).
  void reset(uint64_t seed);
  /// The next action for `env` [action_dim()].
  std::vector<float> act(const Env& env);
  /// Whether the plan has run to its end (the rollout may stop).
  bool done() const;
  /// The TCP pose command of the last act() in the kEndEffectorPose layout [10], whatever the
  /// Env's action mode.
  std::vector<float> pose_command() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Result of running the expert for one episode without recording.
struct RolloutResult {
  bool success = false;
  int steps = 0;
};
/// Resets `env` with `seed` and runs an Expert (seeded with `seed`) until the plan ends and
/// the task succeeds, or max_steps.
RolloutResult run_expert(Env& env, uint64_t seed, double noise = 1.0);

}  // namespace pmp::sim
