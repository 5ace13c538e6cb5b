// Synthetic episodes: determinism, geometric consistency of depth / point maps / cameras, and
// writing (with resume) through the dataset writer.
#include "pmp/formats/synthetic.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <array>
#include <cmath>
#include <filesystem>
#include <string>

#include "test_support.hpp"

namespace pmp::formats {
namespace {

namespace fs = std::filesystem;

SyntheticOptions small_options() {
  SyntheticOptions o;
  o.episodes = 3;
  o.steps = 12;
  o.width = 40;
  o.height = 32;
  o.seed = 7;
  return o;
}

using testing::TempDir;

TEST(SyntheticTest, SameOptionsGiveIdenticalEpisodes) {
  const auto o = small_options();
  const auto a = make_synthetic_episode(o, 1);
  const auto b = make_synthetic_episode(o, 1);
  EXPECT_EQ(a.key, b.key);
  EXPECT_EQ(a.metadata, b.metadata);
  EXPECT_EQ(a.cameras, b.cameras);
  EXPECT_EQ(a.language, b.language);
  ASSERT_EQ(a.streams.size(), b.streams.size());
  for (const auto& [name, array] : a.streams) {
    ASSERT_TRUE(b.streams.count(name)) << name;
    EXPECT_EQ(array.shape, b.streams.at(name).shape) << name;
    EXPECT_TRUE(array.bytes == b.streams.at(name).bytes) << name;
  }
}

TEST(SyntheticTest, DifferentSeedsAndEpisodesGiveDifferentData) {
  auto o = small_options();
  const auto a = make_synthetic_episode(o, 0);
  o.seed = 8;
  const auto b = make_synthetic_episode(o, 0);
  EXPECT_NE(a.key, b.key);
  EXPECT_FALSE(a.streams.at("rgb/static").bytes == b.streams.at("rgb/static").bytes);
  EXPECT_FALSE(a.streams.at("depth/static").bytes == b.streams.at("depth/static").bytes);
  EXPECT_FALSE(a.streams.at("actions").bytes == b.streams.at("actions").bytes);
  const auto c = make_synthetic_episode(o, 3);  // same step count as episode 0
  EXPECT_FALSE(b.streams.at("depth/static").bytes == c.streams.at("depth/static").bytes);
}

TEST(SyntheticTest, EpisodesFollowTheDocumentedShapesAndConventions) {
  const auto o = small_options();
  const auto specs = synthetic_stream_specs(o);
  for (int i = 0; i < 3; ++i) {
    const auto ep = make_synthetic_episode(o, i);
    const int64_t steps = o.steps + i % 3;
    EXPECT_EQ(ep.key, "synthetic-7-" + std::to_string(i));
    ASSERT_EQ(ep.streams.size(), specs.size());
    for (const auto& spec : specs) {
      ASSERT_TRUE(ep.streams.count(spec.name)) << spec.name;
      const Array& a = ep.streams.at(spec.name);
      EXPECT_EQ(a.dtype, spec.dtype) << spec.name;
      std::vector<int64_t> shape{steps};
      shape.insert(shape.end(), spec.shape.begin(), spec.shape.end());
      EXPECT_EQ(a.shape, shape) << spec.name;
      EXPECT_EQ(a.bytes.size(), size_t(steps * spec.step_bytes())) << spec.name;
      EXPECT_EQ(validate_stream_spec(spec), "") << spec.name;
    }
    const auto& k = ep.cameras.at("static");
    EXPECT_NEAR(k.fy, 0.5 * o.height / std::tan(M_PI / 6), 1e-9);
    EXPECT_EQ(k.fx, k.fy);
    EXPECT_EQ(k.cx, o.width / 2.0);
    EXPECT_EQ(k.cy, o.height / 2.0);
    EXPECT_EQ(k.convention, "opencv");
    EXPECT_EQ(k.distortion_model, "none");
    ASSERT_EQ(ep.language.size(), 2u);
    EXPECT_EQ(ep.language[0].start, 0);
    EXPECT_EQ(ep.language[0].end, steps / 2);
    EXPECT_EQ(ep.language[1].start, steps / 2);
    EXPECT_EQ(ep.language[1].end, steps);
    EXPECT_EQ(ep.language[0].embedding.size(), 16u);
    EXPECT_EQ(ep.metadata["source"], "synthetic");
    EXPECT_EQ(ep.metadata["seed"], 7);
    const auto ts = ep.streams.at("timestamp").as<int64_t>();
    EXPECT_EQ(ts[0], 1'700'000'000'000'000'000 + i * 100'000'000'000);
    EXPECT_EQ(ts[1] - ts[0], 100'000'000);
    // The state is the action of the step before.
    const auto actions = ep.streams.at("actions").as<float>();
    const auto state = ep.streams.at("state").as<float>();
    for (int j = 0; j < 8; ++j) EXPECT_EQ(state[8 + j], actions[j]);
  }
}

TEST(SyntheticTest, GripperCameraMovesAndStaticCameraDoesNot) {
  const auto ep = make_synthetic_episode(small_options(), 0);
  const auto fixed = ep.streams.at("extrinsics/static").as<double>();
  const auto wrist = ep.streams.at("extrinsics/gripper").as<double>();
  bool wrist_moved = false;
  for (int i = 0; i < 16; ++i) {
    EXPECT_EQ(fixed[16 + i], fixed[i]);
    if (wrist[16 + i] != wrist[i]) wrist_moved = true;
  }
  EXPECT_TRUE(wrist_moved);
  // Rotation part is orthonormal; bottom row is 0 0 0 1.
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) {
      double d = 0;
      for (int k = 0; k < 3; ++k) d += fixed[k * 4 + r] * fixed[k * 4 + c];
      EXPECT_NEAR(d, r == c ? 1.0 : 0.0, 1e-12);
    }
  }
  EXPECT_EQ(fixed[12], 0.0);
  EXPECT_EQ(fixed[15], 1.0);
}

TEST(SyntheticTest, PointMapProjectsBackOntoItsPixelWithTheStoredDepth) {
  auto o = small_options();
  o.cameras = {"static", "gripper", "side"};
  const auto ep = make_synthetic_episode(o, 2);
  for (const auto& cam : o.cameras) {
    const auto& k = ep.cameras.at(cam);
    const auto depth = ep.streams.at("depth/" + cam).as<float>();
    const auto points = ep.streams.at("pointmap/" + cam).as<float>();
    const auto valid = ep.streams.at("pointmap_valid/" + cam).as<uint8_t>();
    const auto extrinsics = ep.streams.at("extrinsics/" + cam).as<double>();
    const int64_t steps = ep.streams.at("depth/" + cam).shape[0];
    int64_t checked = 0;
    for (int64_t t = 0; t < steps; t += 5) {
      const double* m = extrinsics.data() + t * 16;
      for (int v = 0; v < k.height; v += 3) {
        for (int u = 0; u < k.width; u += 3) {
          const size_t px = size_t(t * k.height * k.width + v * k.width + u);
          if (!valid[px]) {
            EXPECT_EQ(depth[px], 0.0f);
            EXPECT_EQ(points[3 * px], 0.0f);
            continue;
          }
          ASSERT_GT(depth[px], 0.0f);
          ASSERT_LE(depth[px], 3.0f);
          // p_c = R^T (p_w - t) for a camera-to-world [R | t].
          const double d[3] = {points[3 * px] - m[3], points[3 * px + 1] - m[7],
                               points[3 * px + 2] - m[11]};
          std::array<double, 3> pc{};
          for (int r = 0; r < 3; ++r) pc[r] = m[r] * d[0] + m[4 + r] * d[1] + m[8 + r] * d[2];
          ASSERT_GT(pc[2], 0.0);
          EXPECT_NEAR(k.fx * pc[0] / pc[2] + k.cx, u, 1e-4) << cam << " t=" << t;
          EXPECT_NEAR(k.fy * pc[1] / pc[2] + k.cy, v, 1e-4) << cam << " t=" << t;
          EXPECT_NEAR(pc[2], depth[px], 1e-4) << cam << " t=" << t;
          ++checked;
        }
      }
    }
    EXPECT_GT(checked, 50) << cam;
  }
}

TEST(SyntheticTest, StaticCameraSeesTheTableAndSomeObject) {
  const auto ep = make_synthetic_episode(small_options(), 0);
  const auto valid = ep.streams.at("pointmap_valid/static").as<uint8_t>();
  const auto points = ep.streams.at("pointmap/static").as<float>();
  int64_t on_table = 0, above = 0;
  for (size_t px = 0; px < valid.size(); ++px) {
    if (!valid[px]) continue;
    if (std::abs(points[3 * px + 2]) < 1e-4) ++on_table;
    if (points[3 * px + 2] > 0.01f) ++above;
  }
  EXPECT_GT(on_table, 0);
  EXPECT_GT(above, 0);
}

TEST(SyntheticTest, WrittenDatasetReadsBackExactlyAndResumes) {
  TempDir dir;
  const fs::path path = dir.path() / "ds";
  auto o = small_options();
  o.episodes = 2;
  int calls = 0;
  ASSERT_TRUE(write_synthetic_dataset(path, o, {}, [&](int done, int total) {
                ++calls;
                EXPECT_EQ(total, 2);
                EXPECT_EQ(done, calls);
              }).ok());
  EXPECT_EQ(calls, 2);

  auto opened = Dataset::open(path);
  ASSERT_TRUE(opened.ok()) << opened.status().message;
  const auto& ds = **opened;
  ASSERT_EQ(ds.episodes().size(), 2u);
  for (const auto& spec : synthetic_stream_specs(o)) {
    const StreamSpec* stored = ds.stream(spec.name);
    ASSERT_NE(stored, nullptr) << spec.name;
    EXPECT_EQ(stored->codec, spec.codec) << spec.name;
    EXPECT_EQ(stored->filter, spec.filter) << spec.name;
  }
  for (int i = 0; i < 2; ++i) {
    const auto ep = make_synthetic_episode(o, i);
    const auto& info = ds.episodes()[size_t(i)];
    EXPECT_EQ(info.key, ep.key);
    EXPECT_EQ(info.cameras, ep.cameras);
    EXPECT_EQ(info.language, ep.language);
    EXPECT_EQ(info.metadata, ep.metadata);
    for (const auto& [name, array] : ep.streams) {
      auto read = ds.read_array(i, name);
      ASSERT_TRUE(read.ok()) << name << ": " << read.status().message;
      EXPECT_EQ(read->shape, array.shape) << name;
      EXPECT_TRUE(read->bytes == array.bytes) << name;
    }
  }
  EXPECT_EQ(ds.verify([](const std::string& p) { ADD_FAILURE() << p; }), 0);

  // The same run again adds nothing, not even a new version.
  const auto versions = list_versions(path);
  ASSERT_TRUE(write_synthetic_dataset(path, o).ok());
  EXPECT_EQ(list_versions(path), versions);
  auto again = Dataset::open(path);
  ASSERT_TRUE(again.ok());
  EXPECT_EQ((*again)->episodes().size(), 2u);

  // More episodes: only the missing ones are written, after the existing ones.
  o.episodes = 4;
  ASSERT_TRUE(write_synthetic_dataset(path, o).ok());
  auto more = Dataset::open(path);
  ASSERT_TRUE(more.ok());
  ASSERT_EQ((*more)->episodes().size(), 4u);
  for (int i = 0; i < 4; ++i)
    EXPECT_EQ((*more)->episodes()[size_t(i)].key, make_synthetic_episode(o, i).key);
  // Existing episodes keep their blocks where they were.
  for (const auto& [name, blocks] : ds.episodes()[0].blocks) {
    const auto& now = (*more)->episodes()[0].blocks.at(name);
    ASSERT_EQ(now.size(), blocks.size()) << name;
    for (size_t b = 0; b < blocks.size(); ++b) {
      EXPECT_EQ(now[b].file, blocks[b].file) << name;
      EXPECT_EQ(now[b].offset, blocks[b].offset) << name;
      EXPECT_EQ(now[b].crc32c, blocks[b].crc32c) << name;
    }
  }
  const auto ep3 = make_synthetic_episode(o, 3);
  auto depth = (*more)->read_array(3, "depth/gripper");
  ASSERT_TRUE(depth.ok());
  EXPECT_TRUE(depth->bytes == ep3.streams.at("depth/gripper").bytes);
}

TEST(SyntheticTest, WithoutPointMapsNoPointMapStreamsAreWritten) {
  TempDir dir;
  auto o = small_options();
  o.episodes = 1;
  o.pointmaps = false;
  o.cameras = {"static"};
  ASSERT_TRUE(write_synthetic_dataset(dir.path() / "ds", o).ok());
  auto ds = Dataset::open(dir.path() / "ds");
  ASSERT_TRUE(ds.ok());
  EXPECT_EQ((*ds)->stream("pointmap/static"), nullptr);
  EXPECT_NE((*ds)->stream("depth/static"), nullptr);
}

TEST(SyntheticTest, InvalidOptionsAreRejectedWithAReason) {
  TempDir dir;
  auto o = small_options();
  o.cameras = {"static", "static"};
  const Status s = write_synthetic_dataset(dir.path() / "ds", o);
  EXPECT_EQ(s.code, StatusCode::kInvalidArgument);
  EXPECT_NE(s.message.find("twice"), std::string::npos) << s.message;
  o.cameras = {"a/b"};
  EXPECT_EQ(write_synthetic_dataset(dir.path() / "ds", o).code, StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace pmp::formats
