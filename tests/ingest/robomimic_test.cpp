// `pmp ingest robomimic`: files written by h5py (tests/ingest/fixtures/make_robomimic.py),
// ingested and compared with the arrays the script saved.
#include "pmp/ingest/robomimic.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>

#include "hdf5_fixture_support.hpp"
#include "test_support.hpp"

namespace pmp::ingest {
namespace {

using pmp::testing::load_npy;
using pmp::testing::quote;
using pmp::testing::read_stream;
using pmp::testing::run_fixture;
using pmp::testing::same_bytes;
using pmp::testing::TempDir;

constexpr int64_t kH = 12, kW = 16;
constexpr double kZnear = 0.002, kZfar = 40.0;  // what make_robomimic.py writes in model_file
const std::string kLeft = "robot0_agentview_left";
const std::string kHand = "robot0_eye_in_hand";

/// Extent make_robomimic.py gives the demo at position i of its --names list.
double extent_of(int i) { return 1.5 + 0.25 * i; }

struct Run {
  pmp::Result<IngestSummary> summary = pmp::Status{};
  std::shared_ptr<formats::Dataset> dataset;
};

Run ingest(const RobomimicOptions& options, const std::filesystem::path& out,
           IngestOptions ingest_options = {}) {
  Run r;
  auto source = make_robomimic_source(options);
  if (!source.ok()) {
    r.summary = source.status();
    return r;
  }
  if (ingest_options.threads == 0) ingest_options.threads = 2;
  r.summary = run_ingest(**source, out, ingest_options);
  if (r.summary.ok()) {
    auto ds = formats::Dataset::open(out);
    EXPECT_TRUE(ds.ok()) << ds.status().message;
    if (ds.ok()) r.dataset = *ds;
  }
  return r;
}

CameraFile left_camera_file() {
  auto cams = parse_camera_file(nlohmann::json::parse(R"({"cameras": {"robot0_agentview_left": {
        "fovy_deg": 60, "camera_to_world": [[1,0,0,0.5],[0,1,0,-0.25],[0,0,1,1.5],[0,0,0,1]]}}})"),
                                "test cameras");
  EXPECT_TRUE(cams.ok()) << cams.status().message;
  return *cams;
}

/// The flipped copy of `frames` images of kH rows of `row_bytes`.
std::vector<uint8_t> flipped(const formats::Array& a, size_t row_bytes) {
  std::vector<uint8_t> out(a.bytes.size());
  const size_t frame = row_bytes * kH;
  for (size_t f = 0; f < a.bytes.size() / frame; ++f)
    for (int64_t r = 0; r < kH; ++r)
      std::memcpy(out.data() + f * frame + static_cast<size_t>(r) * row_bytes,
                  a.bytes.data() + f * frame + static_cast<size_t>(kH - 1 - r) * row_bytes,
                  row_bytes);
  return out;
}

class RobomimicTest : public ::testing::Test {
 protected:
  void make(const std::string& args) {
    run_fixture("make_robomimic.py",
                quote(file_.string()) + " --expected " + quote(expected_.string()) + " " + args);
  }
  formats::Array expected(const std::string& demo, const std::string& what) {
    return load_npy(expected_ / (demo + "_" + what + ".npy"));
  }
  RobomimicOptions options() {
    RobomimicOptions o;
    o.file = file_;
    return o;
  }

  TempDir tmp_;
  std::filesystem::path file_ = tmp_ / "demo.hdf5";
  std::filesystem::path expected_ = tmp_ / "expected";
  std::filesystem::path out_ = tmp_ / "out";
};

