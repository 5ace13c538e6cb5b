// `pmp ingest gello`: recordings written by Python pickle + NumPy as gello_software does
// (tests/ingest/fixtures/make_gello.py): a wrist camera on the moving end effector and a base
// camera over the table plane z = 0.
#include "pmp/ingest/gello.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>

#include "ingest_test_support.hpp"
#include "pmp/formats/dataset.hpp"
#include "test_support.hpp"
#include "tools/pmp_runner.hpp"

namespace pmp::ingest {
namespace {

namespace fs = std::filesystem;
using formats::Dataset;

constexpr int kW = 32, kH = 24;
constexpr double kFx = 30, kCx = 15.5, kCy = 11.5;

void make_gello(const fs::path& out, const std::string& extra = "") {
  const std::string cmd = "/usr/bin/python3 " + std::string(PMP_SOURCE_DIR) +
                          "/tests/ingest/fixtures/make_gello.py " + testing::quote(out.string()) +
                          " " + extra;
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
}

fs::path write_cameras(const fs::path& file) {
  std::ofstream(file) << R"({"cameras": {
    "wrist": {"width": 32, "height": 24, "K": [[30, 0, 15.5], [0, 30, 11.5], [0, 0, 1]],
              "hand_eye": [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, -0.05], [0, 0, 0, 1]]},
    "base": {"width": 32, "height": 24, "K": [[30, 0, 15.5], [0, 30, 11.5], [0, 0, 1]],
             "camera_to_world": [[1, 0, 0, 0.5], [0, -1, 0, 0.2], [0, 0, -1, 1.2], [0, 0, 0, 1]]}}})";
  return file;
}

pmp::Result<IngestSummary> ingest(const GelloOptions& o, const fs::path& out) {
  return testing::run_source(make_gello_source(o), out, 1);
}

using testing::read_stream;

