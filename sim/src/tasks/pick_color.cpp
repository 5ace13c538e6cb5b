// pick_color: pick up the block of the named colour among 3-4 same-sized blocks.
#include "tasks/common.hpp"

namespace pmp::sim::suite::pick_color {
namespace {

SceneSpec scene() {
  SceneSpec s;
  for (int i = 0; i < 4; ++i) s.objects.push_back(block("block_" + std::to_string(i)));
  return s;
}

void randomize(Env::Impl& e, pmp::Rng& rng, Layout& layout) {
  const int n = 3 + uniform_int(rng, 2);
  const auto colours = distinct_colours(rng, n);
  for (int i = 0; i < n; ++i) use_object(e, layout, i, colours[size_t(i)]);
  e.target = uniform_int(rng, n);
}

std::string instruction(const Env::Impl& e) {
  return std::string("pick up the ") + colour_name(e.objects[size_t(e.target)].colour) + " block";
}

}  // namespace

TaskDef def() {
  return {{"pick_color", TaskCategory::kColour,
           "pick up the block of the named colour among 3-4 same-sized blocks of other colours",
           "pick up the red block", 50},
          Referent::kObject,
          Referent::kNone,
          scene,
          randomize,
          instruction,
          only_target_lifted,
          target_object_state,
          plan_pick};
}

}  // namespace pmp::sim::suite::pick_color