TEST_F(RobomimicTest, ConvertsEveryStreamInNumericDemoOrder) {
  const std::vector<std::string> names = {"demo_1", "demo_2", "demo_10"};
  make("--names demo_1,demo_2,demo_10 --gzip");
  auto options = this->options();
  options.cameras = left_camera_file();
  auto run = ingest(options, out_);
  ASSERT_TRUE(run.summary.ok()) << run.summary.status().message;
  const auto& ds = *run.dataset;
  ASSERT_EQ(ds.episodes().size(), 3u);
  for (size_t i = 0; i < names.size(); ++i) EXPECT_EQ(ds.episodes()[i].key, names[i]);
  EXPECT_EQ(run.summary->frames_written, 5 + 6 + 7);

  // Extrinsics only where the camera file gives a pose; RGB and depth for both cameras.
  EXPECT_NE(ds.stream("extrinsics/" + kLeft), nullptr);
  EXPECT_EQ(ds.stream("extrinsics/" + kHand), nullptr);
  for (const auto& s : {"rgb/" + kLeft, "rgb/" + kHand, "depth/" + kLeft, "depth/" + kHand,
                        std::string("actions"), std::string("state"), std::string("sim_state"),
                        std::string("obs/robot0_joint_pos"), std::string("obs/object"),
                        std::string("rewards"), std::string("dones"), std::string("timestamp")})
    EXPECT_NE(ds.stream(s), nullptr) << s;
  EXPECT_EQ(ds.stream("state")->shape, std::vector<int64_t>{9});
  EXPECT_EQ(ds.stream("obs/object")->dtype, formats::DType::kFloat64);
  EXPECT_EQ(ds.manifest().attrs["ingest"]["depth_units"], "zbuffer");
  EXPECT_EQ(ds.manifest().attrs["ingest"]["flip"], false);

  for (size_t i = 0; i < names.size(); ++i) {
    const std::string& demo = names[i];
    const int64_t e = static_cast<int64_t>(i);
    const auto& info = ds.episodes()[i];
    const int64_t steps = 5 + int64_t(i % 3);
    ASSERT_EQ(info.num_steps, steps);
    for (const auto& cam : {kLeft, kHand}) {
      EXPECT_TRUE(same_bytes(read_stream(ds, e, "rgb/" + cam), expected(demo, "rgb_" + cam).bytes))
          << demo << " " << cam;
      const auto got = read_stream(ds, e, "depth/" + cam);
      const auto want = expected(demo, "depth_" + cam);
      ASSERT_EQ(got.bytes.size(), want.bytes.size());
      const auto g = got.as<float>(), w = want.as<float>();
      for (size_t j = 0; j < g.size(); ++j)
        ASSERT_NEAR(g[j], w[j], 1e-6 * w[j]) << demo << " " << cam << " pixel " << j;
      // Hand computation: d = 0 is the near plane, d = 1 the far plane.
      EXPECT_NEAR(g[0], kZnear * extent_of(int(i)), 1e-9);
      EXPECT_NEAR(g[1], kZfar * extent_of(int(i)), 1e-4);
    }
    EXPECT_TRUE(same_bytes(read_stream(ds, e, "actions"), expected(demo, "actions").bytes));
    EXPECT_TRUE(same_bytes(read_stream(ds, e, "state"), expected(demo, "state").bytes));
    EXPECT_TRUE(same_bytes(read_stream(ds, e, "sim_state"), expected(demo, "states").bytes));
    EXPECT_TRUE(same_bytes(read_stream(ds, e, "rewards"), expected(demo, "rewards").bytes));
    EXPECT_TRUE(same_bytes(read_stream(ds, e, "dones"), expected(demo, "dones").bytes));
    const auto ts = pmp::testing::values<int64_t>(read_stream(ds, e, "timestamp"));
    ASSERT_EQ(ts.size(), size_t(steps));
    for (int64_t t = 0; t < steps; ++t) EXPECT_EQ(ts[size_t(t)], t * 50'000'000);  // 20 Hz

    const auto pose = pmp::testing::values<float>(read_stream(ds, e, "extrinsics/" + kLeft));
    ASSERT_EQ(pose.size(), size_t(steps * 16));
    EXPECT_FLOAT_EQ(pose[16 * (steps - 1) + 3], 0.5f);
    EXPECT_FLOAT_EQ(pose[16 * (steps - 1) + 7], -0.25f);
    EXPECT_FLOAT_EQ(pose[16 * (steps - 1) + 11], 1.5f);

    ASSERT_EQ(info.cameras.count(kLeft), 1u);
    EXPECT_EQ(info.cameras.count(kHand), 0u);
    const auto& k = info.cameras.at(kLeft);
    const double f = 0.5 * kH / std::tan(60.0 * M_PI / 360.0);
    EXPECT_NEAR(k.fx, f, 1e-9);
    EXPECT_NEAR(k.fy, f, 1e-9);
    EXPECT_DOUBLE_EQ(k.cx, kW / 2.0);
    EXPECT_DOUBLE_EQ(k.cy, kH / 2.0);
    EXPECT_EQ(k.width, kW);
    EXPECT_EQ(k.height, kH);

    ASSERT_EQ(info.language.size(), 1u);
    EXPECT_EQ(info.language[0].start, 0);
    EXPECT_EQ(info.language[0].end, steps);
    EXPECT_EQ(info.language[0].text, "pick the object " + std::to_string(i) +
                                         " from the counter and place it in the cabinet");
    EXPECT_EQ(info.language[0].task, "PnPCounterToCab");
    EXPECT_EQ(info.metadata["demo"], demo);
    EXPECT_EQ(info.metadata["success"], true);
    EXPECT_EQ(info.metadata["ep_meta"]["layout_id"], int(i));
    EXPECT_NEAR(info.metadata["depth_planes_m"]["near"].get<double>(), kZnear * extent_of(int(i)),
                1e-12);
  }
}

