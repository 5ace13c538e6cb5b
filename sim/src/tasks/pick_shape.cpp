// pick_shape: pick up the named shape among same-coloured objects of other shapes and sizes.
#include <cmath>
#include <utility>

#include "scene_constants.hpp"
#include "tasks/common.hpp"

namespace pmp::sim::suite::pick_shape {
namespace {

// The first three can be named; the ball and the triangular prism are only distractors.
SceneSpec scene() {
  SceneSpec s;
  s.objects = {
      block(),
      scene_object("cylinder", "cylinder", Shape::kCylinder, kCylHalf, kCylR, 0),
      scene_object("hex_prism", "hexagonal prism", Shape::kHexPrism, kHexHalf,
                   kHexR * std::sqrt(0.75), M_PI / 3),
      scene_object("ball", "ball", Shape::kSphere, kBallR, kBallR, 0),
      scene_object("tri_prism", "triangular prism", Shape::kTriPrism, kTriHalf, kTriR,
                   2 * M_PI / 3),
  };
  return s;
}

void randomize(Env::Impl& e, pmp::Rng& rng, Layout& layout) {
  const int colour = distinct_colours(rng, 1)[0];
  e.target = uniform_int(rng, 3);  // block, cylinder or hexagonal prism
  std::vector<int> others;
  for (int i = 0; i < 5; ++i)
    if (i != e.target) others.push_back(i);
  for (size_t i = others.size() - 1; i > 0; --i)
    std::swap(others[i], others[size_t(uniform_int(rng, int(i) + 1))]);
  others.resize(size_t(2 + uniform_int(rng, 2)));
  use_object(e, layout, e.target, colour);
  for (int o : others) use_object(e, layout, o, colour);
}

std::string instruction(const Env::Impl& e) {
  return "pick up the " + e.objects[size_t(e.target)].word;
}

}  // namespace

TaskDef def() {
  return {{"pick_shape", TaskCategory::kGeometry,
           "pick up the named shape (block, cylinder, hexagonal prism) among same-coloured "
           "objects of other shapes and sizes (a ball, a triangular prism)",
           "pick up the cylinder", 50},
          Referent::kObject,
          Referent::kNone,
          scene,
          randomize,
          instruction,
          only_target_lifted,
          target_object_state,
          plan_pick};
}

}  // namespace pmp::sim::suite::pick_shape
