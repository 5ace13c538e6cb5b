// stack_blocks: put the small block on the large block (same colour; sometimes a cylinder).
#include <cmath>

#include "scene_constants.hpp"
#include "tasks/common.hpp"

namespace pmp::sim::suite::stack_blocks {
namespace {

SceneSpec scene() {
  SceneSpec s;
  s.objects = {
      scene_object("small", "small block", Shape::kBox, kSmallHalf, kSmallHalf, M_PI / 2),
      scene_object("large", "large block", Shape::kBox, kLargeHalf, kLargeHalf, M_PI / 2),
      scene_object("cylinder", "cylinder", Shape::kCylinder, kCylHalf, kCylR, 0),
  };
  return s;
}

void randomize(Env::Impl& e, pmp::Rng& rng, Layout& layout) {
  const int colour = distinct_colours(rng, 1)[0];
  use_object(e, layout, 0, colour);
  use_object(e, layout, 1, colour);
  if (uniform(rng, 0, 1) < 0.7) use_object(e, layout, 2, colour);
  e.target = 0;
  e.goal = 1;
}

std::string instruction(const Env::Impl&) { return "put the small block on the large block"; }

/// The small block centred within the large one's top (1/2 cm margin), resting on it (1 cm).
bool success(const Env::Impl& e) {
  const SceneObject& o = e.objects[size_t(e.target)];
  if (!released_at_rest(e, o)) return false;
  const SceneObject& g = e.objects[size_t(e.goal)];
  const mjtNum* p = e.d->qpos + o.qpos;
  const mjtNum* q = e.d->qpos + g.qpos;
  const double expect = q[2] + g.half_height + o.half_height;
  return std::hypot(p[0] - q[0], p[1] - q[1]) < g.half_height - 0.005 &&
         std::fabs(p[2] - expect) < 0.01;
}

void object_state(const Env::Impl& e, std::span<float> s) {
  target_object_state(e, s);
  const mjtNum* q = e.d->qpos + e.objects[size_t(e.goal)].qpos;
  for (int k = 0; k < 3; ++k) s[size_t(4 + k)] = static_cast<float>(q[k]);
}

void plan(PlanBuilder& b, const Env::Impl& e) {
  const auto g = object_position(e, e.goal);
  plan_pick_and_place(b, e, g, g[2] + e.objects[size_t(e.goal)].half_height);
}

}  // namespace

TaskDef def() {
  return {{"stack_blocks", TaskCategory::kGeometry,
           "put the small block on the large block (same colour; a distractor cylinder)",
           "put the small block on the large block", 70},
          Referent::kObject,
          Referent::kObject,
          scene,
          randomize,
          instruction,
          success,
          object_state,
          plan};
}

}  // namespace pmp::sim::suite::stack_blocks
