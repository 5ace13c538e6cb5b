// `pmp ingest rosbag2`: bags written by independent writers (tests/ingest/ros2_fixture_support.hpp)
// of a rig with a moving wrist camera and a static scene camera over a table (the plane z = 0),
// leader and follower arms, TF, camera info and instructions; and the errors a bad bag gives.
#include "pmp/ingest/rosbag2.hpp"

#include <gtest/gtest.h>
#include <sqlite3.h>
#include <zstd.h>

#include <cmath>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>

#include "ingest_test_support.hpp"
#include "mcap_reader.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/ingest/pose.hpp"
#include "ros2_fixture_support.hpp"
#include "ros2msg.hpp"

namespace pmp::ingest {
namespace {

namespace fs = std::filesystem;
using formats::Dataset;
using nlohmann::json;
using testing::ros2::Scenario;

constexpr int64_t kT0 = 1'700'000'000'000'000'000;
constexpr int64_t kMs = 1'000'000;
constexpr int64_t kLogDelay = 3 * kMs;  // log time = header stamp + 3 ms
constexpr int kW = 32, kH = 24;
constexpr double kFx = 30, kFy = 30, kCx = 15.5, kCy = 11.5;

double leader_value(int j, int i) { return 0.1 * j + 0.01 * i; }
double follower_value(int j, int i) { return -0.1 * j - 0.02 * i; }

/// End-effector pose in base_link at s seconds after kT0: moving and turning about z.
Pose ee_pose(double s) {
  const double a = 0.5 * s;
  return make_pose(rotation_from_quaternion(std::cos(a / 2), 0, 0, std::sin(a / 2)),
                   {0.3 + 0.1 * s, -0.05 + 0.1 * s, 0.6 - 0.1 * s});
}
/// The wrist camera's optical frame in the end-effector frame: 5 cm below, looking down.
Pose ee_to_wrist() { return make_pose(rotation_from_quaternion(0, 1, 0, 0), {0, 0, -0.05}); }
Pose scene_pose() { return make_pose(rotation_from_quaternion(0, 1, 0, 0), {0.5, 0.2, 1.2}); }

json quat_json(const Pose& p) {
  Rotation r{};
  for (int i = 0; i < 3; ++i)
    for (int k = 0; k < 3; ++k) r[3 * i + k] = p[4 * i + k];
  const auto q = quaternion_from_rotation(r);
  return {{"w", q[0]}, {"x", q[1]}, {"y", q[2]}, {"z", q[3]}};
}
json transform_json(int64_t t, const std::string& parent, const std::string& child, const Pose& p) {
  return {
      {"header", testing::ros2::header(t, parent)},
      {"child_frame_id", child},
      {"transform",
       {{"translation", {{"x", p[3]}, {"y", p[7]}, {"z", p[11]}}}, {"rotation", quat_json(p)}}}};
}

/// Depth (metres along the optical axis) of the plane z = 0 seen by a camera at `pose`.
double plane_depth(const Pose& pose, int u, int v) {
  const double d[3] = {(u - kCx) / kFx, (v - kCy) / kFy, 1};
  double dz = 0;
  for (int k = 0; k < 3; ++k) dz += pose[8 + k] * d[k];
  return -pose[11] / dz;
}

uint8_t colour(int u, int v, int c, int frame) {
  return static_cast<uint8_t>(c == 0 ? u * 7 + frame : c == 1 ? v * 9 : (u + v) * 3 + 2 * frame);
}

json image_msg(int64_t t, const std::string& frame, const std::string& encoding, int channels,
               const std::vector<uint8_t>& data, bool big_endian = false) {
  return {{"header", testing::ros2::header(t, frame)},
          {"height", kH},
          {"width", kW},
          {"encoding", encoding},
          {"is_bigendian", big_endian ? 1 : 0},
          {"step", kW * channels},
          {"data", testing::ros2::bytes_json(data.data(), data.size())}};
}

json camera_info(int64_t t, const std::string& frame) {
  return {{"header", testing::ros2::header(t, frame)},
          {"height", kH},
          {"width", kW},
          {"distortion_model", "plumb_bob"},
          {"d", {0, 0, 0, 0, 0}},
          {"k", {kFx, 0, kCx, 0, kFy, kCy, 0, 0, 1}},
          {"r", {1, 0, 0, 0, 1, 0, 0, 0, 1}},
          {"p", {kFx, 0, kCx, 0, 0, kFy, kCy, 0, 0, 0, 1, 0}},
          {"binning_x", 0},
          {"binning_y", 0},
          {"roi",
           {{"x_offset", 0}, {"y_offset", 0}, {"height", 0}, {"width", 0}, {"do_rectify", false}}}};
}

/// Leader joints j1..j3 and gripper "trigger", follower j1..j3 + "finger", `samples` at 100 Hz.
void add_arms(Scenario& s, int samples, int64_t t0, bool custom) {
  s.channel("/leader/joint_states", "sensor_msgs/msg/JointState");
  s.channel("/leader/gripper", "sensor_msgs/msg/JointState");
  s.channel("/follower/arm_state",
            custom ? "pmp_test_msgs/msg/ArmState" : "sensor_msgs/msg/JointState");
  for (int i = 0; i < samples; ++i) {
    const int64_t t = t0 + i * 10 * kMs;
    std::vector<double> lp, fp;
    for (int j = 0; j < 3; ++j)
      lp.push_back(leader_value(j, i)), fp.push_back(follower_value(j, i));
    s.message("/leader/joint_states", t + kLogDelay,
              {{"header", testing::ros2::header(t, "")},
               {"name", {"j1", "j2", "j3"}},
               {"position", lp},
               {"velocity", json::array()},
               {"effort", json::array()}});
    s.message("/leader/gripper", t + kLogDelay,
              {{"header", testing::ros2::header(t, "")},
               {"name", {"trigger"}},
               {"position", {0.002 * i}},
               {"velocity", json::array()},
               {"effort", json::array()}});
    fp.push_back(0.001 * i);  // the finger joint, mapped as the follower's gripper
    json follower = {{"header", testing::ros2::header(t, "")},
                     {"name", {"j1", "j2", "j3", "finger"}},
                     {"position", fp}};
    if (custom) {
      follower["mode"] = 1;
      follower["label"] = "arm";
      follower["tool_offset"] = {0.0, 0.0, 0.1};
      follower["flags"] = {1, -2};
      follower["extra"] = {{"ok", true}, {"counter", 1234567890123LL + i}, {"pair", {0.5, -0.5}}};
    } else {
      follower["velocity"] = json::array();
      follower["effort"] = json::array();
    }
    s.message("/follower/arm_state", t + kLogDelay, follower);
  }
}

struct RigOptions {
  bool custom_follower = true;  ///< follower as pmp_test_msgs/ArmState (decoded from its schema)
  int64_t start = kT0;
  int frames = 21;             ///< at 20 fps
  int drop_wrist_frame = -1;   ///< a wrist frame the camera never delivered
  bool distort_scene = false;  ///< scene CameraInfo with k1 = 0.1 (images are still pinhole)
  bool ee_pose = false;        ///< also /ee_pose (PoseStamped of ee_link) at 100 Hz
  bool ee_transform = false;   ///< ... as a TransformStamped instead
};

/// The rig: 1 s of leader/follower joints (100 Hz), TF (100 Hz) and two RGB-D cameras (20 fps).
Scenario rig(const RigOptions& o = {}) {
  Scenario s;
  s.channel("/tf", "tf2_msgs/msg/TFMessage");
  s.channel("/tf_static", "tf2_msgs/msg/TFMessage");
  for (const char* cam : {"wrist", "scene"}) {
    s.channel(std::string("/") + cam + "/color", "sensor_msgs/msg/Image");
    s.channel(std::string("/") + cam + "/depth", "sensor_msgs/msg/Image");
    s.channel(std::string("/") + cam + "/camera_info", "sensor_msgs/msg/CameraInfo");
  }
  s.channel("/instruction", "std_msgs/msg/String");
  if (o.ee_pose)
    s.channel("/ee_pose", o.ee_transform ? "geometry_msgs/msg/TransformStamped"
                                         : "geometry_msgs/msg/PoseStamped");
  s.channel("/diagnostics_blob", "acme_msgs/msg/Unknown", false, "std_msgs/msg/String");
  const int64_t t0 = o.start;
  s.message("/tf_static", t0,
            {{"transforms",
              {transform_json(t0, "ee_link", "wrist_optical", ee_to_wrist()),
               transform_json(t0, "base_link", "scene_optical", scene_pose())}}});
  s.message("/instruction", t0 + kMs, {{"data", "pick the cup"}});
  s.message("/instruction", t0 + 500 * kMs + kLogDelay, {{"data", "place the cup"}});
  s.message("/diagnostics_blob", t0 + 2 * kMs, {{"data", "opaque"}});
  const int samples = (o.frames - 1) * 5 + 1;
  add_arms(s, samples, t0, o.custom_follower);
  for (int i = 0; i < samples; ++i) {
    const int64_t t = t0 + i * 10 * kMs;
    if (o.ee_pose && o.ee_transform)
      s.message("/ee_pose", t + kLogDelay,
                transform_json(t, "base_link", "ee_link", ee_pose(double(t - t0) * 1e-9)));
    else if (o.ee_pose)
      s.message("/ee_pose", t + kLogDelay,
                {{"header", testing::ros2::header(t, "base_link")},
                 {"pose", [&] {
                    const Pose p = ee_pose(double(t - t0) * 1e-9);
                    return json{{"position", {{"x", p[3]}, {"y", p[7]}, {"z", p[11]}}},
                                {"orientation", quat_json(p)}};
                  }()}});
    s.message("/tf", t + kLogDelay,
              {{"transforms",
                {transform_json(t, "base_link", "ee_link", ee_pose(double(t - t0) * 1e-9))}}});
  }
  for (int f = 0; f < o.frames; ++f) {
    const int64_t t = t0 + f * 50 * kMs;
    const Pose wrist = multiply(ee_pose(double(t - t0) * 1e-9), ee_to_wrist());
    std::vector<uint8_t> rgb(kW * kH * 3), bgr(kW * kH * 3), depth16(kW * kH * 2),
        depth32(kW * kH * 4);
    for (int v = 0; v < kH; ++v)
      for (int u = 0; u < kW; ++u) {
        for (int c = 0; c < 3; ++c) {
          rgb[(v * kW + u) * 3 + c] = colour(u, v, c, f);
          bgr[(v * kW + u) * 3 + 2 - c] = colour(u, v, c, f + 1);
        }
        const uint16_t mm = static_cast<uint16_t>(std::lround(plane_depth(wrist, u, v) * 1000));
        std::memcpy(&depth16[(v * kW + u) * 2], &mm, 2);
        const float m = static_cast<float>(plane_depth(scene_pose(), u, v));
        std::memcpy(&depth32[(v * kW + u) * 4], &m, 4);
      }
    if (f != o.drop_wrist_frame)
      s.message("/wrist/color", t + kLogDelay, image_msg(t, "wrist_optical", "rgb8", 3, rgb));
    s.message("/wrist/depth", t + kLogDelay, image_msg(t, "wrist_optical", "16UC1", 2, depth16));
    s.message("/scene/color", t + kLogDelay, image_msg(t, "scene_optical", "bgr8", 3, bgr));
    s.message("/scene/depth", t + kLogDelay, image_msg(t, "scene_optical", "32FC1", 4, depth32));
    s.message("/wrist/camera_info", t + kLogDelay, camera_info(t, "wrist_optical"));
    json scene_info = camera_info(t, "scene_optical");
    if (o.distort_scene) scene_info["d"] = {0.1, 0, 0, 0, 0};
    s.message("/scene/camera_info", t + kLogDelay, scene_info);
  }
  return s;
}

const char* kRigMap = R"(robot: test_arm
rate_hz: 20
world_frame: base_link
leader: {topic: /leader/joint_states}
leader_gripper: {topic: /leader/gripper, joints: [trigger]}
follower: {topic: /follower/arm_state, joints: [j1, j2, j3]}
follower_gripper: {topic: /follower/arm_state, joints: [finger]}
language: {topic: /instruction}
task: cup
cameras:
  wrist: {color: /wrist/color, depth: /wrist/depth, info: /wrist/camera_info, depth_scale: 0.001}
  scene: {color: /scene/color, depth: /scene/depth, info: /scene/camera_info}
)";

fs::path write_text(const fs::path& file, const std::string& text) {
  std::ofstream(file) << text;
  return file;
}

pmp::Result<IngestSummary> ingest(const Rosbag2Options& o, const fs::path& out) {
  return testing::run_source(make_rosbag2_source(o), out, 2);
}

Rosbag2Options options_for(const fs::path& bag, const fs::path& map) {
  Rosbag2Options o;
  o.input = bag;
  o.map_file = map;
  return o;
}

using testing::read_stream;

void expect_nothing_written(const fs::path& out) {
  auto ds = Dataset::open(out);
  if (ds.ok()) {
    EXPECT_EQ((*ds)->episodes().size(), 0u);
  }
}

/// Checks the rig's dataset: steps, joints, images, point maps on the table, language.
void expect_rig_dataset(const fs::path& dir, int64_t first_step_ns = kT0) {
  auto ds = Dataset::open(dir);
  ASSERT_TRUE(ds.ok()) << ds.status().message;
  ASSERT_EQ((*ds)->episodes().size(), 1u);
  const auto ts = read_stream<int64_t>(**ds, 0, "timestamp");
  ASSERT_EQ(ts.size(), 21u);
  for (size_t s = 0; s < ts.size(); ++s) EXPECT_EQ(ts[s], first_step_ns + int64_t(s) * 50 * kMs);
  const auto actions = read_stream<float>(**ds, 0, "actions");
  const auto state = read_stream<float>(**ds, 0, "state");
  ASSERT_EQ(actions.size(), 21u * 4);
  ASSERT_EQ(state.size(), 21u * 4);
  for (int s = 0; s < 21; ++s) {
    const int i = 5 * s;  // steps land on joint samples
    for (int j = 0; j < 3; ++j) {
      EXPECT_EQ(actions[4 * s + j], float(leader_value(j, i))) << s;
      EXPECT_EQ(state[4 * s + j], float(follower_value(j, i))) << s;
    }
    EXPECT_EQ(actions[4 * s + 3], float(0.002 * i));
    EXPECT_EQ(state[4 * s + 3], float(0.001 * i));
  }
  const auto wrist_rgb = read_stream<uint8_t>(**ds, 0, "rgb/wrist");
  const auto scene_rgb = read_stream<uint8_t>(**ds, 0, "rgb/scene");
  const auto wrist_depth = read_stream<float>(**ds, 0, "depth/wrist");
  const auto scene_depth = read_stream<float>(**ds, 0, "depth/scene");
  const auto wrist_ext = read_stream<float>(**ds, 0, "extrinsics/wrist");
  const auto scene_ext = read_stream<float>(**ds, 0, "extrinsics/scene");
  const size_t px = kW * kH;
  ASSERT_EQ(wrist_rgb.size(), 21 * px * 3);
  ASSERT_EQ(wrist_depth.size(), 21 * px);
  ASSERT_EQ(wrist_ext.size(), 21u * 16);
  double worst = 0;
  for (int s = 0; s < 21; ++s) {
    for (int v = 0; v < kH; ++v)
      for (int u = 0; u < kW; ++u)
        for (int c = 0; c < 3; ++c) {
          ASSERT_EQ(wrist_rgb[(s * px + v * kW + u) * 3 + c], colour(u, v, c, s));
          ASSERT_EQ(scene_rgb[(s * px + v * kW + u) * 3 + c], colour(u, v, c, s + 1));  // bgr8
        }
    // Extrinsics: the TF chain at the frame's capture time.
    const Pose expect = multiply(ee_pose(0.05 * s), ee_to_wrist());
    for (int k = 0; k < 16; ++k) {
      EXPECT_NEAR(wrist_ext[16 * s + k], expect[k], 1e-5) << "step " << s << " element " << k;
      EXPECT_NEAR(scene_ext[16 * s + k], scene_pose()[k], 1e-6);
    }
    // Point maps from depth, intrinsics and extrinsics land on the table (z = 0).
    for (const auto* cam : {"wrist", "scene"}) {
      const bool w = std::string(cam) == "wrist";
      const float* depth = (w ? wrist_depth : scene_depth).data() + s * px;
      const float* e = (w ? wrist_ext : scene_ext).data() + 16 * s;
      for (int v = 0; v < kH; ++v)
        for (int u = 0; u < kW; ++u) {
          const double z = depth[v * kW + u];
          ASSERT_GT(z, 0.1);
          const double p[3] = {(u - kCx) / kFx * z, (v - kCy) / kFy * z, z};
          const double wz = e[8] * p[0] + e[9] * p[1] + e[10] * p[2] + e[11];
          worst = std::max(worst, std::abs(wz));
        }
    }
  }
  EXPECT_LT(worst, 2e-3) << "a point map is off the plane z = 0 by " << worst << " m";
  const auto& ep = (*ds)->episodes()[0];
  ASSERT_EQ(ep.language.size(), 2u);
  EXPECT_EQ(ep.language[0].text, "pick the cup");
  EXPECT_EQ(ep.language[0].start, 0);
  EXPECT_EQ(ep.language[0].end, 11);
  EXPECT_EQ(ep.language[1].text, "place the cup");
  EXPECT_EQ(ep.language[1].end, 21);
  EXPECT_EQ(ep.language[1].task, "cup");
  const auto& k = ep.cameras.at("wrist");
  EXPECT_EQ(k.fx, kFx);
  EXPECT_EQ(k.cy, kCy);
  EXPECT_EQ(k.width, kW);
  EXPECT_EQ(ep.metadata.at("storage").is_string(), true);
}

/// Ingests the rig bag `bag` with the rig's map into tmp/ds and checks the dataset.
void ingest_rig_and_check(const testing::TempDir& tmp, const fs::path& bag) {
  auto summary = ingest(options_for(bag, write_text(tmp / "map.yaml", kRigMap)), tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  expect_rig_dataset(tmp / "ds");
}

// --- MCAP -------------------------------------------------------------------------------------

TEST(Rosbag2IngestTest, McapRigLandsPointMapsOnTheTableThroughTheTfChain) {
  testing::TempDir tmp;
  ASSERT_TRUE(testing::ros2::write_mcap(rig(), tmp / "rig.mcap", {}, tmp.path()));
  const auto map = write_text(tmp / "map.yaml", kRigMap);
  auto summary = ingest(options_for(tmp / "rig.mcap", map), tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  EXPECT_EQ(summary->episodes_written, 1);
  expect_rig_dataset(tmp / "ds");
  const auto& a = summary->details.at("rig").at("alignment");
  EXPECT_EQ(a.at("wrist").at("max_ms").get<double>(), 0.0);
  EXPECT_EQ(a.at("wrist").at("depth_max_ms").get<double>(), 0.0);
  EXPECT_EQ(summary->details.at("rig").at("time"), "header");
}

TEST(Rosbag2IngestTest, LogTimeInsteadOfHeaderStampsIsAChoice) {
  testing::TempDir tmp;
  ASSERT_TRUE(testing::ros2::write_mcap(rig(), tmp / "rig.mcap", {}, tmp.path()));
  auto o = options_for(tmp / "rig.mcap", write_text(tmp / "map.yaml", kRigMap));
  o.time_source = "log";
  auto summary = ingest(o, tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(tmp / "ds");
  ASSERT_TRUE(ds.ok());
  EXPECT_EQ(read_stream<int64_t>(**ds, 0, "timestamp").front(), kT0 + kLogDelay);
  EXPECT_EQ((*ds)->episodes()[0].metadata.at("time"), "log");
}

class McapLayoutTest : public ::testing::TestWithParam<testing::ros2::McapLayout> {};

TEST_P(McapLayoutTest, EveryChunkingCompressionAndSummaryReadsTheSame) {
  testing::TempDir tmp;
  ASSERT_TRUE(testing::ros2::write_mcap(rig(), tmp / "rig.mcap", GetParam(), tmp.path()));
  ingest_rig_and_check(tmp, tmp / "rig.mcap");
}

INSTANTIATE_TEST_SUITE_P(Layouts, McapLayoutTest,
                         ::testing::Values(testing::ros2::McapLayout{false, "", true, 0},
                                           testing::ros2::McapLayout{true, "", false, 4096},
                                           testing::ros2::McapLayout{true, "lz4", true, 8192},
                                           testing::ros2::McapLayout{true, "zstd", false,
                                                                     1 << 20}));

TEST(Rosbag2IngestTest, ReferenceCameraAndLatencyMoveTheSteps) {
  testing::TempDir tmp;
  ASSERT_TRUE(testing::ros2::write_mcap(rig(), tmp / "rig.mcap", {}, tmp.path()));
  std::string map = kRigMap;
  map.replace(map.find("rate_hz: 20"), 11, "reference: wrist");
  map.replace(map.find("depth_scale: 0.001}"), 19, "depth_scale: 0.001, latency_ms: 10}");
  auto summary =
      ingest(options_for(tmp / "rig.mcap", write_text(tmp / "map.yaml", map)), tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(tmp / "ds");
  ASSERT_TRUE(ds.ok());
  // Wrist captures at stamp - 10 ms; the first (t0 - 10 ms) is before the joints start.
  const auto ts = read_stream<int64_t>(**ds, 0, "timestamp");
  ASSERT_EQ(ts.size(), 20u);
  EXPECT_EQ(ts.front(), kT0 + 40 * kMs);
  EXPECT_EQ((*ds)->manifest().attrs.at("ingest").at("reference_camera"), "wrist");
  const auto& a = summary->details.at("rig").at("alignment");
  EXPECT_NEAR(a.at("scene").at("max_ms").get<double>(), 10.0, 1e-9);
  EXPECT_EQ(a.at("wrist").at("max_ms").get<double>(), 0.0);
}

TEST(Rosbag2IngestTest, DroppedFrameIsReportedAndOverToleranceRejects) {
  testing::TempDir tmp;
  RigOptions o;
  o.drop_wrist_frame = 7;
  ASSERT_TRUE(testing::ros2::write_mcap(rig(o), tmp / "rig.mcap", {}, tmp.path()));
  auto opts = options_for(tmp / "rig.mcap", write_text(tmp / "map.yaml", kRigMap));
  opts.tolerance_ns = 30 * kMs;
  auto rejected = ingest(opts, tmp / "ds");
  ASSERT_FALSE(rejected.ok());
  EXPECT_NE(rejected.status().message.find("camera 'wrist' at step 7"), std::string::npos)
      << rejected.status().message;
  expect_nothing_written(tmp / "ds");
  opts.keep_violations = true;
  auto kept = ingest(opts, tmp / "kept");
  ASSERT_TRUE(kept.ok()) << kept.status().message;
  const auto& a = kept->details.at("rig").at("alignment").at("wrist");
  EXPECT_EQ(a.at("dropped"), 1);
  EXPECT_EQ(a.at("violations"), 1);
  EXPECT_FALSE(kept->warnings.empty());
}

TEST(Rosbag2IngestTest, CameraInfoDistortionIsUndone) {
  testing::TempDir tmp;
  RigOptions o;
  o.distort_scene = true;
  ASSERT_TRUE(testing::ros2::write_mcap(rig(o), tmp / "rig.mcap", {}, tmp.path()));
  auto summary =
      ingest(options_for(tmp / "rig.mcap", write_text(tmp / "map.yaml", kRigMap)), tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(tmp / "ds");
  ASSERT_TRUE(ds.ok());
  const auto& k = (*ds)->episodes()[0].cameras.at("scene");
  EXPECT_EQ(k.distortion_model, "none");
  EXPECT_EQ(summary->details.at("rig").at("alignment").at("scene").at("undistorted"), true);
  EXPECT_EQ(summary->details.at("rig").at("alignment").at("wrist").at("undistorted"), false);
}

class HandEyeTest : public ::testing::TestWithParam<bool> {};

TEST_P(HandEyeTest, HandEyeWithAPoseTopicGivesTheTfChainsPoses) {
  testing::TempDir tmp;
  RigOptions o;
  o.ee_pose = true;
  o.ee_transform = GetParam();  // PoseStamped or TransformStamped
  ASSERT_TRUE(testing::ros2::write_mcap(rig(o), tmp / "rig.mcap", {}, tmp.path()));
  std::ofstream(tmp / "cams.json") << R"({"cameras": {"wrist": {
      "hand_eye": [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, -0.05], [0, 0, 0, 1]]}}})";
  auto opts = options_for(
      tmp / "rig.mcap",
      write_text(tmp / "map.yaml", std::string(kRigMap) + "ee_pose: {topic: /ee_pose}\n"));
  opts.cameras_file = tmp / "cams.json";
  auto summary = ingest(opts, tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  expect_rig_dataset(tmp / "ds");
}

INSTANTIATE_TEST_SUITE_P(PoseTypes, HandEyeTest, ::testing::Bool());

TEST(Rosbag2IngestTest, BagFolderOfSeveralFilesReadsInMetadataOrder) {
  testing::TempDir tmp;
  const Scenario all = rig();
  Scenario first = all, second = all;
  first.json["messages"] = json::array();
  second.json["messages"] = json::array();
  for (const auto& m : all.json["messages"])
    (std::stoll(m["log_time"].get<std::string>()) < kT0 + 500 * kMs ? first : second)
        .json["messages"]
        .push_back(m);
  fs::create_directories(tmp / "split");
  ASSERT_TRUE(testing::ros2::write_mcap(first, tmp / "split" / "split_0.mcap", {}, tmp.path()));
  ASSERT_TRUE(testing::ros2::write_mcap(second, tmp / "split" / "split_1.mcap", {}, tmp.path()));
  write_text(tmp / "split" / "metadata.yaml",
             "rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: mcap\n"
             "  relative_file_paths:\n    - split_0.mcap\n    - split_1.mcap\n");
  ingest_rig_and_check(tmp, tmp / "split");
  auto ds = Dataset::open(tmp / "ds");
  EXPECT_EQ((*ds)->episodes()[0].metadata.at("files").size(), 2u);
}

TEST(Rosbag2IngestTest, FieldsOfAnyMessageBecomeStreams) {
  testing::TempDir tmp;
  ASSERT_TRUE(testing::ros2::write_mcap(rig(), tmp / "rig.mcap", {}, tmp.path()));
  std::string map = kRigMap;
  map +=
      "streams:\n  arm_extra:\n    topic: /follower/arm_state\n"
      "    fields: [extra.pair, \"tool_offset[2]\", flags, extra.counter]\n"
      "  extra_all: {topic: /follower/arm_state, fields: [extra]}\n";
  auto summary =
      ingest(options_for(tmp / "rig.mcap", write_text(tmp / "map.yaml", map)), tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(tmp / "ds");
  ASSERT_TRUE(ds.ok());
  const auto extra = read_stream<float>(**ds, 0, "arm_extra");
  ASSERT_EQ(extra.size(), 21u * 6);
  for (int s = 0; s < 21; ++s) {
    EXPECT_EQ(extra[6 * s + 0], 0.5f);
    EXPECT_EQ(extra[6 * s + 1], -0.5f);
    EXPECT_EQ(extra[6 * s + 2], 0.1f);
    EXPECT_EQ(extra[6 * s + 3], 1.f);
    EXPECT_EQ(extra[6 * s + 4], -2.f);
    EXPECT_EQ(extra[6 * s + 5], float(1234567890123.0 + 5 * s));  // interpolated at samples
  }
  // A struct's numbers in field order: ok, counter, pair[0], pair[1].
  const auto all = read_stream<float>(**ds, 0, "extra_all");
  ASSERT_EQ(all.size(), 21u * 4);
  EXPECT_EQ(all[0], 1.f);
  EXPECT_EQ(all[3], -0.5f);
  // A path that is not in the message names the field, topic and message.
  std::string bad = kRigMap;
  bad += "streams:\n  wrench: {topic: /follower/arm_state, fields: [wrench.force.x]}\n";
  auto failed =
      ingest(options_for(tmp / "rig.mcap", write_text(tmp / "bad.yaml", bad)), tmp / "ds2");
  ASSERT_FALSE(failed.ok());
  EXPECT_NE(failed.status().message.find("topic /follower/arm_state message #0: field "
                                         "'wrench.force.x': no 'wrench' there"),
            std::string::npos)
      << failed.status().message;
}

// --- Image encodings --------------------------------------------------------------------------

json compressed_msg(int64_t t, const std::string& format, const std::vector<uint8_t>& data) {
  return {{"header", testing::ros2::header(t, "cam")},
          {"format", format},
          {"data", testing::ros2::bytes_json(data.data(), data.size())}};
}

/// Depth in metres of pixel (u, v) of frame f in the encodings scenario: 0.4 to 1.3 m, with a
/// hole (0) at (0, 0).
double test_depth(int u, int v, int f) {
  return (u == 0 && v == 0) ? 0 : 0.4 + 0.02 * u + 0.01 * v + 0.01 * f;
}

TEST(Rosbag2IngestTest, EveryImageEncodingAndCompressedDepthDecodes) {
  testing::TempDir tmp;
  Scenario s;
  add_arms(s, 21, kT0, false);
  struct Cam {
    const char* name;
    const char* colour;  ///< encoding, or "jpeg"/"png" for CompressedImage
    const char* depth;   ///< 16UC1, 16UC1be, 32FC1, cd16 (compressedDepth), cd32, png16
  };
  const std::vector<Cam> cams = {{"c_rgb8", "rgb8", "16UC1"},   {"c_bgr8", "bgr8", "16UC1be"},
                                 {"c_rgba8", "rgba8", "32FC1"}, {"c_mono8", "mono8", "cd16"},
                                 {"c_jpeg", "jpeg", "cd32"},    {"c_png", "png", "png16"}};
  json cameras_file = {{"cameras", json::object()}};
  std::string map =
      "rate_hz: 20\nleader: {topic: /leader/joint_states}\nfollower: {topic: "
      "/follower/arm_state, joints: [j1, j2, j3]}\ncameras:\n";
  for (const auto& c : cams) {
    const std::string n = c.name;
    const bool compressed = std::string(c.colour) == "jpeg" || std::string(c.colour) == "png";
    s.channel("/" + n + "/color",
              compressed ? "sensor_msgs/msg/CompressedImage" : "sensor_msgs/msg/Image");
    const std::string d = c.depth;
    s.channel("/" + n + "/depth", d.rfind("cd", 0) == 0 || d == "png16"
                                      ? "sensor_msgs/msg/CompressedImage"
                                      : "sensor_msgs/msg/Image");
    map += "  " + n + ": {color: /" + n + "/color, depth: /" + n + "/depth}\n";
    cameras_file["cameras"][n] = {
        {"width", kW},
        {"height", kH},
        {"K", {{kFx, 0, kCx}, {0, kFy, kCy}, {0, 0, 1}}},
        {"camera_to_world", {{1, 0, 0, 0}, {0, 1, 0, 0}, {0, 0, 1, 1}, {0, 0, 0, 1}}}};
  }
  for (int f = 0; f < 5; ++f) {
    const int64_t t = kT0 + f * 50 * kMs;
    cv::Mat rgb(kH, kW, CV_8UC3);
    for (int v = 0; v < kH; ++v)
      for (int u = 0; u < kW; ++u)
        for (int c = 0; c < 3; ++c) rgb.at<cv::Vec3b>(v, u)[c] = colour(u, v, c, f);
    for (const auto& c : cams) {
      const std::string n = c.name, enc = c.colour, d = c.depth;
      cv::Mat m;
      std::vector<uint8_t> bytes;
      if (enc == "rgb8") m = rgb;
      if (enc == "bgr8") cv::cvtColor(rgb, m, cv::COLOR_RGB2BGR);
      if (enc == "rgba8") cv::cvtColor(rgb, m, cv::COLOR_RGB2RGBA);
      if (enc == "mono8") cv::cvtColor(rgb, m, cv::COLOR_RGB2GRAY);
      if (enc == "jpeg" || enc == "png") {
        cv::Mat bgr;
        cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
        cv::imencode(enc == "jpeg" ? ".jpg" : ".png", bgr, bytes, {cv::IMWRITE_JPEG_QUALITY, 98});
        s.message("/" + n + "/color", t,
                  compressed_msg(t, "rgb8; " + enc + " compressed bgr8", bytes));
      } else {
        bytes.assign(m.data, m.data + m.total() * m.elemSize());
        s.message("/" + n + "/color", t, image_msg(t, "cam", enc, int(m.elemSize()), bytes));
      }
      cv::Mat u16(kH, kW, CV_16UC1), f32(kH, kW, CV_32FC1);
      for (int v = 0; v < kH; ++v)
        for (int u = 0; u < kW; ++u) {
          u16.at<uint16_t>(v, u) = uint16_t(std::lround(test_depth(u, v, f) * 1000));
          f32.at<float>(v, u) = u == 0 && v == 0 ? NAN : float(test_depth(u, v, f));
        }
      std::vector<uint8_t> db;
      if (d == "16UC1" || d == "16UC1be") {
        db.assign(u16.data, u16.data + u16.total() * 2);
        if (d == "16UC1be")
          for (size_t k = 0; k < db.size(); k += 2) std::swap(db[k], db[k + 1]);
        s.message("/" + n + "/depth", t, image_msg(t, "cam", "16UC1", 2, db, d == "16UC1be"));
      } else if (d == "32FC1") {
        db.assign(f32.data, f32.data + f32.total() * 4);
        s.message("/" + n + "/depth", t, image_msg(t, "cam", "32FC1", 4, db));
      } else if (d == "png16") {
        cv::imencode(".png", u16, db);
        s.message("/" + n + "/depth", t, compressed_msg(t, "16UC1; png compressed", db));
      } else {
        // image_transport's compressedDepth: int32 format, float depthQuantA, depthQuantB, PNG.
        const float qa = 100.f, qb = 10.f;
        cv::Mat png = u16;
        if (d == "cd32") {
          png = cv::Mat(kH, kW, CV_16UC1);
          for (int v = 0; v < kH; ++v)
            for (int u = 0; u < kW; ++u) {
              const double z = test_depth(u, v, f);
              png.at<uint16_t>(v, u) = z == 0 ? 0 : uint16_t(std::lround(qa / z + qb));
            }
        }
        std::vector<uint8_t> encoded;
        cv::imencode(".png", png, encoded);
        db.resize(12);
        const int32_t format = 0;
        std::memcpy(db.data(), &format, 4);
        std::memcpy(db.data() + 4, &qa, 4);
        std::memcpy(db.data() + 8, &qb, 4);
        db.insert(db.end(), encoded.begin(), encoded.end());
        s.message(
            "/" + n + "/depth", t,
            compressed_msg(
                t, std::string(d == "cd32" ? "32FC1" : "16UC1") + "; compressedDepth png", db));
      }
    }
  }
  ASSERT_TRUE(testing::ros2::write_mcap(s, tmp / "enc.mcap", {}, tmp.path()));
  std::ofstream(tmp / "cams.json") << cameras_file.dump();
  auto o = options_for(tmp / "enc.mcap", write_text(tmp / "map.yaml", map));
  o.cameras_file = tmp / "cams.json";
  auto summary = ingest(o, tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(tmp / "ds");
  ASSERT_TRUE(ds.ok());
  const size_t px = kW * kH;
  for (const auto& c : cams) {
    const std::string n = c.name, enc = c.colour, d = c.depth;
    const auto rgb = read_stream<uint8_t>(**ds, 0, "rgb/" + n);
    const auto depth = read_stream<float>(**ds, 0, "depth/" + n);
    ASSERT_EQ(rgb.size(), 5 * px * 3) << n;
    ASSERT_EQ(depth.size(), 5 * px) << n;
    double colour_err = 0, depth_err = 0;
    for (int f = 0; f < 5; ++f)
      for (int v = 0; v < kH; ++v)
        for (int u = 0; u < kW; ++u) {
          const size_t p = f * px + v * kW + u;
          for (int ch = 0; ch < 3; ++ch) {
            double expect = colour(u, v, ch, f);
            if (enc == "mono8") {  // grey, the same in every channel
              cv::Mat one(1, 1, CV_8UC3,
                          cv::Scalar(colour(u, v, 0, f), colour(u, v, 1, f), colour(u, v, 2, f))),
                  g;
              cv::cvtColor(one, g, cv::COLOR_RGB2GRAY);
              expect = g.at<uint8_t>(0, 0);
            }
            colour_err = std::max(colour_err, std::abs(rgb[p * 3 + ch] - expect));
          }
          const double z = test_depth(u, v, f);
          depth_err = std::max(depth_err, std::abs(depth[p] - z) / std::max(z, 0.1));
          if (z == 0) {
            ASSERT_EQ(depth[p], 0.f) << n << ": a hole stays 0";
          }
        }
    EXPECT_LE(colour_err, enc == "jpeg" ? 12.0 : 0.0) << n;
    EXPECT_LE(depth_err, d == "32FC1" ? 1e-6 : d == "cd32" ? 0.02 : 2e-3) << n;
  }
}

// --- SQLite -----------------------------------------------------------------------------------

TEST(Rosbag2IngestTest, SqliteBagWithDefinitionsReadsLikeTheMcapOne) {
  testing::TempDir tmp;
  ASSERT_TRUE(testing::ros2::write_sqlite(rig(), tmp / "rig", tmp.path(), false, true));
  ingest_rig_and_check(tmp, tmp / "rig");
  auto ds = Dataset::open(tmp / "ds");
  EXPECT_EQ((*ds)->episodes()[0].metadata.at("storage"), "sqlite3");
}

TEST(Rosbag2IngestTest, SqliteBagCompressedPerMessageWithZstdReads) {
  testing::TempDir tmp;
  ASSERT_TRUE(testing::ros2::write_sqlite(rig(), tmp / "rig", tmp.path(), false, true));
  // rosbag2's compression_mode MESSAGE: every data blob is a zstd frame.
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open((tmp / "rig" / "rig_0.db3").c_str(), &db), SQLITE_OK);
  std::vector<std::pair<int64_t, std::vector<uint8_t>>> rows;
  sqlite3_stmt* q = nullptr;
  sqlite3_prepare_v2(db, "SELECT id, data FROM messages", -1, &q, nullptr);
  while (sqlite3_step(q) == SQLITE_ROW) {
    const auto* b = static_cast<const uint8_t*>(sqlite3_column_blob(q, 1));
    std::vector<uint8_t> in(b, b + sqlite3_column_bytes(q, 1));
    std::vector<uint8_t> z(ZSTD_compressBound(in.size()));
    z.resize(ZSTD_compress(z.data(), z.size(), in.data(), in.size(), 3));
    rows.push_back({sqlite3_column_int64(q, 0), std::move(z)});
  }
  sqlite3_finalize(q);
  sqlite3_prepare_v2(db, "UPDATE messages SET data = ? WHERE id = ?", -1, &q, nullptr);
  for (const auto& [id, z] : rows) {
    sqlite3_bind_blob(q, 1, z.data(), int(z.size()), SQLITE_STATIC);
    sqlite3_bind_int64(q, 2, id);
    ASSERT_EQ(sqlite3_step(q), SQLITE_DONE);
    sqlite3_reset(q);
  }
  sqlite3_finalize(q);
  sqlite3_close(db);
  std::string meta = testing::read_all(tmp / "rig" / "metadata.yaml");
  for (const auto& [from, to] :
       {std::pair<std::string, std::string>{"compression_format: \"\"", "compression_format: zstd"},
        {"compression_mode: \"\"", "compression_mode: MESSAGE"}})
    meta.replace(meta.find(from), from.size(), to);
  write_text(tmp / "rig" / "metadata.yaml", meta);
  ingest_rig_and_check(tmp, tmp / "rig");
}

TEST(Rosbag2IngestTest, BigEndianSqliteBagWithoutDefinitionsUsesBuiltInTypes) {
  testing::TempDir tmp;
  RigOptions o;
  o.custom_follower = false;  // a custom type needs the definition the bag lacks
  ASSERT_TRUE(testing::ros2::write_sqlite(rig(o), tmp / "rig", tmp.path(), true, false));
  ingest_rig_and_check(tmp, tmp / "rig");
}

// --- Errors: bag, topic and message named; nothing half-written --------------------------------

TEST(Rosbag2ErrorTest, TruncatedBagSaysWhereItEnds) {
  testing::TempDir tmp;
  ASSERT_TRUE(
      testing::ros2::write_mcap(rig(), tmp / "rig.mcap", {true, "zstd", true, 8192}, tmp.path()));
  fs::resize_file(tmp / "rig.mcap", fs::file_size(tmp / "rig.mcap") * 6 / 10);
  auto summary =
      ingest(options_for(tmp / "rig.mcap", write_text(tmp / "map.yaml", kRigMap)), tmp / "ds");
  ASSERT_FALSE(summary.ok());
  EXPECT_NE(summary.status().message.find((tmp / "rig.mcap").string()), std::string::npos)
      << summary.status().message;
  EXPECT_NE(summary.status().message.find("truncated"), std::string::npos)
      << summary.status().message;
  EXPECT_NE(summary.status().message.find("after message #"), std::string::npos);
  expect_nothing_written(tmp / "ds");
}

TEST(Rosbag2ErrorTest, ChunkWithABadCrcIsRejected) {
  testing::TempDir tmp;
  ASSERT_TRUE(
      testing::ros2::write_mcap(rig(), tmp / "rig.mcap", {true, "", true, 8192}, tmp.path()));
  std::string bytes = testing::read_all(tmp / "rig.mcap");
  const size_t at = bytes.rfind("place the cup");  // inside an uncompressed chunk
  ASSERT_NE(at, std::string::npos);
  bytes[at] = 'P';
  std::ofstream(tmp / "rig.mcap", std::ios::binary) << bytes;
  auto summary =
      ingest(options_for(tmp / "rig.mcap", write_text(tmp / "map.yaml", kRigMap)), tmp / "ds");
  ASSERT_FALSE(summary.ok());
  EXPECT_NE(summary.status().message.find("CRC mismatch"), std::string::npos)
      << summary.status().message;
  EXPECT_NE(summary.status().message.find("rig.mcap: chunk at byte"), std::string::npos);
  expect_nothing_written(tmp / "ds");
}

TEST(Rosbag2ErrorTest, MappedTopicOfAnUnknownTypeWithoutDefinitionNamesIt) {
  testing::TempDir tmp;
  ASSERT_TRUE(testing::ros2::write_mcap(rig(), tmp / "rig.mcap", {}, tmp.path()));
  std::string map = kRigMap;
  map += "ee_pose: {topic: /diagnostics_blob}\n";
  auto summary =
      ingest(options_for(tmp / "rig.mcap", write_text(tmp / "map.yaml", map)), tmp / "ds");
  ASSERT_FALSE(summary.ok());
  const std::string& m = summary.status().message;
  // MCAP: a channel without schema has no type name either.
  EXPECT_NE(m.find("rig.mcap: topic /diagnostics_blob message #0 (no schema)"), std::string::npos)
      << m;
  EXPECT_NE(m.find("no definition"), std::string::npos) << m;
  expect_nothing_written(tmp / "ds");
}

TEST(Rosbag2ErrorTest, UnmappedTopicOfAnUnknownTypeIsIgnored) {
  testing::TempDir tmp;  // the rig carries /diagnostics_blob without a definition
  ASSERT_TRUE(testing::ros2::write_mcap(rig(), tmp / "rig.mcap", {}, tmp.path()));
  auto summary =
      ingest(options_for(tmp / "rig.mcap", write_text(tmp / "map.yaml", kRigMap)), tmp / "ds");
  EXPECT_TRUE(summary.ok()) << summary.status().message;
}

TEST(Rosbag2ErrorTest, MissingTopicNamedInTheMapNamesTheMapKey) {
  testing::TempDir tmp;
  ASSERT_TRUE(testing::ros2::write_mcap(rig(), tmp / "rig.mcap", {}, tmp.path()));
  std::string map = kRigMap;
  map.replace(map.find("/wrist/depth"), 12, "/wrist/aligned_depth");
  auto summary =
      ingest(options_for(tmp / "rig.mcap", write_text(tmp / "map.yaml", map)), tmp / "ds");
  ASSERT_FALSE(summary.ok());
  const std::string& m = summary.status().message;
  EXPECT_NE(m.find("topic /wrist/aligned_depth"), std::string::npos) << m;
  EXPECT_NE(m.find("map.yaml: cameras.wrist.depth"), std::string::npos) << m;
  EXPECT_NE(m.find("is not in the bag"), std::string::npos) << m;
  expect_nothing_written(tmp / "ds");
}

TEST(Rosbag2ErrorTest, CorruptMessageNamesBagTopicIndexAndField) {
  testing::TempDir tmp;
  Scenario s = rig();
  // Message #7 of the leader: a JointState cut inside its position array.
  int seen = 0;
  for (auto& m : s.json["messages"])
    if (m["topic"] == "/leader/joint_states" && seen++ == 7) {
      m.erase("msg");
      m["raw_hex"] =
          "00010000"
          "01000000"
          "02000000"
          "0100000000"
          "000000"
          "03000000"
          "0300000031";
    }
  ASSERT_TRUE(testing::ros2::write_mcap(s, tmp / "rig.mcap", {}, tmp.path()));
  auto summary =
      ingest(options_for(tmp / "rig.mcap", write_text(tmp / "map.yaml", kRigMap)), tmp / "ds");
  ASSERT_FALSE(summary.ok());
  const std::string& m = summary.status().message;
  EXPECT_NE(m.find((tmp / "rig.mcap").string() + ": topic /leader/joint_states message #7"),
            std::string::npos)
      << m;
  EXPECT_NE(m.find("field 'name"), std::string::npos) << m;
  expect_nothing_written(tmp / "ds");
}

TEST(Rosbag2ErrorTest, DamagedSqliteFileAndUnknownStorageAreNamed) {
  testing::TempDir tmp;
  ASSERT_TRUE(testing::ros2::write_sqlite(rig(), tmp / "rig", tmp.path(), false, true));
  const fs::path db = tmp / "rig" / "rig_0.db3";
  std::string bytes = testing::read_all(db);
  bytes.replace(0, 16, "not a database!!");
  std::ofstream(db, std::ios::binary) << bytes;
  const auto map = write_text(tmp / "map.yaml", kRigMap);
  auto damaged = ingest(options_for(tmp / "rig", map), tmp / "ds");
  ASSERT_FALSE(damaged.ok());
  EXPECT_NE(damaged.status().message.find(db.string()), std::string::npos)
      << damaged.status().message;
  write_text(tmp / "rig" / "metadata.yaml",
             "rosbag2_bagfile_information:\n  storage_identifier: rosbag_v2\n"
             "  relative_file_paths: [rig_0.db3]\n");
  auto unknown = ingest(options_for(tmp / "rig", map), tmp / "ds2");
  ASSERT_FALSE(unknown.ok());
  EXPECT_NE(unknown.status().message.find("storage_identifier 'rosbag_v2'"), std::string::npos)
      << unknown.status().message;
}

TEST(Rosbag2ErrorTest, BadMapKeysAreNamed) {
  testing::TempDir tmp;
  auto o = options_for(tmp / "nothing.mcap",
                       write_text(tmp / "map.yaml", std::string(kRigMap) + "camreas: {}\n"));
  auto source = make_rosbag2_source(o);
  ASSERT_FALSE(source.ok());
  EXPECT_NE(source.status().message.find("map.yaml: camreas: unknown key"), std::string::npos)
      << source.status().message;
}

TEST(Rosbag2ErrorTest, CorruptedBytesAnywhereGiveAnErrorNotACrash) {
  testing::TempDir tmp;
  RigOptions small;
  small.frames = 4;
  ASSERT_TRUE(
      testing::ros2::write_mcap(rig(small), tmp / "rig.mcap", {true, "", true, 2048}, tmp.path()));
  const std::string good = testing::read_all(tmp / "rig.mcap");
  const auto map = write_text(tmp / "map.yaml", kRigMap);
  std::mt19937 rng(7);
  int failed = 0;
  for (int k = 0; k < 40; ++k) {
    std::string bytes = good;
    if (k % 4 == 0) {
      bytes.resize(rng() % bytes.size());  // cut anywhere
    } else {
      for (int n = 0; n < 1 + k % 3; ++n) bytes[rng() % bytes.size()] ^= char(1 + rng() % 255);
    }
    const fs::path bag = tmp / ("m" + std::to_string(k) + ".mcap");
    std::ofstream(bag, std::ios::binary) << bytes;
    auto summary = ingest(options_for(bag, map), tmp / ("ds" + std::to_string(k)));
    if (!summary.ok()) {
      ++failed;
      EXPECT_FALSE(summary.status().message.empty());
    }
    auto listing = list_bags(bag);
    (void)listing;
  }
  EXPECT_GT(failed, 10);  // most corruptions are caught (by a CRC, a length, a field)
}

TEST(Ros2MsgTest, RandomBytesNeverCrashTheDecoder) {
  const std::string type = "pmp_test_msgs/msg/ArmState";
  auto schema = ros2::Schema::parse(type, testing::ros2::definitions().at(type), "test");
  ASSERT_TRUE(schema.ok());
  std::mt19937 rng(11);
  for (int k = 0; k < 3000; ++k) {
    std::vector<uint8_t> b(4 + rng() % 200);
    for (auto& x : b) x = uint8_t(rng() % 4 == 0 ? rng() : 0);
    b[0] = 0;
    b[1] = uint8_t(rng() % 2);
    auto v = ros2::decode_cdr(**schema, b, "fuzz");
    if (!v.ok()) {
      EXPECT_EQ(v.status().message.rfind("fuzz: ", 0), 0u);
    }
  }
}

TEST(McapReaderTest, EveryCrcIsCheckedAndReadsFindTheScannedBytes) {
  testing::TempDir tmp;
  RigOptions small;
  small.frames = 3;
  ASSERT_TRUE(testing::ros2::write_mcap(rig(small), tmp / "rig.mcap", {true, "lz4", true, 4096},
                                        tmp.path()));
  auto file = mcap::File::open(tmp / "rig.mcap");
  ASSERT_TRUE(file.ok()) << file.status().message;
  std::vector<std::pair<mcap::Location, std::vector<uint8_t>>> seen;
  auto stats = (*file)->scan([&](const mcap::Message& m) {
    seen.push_back({m.where, {m.data.begin(), m.data.end()}});
    return OkStatus();
  });
  ASSERT_TRUE(stats.ok()) << stats.status().message;
  EXPECT_GT(stats->chunks, 1u);
  EXPECT_TRUE(stats->has_summary);
  EXPECT_TRUE(stats->data_crc_checked);
  EXPECT_TRUE(stats->summary_crc_checked);
  EXPECT_EQ(stats->messages, seen.size());
  // Out of order, across chunks: read() gives the same bytes the scan saw.
  for (size_t i = seen.size(); i-- > 0;) {
    auto bytes = (*file)->read(seen[i].first);
    ASSERT_TRUE(bytes.ok()) << bytes.status().message;
    ASSERT_TRUE(
        std::equal(bytes->begin(), bytes->end(), seen[i].second.begin(), seen[i].second.end()))
        << "message " << i;
  }
  // A flipped byte in the summary (just before the footer) fails its CRC.
  std::string raw = testing::read_all(tmp / "rig.mcap");
  raw[raw.size() - 8 - 29 - 3] ^= 0x5a;
  std::ofstream(tmp / "bad.mcap", std::ios::binary) << raw;
  auto bad = mcap::File::open(tmp / "bad.mcap");
  ASSERT_TRUE(bad.ok());
  auto bad_stats = (*bad)->scan([](const mcap::Message&) { return OkStatus(); });
  ASSERT_FALSE(bad_stats.ok());
  EXPECT_NE(bad_stats.status().message.find("summary CRC mismatch"), std::string::npos)
      << bad_stats.status().message;
}

// --- The command: --list, folders of bags, episode cuts, --skip-bad, resume --------------------

testing::Outcome pmp_run(const testing::TempDir& tmp, const std::string& args) {
  const std::string binary = testing::pmp_binary();
  EXPECT_FALSE(binary.empty()) << testing::kNoPmpBinary;
  return testing::run_pmp(binary, tmp.path(), args);
}

TEST(Rosbag2CliTest, ListShowsTopicsTypesCountsRatesAndWhatTheyHold) {
  testing::TempDir tmp;
  ASSERT_TRUE(testing::ros2::write_mcap(rig(), tmp / "rig.mcap", {}, tmp.path()));
  auto r =
      pmp_run(tmp, "ingest rosbag2 " + testing::quote((tmp / "rig.mcap").string()) + " --list");
  ASSERT_EQ(r.rc, 0) << r.err;
  EXPECT_NE(r.out.find("/wrist/color"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("sensor_msgs/msg/Image"), std::string::npos);
  EXPECT_NE(r.out.find("32x24 rgb8, frame_id 'wrist_optical'"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("joints: j1, j2, j3, finger"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("base_link->ee_link"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("[no definition]"), std::string::npos) << r.out;
  auto j = pmp_run(
      tmp, "ingest rosbag2 " + testing::quote((tmp / "rig.mcap").string()) + " --list --json");
  ASSERT_EQ(j.rc, 0) << j.err;
  const auto listing = json::parse(j.out);
  ASSERT_EQ(listing.size(), 1u);
  EXPECT_EQ(listing[0]["storage"], "mcap");
  bool found = false;
  for (const auto& t : listing[0]["topics"])
    if (t["topic"] == "/leader/joint_states") {
      found = true;
      EXPECT_EQ(t["messages"], 101);
      EXPECT_NEAR(t["rate_hz"].get<double>(), 100.0, 1e-6);
    }
  EXPECT_TRUE(found);
}

TEST(Rosbag2CliTest, FolderOfBagsSkipsABadOneAndResumes) {
  testing::TempDir tmp;
  fs::create_directories(tmp / "bags");
  ASSERT_TRUE(testing::ros2::write_mcap(rig(), tmp / "bags" / "a.mcap", {}, tmp.path()));
  ASSERT_TRUE(testing::ros2::write_sqlite(rig(), tmp / "bags" / "b", tmp.path(), false, true));
  ASSERT_TRUE(testing::ros2::write_mcap(rig(), tmp / "bags" / "c.mcap", {}, tmp.path()));
  // The bad bag sorts first: the layout comes from the first bag that reads.
  fs::rename(tmp / "bags" / "a.mcap", tmp / "bags" / "d.mcap");
  fs::rename(tmp / "bags" / "c.mcap", tmp / "bags" / "a.mcap");
  fs::resize_file(tmp / "bags" / "a.mcap", fs::file_size(tmp / "bags" / "a.mcap") / 2);
  const auto map = write_text(tmp / "map.yaml", kRigMap);
  // --list goes on past a bad bag, names it, and exits 1.
  auto list = pmp_run(tmp, "ingest rosbag2 " + testing::quote((tmp / "bags").string()) + " --list");
  EXPECT_EQ(list.rc, 1);
  EXPECT_NE(list.out.find("d.mcap: mcap"), std::string::npos) << list.out;
  EXPECT_NE(list.out.find("sqlite3"), std::string::npos) << list.out;
  EXPECT_NE(list.err.find("a.mcap: truncated"), std::string::npos) << list.err;
  const std::string base = "ingest rosbag2 " + testing::quote((tmp / "bags").string()) + " ";
  const std::string tail = " --map " + testing::quote(map.string()) + " --threads 1 --json";
  auto fail = pmp_run(tmp, base + testing::quote((tmp / "strict").string()) + tail);
  EXPECT_EQ(fail.rc, 1);
  EXPECT_NE(fail.err.find("a.mcap"), std::string::npos) << fail.err;
  EXPECT_NE(fail.err.find("truncated"), std::string::npos) << fail.err;
  auto r = pmp_run(tmp, base + testing::quote((tmp / "ds").string()) + tail + " --skip-bad");
  ASSERT_EQ(r.rc, 0) << r.err;
  auto summary = json::parse(r.out);
  EXPECT_EQ(summary["episodes_written"], 2) << r.out;
  ASSERT_EQ(summary["skipped"].size(), 1u);
  EXPECT_EQ(summary["skipped"][0]["key"], "a");
  auto again = pmp_run(tmp, base + testing::quote((tmp / "ds").string()) + tail + " --skip-bad");
  ASSERT_EQ(again.rc, 0) << again.err;
  auto second = json::parse(again.out);
  EXPECT_EQ(second["episodes_written"], 0);
  EXPECT_EQ(second["episodes_present"], 2);
  auto ds = Dataset::open(tmp / "ds");
  ASSERT_TRUE(ds.ok());
  ASSERT_EQ((*ds)->episodes().size(), 2u);
  EXPECT_EQ((*ds)->episodes()[0].metadata.at("storage"), "sqlite3");
  EXPECT_EQ((*ds)->episodes()[1].key, "d");
}

TEST(Rosbag2CliTest, ShardsOfAFolderOfBagsMergeIntoOneDataset) {
  testing::TempDir tmp;
  fs::create_directories(tmp / "bags");
  ASSERT_TRUE(testing::ros2::write_mcap(rig(), tmp / "bags" / "a.mcap", {}, tmp.path()));
  fs::copy_file(tmp / "bags" / "a.mcap", tmp / "bags" / "b.mcap");
  const auto map = write_text(tmp / "map.yaml", kRigMap);
  for (int i = 0; i < 2; ++i) {
    auto r = pmp_run(tmp, "ingest rosbag2 " + testing::quote((tmp / "bags").string()) + " " +
                              testing::quote((tmp / ("shard" + std::to_string(i))).string()) +
                              " --map " + testing::quote(map.string()) + " --shard " +
                              std::to_string(i) + "/2 --json");
    ASSERT_EQ(r.rc, 0) << r.err;
    EXPECT_EQ(json::parse(r.out)["episodes_written"], 1);
  }
  auto merged = pmp_run(tmp, "merge " + testing::quote((tmp / "all").string()) + " " +
                                 testing::quote((tmp / "shard0").string()) + " " +
                                 testing::quote((tmp / "shard1").string()));
  ASSERT_EQ(merged.rc, 0) << merged.err;
  auto ds = Dataset::open(tmp / "all");
  ASSERT_TRUE(ds.ok()) << ds.status().message;
  ASSERT_EQ((*ds)->episodes().size(), 2u);
  EXPECT_EQ((*ds)->episodes()[0].key, "a");
  EXPECT_EQ((*ds)->episodes()[1].key, "b");
}

TEST(Rosbag2CliTest, MarkerTopicAndTimeGapsCutABagIntoEpisodes) {
  testing::TempDir tmp;
  Scenario s = rig();
  s.channel("/episode", "std_msgs/msg/String");
  s.message("/episode", kT0, {{"data", "start"}});
  s.message("/episode", kT0 + 500 * kMs, {{"data", "start"}});
  ASSERT_TRUE(testing::ros2::write_mcap(s, tmp / "marked.mcap", {}, tmp.path()));
  const auto map =
      write_text(tmp / "map.yaml", std::string(kRigMap) + "episodes: {marker: /episode}\n");
  auto r = pmp_run(tmp, "ingest rosbag2 " + testing::quote((tmp / "marked.mcap").string()) + " " +
                            testing::quote((tmp / "ds").string()) + " --map " +
                            testing::quote(map.string()) + " --json");
  ASSERT_EQ(r.rc, 0) << r.err;
  auto ds = Dataset::open(tmp / "ds");
  ASSERT_TRUE(ds.ok());
  ASSERT_EQ((*ds)->episodes().size(), 2u);
  EXPECT_EQ((*ds)->episodes()[0].key, "marked_000");
  EXPECT_EQ((*ds)->episodes()[0].num_steps, 10);
  EXPECT_EQ((*ds)->episodes()[1].num_steps, 11);
  EXPECT_EQ(read_stream<int64_t>(**ds, 1, "timestamp").front(), kT0 + 500 * kMs);

  // In a folder, a bag without markers fails alone: --skip-bad lists it, the others go in.
  fs::create_directories(tmp / "bags");
  fs::copy_file(tmp / "marked.mcap", tmp / "bags" / "marked.mcap");
  ASSERT_TRUE(testing::ros2::write_mcap(rig(), tmp / "bags" / "plain.mcap", {}, tmp.path()));
  auto folder = pmp_run(tmp, "ingest rosbag2 " + testing::quote((tmp / "bags").string()) + " " +
                                 testing::quote((tmp / "folder_ds").string()) + " --map " +
                                 testing::quote(map.string()) + " --json --skip-bad");
  ASSERT_EQ(folder.rc, 0) << folder.err;
  const auto fj = json::parse(folder.out);
  EXPECT_EQ(fj["episodes_written"], 2);
  ASSERT_EQ(fj["skipped"].size(), 1u);
  EXPECT_EQ(fj["skipped"][0]["key"], "plain");
  EXPECT_NE(fj["skipped"][0]["reason"].get<std::string>().find("no message on the marker topic"),
            std::string::npos);

  // Two recordings 5 s apart in one bag, cut at the silence.
  Scenario gap = rig();
  RigOptions later;
  later.start = kT0 + 5'000 * kMs;
  const Scenario second = rig(later);
  for (const auto& m : second.json["messages"]) gap.json["messages"].push_back(m);
  ASSERT_TRUE(testing::ros2::write_mcap(gap, tmp / "gap.mcap", {}, tmp.path()));
  const auto gap_map =
      write_text(tmp / "gap.yaml", std::string(kRigMap) + "episodes: {gap_s: 1.0}\n");
  auto g = pmp_run(tmp, "ingest rosbag2 " + testing::quote((tmp / "gap.mcap").string()) + " " +
                            testing::quote((tmp / "gap_ds").string()) + " --map " +
                            testing::quote(gap_map.string()));
  ASSERT_EQ(g.rc, 0) << g.err;
  auto gds = Dataset::open(tmp / "gap_ds");
  ASSERT_TRUE(gds.ok());
  ASSERT_EQ((*gds)->episodes().size(), 2u);
  EXPECT_EQ((*gds)->episodes()[1].key, "gap_001");
  EXPECT_EQ(read_stream<int64_t>(**gds, 1, "timestamp").front(), kT0 + 5'000 * kMs);
}

TEST(Rosbag2CliTest, DraftMapFromABagIngestsIt) {
  testing::TempDir tmp;
  ASSERT_TRUE(testing::ros2::write_mcap(rig(), tmp / "rig.mcap", {}, tmp.path()));
  auto draft = pmp_run(
      tmp, "ingest rosbag2 " + testing::quote((tmp / "rig.mcap").string()) + " --draft-map");
  ASSERT_EQ(draft.rc, 0) << draft.err;
  EXPECT_NE(draft.out.find("world_frame: base_link"), std::string::npos) << draft.out;
  EXPECT_NE(draft.out.find("topic: /leader/joint_states"), std::string::npos) << draft.out;
  EXPECT_NE(draft.out.find("topic: /follower/arm_state"), std::string::npos) << draft.out;
  EXPECT_NE(draft.out.find("depth: /wrist/depth"), std::string::npos) << draft.out;
  EXPECT_NE(draft.out.find("language: {topic: /instruction}"), std::string::npos) << draft.out;
  const auto map = write_text(tmp / "draft.yaml", draft.out);
  auto r = pmp_run(tmp, "ingest rosbag2 " + testing::quote((tmp / "rig.mcap").string()) + " " +
                            testing::quote((tmp / "ds").string()) + " --map " +
                            testing::quote(map.string()) + " --json");
  ASSERT_EQ(r.rc, 0) << r.err;
  EXPECT_EQ(json::parse(r.out)["frames_written"], 31);  // 1 s at 30 Hz
}

TEST(Rosbag2CliTest, MissingMapIsAUsageError) {
  testing::TempDir tmp;
  auto r = pmp_run(tmp, "ingest rosbag2 nowhere.mcap out");
  EXPECT_EQ(r.rc, 2);
  EXPECT_NE(r.err.find("--map"), std::string::npos) << r.err;
  auto h = pmp_run(tmp, "ingest rosbag2 --help");
  EXPECT_EQ(h.rc, 0);
  EXPECT_NE(h.out.find("--list"), std::string::npos);
}

// --- Schemas and CDR --------------------------------------------------------------------------

TEST(Ros2MsgTest, CustomSchemaWithNestedFixedAndBoundedFieldsDecodes) {
  const std::string type = "pmp_test_msgs/msg/ArmState";
  auto schema = ros2::Schema::parse(type, testing::ros2::definitions().at(type), "test");
  ASSERT_TRUE(schema.ok()) << schema.status().message;
  // Little-endian CDR by hand: header, mode, label, tool_offset[3], name[], position[], flags,
  // extra.
  std::string b = std::string("\x00\x01\x00\x00", 4);
  auto put = [&](const void* p, size_t n, size_t align) {
    while ((b.size() - 4) % align) b += '\0';
    b.append(static_cast<const char*>(p), n);
  };
  const int32_t sec = 5;
  const uint32_t nsec = 6, frame_len = 1, label_len = 4, three = 3, one = 1, zero = 0, two = 2;
  put(&sec, 4, 4), put(&nsec, 4, 4), put(&frame_len, 4, 4), put("", 1, 1);
  const uint8_t mode = 1;
  put(&mode, 1, 1);
  put(&label_len, 4, 4), put("arm", 4, 1);
  const float off[3] = {0.f, 0.5f, 1.f};
  put(off, 12, 4);
  put(&one, 4, 4), put(&two, 4, 4), put("j", 2, 1);
  put(&one, 4, 4);
  const double pos = 1.25;
  put(&pos, 8, 8);
  put(&two, 4, 4);
  const int16_t flags[2] = {1, -2};
  put(flags, 4, 2);
  const uint8_t ok = 1;
  put(&ok, 1, 1);
  const int64_t counter = -9;
  put(&counter, 8, 8);
  const double pair[2] = {0.5, -0.5};
  put(pair, 16, 8);
  (void)three, (void)zero;
  auto v = ros2::decode_cdr(**schema, {reinterpret_cast<const uint8_t*>(b.data()), b.size()}, "t");
  ASSERT_TRUE(v.ok()) << v.status().message;
  EXPECT_EQ(v->get("label")->s, "arm");
  EXPECT_EQ(v->get("tool_offset")->items[1].number(), 0.5);
  EXPECT_EQ(v->get("name")->items[0].s, "j");
  EXPECT_EQ(v->get("position")->items[0].number(), 1.25);
  EXPECT_EQ(v->get("flags")->items[1].number(), -2);
  EXPECT_EQ(v->get("extra")->get("counter")->i, -9);
  EXPECT_EQ(v->get("extra")->get("pair")->items[1].number(), -0.5);
  EXPECT_EQ(v->get("header")->get("stamp")->get("sec")->number(), 5);
  // One byte short: an error naming the field.
  auto cut = ros2::decode_cdr(**schema, {reinterpret_cast<const uint8_t*>(b.data()), b.size() - 1},
                              "bag: topic /x message #3");
  ASSERT_FALSE(cut.ok());
  EXPECT_NE(cut.status().message.find("bag: topic /x message #3"), std::string::npos);
  EXPECT_NE(cut.status().message.find("field 'extra.pair'"), std::string::npos)
      << cut.status().message;
}

}  // namespace
}  // namespace pmp::ingest
