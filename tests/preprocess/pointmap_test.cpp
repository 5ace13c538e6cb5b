// Point maps from depth, resizing, intrinsics rescaling, the pointmaps dataset operation, and
// statistics/normalisers.
#include "pmp/preprocess/pointmap.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <set>
#include <string>
#include <vector>

#include "pmp/formats/codec.hpp"
#include "pmp/formats/synthetic.hpp"
#include "pmp/preprocess/normalizers.hpp"
#include "test_support.hpp"

namespace pmp::preprocess {
namespace {

using formats::Array;
using formats::DType;
using formats::Intrinsics;
using pmp::testing::TempDir;

Intrinsics small_camera(const std::string& convention = "opencv") {
  Intrinsics k;
  k.fx = 100;
  k.fy = 50;
  k.cx = 2;
  k.cy = 1;
  k.width = 4;
  k.height = 3;
  k.convention = convention;
  return k;
}

formats::SyntheticOptions synthetic(bool pointmaps) {
  formats::SyntheticOptions o;
  o.episodes = 2;
  o.steps = 6;
  o.width = 32;
  o.height = 24;
  o.pointmaps = pointmaps;
  return o;
}

TEST(Unproject, OpenCvPointsMatchHandComputedOnes) {
  const Intrinsics k = small_camera();
  std::vector<float> depth(12, 2.0f);
  depth[5] = 4.0f;  // u = 1, v = 1
  // Pose: translate by (1, 2, 3).
  const Pose pose = {1, 0, 0, 1, 0, 1, 0, 2, 0, 0, 1, 3, 0, 0, 0, 1};
  std::vector<float> pts(36);
  std::vector<uint8_t> valid(12);
  EXPECT_EQ(unproject_depth(depth.data(), k, pose, {}, pts.data(), valid.data()), 12);
  // u = 0, v = 0, z = 2: x = (0 - 2) * 2 / 100 = -0.04, y = (0 - 1) * 2 / 50 = -0.04.
  EXPECT_NEAR(pts[0], -0.04 + 1, 1e-6);
  EXPECT_NEAR(pts[1], -0.04 + 2, 1e-6);
  EXPECT_NEAR(pts[2], 2 + 3, 1e-6);
  // u = 1, v = 1, z = 4: x = -1 * 4 / 100, y = 0.
  EXPECT_NEAR(pts[15], -0.04 + 1, 1e-6);
  EXPECT_NEAR(pts[16], 0 + 2, 1e-6);
  EXPECT_NEAR(pts[17], 4 + 3, 1e-6);
}

TEST(Unproject, OpenGlConventionFlipsYAndZOfTheCameraPoint) {
  const Intrinsics k = small_camera("opengl");
  std::vector<float> depth(12, 2.0f);
  std::vector<float> pts(36);
  std::vector<uint8_t> valid(12);
  unproject_depth(depth.data(), k, identity_pose(), {}, pts.data(), valid.data());
  // u = 3, v = 2: x = (3 - 2) * 2 / 100 = 0.02, y = -(2 - 1) * 2 / 50 = -0.04, z = -2.
  const size_t i = 3 * (2 * 4 + 3);
  EXPECT_NEAR(pts[i], 0.02, 1e-6);
  EXPECT_NEAR(pts[i + 1], -0.04, 1e-6);
  EXPECT_NEAR(pts[i + 2], -2.0, 1e-6);
  // An OpenGL pose equals the OpenCV pose times diag(1, -1, -1, 1): same world points.
  const Pose gl_pose = {0, 0, 1, 0.5, 1, 0, 0, 0, 0, 1, 0, 1, 0, 0, 0, 1};
  const Pose cv_pose = multiply(gl_pose, {1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1});
  std::vector<float> gl(36), cv(36);
  unproject_depth(depth.data(), k, gl_pose, {}, gl.data(), valid.data());
  unproject_depth(depth.data(), small_camera(), cv_pose, {}, cv.data(), valid.data());
  for (size_t j = 0; j < gl.size(); ++j) EXPECT_NEAR(gl[j], cv[j], 1e-6) << j;
}

TEST(Unproject, EveryPixelOfAnOddWidthRowMatchesADoublePrecisionReferenceOnEverySimdPath) {
  for (int level = 0; level <= 2; ++level) {
    SCOPED_TRACE(level);
    set_unproject_simd_limit(level);
    // 29 columns: the 16-, 8- and 4-wide and scalar loops all run on each row.
    Intrinsics k = small_camera();
    k.width = 29;
    k.height = 5;
    k.cx = 6.2;
    k.cy = 2.1;
    const Pose pose = {0.8, -0.6, 0, 0.3, 0.6, 0.8, 0, -0.2, 0, 0, 1, 0.7, 0, 0, 0, 1};
    const size_t n_px = 29 * 5;
    std::vector<float> depth(n_px);
    for (size_t i = 0; i < depth.size(); ++i)
      depth[i] = (i % 7 == 3) ? 0.0f : 0.5f + 0.003f * float(i);
    depth[20] = NAN;
    UnprojectOptions o;
    o.box = Box3{{-10, -10, -10}, {10, 10, 1.4345f}};
    std::vector<float> pts(n_px * 3);
    std::vector<uint8_t> valid(n_px);
    const int64_t n = unproject_depth(depth.data(), k, pose, o, pts.data(), valid.data());
    int64_t expected_count = 0;
    for (int v = 0; v < 5; ++v)
      for (int u = 0; u < 29; ++u) {
        const size_t i = size_t(v * 29 + u);
        const double z = depth[i];
        const double pc[3] = {(u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z};
        double pw[3];
        for (int r = 0; r < 3; ++r)
          pw[r] = pose[size_t(4 * r)] * pc[0] + pose[size_t(4 * r + 1)] * pc[1] +
                  pose[size_t(4 * r + 2)] * pc[2] + pose[size_t(4 * r + 3)];
        const bool ok = z > 0 && pw[2] <= 1.4345;  // NaN fails z > 0
        expected_count += ok;
        ASSERT_EQ(valid[i], ok ? 1 : 0) << u << "," << v;
        for (int r = 0; r < 3; ++r) ASSERT_NEAR(pts[3 * i + size_t(r)], ok ? pw[r] : 0.0, 1e-5);
      }
    EXPECT_EQ(n, expected_count);
  }
  set_unproject_simd_limit(2);
}

TEST(Unproject, MasksByDepthRangeInvalidValuesAndBox) {
  const Intrinsics k = small_camera();
  std::vector<float> depth = {0.0f, NAN,  INFINITY, -1.0f, 0.4f, 0.5f,
                              1.0f, 2.0f, 2.1f,     1.0f,  1.0f, 1.0f};
  UnprojectOptions o;
  o.min_depth = 0.5f;
  o.max_depth = 2.0f;
  std::vector<float> pts(36, 7.0f);
  std::vector<uint8_t> valid(12, 7);
  EXPECT_EQ(unproject_depth(depth.data(), k, identity_pose(), o, pts.data(), valid.data()), 6);
  const std::vector<uint8_t> expected = {0, 0, 0, 0, 0, 1, 1, 1, 0, 1, 1, 1};
  EXPECT_EQ(valid, expected);
  for (size_t i = 0; i < 12; ++i)
    if (!valid[i]) {
      EXPECT_EQ(pts[3 * i] + pts[3 * i + 1] + pts[3 * i + 2], 0.0f) << i;
    }
  // A box in the output frame: only x >= 0 (u >= 2) survives.
  o.box = Box3{{0.0f, -10, -10}, {10, 10, 10}};
  unproject_depth(depth.data(), k, identity_pose(), o, pts.data(), valid.data());
  const std::vector<uint8_t> boxed = {0, 0, 0, 0, 0, 0, 1, 1, 0, 0, 1, 1};
  EXPECT_EQ(valid, boxed);
}

TEST(Unproject, Uint16DepthUsesTheScaleAndFloat16OutputMatchesFloat32) {
  const Intrinsics k = small_camera();
  std::vector<uint16_t> mm(12, 1500);
  std::vector<float> metres(12, 1.5f);
  UnprojectOptions o;
  o.depth_scale = 0.001f;
  std::vector<float> a(36), b(36);
  std::vector<uint16_t> half(36);
  std::vector<uint8_t> valid(12);
  const Pose pose = {0, -1, 0, 0.3, 1, 0, 0, -0.2, 0, 0, 1, 0.7, 0, 0, 0, 1};
  unproject_depth(mm.data(), k, pose, o, a.data(), valid.data());
  unproject_depth(metres.data(), k, pose, {}, b.data(), valid.data());
  unproject_depth(metres.data(), k, pose, {}, half.data(), valid.data(), PointDType::kFloat16);
  for (size_t i = 0; i < 36; ++i) {
    EXPECT_NEAR(a[i], b[i], 1e-6);
    EXPECT_EQ(half[i], formats::float_to_half(b[i]));
  }
}

TEST(Unproject, MovingWristCameraMatchesTheGeneratorsPointMaps) {
  TempDir dir;
  ASSERT_TRUE(formats::write_synthetic_dataset(dir / "ds", synthetic(true)).ok());
  auto ds = formats::Dataset::open(dir / "ds");
  ASSERT_TRUE(ds.ok());
  const auto& e = (*ds)->episodes()[1];
  const Intrinsics k = e.cameras.at("gripper");
  auto depth = (*ds)->read_array(1, "depth/gripper");
  auto extr = (*ds)->read_array(1, "extrinsics/gripper");
  auto expected = (*ds)->read_array(1, "pointmap/gripper");
  auto expected_valid = (*ds)->read_array(1, "pointmap_valid/gripper");
  ASSERT_TRUE(depth.ok() && extr.ok() && expected.ok() && expected_valid.ok());
  const size_t frame = size_t(k.width) * size_t(k.height);
  std::vector<float> pts(frame * 3);
  std::vector<uint8_t> valid(frame);
  std::set<double> first_elements;  // the pose really changes per step
  for (int64_t t = 0; t < e.num_steps; ++t) {
    Pose pose;
    std::copy_n(extr->as<double>().data() + 16 * t, 16, pose.begin());
    first_elements.insert(pose[3]);
    unproject_depth(depth->as<float>().data() + size_t(t) * frame, k, pose, {}, pts.data(),
                    valid.data());
    const float* ref = expected->as<float>().data() + size_t(t) * frame * 3;
    const uint8_t* ref_valid = expected_valid->bytes.data() + size_t(t) * frame;
    for (size_t i = 0; i < frame; ++i) ASSERT_EQ(valid[i], ref_valid[i]) << t << " " << i;
    for (size_t i = 0; i < 3 * frame; ++i) ASSERT_NEAR(pts[i], ref[i], 1e-4) << t << " " << i;
  }
  EXPECT_GT(first_elements.size(), 1u);
}

TEST(Resize, NearestNeighbourIntroducesNoNewDepthValues) {
  Array depth;
  depth.dtype = DType::kFloat32;
  depth.shape = {2, 7, 9};
  depth.bytes.resize(2 * 7 * 9 * 4);
  auto d = depth.as_mutable<float>();
  for (size_t i = 0; i < d.size(); ++i) d[i] = (i % 5 == 0) ? 0.0f : 1.0f + float(i) * 0.25f;
  const std::set<float> before(d.begin(), d.end());
  for (auto [w, h] : {std::pair{4, 3}, std::pair{20, 15}, std::pair{9, 7}}) {
    const Array r = resize_nearest(depth, w, h);
    ASSERT_EQ(r.shape, (std::vector<int64_t>{2, h, w}));
    for (float v : r.as<float>()) EXPECT_TRUE(before.count(v)) << v;
  }
  // Same size is the identity.
  EXPECT_EQ(resize_nearest(depth, 9, 7).bytes, depth.bytes);
}

TEST(Resize, AreaInterpolatedRgbAveragesBlocks) {
  Array rgb;
  rgb.dtype = DType::kUInt8;
  rgb.shape = {1, 2, 2, 3};
  rgb.bytes = {0, 0, 0, 100, 100, 100, 200, 200, 200, 100, 100, 100};
  const Array r = resize_rgb_area(rgb, 1, 1);
  ASSERT_EQ(r.shape, (std::vector<int64_t>{1, 1, 1, 3}));
  EXPECT_EQ(r.bytes[0], 100);
}

TEST(Intrinsics, RescalingKeepsAPointAtTheSameRelativeImageLocation) {
  Intrinsics k = small_camera();
  k.width = 640;
  k.height = 480;
  k.fx = 600;
  k.fy = 610;
  k.cx = 319.5;
  k.cy = 241;
  const Intrinsics s = rescale_intrinsics(k, 128, 96);
  EXPECT_EQ(s.width, 128);
  EXPECT_EQ(s.height, 96);
  EXPECT_DOUBLE_EQ(s.fx, 120);
  EXPECT_DOUBLE_EQ(s.cx, 63.5);  // the centre stays the centre
  const double x = 0.13, y = -0.07, z = 1.3;
  const double u = k.fx * x / z + k.cx, v = k.fy * y / z + k.cy;
  const double u2 = s.fx * x / z + s.cx, v2 = s.fy * y / z + s.cy;
  // Relative location, measured from the image's left/top edge at -0.5.
  EXPECT_NEAR((u + 0.5) / k.width, (u2 + 0.5) / s.width, 1e-12);
  EXPECT_NEAR((v + 0.5) / k.height, (v2 + 0.5) / s.height, 1e-12);
}

TEST(PointmapJob, AddsStreamsAsANewVersionKeepsSourcesAndReRunAddsNothing) {
  TempDir dir;
  const auto ds_path = dir / "ds";
  ASSERT_TRUE(formats::write_synthetic_dataset(ds_path, synthetic(false)).ok());
  ASSERT_TRUE(formats::write_synthetic_dataset(dir / "ref", synthetic(true)).ok());
  const int64_t before = formats::list_versions(ds_path).back();
  auto src = formats::Dataset::open(ds_path);
  ASSERT_TRUE(src.ok());
  PointmapJobOptions o;
  auto r = compute_pointmaps(ds_path, o);
  ASSERT_TRUE(r.ok()) << r.status().message;
  EXPECT_EQ(r->episodes_written, 2);
  EXPECT_GT(r->version_after, before);
  auto ds = formats::Dataset::open(ds_path);
  auto ref = formats::Dataset::open(dir / "ref");
  ASSERT_TRUE(ds.ok() && ref.ok());
  for (const auto& cam : {"static", "gripper"}) {
    const std::string c = cam;
    ASSERT_NE((*ds)->stream("pointmap/" + c), nullptr);
    EXPECT_EQ((*ds)->stream("pointmap/" + c)->attrs["frame"], "world");
    EXPECT_EQ((*ds)->stream("pointmap/" + c)->attrs["source"], "depth/" + c);
    for (int64_t e = 0; e < 2; ++e) {
      auto got = (*ds)->read_array(e, "pointmap/" + c);
      auto want = (*ref)->read_array(e, "pointmap/" + c);
      ASSERT_TRUE(got.ok() && want.ok());
      auto g = got->as<float>(), w = want->as<float>();
      ASSERT_EQ(g.size(), w.size());
      for (size_t i = 0; i < g.size(); ++i) ASSERT_NEAR(g[i], w[i], 1e-4) << i;
      // Source streams are untouched.
      EXPECT_EQ((*ds)->read_array(e, "depth/" + c)->bytes,
                (*src)->read_array(e, "depth/" + c)->bytes);
    }
  }
  auto again = compute_pointmaps(ds_path, o);
  ASSERT_TRUE(again.ok()) << again.status().message;
  EXPECT_EQ(again->episodes_written, 0);
  EXPECT_EQ(formats::list_versions(ds_path).back(), r->version_after);
}

TEST(PointmapJob, ResizedOutputsGoToANewAlignedCamera) {
  TempDir dir;
  const auto ds_path = dir / "ds";
  ASSERT_TRUE(formats::write_synthetic_dataset(ds_path, synthetic(false)).ok());
  PointmapJobOptions o;
  o.cameras = {"gripper"};
  o.size = std::make_pair(16, 12);
  o.dtype = PointDType::kFloat16;
  auto r = compute_pointmaps(ds_path, o);
  ASSERT_TRUE(r.ok()) << r.status().message;
  auto ds = formats::Dataset::open(ds_path);
  ASSERT_TRUE(ds.ok());
  for (const char* s : {"pointmap/gripper_16x12", "pointmap_valid/gripper_16x12",
                        "depth/gripper_16x12", "rgb/gripper_16x12", "extrinsics/gripper_16x12"})
    ASSERT_NE((*ds)->stream(s), nullptr) << s;
  EXPECT_EQ((*ds)->stream("pointmap/gripper_16x12")->dtype, DType::kFloat16);
  EXPECT_EQ((*ds)->stream("pointmap/gripper"), nullptr) << "only the resized camera is written";
  EXPECT_EQ((*ds)->episodes()[0].cameras.at("gripper_16x12"),
            rescale_intrinsics((*ds)->episodes()[0].cameras.at("gripper"), 16, 12));
}

TEST(PointmapJob, BadInputGivesAClearErrorAndLeavesTheVersionUnchanged) {
  TempDir dir;
  const auto ds_path = dir / "ds";
  auto opts = synthetic(false);
  ASSERT_TRUE(formats::write_synthetic_dataset(ds_path, opts).ok());
  {
    // A camera with depth but no intrinsics, in the second episode only, and a depth stream of
    // the wrong shape for its intrinsics.
    auto w = formats::DatasetWriter::open(ds_path);
    ASSERT_TRUE(w.ok());
    formats::StreamSpec d;
    d.name = "depth/extra";
    d.shape = {5, 5};
    ASSERT_TRUE((*w)->declare_stream(d).ok());
    formats::StreamSpec x;
    x.name = "extrinsics/extra";
    x.dtype = DType::kFloat64;
    x.shape = {4, 4};
    ASSERT_TRUE((*w)->declare_stream(x).ok());
    for (int64_t e = 0; e < 2; ++e) {
      const int64_t steps = (*w)->manifest().episodes[size_t(e)].num_steps;
      auto ep = (*w)->extend_episode(e, {"depth/extra", "extrinsics/extra"});
      ASSERT_TRUE(ep.ok());
      std::vector<float> depth(size_t(steps) * 25, 1.0f);
      std::vector<double> pose;
      for (int64_t t = 0; t < steps; ++t)
        for (double v : identity_pose()) pose.push_back(v);
      Intrinsics k = small_camera();
      k.width = e == 0 ? 5 : 6;  // episode 1: 6 wide, depth 5 wide
      k.height = 5;
      (*ep)->set_camera("extra", k);
      ASSERT_TRUE((*ep)->append<float>("depth/extra", depth).ok());
      ASSERT_TRUE((*ep)->append<double>("extrinsics/extra", pose).ok());
      ASSERT_TRUE((*ep)->finish().ok());
    }
    ASSERT_TRUE((*w)->close().ok());
  }
  const int64_t before = formats::list_versions(ds_path).back();
  PointmapJobOptions o;
  auto r = compute_pointmaps(ds_path, o);
  ASSERT_FALSE(r.ok());
  const std::string& m = r.status().message;
  EXPECT_NE(m.find("dataset " + ds_path.string()), std::string::npos) << m;
  EXPECT_NE(m.find("episode 1"), std::string::npos) << m;
  EXPECT_NE(m.find("camera 'extra'"), std::string::npos) << m;
  EXPECT_NE(m.find("depth/extra"), std::string::npos) << m;
  EXPECT_EQ(formats::list_versions(ds_path).back(), before);
  // A camera with no intrinsics at all.
  o.cameras = {"nosuch"};
  r = compute_pointmaps(ds_path, o);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message.find("nosuch"), std::string::npos);
  EXPECT_EQ(formats::list_versions(ds_path).back(), before);
  // The good cameras alone work.
  o.cameras = {"static"};
  EXPECT_TRUE(compute_pointmaps(ds_path, o).ok());
}

TEST(PointmapJob, CameraWithoutIntrinsicsIsRefusedBeforeWriting) {
  TempDir dir;
  const auto ds_path = dir / "ds";
  ASSERT_TRUE(formats::write_synthetic_dataset(ds_path, synthetic(false)).ok());
  {
    auto w = formats::DatasetWriter::open(ds_path);
    ASSERT_TRUE(w.ok());
    formats::StreamSpec d;
    d.name = "depth/bare";
    d.shape = {3, 4};
    ASSERT_TRUE((*w)->declare_stream(d).ok());
    for (int64_t e = 0; e < 2; ++e) {
      const int64_t steps = (*w)->manifest().episodes[size_t(e)].num_steps;
      auto ep = (*w)->extend_episode(e, {"depth/bare"});
      ASSERT_TRUE(ep.ok());
      std::vector<float> depth(size_t(steps) * 12, 1.0f);
      ASSERT_TRUE((*ep)->append<float>("depth/bare", depth).ok());
      ASSERT_TRUE((*ep)->finish().ok());
    }
    ASSERT_TRUE((*w)->close().ok());
  }
  const int64_t before = formats::list_versions(ds_path).back();
  PointmapJobOptions o;
  o.frame = "camera";
  auto r = compute_pointmaps(ds_path, o);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message.find("camera 'bare': no intrinsics"), std::string::npos)
      << r.status().message;
  EXPECT_EQ(formats::list_versions(ds_path).back(), before);
}

// --- Statistics and normalisers ---------------------------------------------------------------

TEST(Normalizers, StatisticsMatchADirectTwoPassComputation) {
  TempDir dir;
  ASSERT_TRUE(formats::write_synthetic_dataset(dir / "ds", synthetic(true)).ok());
  auto ds = formats::Dataset::open(dir / "ds");
  ASSERT_TRUE(ds.ok());
  auto n = compute_normalizers(**ds, default_stat_streams(**ds));
  ASSERT_TRUE(n.ok()) << n.status().message;
  ASSERT_TRUE(n->streams.count("actions") && n->streams.count("state"));
  ASSERT_TRUE(n->streams.count("pointmap/static"));
  // Direct computation for actions.
  std::vector<std::vector<double>> values(8);
  for (const auto& e : (*ds)->episodes()) {
    auto a = (*ds)->read_array(e.index, "actions");
    ASSERT_TRUE(a.ok());
    auto f = a->as<float>();
    for (size_t i = 0; i < f.size(); ++i) values[i % 8].push_back(f[i]);
  }
  const auto& act = n->streams.at("actions");
  ASSERT_EQ(act.dims.size(), 8u);
  for (size_t c = 0; c < 8; ++c) {
    auto& v = values[c];
    double mean = 0;
    for (double x : v) mean += x;
    mean /= double(v.size());
    double m2 = 0;
    for (double x : v) m2 += (x - mean) * (x - mean);
    const auto& s = act.dims[c];
    EXPECT_EQ(s.count, v.size());
    EXPECT_NEAR(s.mean, mean, 1e-12 + 1e-12 * std::abs(mean));
    EXPECT_NEAR(s.std, std::sqrt(m2 / double(v.size())), 1e-10);
    std::sort(v.begin(), v.end());
    EXPECT_EQ(s.min, v.front());
    EXPECT_EQ(s.max, v.back());
    // Quantiles: the lower-rank sample value, within the sketch's relative accuracy.
    for (auto [q, got] : {std::pair{0.01, s.q01}, std::pair{0.99, s.q99}}) {
      const double want = v[size_t(std::floor(q * double(v.size() - 1)))];
      EXPECT_NEAR(got, want, formats::QuantileSketch::kRelativeAccuracy * std::abs(want) + 1e-9)
          << c << " q" << q;
    }
  }
  // Point-map coordinates: only valid pixels count.
  uint64_t valid = 0;
  double sum_z = 0;
  for (const auto& e : (*ds)->episodes()) {
    auto p = (*ds)->read_array(e.index, "pointmap/static");
    auto m = (*ds)->read_array(e.index, "pointmap_valid/static");
    for (size_t i = 0; i < m->bytes.size(); ++i)
      if (m->bytes[i]) {
        ++valid;
        sum_z += p->as<float>()[3 * i + 2];
      }
  }
  const auto& pm = n->streams.at("pointmap/static");
  EXPECT_EQ(pm.dims[2].count, valid);
  EXPECT_NEAR(pm.dims[2].mean, sum_z / double(valid), 1e-9);
}

TEST(Normalizers, ApplyThenInvertIsTheIdentityAndJsonRoundTrips) {
  TempDir dir;
  ASSERT_TRUE(formats::write_synthetic_dataset(dir / "ds", synthetic(false)).ok());
  auto ds = formats::Dataset::open(dir / "ds");
  ASSERT_TRUE(ds.ok());
  auto n = compute_normalizers(**ds, {"actions"});
  ASSERT_TRUE(n.ok()) << n.status().message;
  auto a = (*ds)->read_array(0, "actions");
  ASSERT_TRUE(a.ok());
  const auto& sn = n->streams.at("actions");
  const std::vector<float> original(a->as<float>().begin(), a->as<float>().end());
  for (auto kind : {NormKind::kMinMax, NormKind::kMeanStd}) {
    std::vector<float> v = original;
    apply_normalizer(sn, kind, v);
    if (kind == NormKind::kMinMax)
      for (float x : v) {
        EXPECT_GE(x, -1.0f - 1e-5f);
        EXPECT_LE(x, 1.0f + 1e-5f);
      }
    invert_normalizer(sn, kind, v);
    for (size_t i = 0; i < v.size(); ++i)
      EXPECT_NEAR(v[i], original[i], 1e-5 * (1 + std::abs(original[i])));
  }
  auto back = normalizers_from_json(to_json(*n));
  ASSERT_TRUE(back.ok()) << back.status().message;
  EXPECT_EQ(to_json(*back), to_json(*n));
  // Stored in the attrs as a new version, other attrs kept.
  const auto attrs_before = (*ds)->manifest().attrs;
  auto v = store_normalizers(dir / "ds", *n);
  ASSERT_TRUE(v.ok()) << v.status().message;
  EXPECT_EQ(*v, (*ds)->version() + 1);
  auto after = formats::Dataset::open(dir / "ds");
  ASSERT_TRUE(after.ok());
  EXPECT_EQ((*after)->manifest().attrs["normalizers"], to_json(*n));
  for (const auto& [key, value] : attrs_before.items())
    EXPECT_EQ((*after)->manifest().attrs[key], value) << key;
}

}  // namespace
}  // namespace pmp::preprocess
