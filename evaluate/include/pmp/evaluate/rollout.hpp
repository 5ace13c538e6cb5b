// Closed-loop rollouts on the built-in task suite (sim/): a controller (a trained policy
// through any ActionSource, the scripted expert, or random actions) plans a chunk of actions
// from the observation, the chunk runs open loop, then it re-plans; success, episode length,
// latency; parallel over episodes; CALVIN-style chains; rollout pictures. Torch-free: the
// policy side is the ActionSource interface (PolicyRunner, PolicyClient).
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "pmp/core/random.hpp"
#include "pmp/evaluate/observation.hpp"
#include "pmp/evaluate/results.hpp"
#include "pmp/sim/env.hpp"

namespace pmp::formats {
class DatasetWriter;
}

namespace pmp::evaluate {

/// Actions to execute open loop, each {action_dim} in the env's action units, with the time
/// the plan took (milliseconds; 0 where not measured).
struct PlannedChunk {
  std::vector<std::vector<float>> actions;
  double act_ms = 0;                         ///< wall time of the request
  double model_ms = 0;                       ///< the policy's own time (ActTiming::model_ms)
  std::vector<float> object_state_estimate;  ///< ActionChunk::object_state_estimate
  /// A policy's whole predicted chunk {H, A}, of which `actions` executes a part (the first
  /// steps, or one ensembled action); empty for the expert and random actions.
  std::vector<std::vector<float>> predicted;
};

/// What drives a rollout. One controller serves one thread.
class Controller {
 public:
  virtual ~Controller() = default;
  /// A new episode starts (after Env::reset(seed)).
  virtual void reset(uint64_t seed) = 0;
  /// The next actions for `env`, whose current observation is `obs` (with images only if
  /// needs_images()).
  virtual PlannedChunk plan(const sim::Env& env, const sim::Observation& obs) = 0;
  /// Whether plan() reads camera images (false: rollouts skip rendering unless recording).
  virtual bool needs_images() const = 0;
  /// True when the controller has finished its episode (the expert's plan ran out).
  virtual bool done() const { return false; }
  /// Short name for results ("checkpoint", "expert", "random").
  virtual std::string kind() const = 0;
};

/// How a PolicyController turns predicted chunks into executed actions, beyond open loop.
struct ChunkExecution {
  /// Temporal ensembling (ACT, Zhao et al. 2023): when set, predicts a chunk at every control
  /// step and executes, for step t, the weighted mean of every prediction still covering t,
  /// the i-th oldest weighted exp(-ensemble * i) (0: a plain mean; < 0 favours the newest).
  /// Replaces execute_steps.
  std::optional<double> ensemble;
  /// Ensembling over the newest `ensemble_window` predictions only (0: every prediction that
  /// covers the step, up to the chunk length): less lag behind the newest plan.
  int ensemble_window = 0;
  /// > 0: each older prediction's weight is also multiplied by exp(-d^2 / (2 tol^2)), d its
  /// distance (action units, all dimensions) from the newest prediction's action for the step:
  /// predictions that disagree with the newest (it starts a motion they had not planned yet)
  /// fade instead of blurring the motion. 0: off.
  double ensemble_tolerance = 0;
  /// Gripper as a binary command: the last action dimension (the width, metres) snapped to
  /// `gripper_closed` or `gripper_open`, whichever is nearer. Off when gripper_open <= 0.
  float gripper_open = 0, gripper_closed = 0;
};

/// A trained policy behind an ActionSource: each plan sends the observation (the cameras the
/// policy reads, state, instruction) and executes the first `execute_steps` actions of the
/// denormalised chunk {H, A} (0 or more than H: all H). DDIM noise seeds derive from the
/// episode seed and the chunk's index, so rollouts are reproducible.
class PolicyController : public Controller {
 public:
  PolicyController(ActionSource& source, int execute_steps, ChunkExecution execution = {});
  void reset(uint64_t seed) override;
  PlannedChunk plan(const sim::Env& env, const sim::Observation& obs) override;
  bool needs_images() const override;
  std::string kind() const override { return "checkpoint"; }