TEST(RobomimicDepth, ZBufferFormulaMatchesHandComputation) {
  // near 0.01, far 50: d = 0.5 -> 0.01 / (1 - 0.5 * (1 - 0.0002)) = 0.01 / 0.5001.
  EXPECT_DOUBLE_EQ(mujoco_zbuffer_to_metres(0.5, 0.01, 50), 0.01 / 0.5001);
  EXPECT_DOUBLE_EQ(mujoco_zbuffer_to_metres(0.0, 0.01, 50), 0.01);
  EXPECT_NEAR(mujoco_zbuffer_to_metres(1.0, 0.01, 50), 50, 1e-9);
  EXPECT_NEAR(mujoco_zbuffer_to_metres(0.99, 0.05, 10), 0.05 / (1 - 0.99 * 0.995), 1e-15);
}

TEST_F(RobomimicTest, FlipYesFlipsRgbAndDepthTogetherBitExactly) {
  make("--demos 1 --depth meters");
  auto options = this->options();
  options.flip = RobomimicOptions::Flip::kYes;
  options.depth_units = RobomimicOptions::DepthUnits::kMeters;
  auto run = ingest(options, out_);
  ASSERT_TRUE(run.summary.ok()) << run.summary.status().message;
  for (const auto& cam : {kLeft, kHand}) {
    EXPECT_TRUE(same_bytes(read_stream(*run.dataset, 0, "rgb/" + cam),
                           flipped(expected("demo_0", "rgb_" + cam), kW * 3)));
    EXPECT_TRUE(same_bytes(read_stream(*run.dataset, 0, "depth/" + cam),
                           flipped(expected("demo_0", "depth_" + cam), kW * 4)));
  }
  EXPECT_EQ(run.dataset->manifest().attrs["ingest"]["flip"], true);
  // Metres are copied as stored when not flipped.
  options.flip = RobomimicOptions::Flip::kNo;
  auto plain = ingest(options, tmp_ / "plain");
  ASSERT_TRUE(plain.summary.ok()) << plain.summary.status().message;
  EXPECT_TRUE(same_bytes(read_stream(*plain.dataset, 0, "depth/" + kLeft),
                         expected("demo_0", "depth_" + kLeft).bytes));
  EXPECT_EQ(plain.dataset->stream("depth/" + kLeft)->attrs["source_units"], "meters");
}

