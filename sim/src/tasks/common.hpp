// Building blocks the task files share: random draws, colours, what goes on the table, and
// the success tests, object states and expert plans more than one task uses.
#pragma once

#include <array>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "env_impl.hpp"
#include "expert_plan.hpp"
#include "pmp/core/random.hpp"
#include "tasks/task.hpp"

namespace pmp::sim {

// --- Random draws (the episode's stream: their order is part of the behaviour) ----------------
/// Uniform in [a, b) from the top 53 bits of one draw.
double uniform(pmp::Rng& rng, double a, double b);
/// Uniform in 0..n-1 (one draw, modulo).
int uniform_int(pmp::Rng& rng, int n);
/// Distinct palette colours, `n` of them, in random order.
std::vector<int> distinct_colours(pmp::Rng& rng, int n);
/// Places discs of radius `radius[i]` in the object area without overlaps and outside the
/// rectangle `keep_out` (x0, x1, y0, y1), m.
std::vector<std::array<double, 2>> sample_places(pmp::Rng& rng, const std::vector<double>& radius,
                                                 const std::array<double, 4>& keep_out);

// --- Scene ----------------------------------------------------------------------------------
/// A movable object of a SceneSpec: `word` is how instructions call it, `grip` half the width
/// the gripper closes on (m), `period` the yaw symmetry a grasp can use (rad, 0: any).
SceneObject scene_object(std::string name, std::string word, Shape shape, double half, double grip,
                         double period);
/// The 4 cm block most scenes hold (a distractor beside the fixtures).
SceneObject block(std::string name = "block");
void set_rgb(mjModel* m, int geom, int colour, float alpha = 1.0f);
const char* colour_name(int colour);

// --- This episode's table -------------------------------------------------------------------
/// Activates object / pad / button `i` with palette colour `colour` and queues it for
/// placement.
void use_object(Env::Impl& e, Layout& layout, int i, int colour);
void use_pad(Env::Impl& e, Layout& layout, int i, int colour);
void use_button(Env::Impl& e, Layout& layout, int i, int colour);
/// The cabinet at a random pose beside the object area (drawer tasks) with the drawer open by
/// a uniform draw in [open_lo, open_hi] m; objects are kept out of its way and a distractor
/// block may stand beside it.
void randomize_cabinet(Env::Impl& e, pmp::Rng& rng, Layout& layout, double open_lo, double open_hi);

// --- Success --------------------------------------------------------------------------------
/// The target lifted >= 5 cm above its resting height, no other object >= 3 cm.
bool only_target_lifted(const Env::Impl& e);
/// Object `o` not touched by a finger and at rest (< 5 cm/s).
bool released_at_rest(const Env::Impl& e, const SceneObject& o);
double drawer_opening(const Env::Impl& e);  ///< m

// --- Privileged object state (kObjectStateDim) ----------------------------------------------
/// [0..3]: the target object's position and its yaw reduced by its symmetry.
void target_object_state(const Env::Impl& e, std::span<float> s);
/// [0..3] the drawer handle's position and approach yaw, [7] the opening.
void drawer_object_state(const Env::Impl& e, std::span<float> s);

// --- Expert plans ---------------------------------------------------------------------------
std::array<double, 3> object_position(const Env::Impl& e, int i);
/// The TCP height that grasps object `i`: its centre, not below kMinGraspZ.
double grasp_z(const Env::Impl& e, int i);
/// Grasp the target object and lift it.
void plan_pick(PlanBuilder& b, const Env::Impl& e);
/// Grasp the target, carry it over `goal` (x, y), lower it onto the height `top` and let go.
void plan_pick_and_place(PlanBuilder& b, const Env::Impl& e, const std::array<double, 3>& goal,
                         double top);
/// Grasp the drawer handle and move it along the drawer's axis by travel(b, opening) m
/// (positive: out, towards the robot).
void plan_drawer(PlanBuilder& b, const Env::Impl& e, double (*travel)(PlanBuilder&, double));

}  // namespace pmp::sim
