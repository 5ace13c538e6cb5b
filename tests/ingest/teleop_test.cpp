// Teleop log ingest (ingest/TELEOP_LOG.md): the alignment math on its own, then logs written in
// the test with OpenCV (PNG/JPEG colour, 16-bit PNG depth) and plain CSV/JSON files, ingested
// and checked stream by stream; bad inputs; the CLI (resume, shards + merge, the example
// recorder script).
#include "pmp/ingest/teleop.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <functional>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <set>

#include "align.hpp"
#include "ingest_test_support.hpp"
#include "pmp/formats/dataset.hpp"
#include "test_support.hpp"
#include "tools/pmp_runner.hpp"

namespace pmp::ingest {
namespace {

namespace fs = std::filesystem;
using formats::Dataset;

constexpr int64_t kMs = 1'000'000;
constexpr int64_t kT0 = 1'700'000'000'000'000'000;  // ns, robot clock

// --- Alignment math ---------------------------------------------------------------------------

TEST(TeleopAlignTest, ControlGridIsComputedPerStepWithoutDrift) {
  const auto grid = align::control_grid(1000, 1000 + 1'000'000'000, 30.0);
  ASSERT_EQ(grid.size(), 31u);
  EXPECT_EQ(grid[0], 1000);
  EXPECT_EQ(grid[30], 1000 + 1'000'000'000);
  EXPECT_EQ(grid[1], 1000 + 33'333'333);
  EXPECT_TRUE(align::control_grid(10, 5, 30).empty());
}

TEST(TeleopAlignTest, InterpolationIsExactAtSamplesAndLinearBetween) {
  align::Signal s{{0, 10, 30}, {0.1, 1.0, 0.7, 2.0, 1.3, 5.0}, 2};
  std::array<double, 2> v{};
  align::interpolate(s, 10, v);
  EXPECT_EQ(v[0], 0.7);
  EXPECT_EQ(v[1], 2.0);
  align::interpolate(s, 30, v);  // the last sample, not a blend that rounds
  EXPECT_EQ(v[0], 1.3);
  align::interpolate(s, 20, v);
  EXPECT_NEAR(v[0], 1.0, 1e-12);
  EXPECT_NEAR(v[1], 3.5, 1e-12);
  align::interpolate(s, -5, v);  // clamped
  EXPECT_EQ(v[0], 0.1);
}

TEST(TeleopAlignTest, WristPosesAreInterpolatedBySlerp) {
  const double half_pi = std::acos(0.0);
  align::PoseTrack track{{0, 100},
                         {make_pose(rotation_from_euler_xyz(0, 0, 0), {0, 0, 0}),
                          make_pose(rotation_from_euler_xyz(0, 0, half_pi), {1, 2, 0})}};
  const Pose mid = align::interpolate_pose_at(track, 50);
  const Pose want = make_pose(rotation_from_euler_xyz(0, 0, half_pi / 2), {0.5, 1, 0});
  for (int i = 0; i < 16; ++i) EXPECT_NEAR(mid[i], want[i], 1e-12) << i;
  const Pose quarter = align::interpolate_pose_at(track, 25);
  EXPECT_NEAR(std::atan2(quarter[4], quarter[0]), half_pi / 4, 1e-12);
}

TEST(TeleopAlignTest, FrameTimelineFindsDuplicatesAndDrops) {
  //               0   1   2   3    4 (same t)  5 (same bytes)  6     7 (gap of 3 periods)
  const std::vector<int64_t> t = {0, 33, 66, 100, 100, 133, 166, 266};
  const std::vector<uint64_t> content = {1, 2, 3, 4, 5, 4, 6, 7};
  const auto tl = align::analyse_frames(t, content);
  EXPECT_EQ(tl.duplicated, 2);
  EXPECT_EQ(tl.kept, (std::vector<size_t>{0, 1, 2, 3, 6, 7}));
  EXPECT_NEAR(tl.period_ns, 33, 1);
  // 100 -> 166 is one missing frame (the repeated one), 166 -> 266 two.
  EXPECT_EQ(tl.dropped, 3);
}

TEST(TeleopAlignTest, NearestAndLatestBeforeMatching) {
  const std::vector<int64_t> frames = {10, 20, 30};
  const std::vector<int64_t> steps = {5, 14, 16, 25, 40};
  const auto nearest = align::match_frames(frames, steps, align::FrameMatch::kNearest);
  EXPECT_EQ(nearest[0].frame, 0u);
  EXPECT_EQ(nearest[0].error_ns, 5);
  EXPECT_EQ(nearest[1].frame, 0u);
  EXPECT_EQ(nearest[2].frame, 1u);
  EXPECT_EQ(nearest[3].frame, 1u);  // tie: the earlier frame
  EXPECT_EQ(nearest[4].frame, 2u);
  const auto latest = align::match_frames(frames, steps, align::FrameMatch::kLatest);
  EXPECT_EQ(latest[0].frame, align::kNoFrame);
  EXPECT_EQ(latest[2].frame, 0u);
  EXPECT_EQ(latest[2].error_ns, 6);
  EXPECT_EQ(latest[4].frame, 2u);
  const auto stats = align::error_stats(latest, 6);
  EXPECT_EQ(stats.violations, 2);  // no frame at 5, 10 ns at 40
  EXPECT_EQ(stats.first_violation, 0u);
}

TEST(TeleopAlignTest, NamedSecondsAcceptSecondsAndMilliseconds) {
  auto v = parse_named_seconds("cam_wrist=0.125,cam_left=30ms,leader=2s", "--latency");
  ASSERT_TRUE(v.ok()) << v.status().message;
  EXPECT_DOUBLE_EQ(v->at("cam_wrist"), 0.125);
  EXPECT_DOUBLE_EQ(v->at("cam_left"), 0.030);
  EXPECT_DOUBLE_EQ(v->at("leader"), 2.0);
  EXPECT_TRUE(parse_named_seconds("", "--latency")->empty());
  auto bad = parse_named_seconds("cam=fast", "--latency");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message.find("--latency: 'cam=fast'"), std::string::npos);
  EXPECT_FALSE(parse_named_seconds("=1", "--latency").ok());
  EXPECT_FALSE(parse_named_seconds("a=1,a=2", "--latency").ok());
}

// --- Log writer -------------------------------------------------------------------------------

struct CamSpec {
  std::string name;
  bool wrist = false;
  bool depth = true;
  std::string ext = ".png";
  int width = 32, height = 24;
  std::vector<int64_t> t_ns;       ///< logged times, one per frames.csv row
  std::vector<int> content;        ///< image index per row (default: the row index)
  std::vector<double> distortion;  ///< plumb_bob coefficients; empty: none
  bool frames_csv = true;          ///< else files named <t_ns>.png
};

struct EpisodeSpec {
  int samples = 80;  ///< joint/pose samples, every 10 ms from kT0
  std::vector<CamSpec> cameras;
  nlohmann::json meta = {{"robot", "franka"},
                         {"joint_names", {"j1", "j2", "j3"}},
                         {"language", "stack the blocks"},
                         {"task", "stack"},
                         {"success", true}};
  int seed = 0;
};

constexpr double kFx = 30, kFy = 29, kCx = 15.5, kCy = 11.5;
constexpr double kDepthScale = 0.001;

float leader_value(int seed, int i, int j) { return float(std::sin(0.05 * i + j + seed)); }
float follower_value(int seed, int i, int j) { return 0.9f * leader_value(seed, i, j) + 0.01f; }
float gripper_value(int seed, int i, bool leader) {
  return float(0.04 * (0.5 + 0.5 * std::cos(0.03 * i + seed))) + (leader ? 0.0f : 0.001f);
}
Pose ee_pose(int i) {
  return make_pose(rotation_from_euler_xyz(0.01 * i, 0.2, 0.03 * i), {0.4 + 0.001 * i, 0.1, 0.3});
}
Pose camera_to_base() { return make_pose(rotation_from_euler_xyz(2.0, 0.1, 0.5), {1.0, 0.2, 0.8}); }
Pose hand_eye() { return make_pose(rotation_from_euler_xyz(0, 0, 1.5), {0.05, 0, 0.04}); }

/// RGB noise image for (camera, content index): poorly compressible, so bit-exactness matters.
cv::Mat rgb_image(const CamSpec& cam, int content) {
  cv::Mat m(cam.height, cam.width, CV_8UC3);
  std::mt19937 rng(static_cast<unsigned>(content * 7919 + cam.name.size() * 31 + cam.width));
  for (int y = 0; y < m.rows; ++y)
    for (int x = 0; x < m.cols; ++x)
      m.at<cv::Vec3b>(y, x) = {uint8_t(rng()), uint8_t(rng()), uint8_t(rng())};
  return m;
}
cv::Mat depth_image(const CamSpec& cam, int content) {
  cv::Mat m(cam.height, cam.width, CV_16UC1);
  for (int y = 0; y < m.rows; ++y)
    for (int x = 0; x < m.cols; ++x)
      m.at<uint16_t>(y, x) =
          (x + y) % 7 == 0 ? 0 : uint16_t(300 + (content * 37 + x * 13 + y * 7) % 3000);
  return m;
}

std::string json_matrix(const Pose& p) {
  nlohmann::json rows = nlohmann::json::array();
  for (int r = 0; r < 4; ++r) rows.push_back({p[4 * r], p[4 * r + 1], p[4 * r + 2], p[4 * r + 3]});
  return rows.dump();
}

void write_text(const fs::path& file, const std::string& text) {
  fs::create_directories(file.parent_path());
  std::ofstream(file) << text;
}

std::string fmt(const char* format, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, format, v);
  return buf;
}

/// Writes one episode folder and returns its path.
fs::path write_episode(const fs::path& dir, const EpisodeSpec& spec) {
  fs::create_directories(dir);
  write_text(dir / "meta.json", spec.meta.dump(2));
  const auto& names = spec.meta.contains("joint_names") ? spec.meta["joint_names"]
                                                        : nlohmann::json{"j1", "j2", "j3"};
  for (const bool leader : {true, false}) {
    std::string csv = "t_ns";
    for (const auto& n : names) csv += "," + n.get<std::string>();
    csv += "\n";
    std::string grip = "t_ns,width\n";
    for (int i = 0; i < spec.samples; ++i) {
      const std::string t = std::to_string(kT0 + i * 10 * kMs);
      csv += t;
      for (size_t j = 0; j < names.size(); ++j)
        csv += "," + fmt("%.9g", leader ? leader_value(spec.seed, i, int(j))
                                        : follower_value(spec.seed, i, int(j)));
      csv += "\n";
      grip += t + "," + fmt("%.9g", gripper_value(spec.seed, i, leader)) + "\n";
    }
    write_text(dir / (leader ? "leader.csv" : "follower.csv"), csv);
    write_text(dir / (leader ? "leader_gripper.csv" : "follower_gripper.csv"), grip);
  }
  std::string ee = "t_ns,x,y,z,qw,qx,qy,qz\n";
  for (int i = 0; i < spec.samples; ++i) {
    const Pose p = ee_pose(i);
    const auto q =
        quaternion_from_rotation({p[0], p[1], p[2], p[4], p[5], p[6], p[8], p[9], p[10]});
    ee += std::to_string(kT0 + i * 10 * kMs);
    for (double v : {p[3], p[7], p[11], q[0], q[1], q[2], q[3]}) ee += "," + fmt("%.17g", v);
    ee += "\n";
  }
  write_text(dir / "ee_pose.csv", ee);
  for (const auto& cam : spec.cameras) {
    const fs::path cdir = dir / "cameras" / cam.name;
    nlohmann::json cj = {{"width", cam.width},
                         {"height", cam.height},
                         {"K", {{kFx, 0, kCx}, {0, kFy, kCy}, {0, 0, 1}}},
                         {"depth_scale", kDepthScale}};
    if (!cam.distortion.empty())
      cj["distortion"] = {{"model", "plumb_bob"}, {"coeffs", cam.distortion}};
    if (cam.wrist)
      cj["hand_eye"] = nlohmann::json::parse(json_matrix(hand_eye()));
    else
      cj["camera_to_base"] = nlohmann::json::parse(json_matrix(camera_to_base()));
    write_text(cdir / "camera.json", cj.dump(2));
    fs::create_directories(cdir / "color");
    if (cam.depth) fs::create_directories(cdir / "depth");
    std::string index = cam.depth ? "t_ns,color,depth\n" : "t_ns,color\n";
    for (size_t k = 0; k < cam.t_ns.size(); ++k) {
      const int content = cam.content.empty() ? int(k) : cam.content[k];
      const std::string stem = cam.frames_csv ? std::to_string(k) : std::to_string(cam.t_ns[k]);
      const std::string color = "color/" + stem + cam.ext, depth = "depth/" + stem + ".png";
      cv::Mat bgr;
      cv::cvtColor(rgb_image(cam, content), bgr, cv::COLOR_RGB2BGR);
      cv::imwrite((cdir / color).string(), bgr);
      if (cam.depth) cv::imwrite((cdir / depth).string(), depth_image(cam, content));
      index += std::to_string(cam.t_ns[k]) + "," + color + (cam.depth ? "," + depth : "") + "\n";
    }
    if (cam.frames_csv) write_text(cdir / "frames.csv", index);
  }
  return dir;
}

/// Frame times every `period` ms from kT0 + first ms, with a deterministic jitter of up to
/// `jitter` ms (none on the first frame).
std::vector<int64_t> frame_times(int count, int64_t first_ms, int64_t period_ms, int64_t jitter_ms,
                                 int seed = 1) {
  std::vector<int64_t> t;
  std::mt19937 rng(static_cast<unsigned>(seed));
  for (int k = 0; k < count; ++k) {
    const int64_t j = k == 0 || jitter_ms == 0
                          ? 0
                          : int64_t(rng() % uint32_t(2 * jitter_ms * 1000 + 1)) - jitter_ms * 1000;
    t.push_back(kT0 + (first_ms + k * period_ms) * kMs + j * 1000);  // jitter in µs steps
  }
  return t;
}

EpisodeSpec two_camera_episode(int seed = 0) {
  EpisodeSpec spec;
  spec.seed = seed;
  CamSpec left{.name = "cam_left"};
  left.t_ns = frame_times(12, 50, 50, 4, seed + 1);
  CamSpec wrist{.name = "cam_wrist", .wrist = true, .ext = ".jpg"};
  wrist.t_ns = frame_times(12, 50, 50, 4, seed + 2);
  spec.cameras = {left, wrist};
  return spec;
}

TeleopOptions options_for(const fs::path& log, double rate = 20) {
  TeleopOptions o;
  o.log_dir = log;
  o.rate_hz = rate;
  return o;
}

pmp::Result<IngestSummary> ingest(const TeleopOptions& options, const fs::path& out,
                                  bool skip_bad = false) {
  return testing::run_source(make_teleop_source(options), out, 2, skip_bad);
}

using testing::read_stream;

// --- Conversion -------------------------------------------------------------------------------

TEST(TeleopIngestTest, ConvertsAlignedStreamsBitExactly) {
  testing::TempDir tmp;
  const EpisodeSpec spec = two_camera_episode();
  write_episode(tmp / "logs" / "ep_000", spec);
  auto summary = ingest(options_for(tmp / "logs"), tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(tmp / "ds");
  ASSERT_TRUE(ds.ok()) << ds.status().message;
  const auto& ep = (*ds)->episodes().at(0);
  // Window: from the first frames (50 ms) to the last joint sample (790 ms) or last frame
  // (600 ms ± 4): steps every 50 ms from 50 ms while within both.
  const auto ts = read_stream<int64_t>(**ds, 0, "timestamp");
  ASSERT_GE(ts.size(), 10u);
  for (size_t s = 0; s < ts.size(); ++s) EXPECT_EQ(ts[s], kT0 + int64_t(50 + 50 * s) * kMs);
  const size_t steps = ts.size();
  EXPECT_EQ(ep.num_steps, int64_t(steps));

  // Steps land on joint samples (every 10 ms), so actions and state are the logged floats.
  const auto actions = read_stream<float>(**ds, 0, "actions");
  const auto state = read_stream<float>(**ds, 0, "state");
  ASSERT_EQ(actions.size(), steps * 4);
  for (size_t s = 0; s < steps; ++s) {
    const int i = int(5 + 5 * s);
    for (int j = 0; j < 3; ++j) {
      EXPECT_EQ(actions[4 * s + j], leader_value(0, i, j)) << s;
      EXPECT_EQ(state[4 * s + j], follower_value(0, i, j)) << s;
    }
    EXPECT_EQ(actions[4 * s + 3], gripper_value(0, i, true));
    EXPECT_EQ(state[4 * s + 3], gripper_value(0, i, false));
  }

  // Images: frame k for step k (jitter 4 ms < half period), PNG bit-exact, JPEG as decoded.
  const auto rgb_left = read_stream<uint8_t>(**ds, 0, "rgb/cam_left");
  const auto rgb_wrist = read_stream<uint8_t>(**ds, 0, "rgb/cam_wrist");
  const auto depth = read_stream<float>(**ds, 0, "depth/cam_left");
  const size_t pixels = 32 * 24;
  for (size_t s = 0; s < steps; ++s) {
    const cv::Mat want = rgb_image(spec.cameras[0], int(s));
    ASSERT_EQ(0, std::memcmp(rgb_left.data() + s * pixels * 3, want.data, pixels * 3)) << s;
    cv::Mat jpeg = cv::imread(
        (tmp / "logs/ep_000/cameras/cam_wrist/color" / (std::to_string(s) + ".jpg")).string());
    cv::cvtColor(jpeg, jpeg, cv::COLOR_BGR2RGB);
    ASSERT_EQ(0, std::memcmp(rgb_wrist.data() + s * pixels * 3, jpeg.data, pixels * 3)) << s;
    const cv::Mat d = depth_image(spec.cameras[0], int(s));
    for (size_t p = 0; p < pixels; ++p)
      ASSERT_NEAR(depth[s * pixels + p], d.at<uint16_t>(int(p)) * kDepthScale, 1e-6);
  }

  // Extrinsics: static = camera_to_base; wrist = ee pose at the frame's capture time (slerp
  // between the 10 ms samples) * hand_eye.
  const auto ext_left = read_stream<float>(**ds, 0, "extrinsics/cam_left");
  const auto ext_wrist = read_stream<float>(**ds, 0, "extrinsics/cam_wrist");
  for (size_t s = 0; s < steps; ++s) {
    const Pose st = camera_to_base();
    for (int e = 0; e < 16; ++e) EXPECT_EQ(ext_left[16 * s + e], float(st[e]));
    const int64_t tf = spec.cameras[1].t_ns[s] - kT0;
    const int i = int(tf / (10 * kMs));
    const double w = double(tf - i * 10 * kMs) / double(10 * kMs);
    const Pose want = multiply(interpolate_pose(ee_pose(i), ee_pose(i + 1), w), hand_eye());
    for (int e = 0; e < 16; ++e) EXPECT_NEAR(ext_wrist[16 * s + e], want[e], 2e-6) << s << " " << e;
  }

  // Cameras, language, metadata, alignment statistics.
  ASSERT_EQ(ep.cameras.count("cam_left"), 1u);
  const auto& k = ep.cameras.at("cam_left");
  EXPECT_EQ(k.fx, kFx);
  EXPECT_EQ(k.cy, kCy);
  EXPECT_EQ(k.width, 32);
  EXPECT_EQ(k.distortion_model, "none");
  ASSERT_EQ(ep.language.size(), 1u);
  EXPECT_EQ(ep.language[0].text, "stack the blocks");
  EXPECT_EQ(ep.language[0].task, "stack");
  EXPECT_EQ(ep.language[0].end, int64_t(steps));
  EXPECT_EQ(ep.metadata["success"], true);
  EXPECT_EQ(ep.metadata["robot"], "franka");
  const auto& al = ep.metadata["alignment"]["cam_left"];
  double max_jitter = 0, sum = 0;
  for (size_t s = 0; s < steps; ++s) {
    const double e = std::abs(double(spec.cameras[0].t_ns[s] - ts[s])) * 1e-6;
    max_jitter = std::max(max_jitter, e);
    sum += e;
  }
  EXPECT_NEAR(al["max_ms"].get<double>(), max_jitter, 1e-9);
  EXPECT_NEAR(al["mean_ms"].get<double>(), sum / double(steps), 1e-9);
  EXPECT_EQ(al["dropped"], 0);
  EXPECT_EQ(al["duplicated"], 0);
  EXPECT_EQ(summary->details["ep_000"]["alignment"]["cam_left"]["max_ms"], al["max_ms"]);
}

TEST(TeleopIngestTest, InterpolatesJointsBetweenSamples) {
  testing::TempDir tmp;
  EpisodeSpec spec = two_camera_episode();
  spec.cameras[0].t_ns = frame_times(12, 53, 50, 0);  // steps at 53 ms + 50k: between samples
  spec.cameras[1].t_ns = frame_times(12, 53, 50, 0);
  write_episode(tmp / "logs" / "ep", spec);
  auto summary = ingest(options_for(tmp / "logs"), tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(tmp / "ds");
  const auto actions = read_stream<float>(**ds, 0, "actions");
  for (size_t s = 0; s * 4 < actions.size(); ++s) {
    const int i = int(5 + 5 * s);  // 53 ms = sample 5 + 0.3
    const double want =
        leader_value(0, i, 1) + 0.3 * (leader_value(0, i + 1, 1) - leader_value(0, i, 1));
    EXPECT_NEAR(actions[4 * s + 1], want, 1e-6);
  }
}

TEST(TeleopIngestTest, ExtraStreamLogsBecomeInterpolatedStreams) {
  testing::TempDir tmp;
  for (int e = 0; e < 2; ++e) {
    EpisodeSpec spec = two_camera_episode(e);
    spec.cameras[0].t_ns = frame_times(12, 53, 50, 0);
    spec.cameras[1].t_ns = frame_times(12, 53, 50, 0);
    const fs::path ep = write_episode(tmp / "logs" / ("ep" + std::to_string(e)), spec);
    std::string csv = "t_ns,fx,fy\n";
    for (int i = 0; i < spec.samples; ++i)
      csv += std::to_string(kT0 + i * 10 * kMs) + "," + std::to_string(i) + "," +
             std::to_string(100 * e - i) + "\n";
    write_text(ep / "streams" / "wrench.csv", csv);
  }
  auto summary = ingest(options_for(tmp / "logs"), tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(tmp / "ds");
  ASSERT_TRUE(ds.ok());
  const auto* spec = (*ds)->stream("wrench");
  ASSERT_NE(spec, nullptr);
  EXPECT_EQ(spec->shape, (std::vector<int64_t>{2}));
  EXPECT_EQ(spec->attrs["columns"], (nlohmann::json{"fx", "fy"}));
  for (int e = 0; e < 2; ++e) {
    const auto w = read_stream<float>(**ds, e, "wrench");
    ASSERT_EQ(int64_t(w.size()), 2 * (*ds)->episodes()[size_t(e)].num_steps);
    for (size_t s = 0; 2 * s < w.size(); ++s) {
      const double i = 5.3 + 5.0 * double(s);  // 53 ms + 50 ms steps, samples every 10 ms
      EXPECT_NEAR(w[2 * s], i, 1e-4) << "episode " << e << " step " << s;
      EXPECT_NEAR(w[2 * s + 1], 100 * e - i, 1e-4);
    }
  }
}

TEST(TeleopBadInputTest, ExtraStreamLogsMustMatchTheFirstEpisode) {
  testing::TempDir tmp;
  for (int e = 0; e < 2; ++e) {
    const fs::path ep =
        write_episode(tmp / "logs" / ("ep" + std::to_string(e)), two_camera_episode(e));
    std::string csv = e == 0 ? "t_ns,fx,fy\n" : "t_ns,fx\n";
    for (int i = 0; i < 80; ++i)
      csv += std::to_string(kT0 + i * 10 * kMs) + (e == 0 ? ",1,2\n" : ",1\n");
    write_text(ep / "streams" / "wrench.csv", csv);
  }
  IngestOptions io;
  io.threads = 1;
  auto source = make_teleop_source(options_for(tmp / "logs"));
  ASSERT_TRUE(source.ok());
  auto summary = run_ingest(**source, tmp / "ds", io);
  ASSERT_FALSE(summary.ok());
  EXPECT_NE(summary.status().message.find("wrench.csv"), std::string::npos)
      << summary.status().message;
  // A reserved or malformed name is refused with the file.
  testing::TempDir bad;
  const fs::path ep = write_episode(bad / "logs" / "ep", two_camera_episode());
  write_text(ep / "streams" / "state.csv", "t_ns,a\n1,0\n");
  auto refused = make_teleop_source(options_for(bad / "logs"));
  std::string message = refused.ok() ? "" : refused.status().message;
  if (refused.ok()) {
    auto r = run_ingest(**refused, bad / "ds", io);
    message = r.ok() ? "" : r.status().message;
  }
  EXPECT_NE(message.find("streams/state.csv"), std::string::npos) << message;
}

TEST(TeleopIngestTest, ReportsDroppedAndDuplicatedFramesAndUsesNeighbours) {
  testing::TempDir tmp;
  EpisodeSpec spec = two_camera_episode();
  CamSpec& cam = spec.cameras[0];
  cam.t_ns = frame_times(16, 50, 50, 0);
  cam.content.resize(16);
  for (int k = 0; k < 16; ++k) cam.content[k] = k;
  cam.t_ns.erase(cam.t_ns.begin() + 5);  // dropped: no frame near 300 ms
  cam.content.erase(cam.content.begin() + 5);
  cam.t_ns.insert(cam.t_ns.begin() + 9, cam.t_ns[8]);  // a second row at 500 ms
  cam.content.insert(cam.content.begin() + 9, 99);
  cam.content[12] = cam.content[11];  // the recorder repeated the 600 ms image at 650 ms
  spec.cameras[1].t_ns = frame_times(16, 50, 50, 0);
  write_episode(tmp / "logs" / "ep", spec);
  TeleopOptions o = options_for(tmp / "logs");
  o.tolerance_ns = 50 * kMs;
  auto summary = ingest(o, tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  const auto& al = summary->details["ep"]["alignment"]["cam_left"];
  EXPECT_EQ(al["duplicated"], 2) << al.dump();
  EXPECT_EQ(al["dropped"], 2) << al.dump();
  EXPECT_EQ(al["max_ms"], 50.0);
  ASSERT_FALSE(summary->warnings.empty());
  EXPECT_NE(summary->warnings[0].find("2 dropped, 2 duplicated"), std::string::npos);
  auto ds = Dataset::open(tmp / "ds");
  const auto rgb = read_stream<uint8_t>(**ds, 0, "rgb/cam_left");
  const size_t bytes = 32 * 24 * 3;
  auto image_at = [&](size_t step) { return rgb.data() + step * bytes; };
  // Step 5 (300 ms): its frame is missing; the tie goes to the earlier frame (250 ms).
  EXPECT_EQ(0, std::memcmp(image_at(5), rgb_image(cam, 4).data, bytes));
  // Step 9 (500 ms): the second row at that time (image 99) is ignored, the first one wins.
  EXPECT_EQ(0, std::memcmp(image_at(9), rgb_image(cam, 9).data, bytes));
  // Step 12 (650 ms): the repeated image is not a capture at 650 ms; its neighbour is used.
  EXPECT_EQ(0, std::memcmp(image_at(12), rgb_image(cam, 11).data, bytes));
}

TEST(TeleopIngestTest, LatencyAndClockOffsetsMoveFramesOntoTheRobotClock) {
  testing::TempDir tmp;
  EpisodeSpec spec = two_camera_episode();
  // The camera PC's clock runs 25 ms ahead and the camera reports 15 ms after capture. Frames
  // start before the joint logs, so the steps (from the joints' first sample) do not follow
  // the frames.
  for (auto& cam : spec.cameras) {
    cam.t_ns = frame_times(16, -100, 50, 0);
    for (auto& t : cam.t_ns) t += 40 * kMs;
  }
  spec.meta["machines"] = {
      {"camera_pc", {{"clock_offset_ns", -25 * kMs}, {"streams", {"cam_left", "cam_wrist"}}}}};
  write_episode(tmp / "logs" / "ep", spec);
  auto max_error = [&](const TeleopOptions& o, const std::string& out) {
    auto s = ingest(o, tmp / out);
    EXPECT_TRUE(s.ok()) << s.status().message;
    return s.ok() ? s->details["ep"]["alignment"]["cam_left"]["max_ms"].get<double>() : -1.0;
  };
  TeleopOptions o = options_for(tmp / "logs");
  EXPECT_NEAR(max_error(o, "clock_only"), 15.0, 1e-9);
  o.latency_s = {{"cam_left", 0.015}, {"cam_wrist", 0.015}};
  EXPECT_NEAR(max_error(o, "both"), 0.0, 1e-9);
  o.latency_s.clear();
  o.clock_offset_s = {{"camera_pc", -0.040}};  // the flag overrides meta.json
  EXPECT_NEAR(max_error(o, "flag"), 0.0, 1e-9);
  auto ds = Dataset::open(tmp / "flag");
  const auto rgb = read_stream<uint8_t>(**ds, 0, "rgb/cam_left");
  EXPECT_EQ(0, std::memcmp(rgb.data(), rgb_image(spec.cameras[0], 2).data, 32 * 24 * 3));
  o.clock_offset_s = {{"no_such_pc", 0.1}};
  auto bad = ingest(o, tmp / "bad");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message.find("--clock-offset: 'no_such_pc'"), std::string::npos);
  o.clock_offset_s.clear();
  o.latency_s = {{"cam_lefty", 0.1}};
  bad = ingest(o, tmp / "bad2");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message.find("--latency: 'cam_lefty'"), std::string::npos);
}

TEST(TeleopIngestTest, ToleranceRejectsEpisodeUnlessKeepViolations) {
  testing::TempDir tmp;
  EpisodeSpec spec = two_camera_episode();
  auto& t = spec.cameras[1].t_ns;
  t = frame_times(12, 50, 50, 0);
  t.erase(t.begin() + 4, t.begin() + 7);  // 200..350 ms missing: 100 ms from the nearest frame
  spec.cameras[1].content = {0, 1, 2, 3, 7, 8, 9, 10, 11};
  write_episode(tmp / "logs" / "ep_bad", spec);
  auto rejected = ingest(options_for(tmp / "logs"), tmp / "ds");
  ASSERT_FALSE(rejected.ok());
  const std::string& m = rejected.status().message;
  EXPECT_NE(m.find("episode 'ep_bad'"), std::string::npos) << m;
  EXPECT_NE(m.find("camera 'cam_wrist' at step 5"), std::string::npos) << m;
  EXPECT_NE(m.find("100.0 ms away (tolerance 50.0 ms)"), std::string::npos) << m;

  TeleopOptions o = options_for(tmp / "logs");
  o.keep_violations = true;
  auto kept = ingest(o, tmp / "ds2");
  ASSERT_TRUE(kept.ok()) << kept.status().message;
  EXPECT_EQ(kept->details["ep_bad"]["alignment"]["cam_wrist"]["violations"], 1);
  bool warned = false;
  for (const auto& w : kept->warnings)
    warned |= w.find("camera 'cam_wrist' at step 5") != std::string::npos;
  EXPECT_TRUE(warned);
}

TEST(TeleopIngestTest, ReferenceCameraAndLatestBeforeMatching) {
  testing::TempDir tmp;
  EpisodeSpec spec = two_camera_episode();
  spec.cameras[1].t_ns = frame_times(12, 70, 50, 0);  // wrist frames 20 ms after the left ones
  spec.cameras[1].frames_csv = false;                 // and named by capture time
  write_episode(tmp / "logs" / "ep", spec);
  TeleopOptions o = options_for(tmp / "logs");
  o.reference_camera = "cam_wrist";
  o.latest_frame = true;
  auto summary = ingest(o, tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(tmp / "ds");
  const auto ts = read_stream<int64_t>(**ds, 0, "timestamp");
  ASSERT_EQ(ts.size(), 11u);  // the left camera's last frame (≈ 600 ms) ends the window
  for (size_t s = 0; s < ts.size(); ++s) EXPECT_EQ(ts[s], spec.cameras[1].t_ns[s]);
  const auto& al = summary->details["ep"]["alignment"];
  EXPECT_EQ(al["cam_wrist"]["max_ms"], 0.0);
  // Latest-before: the left frame captured at or before each wrist frame (≈ 20 ms earlier).
  EXPECT_LE(al["cam_left"]["max_ms"].get<double>(), 24.0 + 1e-9);
  const auto rgb = read_stream<uint8_t>(**ds, 0, "rgb/cam_left");
  for (size_t s = 0; s < ts.size(); ++s) {
    size_t k = 0;
    while (k + 1 < spec.cameras[0].t_ns.size() && spec.cameras[0].t_ns[k + 1] <= ts[s]) ++k;
    EXPECT_EQ(0, std::memcmp(rgb.data() + s * 32 * 24 * 3, rgb_image(spec.cameras[0], int(k)).data,
                             32 * 24 * 3))
        << s;
  }
}

TEST(TeleopIngestTest, SingleEpisodeFolderIsOneEpisode) {
  testing::TempDir tmp;
  write_episode(tmp / "logs" / "ep_42", two_camera_episode());
  auto summary = ingest(options_for(tmp.path() / "logs" / "ep_42" / ""), tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(tmp / "ds");
  ASSERT_EQ((*ds)->episodes().size(), 1u);
  EXPECT_EQ((*ds)->episodes()[0].key, "ep_42");
}

TEST(TeleopIngestTest, CameraFileOverridesCameraJson) {
  testing::TempDir tmp;
  write_episode(tmp / "logs" / "ep", two_camera_episode());
  write_text(
      tmp / "cameras.json",
      R"({"cameras": {"cam_left": {"camera_to_world": [[1,0,0,0.5],[0,1,0,0],[0,0,1,2],[0,0,0,1]],
                                          "K": [[31,0,16],[0,30,12],[0,0,1]], "width": 32, "height": 24}}})");
  TeleopOptions o = options_for(tmp / "logs");
  o.cameras_file = tmp / "cameras.json";
  auto summary = ingest(o, tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(tmp / "ds");
  const auto ext = read_stream<float>(**ds, 0, "extrinsics/cam_left");
  EXPECT_EQ(ext[3], 0.5f);
  EXPECT_EQ(ext[11], 2.0f);
  EXPECT_EQ(ext[0], 1.0f);
  const auto& k = (*ds)->episodes()[0].cameras.at("cam_left");
  EXPECT_EQ(k.fx, 31);
  EXPECT_EQ(k.cx, 16);
  o.cameras_file = tmp / "missing.json";
  EXPECT_FALSE(make_teleop_source(o).ok());
}

// --- Undistortion -----------------------------------------------------------------------------

TEST(TeleopIngestTest, UndistortionRestoresPinholeGeometryAndDepthValues) {
  testing::TempDir tmp;
  const int w = 160, h = 120;
  const double fx = 140, fy = 138, cx = 79.5, cy = 59.5;
  const std::vector<double> dist = {-0.28, 0.09, 0.001, -0.0015, 0.0};
  EpisodeSpec spec;
  CamSpec cam{.name = "cam_left", .width = w, .height = h};
  cam.t_ns = frame_times(6, 50, 50, 0);
  cam.distortion = dist;
  spec.cameras = {cam};
  spec.samples = 40;
  write_episode(tmp / "logs" / "ep", spec);

  // Replace the images with a rendered distorted view of blobs at known pinhole positions: each
  // distorted pixel shows what the ideal camera sees at its undistorted position.
  std::vector<cv::Point2d> centres;
  for (int gy = 0; gy < 5; ++gy)
    for (int gx = 0; gx < 7; ++gx) centres.emplace_back(20 + gx * 20, 20 + gy * 20);
  std::vector<cv::Point2f> pixels;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) pixels.emplace_back(float(x), float(y));
  std::vector<cv::Point2f> ideal;
  const cv::Matx33d K(fx, 0, cx, 0, fy, cy, 0, 0, 1);
  cv::undistortPoints(pixels, ideal, K, dist, cv::noArray(), K);
  cv::Mat bgr(h, w, CV_8UC3), depth(h, w, CV_16UC1);
  const std::vector<uint16_t> levels = {0, 800, 1200, 2500};
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const cv::Point2f p = ideal[size_t(y * w + x)];
      double v = 0;
      for (const auto& c : centres)
        v += std::exp(-((p.x - c.x) * (p.x - c.x) + (p.y - c.y) * (p.y - c.y)) / (2 * 2.0 * 2.0));
      const uint8_t g = uint8_t(std::lround(std::min(1.0, v) * 255));
      bgr.at<cv::Vec3b>(y, x) = {g, g, g};
      depth.at<uint16_t>(y, x) = levels[size_t((x / 9 + y / 7) % 4)];
    }
  const fs::path cdir = tmp / "logs/ep/cameras/cam_left";
  nlohmann::json cj = nlohmann::json::parse(std::ifstream(cdir / "camera.json"));
  cj["K"] = {{fx, 0, cx}, {0, fy, cy}, {0, 0, 1}};
  write_text(cdir / "camera.json", cj.dump());
  for (int k = 0; k < 6; ++k) {
    cv::imwrite((cdir / "color" / (std::to_string(k) + ".png")).string(), bgr);
    cv::imwrite((cdir / "depth" / (std::to_string(k) + ".png")).string(), depth);
  }
  auto summary = ingest(options_for(tmp / "logs"), tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(tmp / "ds");
  const auto& k = (*ds)->episodes()[0].cameras.at("cam_left");
  EXPECT_EQ(k.distortion_model, "none");
  EXPECT_TRUE(k.distortion.empty());
  EXPECT_EQ(k.fx, fx);
  EXPECT_EQ(summary->details["ep"]["alignment"]["cam_left"]["undistorted"], true);

  // Blob centroids in the stored (undistorted) image sit at the pinhole positions.
  auto rgb = (*ds)->read_array(0, "rgb/cam_left", 0, 1);
  ASSERT_TRUE(rgb.ok());
  const uint8_t* img = rgb->as<uint8_t>().data();
  double worst = 0;
  for (const auto& c : centres) {
    double sx = 0, sy = 0, sw = 0;
    for (int y = int(c.y) - 6; y <= int(c.y) + 6; ++y)
      for (int x = int(c.x) - 6; x <= int(c.x) + 6; ++x) {
        const double v = img[(y * w + x) * 3];
        sx += v * x, sy += v * y, sw += v;
      }
    ASSERT_GT(sw, 0);
    worst = std::max(worst, std::hypot(sx / sw - c.x, sy / sw - c.y));
  }
  EXPECT_LT(worst, 0.5);
  // And the distorted input really was distorted: its blobs are elsewhere (corner one).
  EXPECT_GT(std::hypot(ideal[0].x - 0.0, ideal[0].y - 0.0), 2.0);

  // Depth: nearest-neighbour remap, so only values the sensor gave (or 0) appear.
  auto d = (*ds)->read_array(0, "depth/cam_left", 0, 1);
  ASSERT_TRUE(d.ok());
  std::set<float> allowed;
  for (uint16_t l : levels) allowed.insert(float(l * kDepthScale));
  for (float v : d->as<float>()) ASSERT_TRUE(allowed.count(v)) << v;
}

// --- Bad input --------------------------------------------------------------------------------

/// Writes a good episode, lets `damage` break it, ingests, returns the error message.
std::string error_after(const std::function<void(const fs::path&)>& damage,
                        EpisodeSpec spec = two_camera_episode()) {
  testing::TempDir tmp;
  const fs::path ep = write_episode(tmp / "logs" / "ep_7", spec);
  damage(ep);
  auto s = ingest(options_for(tmp / "logs"), tmp / "ds");
  EXPECT_FALSE(s.ok());
  return s.ok() ? "" : s.status().message;
}

TEST(TeleopBadInputTest, MissingMetaField) {
  EpisodeSpec spec = two_camera_episode();
  spec.meta.erase("language");
  const auto m = error_after([](const fs::path&) {}, spec);
  EXPECT_NE(m.find("ep_7/meta.json: field 'language': missing"), std::string::npos) << m;
  spec = two_camera_episode();
  spec.meta["joint_names"] = "j1";
  const auto m2 = error_after([](const fs::path&) {}, spec);
  EXPECT_NE(m2.find("field 'joint_names': expected a non-empty array"), std::string::npos) << m2;
}

TEST(TeleopBadInputTest, NonMonotonicTimestampsNameFileAndLine) {
  auto m = error_after([](const fs::path& ep) {
    std::ifstream in(ep / "follower.csv");
    std::vector<std::string> lines;
    for (std::string l; std::getline(in, l);) lines.push_back(l);
    std::swap(lines[4], lines[5]);
    std::ofstream out(ep / "follower.csv");
    for (const auto& l : lines) out << l << "\n";
  });
  EXPECT_NE(m.find("episode 'ep_7'"), std::string::npos) << m;
  EXPECT_NE(m.find("follower.csv: line 6: timestamps not increasing"), std::string::npos) << m;
  m = error_after([](const fs::path& ep) {
    const fs::path index = ep / "cameras/cam_left/frames.csv";
    std::ifstream in(index);
    std::vector<std::string> lines;
    for (std::string l; std::getline(in, l);) lines.push_back(l);
    std::swap(lines[2], lines[3]);
    std::ofstream out(index);
    for (const auto& l : lines) out << l << "\n";
  });
  EXPECT_NE(m.find("cam_left/frames.csv: line 4: timestamps not monotonic"), std::string::npos)
      << m;
}

TEST(TeleopBadInputTest, UnreadableAndWrongSizedImages) {
  auto m = error_after([](const fs::path& ep) {
    std::ofstream(ep / "cameras/cam_wrist/color/3.jpg", std::ios::trunc) << "not a jpeg";
  });
  EXPECT_NE(m.find("cam_wrist/color/3.jpg: cannot decode"), std::string::npos) << m;
  m = error_after([](const fs::path& ep) {
    cv::imwrite((ep / "cameras/cam_left/depth/2.png").string(),
                cv::Mat(10, 10, CV_16UC1, cv::Scalar(5)));
  });
  EXPECT_NE(m.find("cam_left/depth/2.png: image is 10x10, camera.json says 32x24"),
            std::string::npos)
      << m;
  m = error_after([](const fs::path& ep) {
    cv::imwrite((ep / "cameras/cam_left/depth/2.png").string(),
                cv::Mat(24, 32, CV_8UC1, cv::Scalar(5)));
  });
  EXPECT_NE(m.find("expected 1 channel of uint16"), std::string::npos) << m;
  m = error_after([](const fs::path& ep) { fs::remove(ep / "cameras/cam_left/color/1.png"); });
  EXPECT_NE(m.find("cam_left/color/1.png: cannot open"), std::string::npos) << m;
}

TEST(TeleopBadInputTest, BrokenCsvAndCameraFiles) {
  auto m = error_after([](const fs::path& ep) {
    std::ofstream(ep / "leader.csv", std::ios::app) << "1800000000000000000,0.1\n";
  });
  EXPECT_NE(m.find("leader.csv: line 82: expected 4 values, got 2"), std::string::npos) << m;
  m = error_after([](const fs::path& ep) {
    std::ofstream(ep / "leader.csv", std::ios::trunc) << "t_ns,a,b,c\n1,0,0,0\n2,0,0,0\n";
  });
  EXPECT_NE(m.find("header columns after t_ns are 'a,b,c', meta.json names 'j1,j2,j3'"),
            std::string::npos)
      << m;
  m = error_after([](const fs::path& ep) {
    std::ofstream(ep / "ee_pose.csv", std::ios::app) << "1800000000000000000,0,0,0,nan,0,0,1\n";
  });
  EXPECT_NE(m.find("ee_pose.csv: line 82: column 'qw': 'nan' is not a finite number"),
            std::string::npos)
      << m;
  m = error_after([](const fs::path& ep) {
    auto j = nlohmann::json::parse(std::ifstream(ep / "cameras/cam_left/camera.json"));
    j.erase("K");
    std::ofstream(ep / "cameras/cam_left/camera.json", std::ios::trunc) << j.dump();
  });
  EXPECT_NE(m.find("cam_left/camera.json: field 'K': missing"), std::string::npos) << m;
  m = error_after([](const fs::path& ep) {
    auto j = nlohmann::json::parse(std::ifstream(ep / "cameras/cam_left/camera.json"));
    j.erase("depth_scale");
    std::ofstream(ep / "cameras/cam_left/camera.json", std::ios::trunc) << j.dump();
  });
  EXPECT_NE(m.find("field 'depth_scale': missing"), std::string::npos) << m;
  m = error_after([](const fs::path& ep) { fs::remove(ep / "ee_pose.csv"); });
  EXPECT_NE(m.find("ee_pose.csv: cannot open"), std::string::npos) << m;
}

TEST(TeleopBadInputTest, SkipBadListsTheEpisodeAndWritesTheRest) {
  testing::TempDir tmp;
  write_episode(tmp / "logs" / "ep_0", two_camera_episode(0));
  write_episode(tmp / "logs" / "ep_1", two_camera_episode(1));
  write_episode(tmp / "logs" / "ep_2", two_camera_episode(2));
  std::ofstream(tmp / "logs/ep_1/cameras/cam_left/color/4.png", std::ios::trunc) << "xx";
  auto s = ingest(options_for(tmp / "logs"), tmp / "ds", /*skip_bad=*/true);
  ASSERT_TRUE(s.ok()) << s.status().message;
  ASSERT_EQ(s->skipped.size(), 1u);
  EXPECT_EQ(s->skipped[0].key, "ep_1");
  EXPECT_NE(s->skipped[0].reason.find("color/4.png"), std::string::npos);
  auto ds = Dataset::open(tmp / "ds");
  ASSERT_EQ((*ds)->episodes().size(), 2u);
  EXPECT_EQ((*ds)->episodes()[1].key, "ep_2");
}

// --- CLI --------------------------------------------------------------------------------------

using testing::pmp_binary;

TEST(TeleopCliTest, ResumesAndShardsMergeToTheFullRun) {
  testing::TempDir tmp;
  for (int e = 0; e < 3; ++e)
    write_episode(tmp / "logs" / ("ep_" + std::to_string(e)), two_camera_episode(e));
  const std::string logs = testing::quote((tmp / "logs").string());
  auto run = [&](const std::string& args) {
    return testing::run_pmp(pmp_binary(), tmp.path(), args);
  };
  auto r = run("ingest teleop " + logs + " " + testing::quote((tmp / "full").string()) +
               " --rate 20 --latency cam_wrist=1ms --max-episodes 1");
  ASSERT_EQ(r.rc, 0) << r.err;
  EXPECT_NE(r.out.find("alignment"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("cam_wrist"), std::string::npos) << r.out;
  EXPECT_EQ((*Dataset::open(tmp / "full"))->episodes().size(), 1u);
  r = run("ingest teleop " + logs + " " + testing::quote((tmp / "full").string()) +
          " --rate 20 --latency cam_wrist=1ms --json");
  ASSERT_EQ(r.rc, 0) << r.err;
  const auto json = nlohmann::json::parse(r.out);
  EXPECT_EQ(json["episodes_present"], 1);
  EXPECT_EQ(json["episodes_written"], 2);
  for (const char* shard : {"0/2", "1/2"}) {
    r = run("ingest teleop " + logs + " " +
            testing::quote((tmp / ("s" + std::string(1, shard[0]))).string()) +
            " --rate 20 --latency cam_wrist=1ms --shard " + shard);
    ASSERT_EQ(r.rc, 0) << r.err;
  }
  r = run("merge " + testing::quote((tmp / "merged").string()) + " " +
          testing::quote((tmp / "s0").string()) + " " + testing::quote((tmp / "s1").string()));
  ASSERT_EQ(r.rc, 0) << r.err;
  auto full = Dataset::open(tmp / "full");
  auto merged = Dataset::open(tmp / "merged");
  ASSERT_TRUE(merged.ok());
  std::set<std::string> full_keys, merged_keys;
  for (const auto& e : (*full)->episodes()) full_keys.insert(e.key);
  for (const auto& e : (*merged)->episodes()) merged_keys.insert(e.key);
  EXPECT_EQ(full_keys, merged_keys);
  for (const auto& e : (*merged)->episodes()) {
    const auto* f = (*full)->manifest().find_episode(e.key);
    ASSERT_NE(f, nullptr);
    for (const auto& [stream, spec] : (*full)->manifest().streams) {
      auto a = (*full)->read_array(f->index, stream);
      auto b = (*merged)->read_array(e.index, stream);
      ASSERT_TRUE(a.ok() && b.ok()) << stream;
      EXPECT_EQ(a->bytes, b->bytes) << e.key << " " << stream;
    }
    EXPECT_EQ(f->metadata, e.metadata);
  }
}

TEST(TeleopCliTest, CommitEveryBatchesCommitsAndEndsWithTheSameEpisodes) {
  testing::TempDir tmp;
  for (int e = 0; e < 3; ++e)
    write_episode(tmp / "logs" / ("ep_" + std::to_string(e)), two_camera_episode(e));
  const std::string logs = testing::quote((tmp / "logs").string());
  auto run = [&](const std::string& out, const std::string& every) {
    return testing::run_pmp(pmp_binary(), tmp.path(),
                            "ingest teleop " + logs + " " + testing::quote((tmp / out).string()) +
                                " --rate 20 --threads 1 --commit-every " + every);
  };
  auto r = run("each", "1");
  ASSERT_EQ(r.rc, 0) << r.err;
  r = run("batched", "10");
  ASSERT_EQ(r.rc, 0) << r.err;
  EXPECT_EQ(formats::list_versions(tmp / "each").size(), 3u);
  EXPECT_EQ(formats::list_versions(tmp / "batched").size(), 1u);  // one commit at the end
  r = run("timed", "3600s");
  ASSERT_EQ(r.rc, 0) << r.err;
  EXPECT_EQ(formats::list_versions(tmp / "timed").size(), 1u);
  auto each = Dataset::open(tmp / "each");
  auto batched = Dataset::open(tmp / "batched");
  ASSERT_TRUE(each.ok() && batched.ok());
  ASSERT_EQ((*batched)->episodes().size(), 3u);
  for (size_t e = 0; e < 3; ++e)
    EXPECT_EQ((*each)->episodes()[e].key, (*batched)->episodes()[e].key);
  for (const char* bad : {"0", "-2", "1.5", "10m", "s"}) {
    r = run("bad", bad);
    EXPECT_EQ(r.rc, 2) << bad << ": " << r.out << r.err;
    EXPECT_NE((r.out + r.err).find("--commit-every"), std::string::npos) << bad;
  }
}

TEST(TeleopCliTest, BadInputExitsOneWithTheMessage) {
  testing::TempDir tmp;
  write_episode(tmp / "logs" / "ep_0", two_camera_episode(0));
  std::ofstream(tmp / "logs/ep_0/cameras/cam_left/color/2.png", std::ios::trunc) << "xx";
  const auto r = testing::run_pmp(pmp_binary(), tmp.path(),
                                  "ingest teleop " + testing::quote((tmp / "logs").string()) + " " +
                                      testing::quote((tmp / "ds").string()));
  EXPECT_EQ(r.rc, 1);
  EXPECT_NE(r.err.find("episode 'ep_0'"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("cam_left/color/2.png: cannot decode"), std::string::npos) << r.err;
  const auto u = testing::run_pmp(pmp_binary(), tmp.path(),
                                  "ingest teleop " + testing::quote((tmp / "logs").string()) + " " +
                                      testing::quote((tmp / "ds2").string()) + " --latency cam=x");
  EXPECT_EQ(u.rc, 1);
  EXPECT_NE(u.err.find("--latency: 'cam=x'"), std::string::npos) << u.err;
}

TEST(TeleopCliTest, ExampleRecorderScriptWritesAnIngestibleLog) {
  testing::TempDir tmp;
  const std::string script =
      std::string(PMP_SOURCE_DIR) + "/ingest/tools/teleop_recorder_example.py";
  const std::string cmd = "/usr/bin/python3 " + testing::quote(script) + " " +
                          testing::quote((tmp / "logs").string()) +
                          " --episodes 2 --seconds 1 --width 32 --height 24 >/dev/null";
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  const auto r = testing::run_pmp(pmp_binary(), tmp.path(),
                                  "ingest teleop " + testing::quote((tmp / "logs").string()) + " " +
                                      testing::quote((tmp / "ds").string()) + " --rate 15 --json");
  ASSERT_EQ(r.rc, 0) << r.err << r.out;
  const auto json = nlohmann::json::parse(r.out);
  EXPECT_EQ(json["episodes_written"], 2);
  EXPECT_GT(json["frames_written"].get<int64_t>(), 20);
  auto ds = Dataset::open(tmp / "ds");
  ASSERT_TRUE(ds.ok());
  EXPECT_NE((*ds)->stream("depth/cam_wrist"), nullptr);
  EXPECT_NE((*ds)->stream("extrinsics/cam_wrist"), nullptr);
}

}  // namespace
}  // namespace pmp::ingest