TEST_F(RobomimicTest, FilterKeySelectsTheListedDemos) {
  make("--demos 5");
  auto options = this->options();
  options.filter_key = "50_demos";
  auto run = ingest(options, out_);
  ASSERT_TRUE(run.summary.ok()) << run.summary.status().message;
  std::vector<std::string> keys;
  for (const auto& e : run.dataset->episodes()) keys.push_back(e.key);
  EXPECT_EQ(keys, (std::vector<std::string>{"demo_0", "demo_2", "demo_4"}));
  options.filter_key = "no_such_filter";
  auto bad = ingest(options, tmp_ / "bad");
  ASSERT_FALSE(bad.summary.ok());
  EXPECT_NE(bad.summary.status().message.find("no_such_filter"), std::string::npos);
  EXPECT_NE(bad.summary.status().message.find("50_demos"), std::string::npos);
}

TEST_F(RobomimicTest, StateKeysChooseTheStateAndPerStepPosesAreRead) {
  make("--demos 1 --depth none --extrinsics-key robot0_eye_in_hand:cam_poses");
  auto options = this->options();
  options.state_keys = {"robot0_joint_pos"};
  options.extrinsics_convention = "opencv";
  auto cams =
      parse_camera_file(nlohmann::json::parse(R"({"cameras": {"robot0_eye_in_hand": {"fovy_deg": 75,
        "extrinsics_key": "cam_poses"}}})"),
                        "test");
  ASSERT_TRUE(cams.ok());
  options.cameras = *cams;
  auto run = ingest(options, out_);
  ASSERT_TRUE(run.summary.ok()) << run.summary.status().message;
  EXPECT_EQ(run.dataset->stream("state")->shape, std::vector<int64_t>{7});
  EXPECT_EQ(run.dataset->stream("depth/" + kHand), nullptr);
  const auto poses = expected("demo_0", "poses_" + kHand);
  const auto got = pmp::testing::values<float>(read_stream(*run.dataset, 0, "extrinsics/" + kHand));
  const auto want = poses.as<double>();
  ASSERT_EQ(got.size(), want.size());
  for (size_t j = 0; j < got.size(); ++j) EXPECT_EQ(got[j], static_cast<float>(want[j])) << j;

  // "states" selects the simulator state.
  options.state_keys = {"states"};
  auto sim = ingest(options, tmp_ / "sim");
  ASSERT_TRUE(sim.summary.ok()) << sim.summary.status().message;
  const auto states = pmp::testing::values<double>(expected("demo_0", "states"));
  const auto state = pmp::testing::values<float>(read_stream(*sim.dataset, 0, "state"));
  ASSERT_EQ(state.size(), states.size());
  for (size_t j = 0; j < state.size(); ++j) EXPECT_EQ(state[j], static_cast<float>(states[j]));
}

TEST_F(RobomimicTest, HandEyeCameraFollowsTheEndEffector) {
  make("--demos 1 --depth none");
  auto options = this->options();
  auto cams = parse_camera_file(nlohmann::json::parse(R"({"cameras": {"robot0_eye_in_hand": {
        "hand_eye": [[1,0,0,0],[0,1,0,0],[0,0,1,0.1],[0,0,0,1]]}}})"),
                                "test");
  ASSERT_TRUE(cams.ok());
  options.cameras = *cams;
  auto run = ingest(options, out_);
  ASSERT_TRUE(run.summary.ok()) << run.summary.status().message;
  const auto pos = pmp::testing::values<double>(expected("demo_0", "eef_pos"));
  const auto quat = pmp::testing::values<double>(expected("demo_0", "eef_quat"));  // x y z w
  const auto got = pmp::testing::values<float>(read_stream(*run.dataset, 0, "extrinsics/" + kHand));
  for (size_t t = 0; t < got.size() / 16; ++t) {
    const auto r =
        rotation_from_quaternion(quat[4 * t + 3], quat[4 * t], quat[4 * t + 1], quat[4 * t + 2]);
    // Camera 0.1 m along the end effector's z axis.
    for (int a = 0; a < 3; ++a)
      EXPECT_NEAR(got[16 * t + 4 * size_t(a) + 3],
                  pos[3 * t + size_t(a)] + 0.1 * r[3 * size_t(a) + 2], 1e-5);
  }
}

