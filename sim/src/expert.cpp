// Scripted experts (env.hpp): per task (TaskDef::plan, sim/src/tasks/) a list of TCP waypoints
// (position, yaw about the vertical, gripper width, duration in control steps) computed from
// the true scene at the first step, followed by interpolating between waypoints and solving IK
// each step.
#include <algorithm>
#include <cmath>

#include "env_impl.hpp"
#include "expert_plan.hpp"
#include "scene_constants.hpp"
#include "tasks/task.hpp"

namespace pmp::sim {

double PlanBuilder::gauss(double sigma) {
  if (noise <= 0) return 0.0;
  return std::clamp(rng.normal(0.0, sigma * noise), -2.5 * sigma * noise, 2.5 * sigma * noise);
}

double PlanBuilder::uniform(double a, double b) { return rng.uniform(a, b); }

int PlanBuilder::steps_for(double dist, double per_step, int at_least) const {
  return std::max(at_least, static_cast<int>(std::ceil(dist / (per_step * speed))));
}

void PlanBuilder::add(std::array<double, 3> p, double yaw, double grip, double per_step,
                      int at_least) {
  const std::array<double, 3> prev = plan.empty() ? from_p : plan.back().p;
  const double dist = std::hypot(p[0] - prev[0], p[1] - prev[1], p[2] - prev[2]);
  plan.push_back({p, yaw, grip, steps_for(dist, per_step, at_least)});
}

void PlanBuilder::hold(double grip, int steps) {
  Waypoint w = plan.back();
  w.grip = grip;
  w.steps = steps;
  plan.push_back(w);
}

void PlanBuilder::pick(const std::array<double, 3>& p, double yaw, double zg) {
  const double nx = gauss(0.003), ny = gauss(0.003);
  add({p[0] + nx, p[1] + ny, kPickApproachZ + gauss(0.01)}, yaw, kMaxGripperWidth, 0.04, 3);
  add({p[0] + nx, p[1] + ny, zg}, yaw, kMaxGripperWidth, 0.03, 3);
  hold(0.0, 3);
  add({p[0] + nx, p[1] + ny, kPickLiftZ + gauss(0.01)}, yaw, 0.0, 0.04, 3);
}

double PlanBuilder::grasp_yaw(const Env::Impl& e, int i) {
  const SceneObject& o = e.objects[size_t(i)];
  return nearest_yaw(body_yaw(e.d->qpos + o.qpos + 3), o.yaw_period, ref_yaw) + gauss(0.03);
}

struct Expert::Impl : PlanBuilder {
  bool planned = false;
  uint64_t planned_seed = 0;
  int last_step = -1;
  size_t seg = 0;
  int in_seg = 0;
  double from_yaw = 0;
  std::array<double, kArmJoints> q{};
  std::vector<float> pose;  ///< the last act()'s TCP pose command (kEndEffectorPose layout)

  Impl(uint64_t seed, double n) : PlanBuilder(seed, n) {}

  /// The task's waypoints from where the TCP is now.
  void make_plan(const Env::Impl& e) {
    plan.clear();
    seg = 0;
    in_seg = 0;
    speed = noise > 0 ? uniform(0.85, 1.2) : 1.0;
    const auto tcp = e.site_pose(e.tcp_site);
    from_p = {tcp[0], tcp[1], tcp[2]};
    const mjtNum* R = e.d->site_xmat + 9 * e.tcp_site;
    from_yaw = std::atan2(R[3], R[0]);
    for (int j = 0; j < kArmJoints; ++j) q[size_t(j)] = e.command[size_t(j)];
    ref_yaw = gauss(0.08);
    e.def->plan(*this, e);
    planned = true;
  }
};

Expert::Expert(uint64_t seed, double noise) : impl_(std::make_unique<Impl>(seed, noise)) {}
Expert::~Expert() = default;
Expert::Expert(Expert&&) noexcept = default;
Expert& Expert::operator=(Expert&&) noexcept = default;

void Expert::reset(uint64_t seed) {
  const double noise = impl_->noise;
  impl_ = std::make_unique<Impl>(seed, noise);
}

bool Expert::done() const { return impl_->planned && impl_->seg >= impl_->plan.size(); }
std::vector<float> Expert::pose_command() const { return impl_->pose; }

std::vector<float> Expert::act(const Env& env) {
  Impl& x = *impl_;
  const Env::Impl& e = env.impl();
  // Each act() is followed by a step, so a step count that did not grow means a reset.
  if (!x.planned || e.seed != x.planned_seed || e.step <= x.last_step) {
    x.make_plan(e);
    x.planned_seed = e.seed;
  }
  x.last_step = e.step;
  // The pose this step aims for.
  std::array<double, 3> p;
  double yaw, grip;
  if (x.seg >= x.plan.size()) {
    const Waypoint& w = x.plan.back();
    p = w.p;
    yaw = w.yaw;
    grip = w.grip;
  } else {
    const Waypoint& w = x.plan[x.seg];
    const double s = double(x.in_seg + 1) / w.steps;
    const double a = s * s * (3 - 2 * s);  // smooth start and stop
    for (int k = 0; k < 3; ++k)
      p[size_t(k)] = x.from_p[size_t(k)] + a * (w.p[size_t(k)] - x.from_p[size_t(k)]);
    yaw = x.from_yaw + a * wrap(w.yaw - x.from_yaw);
    grip = w.grip;
    if (++x.in_seg >= w.steps) {
      x.from_p = w.p;
      x.from_yaw = x.from_yaw + wrap(w.yaw - x.from_yaw);
      ++x.seg;
      x.in_seg = 0;
    }
  }
  const auto quat = down_quat(yaw);
  e.solve_ik(p.data(), quat.data(), x.q);
  mjtNum R[9];
  mju_quat2Mat(R, quat.data());
  x.pose = {float(p[0]), float(p[1]), float(p[2]), float(R[0]), float(R[3]),
            float(R[6]), float(R[1]), float(R[4]), float(R[7]), float(grip)};
  std::vector<float> action;
  if (env.options().action_mode == ActionMode::kEndEffectorPose) {
    action = x.pose;
    return action;
  }
  if (env.options().action_mode == ActionMode::kJointPositions) {
    for (double v : x.q) action.push_back(static_cast<float>(v));
  } else {
    const auto& t = e.ee_target;
    for (int k = 0; k < 3; ++k) action.push_back(static_cast<float>(p[size_t(k)] - t[size_t(k)]));
    mjtNum inv[4], dq[4], w[3];
    mju_negQuat(inv, t.data() + 3);
    mju_mulQuat(dq, quat.data(), inv);
    if (dq[0] < 0)
      for (auto& v : dq) v = -v;
    mju_quat2Vel(w, dq, 1.0);
    for (double v : w) action.push_back(static_cast<float>(v));
  }
  action.push_back(static_cast<float>(grip));
  return action;
}

RolloutResult run_expert(Env& env, uint64_t seed, double noise) {
  env.reset(seed);
  Expert expert(seed, noise);
  RolloutResult r;
  while (env.steps_taken() < env.max_steps()) {
    env.step(expert.act(env));
    if (expert.done()) break;
  }
  r.success = env.success();
  r.steps = env.steps_taken();
  return r;
}

}  // namespace pmp::sim
