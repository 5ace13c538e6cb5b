// place_on_pad: put the block on the pad of the named colour among 2-3 pads.
#include <cmath>

#include "scene_constants.hpp"
#include "tasks/common.hpp"

namespace pmp::sim::suite::place_on_pad {
namespace {

SceneSpec scene() {
  SceneSpec s;
  s.objects = {block()};
  s.pads = 3;
  return s;
}

void randomize(Env::Impl& e, pmp::Rng& rng, Layout& layout) {
  const int n = 2 + uniform_int(rng, 2);
  const auto colours = distinct_colours(rng, n + 1);
  use_object(e, layout, 0, colours[size_t(n)]);
  for (int i = 0; i < n; ++i) use_pad(e, layout, i, colours[size_t(i)]);
  e.target = 0;
  e.goal = uniform_int(rng, n);
}

std::string instruction(const Env::Impl& e) {
  return std::string("put the block on the ") + colour_name(e.pads[size_t(e.goal)].colour) + " pad";
}

const mjtNum* pad_position(const Env::Impl& e) {
  return e.d->xpos + 3 * e.pads[size_t(e.goal)].body;
}

/// The block within 4 cm of the named pad's centre, on the table.
bool success(const Env::Impl& e) {
  const SceneObject& o = e.objects[size_t(e.target)];
  if (!released_at_rest(e, o)) return false;
  const mjtNum* p = e.d->qpos + o.qpos;
  const mjtNum* pad = pad_position(e);
  return std::hypot(p[0] - pad[0], p[1] - pad[1]) < kPadR - 0.01 && p[2] < o.half_height + 0.01;
}

void object_state(const Env::Impl& e, std::span<float> s) {
  target_object_state(e, s);
  const mjtNum* pad = pad_position(e);
  for (int k = 0; k < 3; ++k) s[size_t(4 + k)] = static_cast<float>(pad[k]);
}

void plan(PlanBuilder& b, const Env::Impl& e) {
  const mjtNum* p = pad_position(e);
  plan_pick_and_place(b, e, {p[0], p[1], p[2]}, kPadTopZ);
}

}  // namespace

TaskDef def() {
  return {{"place_on_pad", TaskCategory::kColour,
           "put the block on the pad of the named colour among 2-3 pads",
           "put the block on the blue pad", 70},
          Referent::kObject,
          Referent::kPad,
          scene,
          randomize,
          instruction,
          success,
          object_state,
          plan};
}

}  // namespace pmp::sim::suite::place_on_pad
