// close_drawer: push the open drawer (12-15 cm open) shut by its handle.
#include "scene_constants.hpp"
#include "tasks/common.hpp"

namespace pmp::sim::suite::close_drawer {
namespace {

SceneSpec scene() {
  SceneSpec s;
  s.objects = {block()};
  s.cabinet = true;
  return s;
}

void randomize(Env::Impl& e, pmp::Rng& rng, Layout& layout) {
  randomize_cabinet(e, rng, layout, 0.12, 0.15);
}

std::string instruction(const Env::Impl&) { return "close the drawer"; }

bool success(const Env::Impl& e) { return drawer_opening(e) < kDrawerClosed; }

/// In, past closed.
double push(PlanBuilder&, double opening) { return -(opening + kDrawerPushPast); }

void plan(PlanBuilder& b, const Env::Impl& e) { plan_drawer(b, e, push); }

}  // namespace

TaskDef def() {
  return {{"close_drawer", TaskCategory::kArticulated, "push the open drawer shut by its handle",
           "close the drawer", 50},
          Referent::kNone,
          Referent::kNone,
          scene,
          randomize,
          instruction,
          success,
          drawer_object_state,
          plan};
}

}  // namespace pmp::sim::suite::close_drawer
