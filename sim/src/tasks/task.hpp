// The task registry: one TaskDef per task (sim/src/tasks/<name>.cpp), listed once in
// registry.cpp. The Env and the Expert reach every task-specific piece through it.
#pragma once

#include <array>
#include <span>
#include <string>
#include <vector>

#include "env_impl.hpp"
#include "pmp/core/random.hpp"

namespace pmp::sim {

/// What a task's scene holds besides the arm: its movable objects and how many fixtures.
struct SceneSpec {
  std::vector<SceneObject> objects;
  int pads = 0, buttons = 0;
  bool cabinet = false;
};

/// What an episode puts on the table, in placement order: sample_places draws the positions
/// for these footprints in this order, then each gets a yaw.
struct Layout {
  enum class Kind { kObject, kPad, kButton };
  struct Item {
    Kind kind;
    int index;      ///< into Env::Impl::objects, pads or buttons
    double radius;  ///< footprint, m
  };
  std::vector<Item> items;
  std::array<double, 4> keep_out = {10, 10, 10, 10};  ///< x0, x1, y0, y1 (m) left free
};

/// What Env::Impl::target / goal index (Env::target_object and goal_object name it).
enum class Referent { kNone, kObject, kPad, kButton };

struct PlanBuilder;

struct TaskDef {
  TaskInfo info;
  Referent target = Referent::kNone, goal = Referent::kNone;
  /// The objects and fixtures the scene is built with (once per Env).
  SceneSpec (*scene)() = nullptr;
  /// Per episode, after the arm's pose: which objects and fixtures are active, their colours,
  /// target and goal, fixture poses; what to place goes into the Layout. Draws from `rng` in a
  /// fixed order (the episode depends on it).
  void (*randomize)(Env::Impl&, pmp::Rng& rng, Layout&) = nullptr;
  /// The instruction of the episode randomize() made.
  std::string (*instruction)(const Env::Impl&) = nullptr;
  bool (*success)(const Env::Impl&) = nullptr;
  /// Fills the privileged object state [kObjectStateDim] (zeros on entry).
  void (*object_state)(const Env::Impl&, std::span<float>) = nullptr;
  /// The scripted expert's waypoints from the true scene at the plan's first step.
  void (*plan)(PlanBuilder&, const Env::Impl&) = nullptr;
};

/// Every task, in the order of tasks().
const std::vector<TaskDef>& task_defs();
/// The task named `name`; throws std::invalid_argument as task_info() does.
const TaskDef& task_def(const std::string& name);

}  // namespace pmp::sim
