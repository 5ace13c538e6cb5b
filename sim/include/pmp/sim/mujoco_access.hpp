// The MuJoCo model and data behind an Env, for tests, benchmarks and tools that need more
// than env.hpp offers (contacts, mj_ray, raw state). Changing them bypasses the Env's checks.
#pragma once

#include <mujoco/mujoco.h>

#include "pmp/sim/env.hpp"

namespace pmp::sim {

const mjModel* model_of(const Env& env);
mjModel* model_of(Env& env);
const mjData* data_of(const Env& env);
mjData* data_of(Env& env);
/// MuJoCo camera id of camera `index` (kCameraNames order).
int camera_id(const Env& env, int index);

}  // namespace pmp::sim
