// The task suite's environments: API and observation shapes, determinism, randomisation,
// success checks on hand-made states, and the scripted experts' success rates.
#include "pmp/sim/env.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <set>
#include <string>
#include <vector>

#include "pmp/sim/mujoco_access.hpp"
#include "pmp/sim/render.hpp"

namespace pmp::sim {
namespace {

EnvOptions no_render() {
  EnvOptions o;
  o.render = false;
  return o;
}

TEST(SimEnv, SuiteHasEveryCategory) {
  std::set<TaskCategory> cats;
  std::set<std::string> names;
  for (const auto& t : tasks()) {
    cats.insert(t.category);
    names.insert(t.name);
    EXPECT_GT(t.max_steps, 10);
    EXPECT_EQ(&task_info(t.name), &t);
  }
  EXPECT_GE(tasks().size(), 6u);
  EXPECT_EQ(cats.size(), 3u);
  EXPECT_EQ(names.size(), tasks().size());
  EXPECT_THROW(task_info("no_such_task"), std::invalid_argument);
  EXPECT_THROW(Env("no_such_task"), std::invalid_argument);
  EnvOptions bad;
  bad.width = 2;
  EXPECT_THROW(Env("pick_color", bad), std::invalid_argument);
}

TEST(SimEnv, ObservationLayout) {
  EnvOptions o;
  o.width = 40;
  o.height = 30;
  Env env("pick_color", o);
  env.reset(11);
  const Observation obs = env.observe();
  ASSERT_EQ(obs.cameras.size(), 3u);
  for (int c = 0; c < 3; ++c) {
    const CameraView& v = obs.cameras[size_t(c)];
    EXPECT_EQ(v.name, kCameraNames[size_t(c)]);
    EXPECT_EQ(v.rgb.size(), 40u * 30u * 3u);
    EXPECT_EQ(v.depth.size(), 40u * 30u);
    EXPECT_EQ(v.wrist, c == 2);
    const auto K = pinhole_intrinsics(v.fovy_deg, 40, 30);
    EXPECT_EQ(v.K, K);
    // A rotation in the upper 3x3, camera z looking down onto the table.
    const auto& T = v.camera_to_world;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) {
        double dot = 0;
        for (int k = 0; k < 3; ++k) dot += T[size_t(4 * k + i)] * T[size_t(4 * k + j)];
        EXPECT_NEAR(dot, i == j ? 1.0 : 0.0, 1e-9);
      }
    EXPECT_LT(T[10], -0.3) << v.name;
  }
  EXPECT_EQ(obs.state.size(), size_t(kStateDim));
  EXPECT_NEAR(obs.state[7], kMaxGripperWidth, 1e-6);  // the gripper starts open
  EXPECT_EQ(obs.task, "pick_color");
  EXPECT_EQ(obs.instruction, env.instruction());
  EXPECT_EQ(env.action_dim(), 8);
  EnvOptions ee;
  ee.action_mode = ActionMode::kEndEffectorDelta;
  ee.render = false;
  EXPECT_EQ(Env("pick_color", ee).action_dim(), 7);
  EXPECT_TRUE(Env("pick_color", no_render()).observe().cameras.empty());
}

TEST(SimEnv, StepChecksActions) {
  Env env("open_drawer", no_render());
  std::vector<float> a(7, 0.0f);
  EXPECT_THROW(env.step(a), std::invalid_argument);
  a.assign(8, 0.0f);
  a[2] = std::nanf("");
  EXPECT_THROW(env.step(a), std::invalid_argument);
  EXPECT_EQ(env.steps_taken(), 0);
}

TEST(SimEnv, JointTargetsAreTracked) {
  Env env("pick_color", no_render());
  env.reset(2);
  std::vector<float> a = env.state();
  a[0] += 0.1f;
  a[3] -= 0.1f;
  a[7] = 0.03f;
  for (int i = 0; i < 3; ++i) env.step(a);
  const auto s = env.state();
  for (int j = 0; j < 7; ++j) EXPECT_NEAR(s[size_t(j)], a[size_t(j)], 0.01) << "joint " << j;
  EXPECT_NEAR(s[7], 0.03, 0.002);
}

TEST(SimEnv, CommandedTcpPositionsFollowEachActionMode) {
  // Joint targets: forward kinematics. The current joints command the current TCP, and a
  // joint target reached by stepping commands where the TCP then is.
  Env env("pick_color", no_render());
  env.reset(3);
  const auto tcp = env.tcp_pose();
  std::vector<float> here = env.state();
  std::vector<float> moved = here;
  moved[0] += 0.2f;
  moved[1] -= 0.1f;
  const auto path = env.commanded_tcp_positions({here, moved});
  ASSERT_EQ(path.size(), 2u);
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(path[0][size_t(k)], tcp[size_t(k)], 1e-6) << k;
  EXPECT_EQ(env.tcp_pose(), tcp);  // nothing moved
  for (int i = 0; i < 30; ++i) env.step(moved);
  const auto reached = env.tcp_pose();
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(path[1][size_t(k)], reached[size_t(k)], 0.01) << k;

  // Pose targets: their position as it is.
  EnvOptions pose = no_render();
  pose.action_mode = ActionMode::kEndEffectorPose;
  Env posed("pick_color", pose);
  posed.reset(3);
  const std::vector<float> target = {0.5f, 0.1f, 0.2f, 1, 0, 0, 0, -1, 0, 0.04f};
  const auto p = posed.commanded_tcp_positions({target});
  ASSERT_EQ(p.size(), 1u);
  EXPECT_DOUBLE_EQ(p[0][0], 0.5f);
  EXPECT_DOUBLE_EQ(p[0][2], 0.2f);

  // Deltas: accumulated from the current target.
  EnvOptions delta = no_render();
  delta.action_mode = ActionMode::kEndEffectorDelta;
  Env deltas("pick_color", delta);
  deltas.reset(3);
  const auto start = deltas.tcp_pose();
  const std::vector<float> step = {0.01f, 0, -0.02f, 0, 0, 0, 0.04f};
  const auto d = deltas.commanded_tcp_positions({step, step});
  ASSERT_EQ(d.size(), 2u);
  EXPECT_NEAR(d[1][0] - start[0], 0.02, 1e-6);
  EXPECT_NEAR(d[1][2] - start[2], -0.04, 1e-6);
}

TEST(SimEnv, ResetIsDeterministicAndRandomises) {
  EnvOptions o;
  o.width = 24;
  o.height = 24;
  Env a("pick_shape", o), b("pick_shape", o);
  a.reset(7);
  b.reset(7);
  const auto oa = a.observe(), ob = b.observe();
  EXPECT_EQ(oa.state, ob.state);
  EXPECT_EQ(oa.instruction, ob.instruction);
  for (int c = 0; c < 3; ++c) EXPECT_EQ(oa.cameras[size_t(c)].rgb, ob.cameras[size_t(c)].rgb);
  std::set<std::string> instructions;
  std::set<double> xs;
  for (uint64_t s = 0; s < 12; ++s) {
    a.reset(s);
    instructions.insert(a.instruction());
    xs.insert(a.object_pose(a.target_object())[0]);
  }
  EXPECT_GE(instructions.size(), 3u);  // block, cylinder, hexagonal prism
  EXPECT_EQ(xs.size(), 12u);
  // Colours change between episodes too.
  Env c("pick_color", o);
  std::set<std::string> colours;
  for (uint64_t s = 0; s < 12; ++s) {
    c.reset(s);
    colours.insert(c.instruction());
  }
  EXPECT_GE(colours.size(), 4u);
}

TEST(SimEnv, RandomizedCamerasMoveOnlyTheStaticCameras) {
  EnvOptions o;
  o.width = 16;
  o.height = 16;
  Env fixed("pick_color", o);
  o.randomize_cameras = true;
  Env moved("pick_color", o);
  fixed.reset(4);
  moved.reset(4);
  const auto f = fixed.observe(), m = moved.observe();
  EXPECT_NE(f.cameras[0].camera_to_world, m.cameras[0].camera_to_world);
  EXPECT_NE(f.cameras[1].camera_to_world, m.cameras[1].camera_to_world);
  for (int k = 0; k < 16; ++k)
    EXPECT_NEAR(f.cameras[2].camera_to_world[size_t(k)], m.cameras[2].camera_to_world[size_t(k)],
                1e-12);
}

std::array<double, 7> at(double x, double y, double z) { return {x, y, z, 1, 0, 0, 0}; }

TEST(SimSuccess, PickFiresOnlyForTheNamedObject) {
  for (const char* task : {"pick_color", "pick_shape"}) {
    Env env(task, no_render());
    for (uint64_t seed = 0; seed < 4; ++seed) {
      env.reset(seed);
      EXPECT_FALSE(env.success()) << task;
      const std::string target = env.target_object();
      auto p = env.object_pose(target);
      env.set_object_pose(target, at(p[0], p[1], p[2] + 0.1));
      EXPECT_TRUE(env.success()) << task << " seed " << seed;
      env.set_object_pose(target, at(p[0], p[1], p[2] + 0.04));
      EXPECT_FALSE(env.success()) << "4 cm is not lifted";
      env.set_object_pose(target, at(p[0], p[1], p[2]));
      // Lifting a distractor instead, or as well, fails.
      for (const auto& other : env.object_names()) {
        if (other == target) continue;
        const auto q = env.object_pose(other);
        if (q[0] < -1) continue;  // not in this episode
        env.set_object_pose(other, at(q[0], q[1], q[2] + 0.1));
        EXPECT_FALSE(env.success());
        env.set_object_pose(target, at(p[0], p[1], p[2] + 0.1));
        EXPECT_FALSE(env.success()) << "two objects lifted";
        env.set_object_pose(target, at(p[0], p[1], p[2]));
        env.set_object_pose(other, q);
        break;
      }
    }
  }
}

TEST(SimSuccess, StackNeedsTheSmallBlockRestingOnTheLarge) {
  Env env("stack_blocks", no_render());
  env.reset(1);
  EXPECT_FALSE(env.success());
  const auto large = env.object_pose("large");
  const double z = large[2] + 0.035 + 0.018;
  env.set_object_pose("small", at(large[0] + 0.01, large[1] - 0.01, z));
  EXPECT_TRUE(env.success());
  env.set_object_pose("small", at(large[0] + 0.04, large[1], z));
  EXPECT_FALSE(env.success()) << "off the large block";
  env.set_object_pose("small", at(large[0], large[1], z + 0.03));
  EXPECT_FALSE(env.success()) << "floating above it";
  // The reverse (large on small) is not the task.
  env.reset(1);
  const auto small = env.object_pose("small");
  env.set_object_pose("large", at(small[0], small[1], small[2] + 0.018 + 0.035));
  EXPECT_FALSE(env.success());
}

TEST(SimSuccess, PlaceNeedsTheNamedPad) {
  Env env("place_on_pad", no_render());
  env.reset(5);
  EXPECT_FALSE(env.success());
  const std::string goal = env.goal_object();
  ASSERT_FALSE(goal.empty());
  const mjData* d = data_of(env);
  const int body = mj_name2id(model_of(env), mjOBJ_BODY, goal.c_str());
  env.set_object_pose("block", at(d->xpos[3 * body], d->xpos[3 * body + 1], 0.0205));
  EXPECT_TRUE(env.success());
  env.set_object_pose("block", at(d->xpos[3 * body] + 0.045, d->xpos[3 * body + 1], 0.0205));
  EXPECT_FALSE(env.success()) << "beside the pad";
  const std::string other = goal == "pad_0" ? "pad_1" : "pad_0";
  const int ob = mj_name2id(model_of(env), mjOBJ_BODY, other.c_str());
  env.set_object_pose("block", at(d->xpos[3 * ob], d->xpos[3 * ob + 1], 0.0205));
  EXPECT_FALSE(env.success()) << "on the other pad";
}

TEST(SimSuccess, DrawerThresholds) {
  Env open("open_drawer", no_render()), close("close_drawer", no_render());
  open.reset(0);
  close.reset(0);
  EXPECT_FALSE(open.success());
  EXPECT_FALSE(close.success());
  EXPECT_GT(close.joint("drawer"), 0.1);
  open.set_joint("drawer", 0.12);
  EXPECT_TRUE(open.success());
  open.set_joint("drawer", 0.09);
  EXPECT_FALSE(open.success());
  close.set_joint("drawer", 0.01);
  EXPECT_TRUE(close.success());
  close.set_joint("drawer", 0.03);
  EXPECT_FALSE(close.success());
}

TEST(SimSuccess, ButtonLatchesAndTheOtherButtonSpoilsIt) {
  Env env("press_button", no_render());
  env.reset(3);
  EXPECT_FALSE(env.success());
  const std::string target = env.target_object();
  const std::string other = target == "button_0" ? "button_1" : "button_0";
  env.set_joint(target, -0.005);
  EXPECT_FALSE(env.success()) << "half-way down";
  env.set_joint(target, -0.012);
  EXPECT_TRUE(env.success());
  env.set_joint(target, 0.0);
  EXPECT_TRUE(env.success()) << "latched after release";
  env.set_joint(other, -0.012);
  EXPECT_FALSE(env.success()) << "both pressed";
  env.reset(3);
  EXPECT_FALSE(env.success()) << "reset clears the latch";
}

// The claim: every expert succeeds on >= 95 % of a fixed set of seeds (rendering off: the
// images do not change what the expert does).
TEST(SimExpert, SucceedsOnAtLeast95PercentOfSeeds) {
  constexpr int kSeeds = 20;
  for (const auto& t : tasks()) {
    Env env(t.name, no_render());
    int ok = 0;
    std::string failed;
    for (int s = 0; s < kSeeds; ++s) {
      const auto r = run_expert(env, uint64_t(1000 + s));
      ok += r.success;
      EXPECT_LE(r.steps, t.max_steps);
      if (!r.success) failed += " " + std::to_string(1000 + s);
    }
    EXPECT_GE(ok, (95 * kSeeds + 99) / 100) << t.name << " failed seeds:" << failed;
  }
}

TEST(SimExpert, WorksInEndEffectorDeltaMode) {
  EnvOptions o = no_render();
  o.action_mode = ActionMode::kEndEffectorDelta;
  for (const char* task : {"pick_color", "open_drawer"}) {
    Env env(task, o);
    int ok = 0;
    for (int s = 0; s < 4; ++s) ok += run_expert(env, uint64_t(50 + s)).success;
    EXPECT_GE(ok, 3) << task;
  }
}

TEST(SimExpert, PoseCommandsDriveTheArmAsItsJointCommandsDo) {
  // The expert's TCP pose commands, executed in the pose mode, reach what its joint commands
  // reach in the joint mode: the same episode step for step, to a fraction of a millimetre.
  EnvOptions pose = no_render();
  pose.action_mode = ActionMode::kEndEffectorPose;
  for (const char* task : {"pick_shape", "stack_blocks", "open_drawer", "press_button"}) {
    Env a(task, no_render()), b(task, pose);
    EXPECT_EQ(b.action_dim(), kPoseActionDim);
    a.reset(61);
    b.reset(61);
    Expert ea(61), eb(61);
    double worst = 0;
    while (a.steps_taken() < a.max_steps() && !ea.done()) {
      const auto joints = ea.act(a);
      const auto command = ea.pose_command();
      ASSERT_EQ(command.size(), size_t(kPoseActionDim));
      const auto p = eb.act(b);
      EXPECT_EQ(p, command);  // the expert acts in the pose layout in the pose mode
      a.step(joints);
      b.step(p);
      const auto ta = a.tcp_pose(), tb = b.tcp_pose();
      worst = std::max(worst, std::hypot(ta[0] - tb[0], ta[1] - tb[1], ta[2] - tb[2]));
    }
    EXPECT_LT(worst, 5e-4) << task;
    EXPECT_EQ(a.success(), b.success()) << task;
    EXPECT_TRUE(b.success()) << task;
  }
  Env env("pick_color", pose);
  std::vector<float> zero(kPoseActionDim, 0.0f);
  EXPECT_THROW(env.step(zero), std::invalid_argument);  // no rotation
}

TEST(SimEnv, ObjectStateNamesTheTargetAndItsGoal) {
  Env env("stack_blocks", no_render());
  env.reset(4);
  const auto s = env.object_state();
  ASSERT_EQ(s.size(), size_t(kObjectStateDim));
  const auto target = env.object_pose(env.target_object());
  const auto goal = env.object_pose(env.goal_object());
  for (int k = 0; k < 3; ++k) {
    EXPECT_NEAR(s[size_t(k)], target[size_t(k)], 1e-6);
    EXPECT_NEAR(s[size_t(4 + k)], goal[size_t(k)], 1e-6);
  }
  EXPECT_LE(std::fabs(s[3]), M_PI / 4 + 1e-6);  // a block's yaw reduced by its 90 degrees
  EXPECT_EQ(env.observe().object_state, s);
  Env drawer("close_drawer", no_render());
  drawer.reset(4);
  EXPECT_NEAR(drawer.object_state()[7], drawer.joint("drawer"), 1e-6);  // the opening, m
  EXPECT_GT(drawer.object_state()[7], 0.1);
}

TEST(SimExpert, WithoutNoiseTheSameSeedGivesTheSameActions) {
  Env a("stack_blocks", no_render()), b("stack_blocks", no_render());
  a.reset(9);
  b.reset(9);
  Expert ea(9), eb(9);
  for (int k = 0; k < 10; ++k) {
    const auto x = ea.act(a), y = eb.act(b);
    ASSERT_EQ(x, y);
    a.step(x);
    b.step(y);
  }
}

}  // namespace
}  // namespace pmp::sim
