// press_button: press the button of the named colour of two; the other must stay unpressed.
#include "scene_constants.hpp"
#include "tasks/common.hpp"

namespace pmp::sim::suite::press_button {
namespace {

SceneSpec scene() {
  SceneSpec s;
  s.objects = {block()};
  s.buttons = 2;
  return s;
}

void randomize(Env::Impl& e, pmp::Rng& rng, Layout& layout) {
  const auto colours = distinct_colours(rng, 3);
  for (int i = 0; i < 2; ++i) use_button(e, layout, i, colours[size_t(i)]);
  if (uniform(rng, 0, 1) < 0.6) use_object(e, layout, 0, colours[2]);
  e.target = uniform_int(rng, 2);
}

std::string instruction(const Env::Impl& e) {
  return std::string("press the ") + colour_name(e.buttons[size_t(e.target)].colour) + " button";
}

/// The latches (Env::Impl::update_latches) remember presses since reset.
bool success(const Env::Impl& e) {
  return e.pressed[size_t(e.target)] && !e.pressed[size_t(1 - e.target)];
}

void object_state(const Env::Impl& e, std::span<float> s) {
  const Fixture& b = e.buttons[size_t(e.target)];
  for (int k = 0; k < 3; ++k) s[size_t(k)] = static_cast<float>(e.d->xpos[3 * b.body + k]);
  s[7] = static_cast<float>(e.d->qpos[b.joint_qpos]);
}

/// Above the button, down to the cap, press with the closed fingertips, back up.
void plan(PlanBuilder& b, const Env::Impl& e) {
  const mjtNum* p = e.d->xpos + 3 * e.buttons[size_t(e.target)].body;
  const double nx = b.gauss(0.003), ny = b.gauss(0.003);
  const double x = p[0] + nx, y = p[1] + ny, yaw = b.ref_yaw;
  b.add({x, y, kButtonApproachZ + b.gauss(0.01)}, yaw, 0.0, 0.04, 3);
  b.add({x, y, kButtonPrePressZ}, yaw, 0.0, 0.04, 2);
  b.add({x, y, kButtonTop - kButtonPressDepth + kFingertipBeyondTcp}, yaw, 0.0, 0.02, 3);
  b.hold(0.0, 1);
  b.add({x, y, kButtonRetreatZ}, yaw, 0.0, 0.04, 3);
}

}  // namespace

TaskDef def() {
  return {{"press_button", TaskCategory::kArticulated,
           "press the button of the named colour of two (the other must stay unpressed)",
           "press the green button", 45},
          Referent::kButton,
          Referent::kNone,
          scene,
          randomize,
          instruction,
          success,
          object_state,
          plan};
}

}  // namespace pmp::sim::suite::press_button