TEST_F(RobomimicTest, ZBufferWithoutExtentNamesTheFlag) {
  make("--demos 1 --no-extent");
  auto run = ingest(options(), out_);
  ASSERT_FALSE(run.summary.ok());
  EXPECT_NE(run.summary.status().message.find("--extent"), std::string::npos)
      << run.summary.status().message;
  auto options = this->options();
  options.extent = 2.0;
  options.znear = 0.01;
  auto fixed = ingest(options, tmp_ / "fixed");
  ASSERT_TRUE(fixed.summary.ok()) << fixed.summary.status().message;
  const auto d = pmp::testing::values<float>(read_stream(*fixed.dataset, 0, "depth/" + kLeft));
  EXPECT_NEAR(d[0], 0.02, 1e-9);         // flag znear * flag extent
  EXPECT_NEAR(d[1], kZfar * 2.0, 1e-4);  // model_file zfar * flag extent
}

TEST_F(RobomimicTest, CameraFileWithAnUnknownCameraIsAnError) {
  make("--demos 1");
  auto options = this->options();
  auto cams = parse_camera_file(
      nlohmann::json::parse(R"({"cameras": {"agentview": {"fovy_deg": 45}}})"), "test");
  ASSERT_TRUE(cams.ok());
  options.cameras = *cams;
  auto run = ingest(options, out_);
  ASSERT_FALSE(run.summary.ok());
  EXPECT_NE(run.summary.status().message.find("'agentview'"), std::string::npos);
  EXPECT_NE(run.summary.status().message.find(kLeft), std::string::npos);
}

// Bad input: exit 1 from the CLI and a message naming file, demo and field; with --skip-bad
// each bad demo is listed with its reason and the others land. One file holds all the cases.
TEST_F(RobomimicTest, BadDemosFailNamingFileDemoAndFieldAndSkipBadSkipsThem) {
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"int_actions", "/actions: expected actions (float"},
      {"missing_actions", "/actions: missing"},
      {"short_images", "robot0_agentview_left_image: expected uint8 RGB images, one per step"},
      {"image_channels", "robot0_agentview_left_image: expected"},
      {"zbuffer_range", "--depth-units meters"},
      {"num_samples", "attribute num_samples is"},
      {"ep_meta", "attribute 'ep_meta': not valid JSON"}};
  std::string bad;
  for (size_t i = 0; i < cases.size(); ++i)
    bad += (i ? "," : "") + cases[i].first + "@demo_" + std::to_string(i + 1);
  const int demos = int(cases.size()) + 2;
  make("--demos " + std::to_string(demos) + " --bad " + bad);

  const std::string base = "ingest robomimic " + quote(file_.string()) + " ";
  auto r = pmp::testing::run_pmp(pmp::testing::pmp_binary(), tmp_.path(),
                                 base + quote(out_.string()) + " --threads 2");
  EXPECT_EQ(r.rc, 1) << r.out << r.err;
  for (const std::string& part : {std::string("demo.hdf5"), std::string("demo_1"), cases[0].second})
    EXPECT_NE(r.err.find(part), std::string::npos) << part << " not in: " << r.err;
  auto skip = pmp::testing::run_pmp(pmp::testing::pmp_binary(), tmp_.path(),
                                    base + quote((tmp_ / "skip").string()) + " --skip-bad --json");
  ASSERT_EQ(skip.rc, 0) << skip.out << skip.err;
  const auto summary = nlohmann::json::parse(skip.out);
  EXPECT_EQ(summary["episodes_written"], 2);
  ASSERT_EQ(summary["skipped"].size(), cases.size());
  for (size_t i = 0; i < cases.size(); ++i) {
    const auto& s = summary["skipped"][i];
    const std::string demo = "demo_" + std::to_string(i + 1), reason = s["reason"];
    EXPECT_EQ(s["key"], demo);
    EXPECT_NE(reason.find("demo.hdf5"), std::string::npos) << reason;
    EXPECT_NE(reason.find(demo), std::string::npos) << reason;
    EXPECT_NE(reason.find(cases[i].second), std::string::npos) << cases[i].first << ": " << reason;
  }
  auto ds = formats::Dataset::open(tmp_ / "skip");
  ASSERT_TRUE(ds.ok());
  ASSERT_EQ((*ds)->episodes().size(), 2u);
  EXPECT_EQ((*ds)->episodes()[0].key, "demo_0");
  EXPECT_EQ((*ds)->episodes()[1].key, "demo_" + std::to_string(demos - 1));
}

