// Building blocks the task files share (common.hpp).
#include "tasks/common.hpp"

#include <algorithm>
#include <cmath>
#include <utility>

#include "scene_constants.hpp"

namespace pmp::sim {

double uniform(pmp::Rng& rng, double a, double b) { return rng.uniform(a, b); }

int uniform_int(pmp::Rng& rng, int n) { return static_cast<int>(rng.below(uint64_t(n))); }

std::vector<int> distinct_colours(pmp::Rng& rng, int n) {
  std::vector<int> c(kPalette.size());
  for (size_t i = 0; i < c.size(); ++i) c[i] = static_cast<int>(i);
  for (size_t i = c.size() - 1; i > 0; --i) std::swap(c[i], c[uniform_int(rng, int(i) + 1)]);
  c.resize(static_cast<size_t>(n));
  return c;
}

namespace {

/// One try at placing every disc: a candidate is drawn up to 200 times per disc.
bool try_places(pmp::Rng& rng, const std::vector<double>& radius,
                const std::array<double, 4>& keep_out, std::vector<std::array<double, 2>>& p) {
  bool ok = true;
  for (size_t i = 0; i < radius.size() && ok; ++i) {
    ok = false;
    for (int t = 0; t < 200 && !ok; ++t) {
      const std::array<double, 2> q = {uniform(rng, 0.36, 0.62), uniform(rng, -0.22, 0.22)};
      ok = !(q[0] > keep_out[0] - radius[i] && q[0] < keep_out[1] + radius[i] &&
             q[1] > keep_out[2] - radius[i] && q[1] < keep_out[3] + radius[i]);
      for (size_t j = 0; j < p.size() && ok; ++j)
        ok = std::hypot(q[0] - p[j][0], q[1] - p[j][1]) > radius[i] + radius[j] + 0.03;
      if (ok) p.push_back(q);
    }
  }
  return ok;
}

}  // namespace

std::vector<std::array<double, 2>> sample_places(pmp::Rng& rng, const std::vector<double>& radius,
                                                 const std::array<double, 4>& keep_out) {
  for (int attempt = 0;; ++attempt) {
    std::vector<std::array<double, 2>> p;
    const bool ok = try_places(rng, radius, keep_out, p);
    if (ok || attempt > 50) return p;
  }
}

SceneObject scene_object(std::string name, std::string word, Shape shape, double half, double grip,
                         double period) {
  return {std::move(name), std::move(word), shape, half, grip, period};
}

SceneObject block(std::string name) {
  return scene_object(std::move(name), "block", Shape::kBox, kBlockHalf, kBlockHalf, M_PI / 2);
}

void set_rgb(mjModel* m, int geom, int colour, float alpha) {
  for (int k = 0; k < 3; ++k) m->geom_rgba[4 * geom + k] = kPalette[size_t(colour)].rgb[k];
  m->geom_rgba[4 * geom + 3] = alpha;
}

const char* colour_name(int colour) { return kPalette[size_t(colour)].name; }

void use_object(Env::Impl& e, Layout& layout, int i, int colour) {
  SceneObject& o = e.objects[size_t(i)];
  o.active = true;
  o.colour = colour;
  // The large block needs more room than the 4-5 cm objects.
  const double radius = o.shape == Shape::kBox && o.half_height > 0.03 ? 0.05 : 0.035;
  layout.items.push_back({Layout::Kind::kObject, i, radius});
}

void use_pad(Env::Impl& e, Layout& layout, int i, int colour) {
  e.pads[size_t(i)].active = true;
  e.pads[size_t(i)].colour = colour;
  layout.items.push_back({Layout::Kind::kPad, i, kPadR + 0.005});
}

void use_button(Env::Impl& e, Layout& layout, int i, int colour) {
  e.buttons[size_t(i)].active = true;
  e.buttons[size_t(i)].colour = colour;
  layout.items.push_back({Layout::Kind::kButton, i, 0.055});
}

void randomize_cabinet(Env::Impl& e, pmp::Rng& rng, Layout& layout, double open_lo,
                       double open_hi) {
  const double side = uniform(rng, 0, 1) < 0.5 ? -1.0 : 1.0;
  const double cx = uniform(rng, 0.6, 0.66), cy = side * uniform(rng, 0.1, 0.18);
  const double yaw = uniform(rng, -0.15, 0.15);
  mjtNum* pos = e.m->body_pos + 3 * e.cabinet.body;
  pos[0] = cx;
  pos[1] = cy;
  pos[2] = 0;
  mjtNum* quat = e.m->body_quat + 4 * e.cabinet.body;
  quat[0] = std::cos(yaw / 2);
  quat[1] = 0;
  quat[2] = 0;
  quat[3] = std::sin(yaw / 2);
  e.d->qpos[e.cabinet.joint_qpos] = uniform(rng, open_lo, open_hi);
  layout.keep_out = {cx - 0.35, 1.0, cy - 0.15, cy + 0.15};
  if (uniform(rng, 0, 1) < 0.6) use_object(e, layout, 0, distinct_colours(rng, 1)[0]);
}

bool only_target_lifted(const Env::Impl& e) {
  auto z_of = [&](int i) { return e.d->qpos[e.objects[size_t(i)].qpos + 2]; };
  const SceneObject& o = e.objects[size_t(e.target)];
  if (z_of(e.target) < o.half_height + 0.05) return false;
  for (size_t i = 0; i < e.objects.size(); ++i)
    if (int(i) != e.target && e.objects[i].active && z_of(int(i)) > e.objects[i].half_height + 0.03)
      return false;
  return true;
}

bool released_at_rest(const Env::Impl& e, const SceneObject& o) {
  if (e.finger_touches(o.geom)) return false;
  mjtNum lin[6];
  mj_objectVelocity(e.m, e.d, mjOBJ_BODY, o.body, lin, 0);
  return !(std::hypot(lin[3], lin[4], lin[5]) > 0.05);
}

double drawer_opening(const Env::Impl& e) { return e.d->qpos[e.cabinet.joint_qpos]; }

void target_object_state(const Env::Impl& e, std::span<float> s) {
  if (e.target < 0) return;
  const SceneObject& o = e.objects[size_t(e.target)];
  const mjtNum* q = e.d->qpos + o.qpos;
  for (int k = 0; k < 3; ++k) s[size_t(k)] = static_cast<float>(q[k]);
  s[3] = static_cast<float>(nearest_yaw(body_yaw(q + 3), o.yaw_period, 0.0));
}

void drawer_object_state(const Env::Impl& e, std::span<float> s) {
  const mjtNum* h = e.d->geom_xpos + 3 * mj_name2id(e.m, mjOBJ_GEOM, "handle");
  for (int k = 0; k < 3; ++k) s[size_t(k)] = static_cast<float>(h[k]);
  s[3] = static_cast<float>(
      std::remainder(body_yaw(e.m->body_quat + 4 * e.cabinet.body) - M_PI / 2, 2 * M_PI));
  s[7] = static_cast<float>(drawer_opening(e));
}

std::array<double, 3> object_position(const Env::Impl& e, int i) {
  const mjtNum* p = e.d->qpos + e.objects[size_t(i)].qpos;
  return {p[0], p[1], p[2]};
}

double grasp_z(const Env::Impl& e, int i) {
  return std::max(e.objects[size_t(i)].half_height, kMinGraspZ);
}

void plan_pick(PlanBuilder& b, const Env::Impl& e) {
  const double yaw = b.grasp_yaw(e, e.target);
  b.pick(object_position(e, e.target), yaw, grasp_z(e, e.target));
  b.hold(0.0, 2);
}

void plan_pick_and_place(PlanBuilder& b, const Env::Impl& e, const std::array<double, 3>& goal,
                         double top) {
  const SceneObject& o = e.objects[size_t(e.target)];
  const double yaw = b.grasp_yaw(e, e.target);
  b.pick(object_position(e, e.target), yaw, grasp_z(e, e.target));
  const double nx = b.gauss(0.002), ny = b.gauss(0.002);
  const double x = goal[0] + nx, y = goal[1] + ny;
  const double zg = grasp_z(e, e.target) - o.half_height;  // TCP below the object's centre
  b.add({x, y, top + o.half_height + zg + kPlaceHoverAbove}, yaw, 0.0, 0.04, 3);
  b.add({x, y, top + o.half_height + zg + kPlaceReleaseAbove}, yaw, 0.0, 0.025, 3);
  b.hold(kMaxGripperWidth, 3);
  b.add({x, y, top + kPlaceRetreatAbove}, yaw, kMaxGripperWidth, 0.04, 3);
}

void plan_drawer(PlanBuilder& b, const Env::Impl& e, double (*travel)(PlanBuilder&, double)) {
  const mjtNum* h = e.d->geom_xpos + 3 * mj_name2id(e.m, mjOBJ_GEOM, "handle");
  const double alpha = body_yaw(e.m->body_quat + 4 * e.cabinet.body);
  const double yaw = wrap(alpha - M_PI / 2) + b.gauss(0.03);
  // The drawer opens along the cabinet's -x axis.
  const double dx = -std::cos(alpha), dy = -std::sin(alpha);
  const double t = travel(b, drawer_opening(e));
  const double nx = b.gauss(0.002), ny = b.gauss(0.002);
  const double x = h[0] + nx, y = h[1] + ny;
  b.add({x, y, kHandleApproachZ + b.gauss(0.01)}, yaw, kMaxGripperWidth, 0.04, 3);
  b.add({x, y, kHandleGraspZ}, yaw, kMaxGripperWidth, 0.03, 3);
  b.hold(0.0, 3);
  b.add({x + t * dx, y + t * dy, kHandleGraspZ}, yaw, 0.0, 0.025, 4);
  b.hold(0.0, 1);
}

}  // namespace pmp::sim