 private:
  /// A prediction kept for temporal ensembling: the control step of its first action.
  struct Prediction {
    int64_t start = 0;
    std::vector<float> actions;  ///< {H, A}
    int64_t horizon = 0;
  };
  ActionSource& source_;
  int execute_steps_;
  ChunkExecution execution_;
  uint64_t seed_ = 0;
  uint64_t chunk_ = 0;
  int64_t step_ = 0;                     ///< control steps planned this episode (ensembling)
  std::vector<Prediction> predictions_;  ///< oldest first (ensembling)
};

/// The scripted expert (sim::Expert), one action per plan; done() when its plan has ended.
/// Through the same rollout code as a policy, it checks that code against sim::run_expert.
class ExpertController : public Controller {
 public:
  /// noise: scale of the expert's own plan noise (sim::Expert). joint_error_rad > 0 adds a
  /// Gaussian offset of that standard deviation to every joint target, redrawn every
  /// kJointErrorHold steps: the error of a policy's executed chunk, so that the expert shows
  /// how much joint-space imprecision a task tolerates. Seeded by the episode seed.
  explicit ExpertController(double noise = 1.0, double joint_error_rad = 0)
      : noise_(noise), joint_error_(joint_error_rad) {}
  static constexpr int kJointErrorHold = 5;
  void reset(uint64_t seed) override;
  PlannedChunk plan(const sim::Env& env, const sim::Observation& obs) override;
  bool needs_images() const override { return false; }
  bool done() const override;
  std::string kind() const override { return "expert"; }

 private:
  double noise_, joint_error_;
  std::unique_ptr<sim::Expert> expert_;
  pmp::Rng rng_{0};
  int steps_ = 0;
  std::vector<float> offset_;
};

/// Random actions: joint targets = current joints + uniform(±0.25 rad), a random gripper
/// width (end-effector mode: uniform ±2 cm / ±0.1 rad). The floor a trained policy must beat.
class RandomController : public Controller {
 public:
  void reset(uint64_t seed) override { rng_ = pmp::Rng(seed * 0x9E3779B97F4A7C15ull + 1); }
  PlannedChunk plan(const sim::Env& env, const sim::Observation& obs) override;
  bool needs_images() const override { return false; }
  std::string kind() const override { return "random"; }

