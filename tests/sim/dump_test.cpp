// Simulator dumps through the real readers: `pmp sim demos` in the teleop and robomimic
// layouts, ingested with `pmp ingest teleop|robomimic`; the ingested actions, state and
// images equal the Env's, and point maps from the ingested depth, intrinsics and extrinsics
// land on the surfaces MuJoCo's ray test finds.
#include "pmp/sim/dump.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pmp/formats/dataset.hpp"
#include "pmp/sim/env.hpp"
#include "pmp/sim/mujoco_access.hpp"
#include "tools/pmp_runner.hpp"

namespace pmp::sim {
namespace {

namespace fs = std::filesystem;
using testing::quote;
using testing::read_all;
using testing::run_pmp;

constexpr int kW = 40, kH = 32;

class SimDump : public ::testing::Test {
 protected:
  void SetUp() override {
    binary_ = pmp::testing::pmp_binary();
    ASSERT_FALSE(binary_.empty()) << pmp::testing::kNoPmpBinary;
    dir_ = fs::temp_directory_path() /
           ("pmp_sim_dump_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  DemoOptions options(std::vector<std::string> tasks, int episodes) const {
    DemoOptions o;
    o.tasks = std::move(tasks);
    o.episodes = episodes;
    o.width = kW;
    o.height = kH;
    o.seed = 40;
    o.threads = 2;
    return o;
  }

  std::string binary_;
  fs::path dir_;
};

struct Rollout {
  std::vector<std::vector<float>> actions, states, objects, poses;
  std::vector<Observation> obs;
};

/// Replays episode `seed` of `task` in-process with the same expert.
Rollout replay(const std::string& task, uint64_t seed, int steps) {
  EnvOptions o;
  o.width = kW;
  o.height = kH;
  Env env(task, o);
  env.reset(seed);
  Expert expert(seed);
  Rollout r;
  for (int k = 0; k < steps; ++k) {
    r.obs.push_back(env.observe());
    r.states.push_back(env.state());
    r.objects.push_back(env.object_state());
    r.actions.push_back(expert.act(env));
    r.poses.push_back(expert.pose_command());
    env.step(r.actions.back());
  }
  return r;
}

/// Checks stream `name` of episode `e` (if the dataset has it) against per-step vectors.
void expect_stream_equals(const formats::Dataset& ds, int64_t e, const std::string& name,
                          const std::vector<std::vector<float>>& want) {
  if (!ds.stream(name)) return;
  auto got = ds.read_array(e, name);
  ASSERT_TRUE(got.ok()) << got.status().message;
  const int64_t n = int64_t(want.size()), d = int64_t(want.front().size());
  ASSERT_EQ(got->shape, (std::vector<int64_t>{n, d})) << name;
  for (int64_t k = 0; k < n; ++k)
    for (int64_t j = 0; j < d; ++j)
      ASSERT_NEAR(got->as<float>()[size_t(k * d + j)], want[size_t(k)][size_t(j)], 1e-6)
          << "episode " << e << " step " << k << " " << name << " " << j;
}

/// Checks an ingested episode against the in-process rollout; `exact_depth_m`: depth tolerance.
void expect_episode_matches(const formats::Dataset& ds, int64_t e, const std::string& task,
                            uint64_t seed, double depth_tol, bool rgb_exact) {
  const auto& info = ds.episodes()[size_t(e)];
  const int64_t n = info.num_steps;
  ASSERT_GT(n, 5);
  const Rollout r = replay(task, seed, int(n));
  auto actions = ds.read_array(e, "actions");
  auto state = ds.read_array(e, "state");
  ASSERT_TRUE(actions.ok()) << actions.status().message;
  ASSERT_TRUE(state.ok()) << state.status().message;
  ASSERT_EQ(actions->shape, (std::vector<int64_t>{n, 8}));
  ASSERT_EQ(state->shape, (std::vector<int64_t>{n, 8}));
  for (int64_t k = 0; k < n; ++k)
    for (int j = 0; j < 8; ++j) {
      ASSERT_NEAR(actions->as<float>()[size_t(k * 8 + j)], r.actions[size_t(k)][size_t(j)], 1e-6)
          << "episode " << e << " step " << k << " action " << j;
      ASSERT_NEAR(state->as<float>()[size_t(k * 8 + j)], r.states[size_t(k)][size_t(j)], 1e-6)
          << "episode " << e << " step " << k << " state " << j;
    }
  // The expert's TCP pose commands and the privileged object state, from streams/*.csv.
  expect_stream_equals(ds, e, kPoseCommandStream, r.poses);
  expect_stream_equals(ds, e, "object_state", r.objects);
  ASSERT_FALSE(info.language.empty());
  EXPECT_EQ(info.language.front().text, r.obs.front().instruction);
  for (int c = 0; c < 3; ++c) {
    const std::string cam = kCameraNames[size_t(c)];
    auto rgb = ds.read_array(e, "rgb/" + cam);
    auto depth = ds.read_array(e, "depth/" + cam);
    ASSERT_TRUE(rgb.ok()) << rgb.status().message;
    ASSERT_TRUE(depth.ok()) << depth.status().message;
    ASSERT_EQ(depth->shape, (std::vector<int64_t>{n, kH, kW}));
    for (int64_t k = 0; k < n; ++k) {
      const CameraView& v = r.obs[size_t(k)].cameras[size_t(c)];
      const uint8_t* px = rgb->as<uint8_t>().data() + k * kW * kH * 3;
      if (rgb_exact) {
        ASSERT_TRUE(std::equal(v.rgb.begin(), v.rgb.end(), px)) << cam << " step " << k;
      }
      const float* z = depth->as<float>().data() + k * kW * kH;
      for (int i = 0; i < kW * kH; ++i) {
        // The teleop dump's 16-bit depth ends at 6.5535 m: farther is 0, no measurement.
        const float want =
            depth_tol < 1e-3 && v.depth[size_t(i)] > 6.5535f ? 0.0f : v.depth[size_t(i)];
        ASSERT_NEAR(z[i], want, depth_tol) << cam << " step " << k << " pixel " << i;
      }
    }
  }
}

/// Point maps of an ingested episode against MuJoCo's ray hits in the replayed scene:
/// returns the fraction of valid pixels within `tol` metres; `median` gets the median error.
double point_map_agreement(const formats::Dataset& ds, int64_t e, const std::string& task,
                           uint64_t seed, double tol, double& median) {
  const int64_t n = ds.episodes()[size_t(e)].num_steps;
  EnvOptions o;
  o.width = kW;
  o.height = kH;
  o.render = false;
  Env env(task, o);
  env.reset(seed);
  Expert expert(seed);
  std::vector<double> errors;
  for (int64_t k = 0; k < n; ++k) {
    if (k % 3 == 0) {
      for (int c = 0; c < 3; ++c) {
        const std::string cam = kCameraNames[size_t(c)];
        const auto& K = ds.episodes()[size_t(e)].cameras.at(cam);
        auto depth = ds.read_array(e, "depth/" + cam, k, k + 1);
        auto pose = ds.read_array(e, "extrinsics/" + cam, k, k + 1);
        EXPECT_TRUE(depth.ok() && pose.ok());
        if (!depth.ok() || !pose.ok()) return 0;
        const float* T = pose->as<float>().data();
        const float* z = depth->as<float>().data();
        // The true camera, for the rays.
        const mjData* d = data_of(env);
        const int id = camera_id(env, c);
        const mjtNum* R = d->cam_xmat + 9 * id;
        for (int v = 0; v < kH; v += 2)
          for (int u = 0; u < kW; u += 2) {
            const double zz = z[v * kW + u];
            if (zz <= 0 || zz > 50) continue;  // no hit (robomimic: the far plane)
            const double x = (u - K.cx) / K.fx * zz, y = (v - K.cy) / K.fy * zz;
            double p[3];
            for (int r = 0; r < 3; ++r)
              p[r] = T[4 * r] * x + T[4 * r + 1] * y + T[4 * r + 2] * zz + T[4 * r + 3];
            // The ray of this pixel from the true camera (OpenCV = MuJoCo x, -y, -z).
            const double cx = (u - K.cx) / K.fx, cy = (v - K.cy) / K.fy;
            mjtNum dir[3];
            for (int r = 0; r < 3; ++r) dir[r] = R[3 * r] * cx - R[3 * r + 1] * cy - R[3 * r + 2];
            mju_normalize3(dir);
            int geom = -1;
            const double t =
                mj_ray(model_of(env), d, d->cam_xpos + 3 * id, dir, nullptr, 1, -1, &geom);
            if (t < 0) {
              errors.push_back(1e9);
              continue;
            }
            double err = 0;
            for (int r = 0; r < 3; ++r) {
              const double q = d->cam_xpos[3 * id + r] + t * dir[r];
              err += (p[r] - q) * (p[r] - q);
            }
            errors.push_back(std::sqrt(err));
          }
      }
    }
    env.step(expert.act(env));
  }
  EXPECT_FALSE(errors.empty());
  std::vector<double> sorted = errors;
  std::sort(sorted.begin(), sorted.end());
  median = sorted[sorted.size() / 2];
  return double(std::count_if(errors.begin(), errors.end(), [&](double x) { return x < tol; })) /
         double(errors.size());
}

TEST_F(SimDump, TeleopDumpIngestsAndMatchesTheEnv) {
  const fs::path raw = dir_ / "raw";
  const auto report = generate_demos(raw, options({"pick_color", "open_drawer"}, 2));
  ASSERT_EQ(report.episodes.size(), 4u);
  for (const auto& e : report.episodes) {
    EXPECT_TRUE(e.success) << e.name;
    EXPECT_TRUE(fs::exists(raw / e.name / "meta.json"));
    EXPECT_TRUE(fs::exists(raw / e.name / "cameras" / "wrist" / "camera.json"));
  }
  for (const auto& entry : fs::directory_iterator(raw))
    EXPECT_NE(entry.path().filename().string()[0], '.') << "temporary left: " << entry.path();
  const auto meta = nlohmann::json::parse(read_all(raw / "pick_color_0000" / "meta.json"));
  EXPECT_EQ(meta["task"], "pick_color");
  EXPECT_EQ(meta["success"], true);
  EXPECT_EQ(meta["joint_names"].size(), 7u);
  const auto wrist = nlohmann::json::parse(
      read_all(raw / "pick_color_0000" / "cameras" / "wrist" / "camera.json"));
  EXPECT_TRUE(wrist.contains("hand_eye"));
  EXPECT_FALSE(wrist.contains("camera_to_base"));

  // The printed command is the one to use.
  ASSERT_NE(report.ingest_command.find("--rate 10"), std::string::npos);
  const std::string flags = report.ingest_command.substr(report.ingest_command.find(" OUT ") + 5);
  const fs::path out = dir_ / "ds";
  const auto rc = run_pmp(
      binary_, dir_,
      "ingest teleop " + quote(raw.string()) + " " + quote(out.string()) + " " + flags + " --json");
  ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  auto ds = formats::Dataset::open(out);
  ASSERT_TRUE(ds.ok()) << ds.status().message;
  ASSERT_EQ((*ds)->episodes().size(), 4u);
  ASSERT_NE((*ds)->stream("object_state"), nullptr);
  ASSERT_NE((*ds)->stream(kPoseCommandStream), nullptr);
  EXPECT_EQ((*ds)->stream("object_state")->attrs["columns"][0], "target_x");
  // Episodes in folder order: open_drawer_0000, open_drawer_0001, pick_color_0000, ...
  EXPECT_EQ((*ds)->episodes()[2].key, "pick_color_0000");
  for (int64_t e = 0; e < 4; ++e) {
    const std::string task = e < 2 ? "open_drawer" : "pick_color";
    const uint64_t seed = 40 + uint64_t(e % 2);
    EXPECT_EQ((*ds)->episodes()[size_t(e)].num_steps,
              report.episodes[size_t(e < 2 ? 2 + e : e - 2)].steps);
    expect_episode_matches(**ds, e, task, seed, 6e-5, true);
    double median = 0;
    const double within = point_map_agreement(**ds, e, task, seed, 2e-3, median);
    EXPECT_GT(within, 0.99) << "episode " << e;
    EXPECT_LT(median, 5e-4) << "episode " << e;
  }
}

TEST_F(SimDump, DartDumpRecordsTheCleanExpertFromPerturbedStates) {
  auto o = options({"open_drawer"}, 1);
  o.keep_failures = true;  // the same seed in both dumps, whether or not the noise costs it
  const auto report = generate_demos(dir_ / "clean", o);
  o.dart_sigma = 0.05;
  generate_demos(dir_ / "dart", o);
  const std::string flags = report.ingest_command.substr(report.ingest_command.find(" OUT ") + 5);
  const fs::path out_clean = dir_ / "ds_clean", out_dart = dir_ / "ds_dart";
  for (const auto& [raw, out] : {std::pair{dir_ / "clean", out_clean}, {dir_ / "dart", out_dart}}) {
    const auto rc = run_pmp(binary_, dir_,
                            "ingest teleop " + quote(raw.string()) + " " + quote(out.string()) +
                                " " + flags + " --json");
    ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  }
  auto clean = formats::Dataset::open(out_clean);
  auto dart = formats::Dataset::open(out_dart);
  ASSERT_TRUE(clean.ok() && dart.ok());
  auto ca = (*clean)->read_array(0, "actions"), da = (*dart)->read_array(0, "actions");
  auto cs = (*clean)->read_array(0, "state"), dst = (*dart)->read_array(0, "state");
  ASSERT_TRUE(ca.ok() && da.ok() && cs.ok() && dst.ok());
  // The expert's plan is open loop in time, so its clean labels are the same commands whatever
  // the executed noise did; the states it visited are not.
  const size_t n = std::min(ca->as<float>().size(), da->as<float>().size());
  ASSERT_GT(n, 80u);
  double action_diff = 0, state_diff = 0;
  for (size_t i = 0; i < n; ++i) {
    action_diff = std::max(action_diff, double(std::fabs(ca->as<float>()[i] - da->as<float>()[i])));
    state_diff = std::max(state_diff, double(std::fabs(cs->as<float>()[i] - dst->as<float>()[i])));
  }
  EXPECT_LT(action_diff, 1e-6);
  EXPECT_GT(state_diff, 0.01);
  EXPECT_EQ((*dart)->episodes()[0].num_steps, (*clean)->episodes()[0].num_steps);
}

TEST_F(SimDump, DumpIsDeterministicWhateverTheThreads) {
  auto o = options({"press_button"}, 2);
  o.threads = 1;
  generate_demos(dir_ / "a", o);
  o.threads = 3;
  generate_demos(dir_ / "b", o);
  size_t files = 0;
  for (const auto& entry : fs::recursive_directory_iterator(dir_ / "a")) {
    if (!entry.is_regular_file()) continue;
    const fs::path rel = fs::relative(entry.path(), dir_ / "a");
    ASSERT_EQ(read_all(entry.path()), read_all(dir_ / "b" / rel)) << rel;
    ++files;
  }
  EXPECT_GT(files, 20u);
  // An existing episode is not overwritten.
  EXPECT_THROW(generate_demos(dir_ / "a", o), std::runtime_error);
}

TEST_F(SimDump, RobomimicDumpIngestsWithZBufferDepth) {
  const fs::path raw = dir_ / "raw";
  auto o = options({"place_on_pad"}, 2);
  o.format = DumpFormat::kRobomimic;
  const auto report = generate_demos(raw, o);
  ASSERT_TRUE(fs::exists(raw / "demos.hdf5"));
  ASSERT_TRUE(fs::exists(raw / "cameras.json"));
  EXPECT_FALSE(fs::exists(raw / ".demos.hdf5.tmp"));
  const std::string flags = report.ingest_command.substr(report.ingest_command.find(" OUT ") + 5);
  const fs::path out = dir_ / "ds";
  const auto rc = run_pmp(binary_, dir_,
                          "ingest robomimic " + quote((raw / "demos.hdf5").string()) + " " +
                              quote(out.string()) + " " + flags + " --json");
  ASSERT_EQ(rc.rc, 0) << rc.out << rc.err;
  auto ds = formats::Dataset::open(out);
  ASSERT_TRUE(ds.ok()) << ds.status().message;
  ASSERT_EQ((*ds)->episodes().size(), 2u);
  for (int64_t e = 0; e < 2; ++e) {
    // Depth through a float32 z-buffer keeps ~micrometres here; misses come back at the far
    // plane (100 m), as MuJoCo's depth buffer has them.
    const int64_t n = (*ds)->episodes()[size_t(e)].num_steps;
    const Rollout r = replay("place_on_pad", 40 + uint64_t(e), int(n));
    auto depth = (*ds)->read_array(e, "depth/front");
    ASSERT_TRUE(depth.ok());
    for (int64_t k = 0; k < n; ++k)
      for (int i = 0; i < kW * kH; ++i) {
        const float truth = r.obs[size_t(k)].cameras[0].depth[size_t(i)];
        const float got = depth->as<float>()[size_t(k * kW * kH + i)];
        if (truth == 0)
          ASSERT_NEAR(got, 100.0, 1e-2);
        else
          ASSERT_NEAR(got, truth, 1e-4 * truth + 2e-5) << "step " << k << " pixel " << i;
      }
    double median = 0;
    EXPECT_GT(point_map_agreement(**ds, e, "place_on_pad", 40 + uint64_t(e), 2e-3, median), 0.99);
    EXPECT_LT(median, 2e-4);
    // Actions and the joint state as the Env has them (state keys from the printed command).
    auto actions = (*ds)->read_array(e, "actions");
    auto state = (*ds)->read_array(e, "state");
    ASSERT_TRUE(actions.ok() && state.ok());
    for (int64_t k = 0; k < n; ++k)
      for (int j = 0; j < 8; ++j) {
        ASSERT_NEAR(actions->as<float>()[size_t(k * 8 + j)], r.actions[size_t(k)][size_t(j)], 1e-6);
        ASSERT_NEAR(state->as<float>()[size_t(k * 8 + j)], r.states[size_t(k)][size_t(j)], 1e-6);
      }
  }
}

TEST_F(SimDump, CommandLine) {
  auto rc = run_pmp(binary_, dir_, "sim tasks --json");
  ASSERT_EQ(rc.rc, 0) << rc.err;
  const auto list = nlohmann::json::parse(rc.out);
  ASSERT_EQ(list.size(), tasks().size());
  EXPECT_EQ(list[0]["name"], tasks()[0].name);
  EXPECT_TRUE(list[0].contains("category"));

  const fs::path png = dir_ / "scene.png";
  rc = run_pmp(binary_, dir_,
               "sim render --task open_drawer --seed 2 --size 32x24 --out " + quote(png.string()));
  ASSERT_EQ(rc.rc, 0) << rc.err;
  const std::string bytes = read_all(png);
  ASSERT_GT(bytes.size(), 24u);
  EXPECT_EQ(bytes.substr(1, 3), "PNG");
  // IHDR width: 3 cameras side by side, each scaled to >= 256 px tall.
  const auto be32 = [&](size_t at) {
    return (uint32_t(uint8_t(bytes[at])) << 24) | (uint32_t(uint8_t(bytes[at + 1])) << 16) |
           (uint32_t(uint8_t(bytes[at + 2])) << 8) | uint32_t(uint8_t(bytes[at + 3]));
  };
  EXPECT_EQ(be32(16), 3u * 32u * 11u);
  EXPECT_EQ(be32(20), 2u * 24u * 11u);

  rc = run_pmp(binary_, dir_,
               "sim demos --task press_button --episodes 1 --size 16x16 --json --out " +
                   quote((dir_ / "raw").string()));
  ASSERT_EQ(rc.rc, 0) << rc.err;
  const auto summary = nlohmann::json::parse(rc.out);
  EXPECT_EQ(summary["successful"], 1);
  EXPECT_TRUE(fs::exists(dir_ / "raw" / "press_button_0000" / "leader.csv"));

  rc = run_pmp(binary_, dir_, "sim demos --task nope --out " + quote((dir_ / "x").string()));
  EXPECT_EQ(rc.rc, 2);
  EXPECT_NE(rc.err.find("unknown task"), std::string::npos) << rc.err;
  rc = run_pmp(binary_, dir_,
               "sim render --task pick_color --size 3x3 --out " + quote(png.string()));
  EXPECT_EQ(rc.rc, 2);
}

}  // namespace
}  // namespace pmp::sim
