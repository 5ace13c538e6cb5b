// The task table (sim/src/tasks/registry.cpp) against the public task list: every task has a
// complete definition, names are unique, and each definition builds a working Env.
#include <gtest/gtest.h>

#include <set>
#include <string>

#include "pmp/sim/env.hpp"
#include "tasks/task.hpp"

namespace pmp::sim {
namespace {

TEST(TaskRegistryTest, EveryListedTaskHasACompleteDefinition) {
  ASSERT_EQ(task_defs().size(), tasks().size());
  for (size_t i = 0; i < tasks().size(); ++i) {
    const TaskInfo& info = tasks()[i];
    const TaskDef& def = task_def(info.name);
    EXPECT_EQ(&def, &task_defs()[i]) << "tasks() keeps the table's order";
    EXPECT_EQ(def.info.name, info.name);
    EXPECT_EQ(def.info.max_steps, info.max_steps);
    EXPECT_NE(def.scene, nullptr) << info.name;
    EXPECT_NE(def.randomize, nullptr) << info.name;
    EXPECT_NE(def.instruction, nullptr) << info.name;
    EXPECT_NE(def.success, nullptr) << info.name;
    EXPECT_NE(def.object_state, nullptr) << info.name;
    EXPECT_NE(def.plan, nullptr) << info.name;
  }
}

TEST(TaskRegistryTest, TaskNamesAreUnique) {
  std::set<std::string> names;
  for (const TaskDef& def : task_defs())
    EXPECT_TRUE(names.insert(def.info.name).second) << def.info.name << " twice";
}

TEST(TaskRegistryTest, UnknownNamesAreRefusedWithTheKnownOnes) {
  try {
    task_def("no_such_task");
    FAIL() << "no exception";
  } catch (const std::invalid_argument& e) {
    for (const TaskDef& def : task_defs())
      EXPECT_NE(std::string(e.what()).find(def.info.name), std::string::npos) << e.what();
  }
}

TEST(TaskRegistryTest, EveryDefinitionNamesWhatItsTargetAndGoalReferTo) {
  EnvOptions o;
  o.render = false;
  for (const TaskDef& def : task_defs()) {
    Env env(def.info.name, o);
    EXPECT_FALSE(env.instruction().empty()) << def.info.name;
    EXPECT_EQ(env.target_object().empty(), def.target == Referent::kNone) << def.info.name;
    EXPECT_EQ(env.goal_object().empty(), def.goal == Referent::kNone) << def.info.name;
  }
}

}  // namespace
}  // namespace pmp::sim
