// The task table. A new task: its file tasks/<name>.cpp defining suite::<name>::def(), its
// declaration and its entry below, and its source line in sim/CMakeLists.txt.
#include <stdexcept>
#include <string>
#include <vector>

#include "tasks/task.hpp"

namespace pmp::sim {

namespace suite {
namespace pick_color {
TaskDef def();
}
namespace pick_shape {
TaskDef def();
}
namespace stack_blocks {
TaskDef def();
}
namespace place_on_pad {
TaskDef def();
}
namespace open_drawer {
TaskDef def();
}
namespace close_drawer {
TaskDef def();
}
namespace press_button {
TaskDef def();
}
}  // namespace suite

const std::vector<TaskDef>& task_defs() {
  static const std::vector<TaskDef> defs = {
      suite::pick_color::def(),   suite::pick_shape::def(),  suite::stack_blocks::def(),
      suite::place_on_pad::def(), suite::open_drawer::def(), suite::close_drawer::def(),
      suite::press_button::def(),
  };
  return defs;
}

const TaskDef& task_def(const std::string& name) {
  const TaskInfo& info = task_info(name);  // throws for an unknown name, listing the known ones
  return task_defs()[static_cast<size_t>(&info - tasks().data())];
}

const std::vector<TaskInfo>& tasks() {
  static const std::vector<TaskInfo> list = [] {
    std::vector<TaskInfo> l;
    for (const TaskDef& t : task_defs()) l.push_back(t.info);
    return l;
  }();
  return list;
}

const TaskInfo& task_info(const std::string& name) {
  std::string known;
  for (const auto& t : tasks()) {
    if (t.name == name) return t;
    known += (known.empty() ? "" : ", ") + t.name;
  }
  throw std::invalid_argument("unknown task '" + name + "' (tasks: " + known + ")");
}

}  // namespace pmp::sim
