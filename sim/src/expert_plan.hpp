// The scripted expert's plan: TCP waypoints built by each task's TaskDef::plan with these
// building blocks (expert.cpp), then followed by Expert::act.
#pragma once

#include <array>
#include <cmath>
#include <cstdint>
#include <vector>

#include "env_impl.hpp"
#include "pmp/core/random.hpp"

namespace pmp::sim {

struct Waypoint {
  std::array<double, 3> p;  ///< TCP position, m
  double yaw;               ///< about the vertical, rad
  double grip;              ///< gripper width command during the segment, m
  int steps;                ///< control steps to reach it
};

/// An angle wrapped to [-pi, pi].
inline double wrap(double a) { return std::remainder(a, 2 * M_PI); }

struct PlanBuilder {
  pmp::Rng rng;  ///< the expert's noise; draws happen in plan order
  double noise;  ///< noise scale (0: none)
  std::vector<Waypoint> plan;
  std::array<double, 3> from_p{};  ///< the TCP where the plan starts
  double speed = 1;                ///< speed noise factor
  double ref_yaw = 0;              ///< the yaw grasps stay near, rad

  PlanBuilder(uint64_t seed, double n) : rng(seed ^ 0xE7E7E7E7ull), noise(n) {}

  /// N(0, sigma * noise) clipped to 2.5 of its sigmas; 0 without noise (and no draw).
  double gauss(double sigma);
  double uniform(double a, double b);
  /// Steps to move `dist` metres at `per_step` metres per step (scaled by the speed noise).
  int steps_for(double dist, double per_step, int at_least) const;
  /// A waypoint reached at `per_step` m per step, in at least `at_least` steps.
  void add(std::array<double, 3> p, double yaw, double grip, double per_step, int at_least);
  /// Stay at the last waypoint with the gripper at `grip` for `steps`.
  void hold(double grip, int steps);
  /// Above, down, close, up: the grasp of an object at `p` (TCP height zg at the grasp).
  void pick(const std::array<double, 3>& p, double yaw, double zg);
  /// The grasp yaw of object `i` nearest ref_yaw under its symmetry, plus noise.
  double grasp_yaw(const Env::Impl& e, int i);
};

}  // namespace pmp::sim