TEST(GelloTimeTest, FileNamesAreIsoTimesOrNanoseconds) {
  EXPECT_EQ(gello_time_from_name("1970-01-01T00:00:01.5"), 1'500'000'000);
  EXPECT_EQ(gello_time_from_name("2024-01-05T10:22:33.125000"), 1704450153'125'000'000);
  EXPECT_EQ(gello_time_from_name("2024-01-05T10:22:33"), 1704450153'000'000'000);
  EXPECT_EQ(gello_time_from_name("1704450153125000000"), 1704450153125000000);
  EXPECT_FALSE(gello_time_from_name("frame_0001"));
  EXPECT_FALSE(gello_time_from_name("2024-01-05T10:22:33.x"));
}

TEST(GelloIngestTest, PicklesBecomeStepsWithPointMapsOnTheTable) {
  testing::TempDir tmp;
  make_gello(tmp / "gello" / "0105_102233");
  GelloOptions o;
  o.dir = tmp / "gello";
  o.cameras_file = write_cameras(tmp / "cams.json");
  auto summary = ingest(o, tmp / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(tmp / "ds");
  ASSERT_TRUE(ds.ok()) << ds.status().message;
  ASSERT_EQ((*ds)->episodes().size(), 1u);
  EXPECT_EQ((*ds)->episodes()[0].key, "0105_102233");
  const auto ts = read_stream<int64_t>(**ds, 0, "timestamp");
  ASSERT_EQ(ts.size(), 15u);  // one step per pickle
  for (size_t i = 0; i < ts.size(); ++i)
    EXPECT_EQ(ts[i], 1704450153'125'000'000 + int64_t(i) * 50'000'000);
  const auto actions = read_stream<float>(**ds, 0, "actions");
  const auto state = read_stream<float>(**ds, 0, "state");
  const auto grip = read_stream<float>(**ds, 0, "gripper_position");
  const auto vel = read_stream<float>(**ds, 0, "joint_velocities");
  ASSERT_EQ(actions.size(), 15u * 7);
  ASSERT_EQ(grip.size(), 15u);
  for (int i = 0; i < 15; ++i) {
    for (int j = 0; j < 7; ++j) {
      EXPECT_EQ(actions[7 * i + j], float(-0.1 * j - 0.02 * i));
      EXPECT_EQ(state[7 * i + j], float(0.1 * j + 0.01 * i));
      EXPECT_EQ(vel[7 * i + j], float(0.5 * i));
    }
    EXPECT_EQ(grip[i], float(0.002 * i));
  }
  const size_t px = kW * kH;
  const auto rgb = read_stream<uint8_t>(**ds, 0, "rgb/wrist");
  ASSERT_EQ(rgb.size(), 15 * px * 3);
  for (int i = 0; i < 15; ++i)
    for (int v = 0; v < kH; ++v)
      for (int u = 0; u < kW; ++u) {
        const size_t p = (i * px + v * kW + u) * 3;
        ASSERT_EQ(rgb[p], uint8_t((u * 7 + i) % 256));
        ASSERT_EQ(rgb[p + 2], uint8_t(((u + v) * 3 + 2 * i) % 256));
      }
  // Point maps: depth (mm, scale 0.001), K and the extrinsics put every pixel on z = 0.
  double worst = 0;
  for (const char* cam : {"wrist", "base"}) {
    const auto depth = read_stream<float>(**ds, 0, std::string("depth/") + cam);
    const auto ext = read_stream<float>(**ds, 0, std::string("extrinsics/") + cam);
    ASSERT_EQ(depth.size(), 15 * px);
    for (int i = 0; i < 15; ++i)
      for (int v = 0; v < kH; ++v)
        for (int u = 0; u < kW; ++u) {
          const double z = depth[i * px + v * kW + u];
          ASSERT_GT(z, 0.1);
          const double p[3] = {(u - kCx) / kFx * z, (v - kCy) / kFx * z, z};
          const float* e = ext.data() + 16 * i;
          worst = std::max(worst, std::abs(e[8] * p[0] + e[9] * p[1] + e[10] * p[2] + e[11]));
        }
  }
  EXPECT_LT(worst, 2e-3);
  const auto& attrs = (*ds)->manifest().attrs.at("ingest");
  EXPECT_EQ(attrs.at("steps"), "one per pickle");
  EXPECT_EQ(attrs.at("ignored_keys"), nlohmann::json::array({"note"}));
}

TEST(GelloIngestTest, CamerasWithoutCalibrationAreNamed) {
  testing::TempDir tmp;
  make_gello(tmp / "ep", "--steps 3");
  GelloOptions o;
  o.dir = tmp / "ep";
  auto summary = ingest(o, tmp / "ds");
  ASSERT_FALSE(summary.ok());
  EXPECT_NE(summary.status().message.find("camera 'base'"), std::string::npos)
      << summary.status().message;
  EXPECT_NE(summary.status().message.find("--cameras"), std::string::npos);
}

TEST(GelloIngestTest, ZeroQuaternionForAHandEyeCameraIsNamed) {
  testing::TempDir tmp;
  make_gello(tmp / "ep", "--steps 3 --zero-quat");
  GelloOptions o;
  o.dir = tmp / "ep";
  o.cameras_file = write_cameras(tmp / "cams.json");
  auto summary = ingest(o, tmp / "ds");
  ASSERT_FALSE(summary.ok());
  EXPECT_NE(summary.status().message.find("key 'ee_pos_quat': the quaternion is zero"),
            std::string::npos)
      << summary.status().message;
}

TEST(GelloIngestTest, PickleThatWouldRunCodeIsRefusedWithItsFile) {
  testing::TempDir tmp;
  make_gello(tmp / "ep", "--steps 3");
  // A pickle calling os.system: protocol 2, GLOBAL 'os system', a string, TUPLE1, REDUCE.
  const fs::path evil = tmp / "ep" / "2024-01-05T10:22:33.175000.pkl";
  std::ofstream(evil, std::ios::binary) << std::string(
      "\x80\x02"
      "cos\nsystem\n"
      "X\x04\x00\x00\x00true"
      "\x85R.",
      26);
  GelloOptions o;
  o.dir = tmp / "ep";
  o.cameras_file = write_cameras(tmp / "cams.json");
  auto summary = ingest(o, tmp / "ds");
  ASSERT_FALSE(summary.ok());
  EXPECT_NE(summary.status().message.find(evil.string()), std::string::npos)
      << summary.status().message;
  EXPECT_NE(summary.status().message.find("os"), std::string::npos);
  auto ds = Dataset::open(tmp / "ds");
  if (ds.ok()) {
    EXPECT_EQ((*ds)->episodes().size(), 0u);
  }
}

TEST(GelloCliTest, CommandWritesTheDatasetAndAJsonSummary) {
  testing::TempDir tmp;
  make_gello(tmp / "ep", "--steps 4");
  const std::string binary = testing::pmp_binary();
  ASSERT_FALSE(binary.empty()) << testing::kNoPmpBinary;
  auto r = testing::run_pmp(binary, tmp.path(),
                            "ingest gello " + testing::quote((tmp / "ep").string()) + " " +
                                testing::quote((tmp / "ds").string()) + " --cameras " +
                                testing::quote(write_cameras(tmp / "c.json").string()) +
                                " --json --rate 10");
  ASSERT_EQ(r.rc, 0) << r.err;
  auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["episodes_written"], 1);
  EXPECT_EQ(j["frames_written"], 2);  // 150 ms of steps at 10 Hz
}

}  // namespace
}  // namespace pmp::ingest
