// Golden values of the task suite, recorded from the code as it was before the tasks moved
// into a registry: per task and seed, a hash of the first observation after reset and the
// scripted expert's outcome. A refactoring of sim/ must reproduce them bit for bit.
//
// The hashes pin floating-point results of this platform (x86-64, libstdc++: the episode seed
// includes std::hash of the task name). A change of behaviour on purpose regenerates the table:
// a failing row prints its new value in the table's syntax.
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
    {"pick_color", 0, 0x6a4b4beeb40803f8ull, 0x69dc7751526d1a0aull, true, 20, 0xb2f453e4f640f78cull},
    {"pick_color", 1, 0xc7526f53f528c9bfull, 0x2040ce0261ba42d5ull, true, 17, 0xc05fc5ac17b0e58dull},
    {"pick_color", 2, 0x713574045caf1cdfull, 0xc7b17800e2e83bdfull, true, 22, 0xd8a2e265fe09cac8ull},
    {"pick_shape", 0, 0x2e8e6c812c29a4feull, 0x8c07130acbce8014ull, true, 19, 0x5641fa2fcd77f0b3ull},
    {"pick_shape", 1, 0x40731c1a04f73546ull, 0x71ee480207510ae3ull, true, 19, 0xb9caecbfc51230b9ull},
    {"pick_shape", 2, 0x0888ae2dc13c74bfull, 0x1ee36b1d7a4a2a9eull, true, 20, 0x5a10c69418e09c64ull},
    {"stack_blocks", 0, 0x8ce1e77ad3bc57d8ull, 0xab96dc41f86b2257ull, true, 34, 0x8afc01cc7f9ccb91ull},
    {"stack_blocks", 1, 0xd45bf1a1f5c389a9ull, 0x9cb33b2a10f58734ull, true, 35, 0xd0f9c854620b67e7ull},
    {"stack_blocks", 2, 0x0a09c42a543dcccbull, 0xbf4315d45555416bull, true, 36, 0xdb9f853d4858bc28ull},
    {"place_on_pad", 0, 0xedf702e41339127eull, 0x37a63b3f7f7b793cull, true, 34, 0x07afbd030f991005ull},
    {"place_on_pad", 1, 0x2f959648e5c9c667ull, 0x53b0145ce62041fcull, true, 32, 0x29bfb4cca551b7cfull},
    {"place_on_pad", 2, 0x5a3752b819e0c53aull, 0x4d8088a066460c1dull, true, 44, 0x9b162d6507c582dcull},
    {"open_drawer", 0, 0x60abe61118575378ull, 0x72eac984e2dab258ull, true, 19, 0x4f686ce525cb0392ull},
    {"open_drawer", 1, 0x5f7639c17c1ef126ull, 0x46cba05c6a505799ull, true, 17, 0x2e98234ca12a2d75ull},
    {"open_drawer", 2, 0xfa657cf6db19f2daull, 0x6040f4486cc7cf94ull, true, 19, 0x7f1d2d1bbcc0045full},
    {"close_drawer", 0, 0x077b07a08bea69e3ull, 0xe31deac623c4a5fdull, true, 18, 0xc2af29510960acd3ull},
    {"close_drawer", 1, 0x4b9017fe35684bdfull, 0x1670d2ef6b28d087ull, true, 17, 0xb240cfae24fbcb5cull},
    {"close_drawer", 2, 0x747941aa812ab554ull, 0x2a6ad93f52acdb1dull, true, 20, 0xa4ecd49493254324ull},
    {"press_button", 0, 0x0095e6c3ac640e51ull, 0x18611986a4b79698ull, true, 15, 0x435f0ee41acc42c1ull},
    {"press_button", 1, 0x7aa313383ecd8c86ull, 0x1121c703d888e2b8ull, true, 14, 0x7cf05f6cbaf5d183ull},
    {"press_button", 2, 0xd5dca7074dcbd315ull, 0xb5c23889c2142b60ull, true, 15, 0xbd625e541da3208bull},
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