TEST_F(RobomimicTest, TruncatedFileIsAnErrorNamingIt) {
  make("--demos 2 --gzip");
  const auto size = std::filesystem::file_size(file_);
  const auto cut = tmp_ / "cut.hdf5";
  for (double fraction : {0.5, 0.97}) {
    std::filesystem::copy_file(file_, cut, std::filesystem::copy_options::overwrite_existing);
    std::filesystem::resize_file(cut, static_cast<uintmax_t>(double(size) * fraction));
    auto options = this->options();
    options.file = cut;
    auto run = ingest(options, tmp_ / ("cut_out" + std::to_string(fraction)));
    ASSERT_FALSE(run.summary.ok()) << fraction;
    EXPECT_NE(run.summary.status().message.find("cut.hdf5"), std::string::npos)
        << run.summary.status().message;
  }
  auto r = pmp::testing::run_pmp(
      pmp::testing::pmp_binary(), tmp_.path(),
      "ingest robomimic " + quote(cut.string()) + " " + quote((tmp_ / "cli_out").string()));
  EXPECT_EQ(r.rc, 1) << r.out << r.err;
  EXPECT_NE(r.err.find("cut.hdf5"), std::string::npos) << r.err;
}

TEST_F(RobomimicTest, ResumesAndShardsMergeToTheFullRun) {
  make("--demos 3");
  const std::string in = "ingest robomimic " + quote(file_.string()) + " ";
  auto run = [&](const std::string& args) {
    auto r = pmp::testing::run_pmp(pmp::testing::pmp_binary(), tmp_.path(), args);
    EXPECT_EQ(r.rc, 0) << args << "\n" << r.out << r.err;
    return r;
  };
  const auto full = tmp_ / "full", resumed = tmp_ / "resumed";
  ASSERT_TRUE(ingest(options(), full).summary.ok());
  run(in + quote(resumed.string()) + " --max-episodes 1");
  auto second = run(in + quote(resumed.string()) + " --json");
  const auto summary = nlohmann::json::parse(second.out);
  EXPECT_EQ(summary["episodes_present"], 1);
  EXPECT_EQ(summary["episodes_written"], 2);
  pmp::testing::expect_same_content(full, resumed);

  const auto s0 = tmp_ / "s0", s1 = tmp_ / "s1", merged = tmp_ / "merged";
  run(in + quote(s0.string()) + " --shard 0/2");
  run(in + quote(s1.string()) + " --shard 1/2");
  ASSERT_TRUE(formats::merge_datasets(merged, {s0, s1}).ok());
  pmp::testing::expect_same_content(full, merged);
}

}  // namespace
}  // namespace pmp::ingest
