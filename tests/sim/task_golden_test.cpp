// Golden values of the task suite: per task and seed, a hash of the first observation after
// reset, of the compiled scene, and the scripted expert's outcome. A refactoring of sim/ must
// reproduce them bit for bit. Recorded before the tasks moved into a registry (which kept them),
// then once more when the suite switched to the portable pmp::Rng and a fixed hash of the task
// name (which changes every episode on purpose).
//
// The randomness is the same on every standard library; the hashes still pin this platform's
// floating-point results (x86-64, MuJoCo's build). A change of behaviour on purpose regenerates
// the table: a failing row prints its new value in the table's syntax.
#include <gtest/gtest.h>

#include <cstdint>
#include <cstdio>
#include <span>
#include <string>
#include <vector>

#include "pmp/sim/env.hpp"
#include "pmp/sim/mujoco_access.hpp"

namespace pmp::sim {
namespace {

/// 64-bit FNV-1a over raw bytes, chained through `h`.
class Fnv1a {
 public:
  void bytes(const void* data, size_t n) {
    const auto* p = static_cast<const unsigned char*>(data);
    for (size_t i = 0; i < n; ++i) h_ = (h_ ^ p[i]) * 0x100000001b3ull;
  }
  template <typename T>
  void values(std::span<const T> v) {
    bytes(v.data(), v.size_bytes());
  }
  void text(const std::string& s) { bytes(s.data(), s.size()); }
  uint64_t value() const { return h_; }

