#include "pmp/preprocess/fill_depth.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include "pmp/formats/dataset.hpp"
#include "pmp/formats/synthetic.hpp"
#include "test_support.hpp"

namespace pmp::preprocess {
namespace {

using formats::Array;
using formats::DType;
using formats::StreamSpec;
using pmp::testing::TempDir;

/// Frame `t` of camera "static" of a synthetic episode: (depth, rgb).
std::pair<std::vector<float>, std::vector<uint8_t>> synthetic_frame(int height, int width,
                                                                    int t = 0) {
  formats::SyntheticOptions options;
  options.width = width;
  options.height = height;
  options.steps = t + 1;
  options.cameras = {"static"};
  options.pointmaps = false;
  const auto ep = formats::make_synthetic_episode(options, 0);
  const size_t frame = static_cast<size_t>(height) * static_cast<size_t>(width);
  const auto depth = ep.streams.at("depth/static").as<float>();
  const auto& rgb = ep.streams.at("rgb/static").bytes;
  const size_t at = static_cast<size_t>(t) * frame;
  return {std::vector<float>(depth.begin() + long(at), depth.begin() + long(at + frame)),
          std::vector<uint8_t>(rgb.begin() + long(3 * at), rgb.begin() + long(3 * (at + frame)))};
}

/// A square hole of side `s` at (y, x), plus a few single pixels.
std::vector<float> with_holes(std::vector<float> depth, int width, int y, int x, int s) {
  for (int v = y; v < y + s; ++v)
    for (int u = x; u < x + s; ++u) depth[size_t(v * width + u)] = 0.0f;
  depth[3] = 0.0f;
  depth[size_t(width * 2 + 7)] = 0.0f;
  return depth;
}

TEST(FillDepth, BeatsNearestNeighbourOnASyntheticSceneWithHoles) {
  const int h = 120, w = 160;
  auto [truth, rgb] = synthetic_frame(h, w, 2);
  std::vector<float> holed = truth;
  const auto mask = punch_depth_holes(holed, h, w, 0.05, 7);
  size_t punched = 0;
  for (auto m : mask) punched += m;
  ASSERT_GT(punched, size_t(h * w) / 50);

  const auto guided = fill_depth(holed, h, w, rgb);
  ASSERT_TRUE(guided.ok()) << guided.status().message;
  const auto plain = fill_depth(holed, h, w, {}, {.use_guide = false});
  ASSERT_TRUE(plain.ok()) << plain.status().message;
  const auto nearest = fill_depth_nearest(holed, h, w);
  ASSERT_TRUE(nearest.ok()) << nearest.status().message;

  const double rmse_guided = masked_rmse(guided->depth, truth, mask);
  const double rmse_plain = masked_rmse(plain->depth, truth, mask);
  const double rmse_nearest = masked_rmse(nearest->depth, truth, mask);
  EXPECT_LT(rmse_guided, rmse_nearest);
  EXPECT_LT(rmse_plain, rmse_nearest);
  EXPECT_GE(guided->filled, int64_t(punched));
}

TEST(FillDepth, LeavesValidPixelsExactlyUnchanged) {
  const int h = 48, w = 64;
  auto [truth, rgb] = synthetic_frame(h, w);
  std::vector<float> holed = with_holes(truth, w, 10, 20, 6);
  const auto out = fill_depth(holed, h, w, rgb);
  ASSERT_TRUE(out.ok()) << out.status().message;
  for (size_t p = 0; p < holed.size(); ++p)
    if (holed[p] > 0) {
      ASSERT_EQ(std::memcmp(&out->depth[p], &holed[p], sizeof(float)), 0) << p;
    }
}

TEST(FillDepth, FillsAConstantImageWithThatConstant) {
  const int h = 30, w = 40;
  std::vector<float> depth = with_holes(std::vector<float>(size_t(h * w), 1.25f), w, 5, 5, 10);
  std::vector<uint8_t> rgb(size_t(h * w * 3));
  for (size_t i = 0; i < rgb.size(); ++i) rgb[i] = uint8_t((i * 37) % 256);  // arbitrary guide
  const auto out = fill_depth(depth, h, w, rgb);
  ASSERT_TRUE(out.ok()) << out.status().message;
  EXPECT_EQ(out->holes, 102);
  EXPECT_EQ(out->filled, 102);
  for (float d : out->depth) EXPECT_NEAR(d, 1.25f, 1e-5f);
}

TEST(FillDepth, FillsALinearRampNearlyExactly) {
  const int h = 20, w = 50;
  std::vector<float> ramp(size_t(h * w));
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) ramp[size_t(y * w + x)] = 0.5f + 0.02f * float(x);
  // A linear function is harmonic on the grid (its discrete Laplacian is 0), so the unweighted
  // fill reproduces it.
  const std::vector<float> holed = with_holes(ramp, w, 4, 10, 12);
  const auto out = fill_depth(holed, h, w);
  ASSERT_TRUE(out.ok()) << out.status().message;
  for (size_t p = 0; p < ramp.size(); ++p) EXPECT_NEAR(out->depth[p], ramp[p], 1e-4f) << p;
}

TEST(FillDepth, KeepsAnImageWithoutValidPixelsAtZero) {
  const int h = 16, w = 16;
  std::vector<float> depth(size_t(h * w), 0.0f);
  depth[5] = std::numeric_limits<float>::quiet_NaN();
  const auto out = fill_depth(depth, h, w);
  ASSERT_TRUE(out.ok()) << out.status().message;
  EXPECT_EQ(out->holes, h * w);
  EXPECT_EQ(out->filled, 0);
  for (float d : out->depth) EXPECT_EQ(d, 0.0f);
  const auto nearest = fill_depth_nearest(depth, h, w);
  ASSERT_TRUE(nearest.ok());
  for (float d : nearest->depth) EXPECT_EQ(d, 0.0f);
}

TEST(FillDepth, ReturnsAnImageWithoutHolesAsItIs) {
  const int h = 10, w = 10;
  std::vector<float> depth(size_t(h * w), 2.0f);
  const auto out = fill_depth(depth, h, w);
  ASSERT_TRUE(out.ok());
  EXPECT_EQ(out->holes, 0);
  EXPECT_EQ(out->filled, 0);
  EXPECT_EQ(out->depth, depth);
}

TEST(FillDepth, TreatsNanInfAndOutOfRangeAsHoles) {
  const int h = 8, w = 8;
  std::vector<float> depth(size_t(h * w), 1.0f);
  depth[9] = std::numeric_limits<float>::quiet_NaN();
  depth[10] = std::numeric_limits<float>::infinity();
  depth[11] = -std::numeric_limits<float>::infinity();
  depth[12] = -1.0f;
  depth[20] = 0.05f;  // below min_depth
  depth[30] = 50.0f;  // above max_depth
  depth[40] = 0.0f;
  FillDepthOptions options;
  options.min_depth = 0.1f;
  options.max_depth = 10.0f;
  const auto out = fill_depth(depth, h, w, {}, options);
  ASSERT_TRUE(out.ok()) << out.status().message;
  EXPECT_EQ(out->holes, 7);
  EXPECT_EQ(out->filled, 7);
  for (float d : out->depth) EXPECT_NEAR(d, 1.0f, 1e-6f);
  const auto nearest = fill_depth_nearest(depth, h, w, options);
  ASSERT_TRUE(nearest.ok());
  for (float d : nearest->depth) EXPECT_EQ(d, 1.0f);
}

TEST(FillDepth, RejectsSizesThatDoNotMatch) {
  std::vector<float> depth(12, 1.0f);
  std::vector<uint8_t> rgb(12 * 2);
  EXPECT_FALSE(fill_depth(depth, 3, 5).ok());
  EXPECT_FALSE(fill_depth(depth, 3, 4, rgb).ok());
  EXPECT_FALSE(fill_depth(depth, 3, 4, {}, {.min_depth = 2, .max_depth = 1}).ok());
}

// ---------------------------------------------------------------------------------------------
// The dataset operation (what `pmp preprocess fill-depth` runs).

int64_t latest_version(const std::filesystem::path& path) {
  const auto versions = formats::list_versions(path);
  return versions.empty() ? 0 : versions.back();
}

TEST(FillDepthDataset, AddsFilledDepthAsANewVersionAndResumes) {
  TempDir dir;
  const auto path = dir / "ds";
  formats::SyntheticOptions synth;
  synth.episodes = 2;
  synth.steps = 3;
  synth.width = 40;
  synth.height = 30;
  synth.pointmaps = false;
  ASSERT_TRUE(formats::write_synthetic_dataset(path, synth).ok());
  const int64_t before = latest_version(path);

  FillDepthStreamOptions options;
  options.cameras = {"static"};
  std::vector<StreamSpec> outputs;
  {
    auto ds = formats::Dataset::open(path);
    ASSERT_TRUE(ds.ok());
    auto planned = plan_fill_depth(**ds, options);
    ASSERT_TRUE(planned.ok()) << planned.status().message;
    outputs = *planned;
  }
  ASSERT_EQ(outputs.size(), 1u);
  auto tally = std::make_shared<FillDepthTally>();
  auto written = add_streams(path, outputs, make_fill_depth_function(options, tally));
  ASSERT_TRUE(written.ok()) << written.status().message;
  EXPECT_EQ(*written, 2);
  EXPECT_GT(latest_version(path), before);
  EXPECT_EQ(tally->episodes, 2);
  EXPECT_EQ(tally->pixels, tally->frames * 40 * 30);

  auto ds = formats::Dataset::open(path);
  ASSERT_TRUE(ds.ok());
  const StreamSpec* spec = (*ds)->stream("depth_filled/static");
  ASSERT_NE(spec, nullptr);
  EXPECT_EQ(spec->dtype, DType::kFloat32);
  EXPECT_EQ(spec->shape, (std::vector<int64_t>{30, 40}));
  EXPECT_EQ(spec->attrs.at("source"), "depth/static");
  EXPECT_EQ(spec->attrs.at("method"), "colour-guided laplacian");
  EXPECT_EQ(spec->attrs.at("unit"), "m");
  EXPECT_EQ((*ds)->stream("depth_filled/gripper"), nullptr);
  for (const auto& e : (*ds)->episodes()) {
    auto depth = (*ds)->read_array(e.index, "depth/static");
    auto filled = (*ds)->read_array(e.index, "depth_filled/static");
    ASSERT_TRUE(depth.ok() && filled.ok());
    const auto d = depth->as<float>(), f = filled->as<float>();
    ASSERT_EQ(d.size(), f.size());
    for (size_t i = 0; i < d.size(); ++i) {
      ASSERT_TRUE(std::isfinite(f[i]));
      if (d[i] > 0) {
        ASSERT_EQ(f[i], d[i]);
      }
    }
  }

  // A re-run finds every episode done and writes nothing; the other camera can be added.
  const int64_t after = latest_version(path);
  auto again = fill_depth_dataset(path, {.cameras = {"static"}});
  ASSERT_TRUE(again.ok()) << again.status().message;
  EXPECT_EQ(again->episodes, 0);
  EXPECT_EQ(latest_version(path), after);
  auto rest = fill_depth_dataset(path, {});
  ASSERT_TRUE(rest.ok()) << rest.status().message;
  EXPECT_EQ(rest->cameras, (std::vector<std::string>{"gripper"}));
  EXPECT_EQ(rest->episodes, 2);
}

/// A one-episode dataset with the given depth and rgb declarations for camera "cam".
void write_dataset(const std::filesystem::path& path, const StreamSpec& depth,
                   const StreamSpec& rgb) {
  auto writer = formats::DatasetWriter::open(path);
  ASSERT_TRUE(writer.ok()) << writer.status().message;
  ASSERT_TRUE((*writer)->declare_stream(depth).ok());
  ASSERT_TRUE((*writer)->declare_stream(rgb).ok());
  auto ep = (*writer)->begin_episode("ep0", {depth.name, rgb.name});
  ASSERT_TRUE(ep.ok()) << ep.status().message;
  const std::vector<uint8_t> d(size_t(2 * depth.step_bytes()), 1);
  const std::vector<uint8_t> c(size_t(2 * rgb.step_bytes()), 100);
  ASSERT_TRUE((*ep)->append(depth.name, d.data(), d.size()).ok());
  ASSERT_TRUE((*ep)->append(rgb.name, c.data(), c.size()).ok());
  ASSERT_TRUE((*ep)->finish().ok());
  ASSERT_TRUE((*writer)->close().ok());
}

StreamSpec spec(std::string name, DType dtype, std::vector<int64_t> shape,
                nlohmann::json attrs = nlohmann::json::object()) {
  StreamSpec s;
  s.name = std::move(name);
  s.dtype = dtype;
  s.shape = std::move(shape);
  s.attrs = std::move(attrs);
  return s;
}

TEST(FillDepthDataset, RejectsDepthWhoseShapeDoesNotMatchRgbAndWritesNothing) {
  TempDir dir;
  const auto path = dir / "ds";
  write_dataset(path, spec("depth/cam", DType::kFloat32, {8, 6}),
                spec("rgb/cam", DType::kUInt8, {8, 8, 3}));
  const int64_t before = latest_version(path);
  auto result = fill_depth_dataset(path, {});
  ASSERT_FALSE(result.ok());
  const std::string& message = result.status().message;
  EXPECT_NE(message.find("dataset " + path.string()), std::string::npos) << message;
  EXPECT_NE(message.find("episode 0 ('ep0')"), std::string::npos) << message;
  EXPECT_NE(message.find("camera 'cam'"), std::string::npos) << message;
  EXPECT_NE(message.find("'rgb/cam'"), std::string::npos) << message;
  EXPECT_NE(message.find("[8,6]"), std::string::npos) << message;
  EXPECT_EQ(latest_version(path), before);
  // Without the guide the same depth is fine.
  FillDepthStreamOptions options;
  options.fill.use_guide = false;
  auto unguided = fill_depth_dataset(path, options);
  ASSERT_TRUE(unguided.ok()) << unguided.status().message;
  EXPECT_EQ(unguided->frames, 2);
}

TEST(FillDepthDataset, RejectsUint16DepthWithoutAUsableScaleAndWritesNothing) {
  TempDir dir;
  const auto path = dir / "ds";
  // The writer insists on a depth_scale key; a non-numeric one is the case to catch here.
  write_dataset(path, spec("depth/cam", DType::kUInt16, {4, 5}, {{"depth_scale", "mm"}}),
                spec("rgb/cam", DType::kUInt8, {4, 5, 3}));
  const int64_t before = latest_version(path);
  auto result = fill_depth_dataset(path, {.cameras = {"cam"}});
  ASSERT_FALSE(result.ok());
  const std::string& message = result.status().message;
  EXPECT_NE(message.find("episode 0 ('ep0'), camera 'cam', stream 'depth/cam'"), std::string::npos)
      << message;
  EXPECT_NE(message.find("depth_scale"), std::string::npos) << message;
  EXPECT_EQ(latest_version(path), before);
  EXPECT_EQ(formats::Dataset::open(path).value()->stream("depth_filled/cam"), nullptr);
}

TEST(FillDepthDataset, ConvertsUint16DepthToMetres) {
  TempDir dir;
  const auto path = dir / "ds";
  write_dataset(path, spec("depth/cam", DType::kUInt16, {4, 5}, {{"depth_scale", 0.001}}),
                spec("rgb/cam", DType::kUInt8, {4, 5, 3}));
  auto result = fill_depth_dataset(path, {});
  ASSERT_TRUE(result.ok()) << result.status().message;
  auto ds = formats::Dataset::open(path);
  ASSERT_TRUE(ds.ok());
  auto filled = (*ds)->read_array(0, "depth_filled/cam");
  ASSERT_TRUE(filled.ok());
  for (float f : filled->as<float>()) EXPECT_FLOAT_EQ(f, 257 * 0.001f);  // bytes 0x0101
}

TEST(FillDepthDataset, NamesAnUnknownCamera) {
  TempDir dir;
  const auto path = dir / "ds";
  write_dataset(path, spec("depth/cam", DType::kFloat32, {4, 5}),
                spec("rgb/cam", DType::kUInt8, {4, 5, 3}));
  auto result = fill_depth_dataset(path, {.cameras = {"wrist"}});
  ASSERT_FALSE(result.ok());
  EXPECT_NE(result.status().message.find("camera 'wrist' has no stream 'depth/wrist'"),
            std::string::npos)
      << result.status().message;
}

}  // namespace
}  // namespace pmp::preprocess
