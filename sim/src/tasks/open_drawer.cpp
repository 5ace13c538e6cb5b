// open_drawer: pull the drawer (closed, <= 1 cm open) open by its handle.
#include "scene_constants.hpp"
#include "tasks/common.hpp"

namespace pmp::sim::suite::open_drawer {
namespace {

SceneSpec scene() {
  SceneSpec s;
  s.objects = {block()};
  s.cabinet = true;
  return s;
}

void randomize(Env::Impl& e, pmp::Rng& rng, Layout& layout) {
  randomize_cabinet(e, rng, layout, 0.0, 0.01);
}

std::string instruction(const Env::Impl&) { return "open the drawer"; }

bool success(const Env::Impl& e) { return drawer_opening(e) > kDrawerOpen; }

/// Out to kDrawerPullTo, up to 1 cm further with noise.
double pull(PlanBuilder& b, double opening) {
  return kDrawerPullTo - opening + b.uniform(0, 0.01) * b.noise;
}

void plan(PlanBuilder& b, const Env::Impl& e) { plan_drawer(b, e, pull); }

}  // namespace

TaskDef def() {
  return {{"open_drawer", TaskCategory::kArticulated, "pull the drawer open by its handle",
           "open the drawer", 50},
          Referent::kNone,
          Referent::kNone,
          scene,
          randomize,
          instruction,
          success,
          drawer_object_state,
          plan};
}

}  // namespace pmp::sim::suite::open_drawer