 private:
  uint64_t h_ = 0xcbf29ce484222325ull;
};

/// Every image byte, depth float, camera matrix, state, object state and the instruction.
uint64_t observation_hash(const Observation& o) {
  Fnv1a h;
  for (const CameraView& c : o.cameras) {
    h.text(c.name);
    h.values(std::span<const uint8_t>(c.rgb));
    h.values(std::span<const float>(c.depth));
    h.values(std::span<const double>(c.K));
    h.values(std::span<const double>(c.camera_to_world));
  }
  h.values(std::span<const float>(o.state));
  h.values(std::span<const float>(o.object_state));
  h.text(o.instruction);
  return h.value();
}

/// The compiled scene after reset: sizes, poses, colours, joint ranges, springs and gains,
/// which the images alone may not show (a drawer's travel, a button's spring).
uint64_t model_hash(const mjModel* m) {
  Fnv1a h;
  auto put = [&](const mjtNum* p, int n) { h.bytes(p, sizeof(mjtNum) * size_t(n)); };
  put(m->body_pos, 3 * m->nbody);
  put(m->body_quat, 4 * m->nbody);
  put(m->geom_size, 3 * m->ngeom);
  put(m->geom_pos, 3 * m->ngeom);
  h.bytes(m->geom_rgba, sizeof(float) * 4 * size_t(m->ngeom));
  put(m->jnt_range, 2 * m->njnt);
  put(m->jnt_stiffness, m->njnt);
  put(m->dof_damping, m->nv);
  put(m->actuator_gainprm, mjNGAIN * m->nu);
  put(m->actuator_ctrlrange, 2 * m->nu);
  return h.value();
}

/// Where the expert's episode ended: the state, object state and TCP pose after its last step.
/// The physics amplifies any change of a waypoint or a gain into these bits.
uint64_t final_state_hash(const Env& env) {
  Fnv1a h;
  h.values(std::span<const float>(env.state()));
  h.values(std::span<const float>(env.object_state()));
  const auto tcp = env.tcp_pose();
  h.values(std::span<const double>(tcp));
  return h.value();
}

struct Golden {
  const char* task;
  uint64_t seed;
  uint64_t observation;  ///< observation_hash after reset(seed), 64x64 images
  uint64_t model;        ///< model_hash after reset(seed)
  bool success;          ///< run_expert(env, seed)
  int steps;
  uint64_t final_state;  ///< final_state_hash after run_expert
};

// clang-format off
constexpr Golden kGolden[] = {
    {"pick_color", 0, 0xfb28a37f6a262896ull, 0x5d2aa7f49bb31469ull, true, 19, 0x27d142d2f489d2ddull},
    {"pick_color", 1, 0xd9bc71438eeac923ull, 0x8ecd201004f8c205ull, true, 22, 0x53012817d9963453ull},
    {"pick_color", 2, 0x9f9c86e2e811b1c0ull, 0x4af4d5d6f4541515ull, true, 19, 0xd2d6b9fc434656bfull},
    {"pick_shape", 0, 0x8843f93def07ecc1ull, 0x6a73c381fbc5f31bull, true, 19, 0xbd2ad12c2a767107ull},
    {"pick_shape", 1, 0xf6700fa41e334b9bull, 0x6a73c381fbc5f31bull, true, 20, 0x21c40179ec446267ull},
    {"pick_shape", 2, 0xc3cdbb53803e3702ull, 0xdc3f314d9db430d4ull, true, 19, 0x30fda622e12d9324ull},
    {"stack_blocks", 0, 0xbdbc70266857460dull, 0x92b12e4421776719ull, true, 33, 0xb94a8360b0118888ull},
    {"stack_blocks", 1, 0x070ecd2c0bf459e0ull, 0xdd253bf6c67fc12eull, true, 35, 0x06c122b98d0ff557ull},
    {"stack_blocks", 2, 0xd33ead9b42aa91eaull, 0xf9e3346b82e2564bull, true, 35, 0x5ee2ecda9ae91363ull},
    {"place_on_pad", 0, 0x0627727aff7ea76cull, 0x7982fd57d752216full, true, 30, 0x995c5c06859910fdull},
    {"place_on_pad", 1, 0x7f83fbded56aaea8ull, 0xd2f4b9abaa774875ull, true, 41, 0xbabcf205521d8553ull},
    {"place_on_pad", 2, 0x710b143f24de9472ull, 0x9318b34dc8cf5760ull, true, 33, 0x96d4512a50d5632aull},
    {"open_drawer", 0, 0x32e7d17cdb95032cull, 0x2eb65172762130d2ull, true, 19, 0x07d2af3ad0a94bd5ull},
    {"open_drawer", 1, 0x137efbe3fe014263ull, 0x601dd25a9add8304ull, true, 17, 0xce700dc82fae03bdull},
    {"open_drawer", 2, 0x749167d8f7b433dbull, 0x13d39d4fdfc9a237ull, true, 19, 0x876600bad494d0e9ull},
    {"close_drawer", 0, 0x656ea97d9ec05065ull, 0x6e0b9d389c1574a2ull, true, 16, 0x0d33abde01bdd018ull},
    {"close_drawer", 1, 0x35edf947e82e290bull, 0xda67357b702b8be5ull, true, 18, 0x21a8fe7f7471a3aeull},
    {"close_drawer", 2, 0xdbe4956e6af6ff87ull, 0xb86ac94e55de1298ull, true, 18, 0xfebf64e91ad18e89ull},
    {"press_button", 0, 0x4948ec9f2f3f19bcull, 0x7b549c3bdc3bf7c4ull, true, 15, 0x2d4c7ae95ae47ee3ull},
    {"press_button", 1, 0x24bd4c20c17bdd34ull, 0x82120e8164682632ull, true, 15, 0xfd949636f1902ef1ull},
    {"press_button", 2, 0x64a3e1c328791d77ull, 0x5194f5b1fd62f87cull, true, 15, 0xc5c5483d449abcb5ull},
};
// clang-format on

constexpr uint64_t kSeeds[] = {0, 1, 2};

std::string row(const Golden& g) {
  char b[200];
  std::snprintf(
      b, sizeof b, "    {\"%s\", %llu, 0x%016llxull, 0x%016llxull, %s, %d, 0x%016llxull},", g.task,
      static_cast<unsigned long long>(g.seed), static_cast<unsigned long long>(g.observation),
      static_cast<unsigned long long>(g.model), g.success ? "true" : "false", g.steps,
      static_cast<unsigned long long>(g.final_state));
  return b;
}

const Golden* expected(const std::string& task, uint64_t seed) {
  for (const Golden& g : kGolden)
    if (task == g.task && seed == g.seed) return &g;
  return nullptr;
}

TEST(TaskGoldenTest, FirstObservationAndExpertOutcomeAreUnchanged) {
  EnvOptions options;
  options.width = 64;
  options.height = 64;
  for (const TaskInfo& t : tasks()) {
    Env env(t.name, options);
    for (uint64_t seed : kSeeds) {
      env.reset(seed);
      Golden got{t.name.c_str(), seed, 0, 0, false, 0, 0};
      got.observation = observation_hash(env.observe());
      got.model = model_hash(model_of(env));
      const RolloutResult r = run_expert(env, seed);
      got.success = r.success;
      got.steps = r.steps;
      got.final_state = final_state_hash(env);
      const Golden* want = expected(t.name, seed);
      if (!want) {
        ADD_FAILURE() << "no golden row; recorded now:\n" << row(got);
        continue;
      }
      EXPECT_EQ(got.observation, want->observation) << "now:\n" << row(got);
      EXPECT_EQ(got.model, want->model) << "now:\n" << row(got);
      EXPECT_EQ(got.success, want->success) << "now:\n" << row(got);
      EXPECT_EQ(got.steps, want->steps) << "now:\n" << row(got);
      EXPECT_EQ(got.final_state, want->final_state) << "now:\n" << row(got);
    }
  }
}

TEST(TaskGoldenTest, TableCoversEveryTaskAndSeed) {
  EXPECT_EQ(std::size(kGolden), tasks().size() * std::size(kSeeds));
  for (const TaskInfo& t : tasks())
    for (uint64_t seed : kSeeds) EXPECT_NE(expected(t.name, seed), nullptr) << t.name << seed;
}

}  // namespace
}  // namespace pmp::sim