 private:
  pmp::Rng rng_{1};
};

/// The sim observation as the policy's raw observation: per camera rgb uint8 {H, W, 3},
/// depth float32 {H, W} metres, intrinsics and camera_to_world (OpenCV axes); state float32
/// {8}; the instruction. With `metadata`, only the cameras the policy reads. The views point
/// into `obs`, which must outlive the result. Throws ObservationError naming a camera the
/// policy needs that the simulator lacks.
RawObservation to_raw_observation(const sim::Observation& obs,
                                  const PolicyMetadata* metadata = nullptr);

struct RolloutOptions {
  int max_steps = 0;            ///< 0: the task's own max_steps
  bool stop_on_success = true;  ///< end the episode as soon as the task succeeds
  bool record = false;          ///< keep frames for rollout pictures
  int record_columns = 8;       ///< frames in a picture strip
  /// Std of a Gaussian offset (metres), drawn once per episode from its seed, added to each
  /// position value of the object state the controller sees (sim::kObjectStatePositionIndices):
  /// the privileged lane with a perception module's localisation error. 0: exact.
  double object_state_error = 0;
};

/// One control step of a recorded rollout: what the cameras saw before the action ran.
struct RecordedStep {
  sim::Observation observation;  ///< every camera (RGB, depth, pose), state, instruction
  std::vector<float> action;     ///< the action executed, {action_dim}
  /// Where the plan in force commands the TCP ({H} points, m, world frame: the predicted
  /// chunk of a policy, else the executed actions), from Env::commanded_tcp_positions.
  std::vector<std::array<double, 3>> plan_tcp;
  bool planned = false;         ///< a new chunk was planned at this step
  std::array<double, 3> tcp{};  ///< the TCP position before the action, m
};

/// One finished rollout.
struct Rollout {
  EpisodeOutcome outcome;
  std::vector<double> act_ms, model_ms;  ///< per plan
  std::vector<sim::Observation> strip;   ///< recorded: full observations at evenly spaced steps
  std::vector<std::vector<std::vector<uint8_t>>> rgb;  ///< recorded: [plan][camera] RGB
  std::vector<RecordedStep> steps;                     ///< recorded: every control step
};

/// Resets `env` with `seed` and runs `controller` until success (stop_on_success), the
/// controller is done, or max_steps control steps.
Rollout run_rollout(sim::Env& env, Controller& controller, uint64_t seed,
                    const RolloutOptions& options = {});

/// Writes a recorded rollout's pictures under `dir`: per camera a PNG strip
/// (<stem>_<camera>.png: rows RGB, depth, point map; columns the strip's steps) and an
/// animated GIF of the RGB frames (<stem>_<camera>.gif). Returns the file names written.
std::vector<std::string> write_rollout_media(const Rollout& rollout,
                                             const std::filesystem::path& dir,
                                             const std::string& stem);

/// Adds a recorded rollout to `writer` as episode `key` (commits with the writer's policy):
/// per camera rgb/<cam> uint8 [H,W,3], depth/<cam> float32 [H,W] m, extrinsics/<cam> float32
/// [4,4] and its intrinsics; state float32 [8]; actions float32 [A] (executed); tcp float32
/// [3] (columns x, y, z); plan_tcp float32 [kRecordedPlanPoints,3] (the plan in force, NaN
/// rows past its end, longer plans cut) and planned uint8 []; the instruction as a language
/// segment; metadata task, seed, success, steps. `pmp view` draws plan_tcp into its 3D view. Throws
/// std::runtime_error naming the episode on a write failure.
inline constexpr size_t kRecordedPlanPoints = 64;
void write_rollout_recording(const Rollout& rollout, formats::DatasetWriter& writer,
                             const std::string& key);

struct SuiteOptions {
  std::vector<std::string> tasks;  ///< empty: every task of the suite
  int episodes = 10;               ///< per task
  /// Episode i of every task uses seed + i. The default keeps away from the seeds
  /// `pmp sim demos` draws training demonstrations from (0, 1, ...).
  uint64_t seed = 100000000;
  int threads = 0;  ///< 0: one per core
  sim::EnvOptions env;
  RolloutOptions rollout;
  int save_rollouts = 1;            ///< rollouts per task saved as pictures (the first episodes)
  std::filesystem::path media_dir;  ///< where pictures go (empty: none are saved)
  std::string media_prefix = "rollouts";  ///< media file names in results are relative to
                                          ///< media_dir's parent: "<prefix>/<file>"
  /// The saved rollouts (save_rollouts per task) also go here as a pmp dataset, every control
  /// step with all cameras (write_rollout_recording), replacing what the directory held.
  /// Empty: not recorded.
  std::filesystem::path recordings_dir;
  int chains = 0;  ///< chain mode: chains of chain_length instructions (0: none)
  int chain_length = 5;
  /// Called after each finished episode or chain (from worker threads, serialised).
  std::function<void(size_t done, size_t total)> progress;
};

/// Runs every task's episodes (and chains) on `threads` workers, each with its own Env per
/// task and its own controller from make_controller(worker). Fills episodes, tasks, average,
/// chains, latency, rollouts and settings of the results (the caller sets variant and
/// checkpoint). An exception in a worker stops the others and is rethrown here.
///
/// Chains: chain c draws chain_length tasks (uniformly, from seed + c) and gives them in a
/// row, stopping at the first failure. The built-in tasks each build their own scene, so every
/// instruction of a chain starts from a fresh reset of its task (seed derived from the chain);
/// the score is CALVIN's (average number completed in a row) over such sequences.
EvalResults evaluate_suite(
    const SuiteOptions& options,
    const std::function<std::unique_ptr<Controller>(int worker)>& make_controller);

/// Which policy drives closed-loop rollouts (`pmp eval --checkpoint|--server|--expert|--random`).
enum class PolicyKind { kCheckpoint, kServer, kExpert, kRandom };
/// "checkpoint", "server", "expert" or "random": results.json's "policy".
const char* policy_kind_name(PolicyKind kind);

/// What make_controllers builds, and how.
struct ControllerSpec {
  PolicyKind kind = PolicyKind::kCheckpoint;
  int execute_steps = 0;              ///< policies: actions of each chunk run open loop (0: all)
  ChunkExecution execution;           ///< policies: ensembling, binary gripper
  double expert_noise = 1.0;          ///< kExpert: the expert's plan noise scale
  double expert_joint_error_rad = 0;  ///< kExpert: ExpertController's joint_error_rad
};

/// The controller factory evaluate_suite takes: kCheckpoint and kServer wrap source(worker)
/// (a PolicyRunner replica or a PolicyClient per rollout thread, kept alive by the caller
/// while the suite runs) in a PolicyController; kExpert and kRandom need no source. Throws
/// std::invalid_argument when a policy kind is given no source.
std::function<std::unique_ptr<Controller>(int worker)> make_controllers(
    const ControllerSpec& spec, std::function<ActionSource&(int worker)> source = {});

/// Records how the controllers ran into `settings` (execute, ensembling, binary gripper; the
/// expert's noise and joint error).
void record_controller_settings(const ControllerSpec& spec, EvalSettings& settings);

/// Fits the simulator to what a policy reads: TCP pose commands if it was trained on the
/// simulator's pose-command stream (sim::kPoseCommandStream), else joint targets; cameras at
/// the size it was trained at. Throws std::invalid_argument when its cameras differ in size
/// (the built-in tasks render every camera at one size).
void fit_env_to_policy(const PolicyMetadata& policy, sim::EnvOptions& env);

/// Teacher forcing (`pmp eval --teacher-forced`): who moves the robot while the policy
/// predicts a chunk from the live observation at every step.
enum class TeacherDriver {
  kExpert,  ///< the scripted expert drives; the policy's chunks are compared with the
            ///< expert's next H actions: the closed-loop twin of offline evaluation on the
            ///< demonstrations of the same seeds (a difference is train/eval skew)
  kPolicy,  ///< the policy drives (the first action of each chunk), the expert's plan labels
            ///< every step: how fast the policy leaves the demonstrations and its error grows
};

struct TeacherForcedOptions {
  std::vector<std::string> tasks;  ///< empty: every task
  int episodes = 10;               ///< per task
  uint64_t seed = 0;               ///< episode i uses seed + i (0: the demonstrations' seeds)
  int threads = 0;                 ///< 0: one per core
  sim::EnvOptions env;
  TeacherDriver driver = TeacherDriver::kExpert;
  double noise = 1.0;  ///< the expert's plan noise (1: as `pmp sim demos` records)
  std::function<void(size_t done, size_t total)> progress;
};

/// Runs every task's episodes on `threads` workers, each with its own action source
/// (source(worker) must return a distinct source per worker). Returns JSON:
///   {"driver": "expert"|"policy", "episodes", "seed",
///    "all": ChunkErrors (metrics.hpp) of every predicted chunk against the expert's actions
///           (dataset units) + "rms_per_step" [t]: RMS of the first predicted action against
///           the expert's action at control step t (over episodes still running),
///    "tasks": {task: the same + "success_rate" (policy driver)}}.
nlohmann::json teacher_forced_suite(const TeacherForcedOptions& options,
                                    const std::function<ActionSource&(int worker)>& source);

}  // namespace pmp::evaluate
