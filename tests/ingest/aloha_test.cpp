// `pmp ingest aloha`: episodes written by h5py (tests/ingest/fixtures/make_aloha.py), the
// JPEG variant by aloha_compress (OpenCV imencode, as ALOHA's recorder), ingested and compared.
#include "pmp/ingest/aloha.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/imgcodecs.hpp>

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

constexpr int kH = 48, kW = 64;
const std::vector<std::string> kCams = {"cam_high", "cam_left_wrist", "cam_right_wrist"};

class AlohaTest : public ::testing::Test {
 protected:
  void make(const std::string& args) {
    run_fixture("make_aloha.py",
                quote(raw_.string()) + " --expected " + quote(expected_.string()) + " " + args);
  }
  /// Compresses every raw_/<episode>.hdf5 into jpeg_/<episode>.hdf5 (JPEG quality 90).
  void compress(const std::string& args = "") {
    const std::string command = quote(PMP_ALOHA_COMPRESS) + " " + quote(raw_.string()) + " " +
                                quote(jpeg_.string()) + " --quality 90 " + args;
    ASSERT_EQ(std::system(command.c_str()), 0) << command;
  }
  formats::Array expected(const std::string& episode, const std::string& what) {
    return load_npy(expected_ / (episode + "_" + what + ".npy"));
  }
  std::shared_ptr<formats::Dataset> ingest(AlohaOptions options, const std::filesystem::path& out) {
    auto source = make_aloha_source(options);
    EXPECT_TRUE(source.ok()) << source.status().message;
    if (!source.ok()) return nullptr;
    IngestOptions io;
    io.threads = 2;
    auto summary = run_ingest(**source, out, io);
    EXPECT_TRUE(summary.ok()) << summary.status().message;
    if (!summary.ok()) return nullptr;
    auto ds = formats::Dataset::open(out);
    EXPECT_TRUE(ds.ok());
    return ds.ok() ? *ds : nullptr;
  }
  pmp::testing::Outcome cli(const std::string& args) {
    return pmp::testing::run_pmp(pmp::testing::pmp_binary(), tmp_.path(), args);
  }

  TempDir tmp_;
  std::filesystem::path raw_ = tmp_ / "raw", jpeg_ = tmp_ / "jpeg";
  std::filesystem::path expected_ = tmp_ / "expected", out_ = tmp_ / "out";
};

TEST_F(AlohaTest, RawEpisodesConvertBitExactlyInNumericOrder) {
  make("--indices 0,2,10 --dtype float64");
  AlohaOptions options;
  options.dir = raw_;
  auto cams = parse_camera_file(nlohmann::json::parse(R"({"cameras": {"cam_high": {
      "width": 640, "height": 480, "K": [[600, 0, 319.5], [0, 600, 239.5], [0, 0, 1]],
      "camera_to_world": [[1,0,0,0.1],[0,1,0,0.2],[0,0,1,0.9],[0,0,0,1]]}}})"),
                                "test");
  ASSERT_TRUE(cams.ok()) << cams.status().message;
  options.cameras = *cams;
  auto ds = ingest(options, out_);
  ASSERT_TRUE(ds);
  const std::vector<std::string> keys = {"episode_0", "episode_2", "episode_10"};
  ASSERT_EQ(ds->episodes().size(), 3u);
  EXPECT_NE(ds->stream("extrinsics/cam_high"), nullptr);
  EXPECT_EQ(ds->stream("extrinsics/cam_left_wrist"), nullptr);
  for (size_t e = 0; e < keys.size(); ++e) {
    const auto& info = ds->episodes()[e];
    EXPECT_EQ(info.key, keys[e]);
    const int64_t steps = 6 + int64_t(e % 2);
    ASSERT_EQ(info.num_steps, steps);
    const auto ep = static_cast<int64_t>(e);
    for (const auto& cam : kCams)
      EXPECT_TRUE(
          same_bytes(read_stream(*ds, ep, "rgb/" + cam), expected(keys[e], "rgb_" + cam).bytes))
          << keys[e] << " " << cam;
    EXPECT_TRUE(same_bytes(read_stream(*ds, ep, "actions"), expected(keys[e], "actions").bytes));
    EXPECT_TRUE(same_bytes(read_stream(*ds, ep, "state"), expected(keys[e], "qpos").bytes));
    EXPECT_TRUE(same_bytes(read_stream(*ds, ep, "qvel"), expected(keys[e], "qvel").bytes));
    EXPECT_TRUE(same_bytes(read_stream(*ds, ep, "effort"), expected(keys[e], "effort").bytes));
    const auto ts = pmp::testing::values<int64_t>(read_stream(*ds, ep, "timestamp"));
    for (int64_t t = 0; t < steps; ++t) EXPECT_EQ(ts[size_t(t)], t * 20'000'000);  // 50 Hz
    const auto pose = pmp::testing::values<float>(read_stream(*ds, ep, "extrinsics/cam_high"));
    EXPECT_FLOAT_EQ(pose[16 * (steps - 1) + 11], 0.9f);
    // K given at 640x480, scaled to the 64x48 images (pixel centres at integers).
    const auto& k = info.cameras.at("cam_high");
    EXPECT_NEAR(k.fx, 60.0, 1e-9);
    EXPECT_NEAR(k.cx, (319.5 + 0.5) * 0.1 - 0.5, 1e-9);
    EXPECT_EQ(info.cameras.count("cam_left_wrist"), 0u);
    EXPECT_EQ(info.metadata["compressed"], false);
  }
}

TEST_F(AlohaTest, JpegEpisodesDecodeExactlyAsOpenCvAndCloseToTheOriginal) {
  make("--episodes 2");
  compress();
  AlohaOptions options;
  options.dir = jpeg_;
  options.rate_hz = 30;
  auto ds = ingest(options, out_);
  ASSERT_TRUE(ds);
  ASSERT_EQ(ds->episodes().size(), 2u);
  for (int64_t e = 0; e < 2; ++e) {
    const std::string key = "episode_" + std::to_string(e);
    EXPECT_EQ(ds->episodes()[size_t(e)].metadata["compressed"], true);
    EXPECT_TRUE(same_bytes(read_stream(*ds, e, "actions"), expected(key, "actions").bytes));
    const auto ts = pmp::testing::values<int64_t>(read_stream(*ds, e, "timestamp"));
    EXPECT_EQ(ts[1], 33'333'333);
    for (const auto& cam : kCams) {
      const auto original = expected(key, "rgb_" + cam);
      const auto got = read_stream(*ds, e, "rgb/" + cam);
      ASSERT_EQ(got.bytes.size(), original.bytes.size());
      const size_t frame = kH * kW * 3;
      double sum = 0;
      int worst = 0;
      for (size_t t = 0; t < got.bytes.size() / frame; ++t) {
        // imencode is deterministic: the same call as the fixture's gives the stored bytes.
        cv::Mat image(kH, kW, CV_8UC3, const_cast<uint8_t*>(original.bytes.data() + t * frame));
        std::vector<uint8_t> bytes;
        ASSERT_TRUE(cv::imencode(".jpg", image, bytes, {cv::IMWRITE_JPEG_QUALITY, 90}));
        cv::Mat decoded = cv::imdecode(bytes, cv::IMREAD_COLOR);
        ASSERT_EQ(decoded.total() * 3, frame);
        EXPECT_EQ(std::memcmp(decoded.data, got.bytes.data() + t * frame, frame), 0)
            << key << " " << cam << " frame " << t;
        for (size_t j = 0; j < frame; ++j) {
          const int d =
              std::abs(int(got.bytes[t * frame + j]) - int(original.bytes[t * frame + j]));
          sum += d;
          worst = std::max(worst, d);
        }
      }
      EXPECT_LT(sum / double(got.bytes.size()), 3.0) << cam;
      EXPECT_LT(worst, 48) << cam;
    }
  }
  // bgr: the channels come out swapped.
  options.jpeg_channels = "bgr";
  auto swapped = ingest(options, tmp_ / "bgr");
  ASSERT_TRUE(swapped);
  const auto a = read_stream(*ds, 0, "rgb/cam_high"), b = read_stream(*swapped, 0, "rgb/cam_high");
  for (size_t j = 0; j < a.bytes.size(); j += 3) {
    ASSERT_EQ(a.bytes[j], b.bytes[j + 2]);
    ASSERT_EQ(a.bytes[j + 1], b.bytes[j + 1]);
  }
}

// Bad input: exit 1 from the CLI naming file and field; with --skip-bad each bad episode is
// listed with its reason and the others land. One folder holds all the raw cases, another the
// JPEG ones.
void expect_skipped(const pmp::testing::Outcome& skip,
                    const std::vector<std::pair<std::string, std::string>>& cases, int written) {
  ASSERT_EQ(skip.rc, 0) << skip.out << skip.err;
  const auto summary = nlohmann::json::parse(skip.out);
  EXPECT_EQ(summary["episodes_written"], written);
  ASSERT_EQ(summary["skipped"].size(), cases.size());
  for (size_t i = 0; i < cases.size(); ++i) {
    const std::string key = "episode_" + std::to_string(i + 1),
                      reason = summary["skipped"][i]["reason"];
    EXPECT_EQ(summary["skipped"][i]["key"], key);
    EXPECT_NE(reason.find(key + ".hdf5"), std::string::npos) << reason;
    EXPECT_NE(reason.find(cases[i].second), std::string::npos) << cases[i].first << ": " << reason;
  }
}

TEST_F(AlohaTest, BadRawEpisodesFailNamingFileAndFieldAndSkipBadSkipsThem) {
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"int_actions", "/action: expected actions (float"},
      {"missing_qpos", "/observations/qpos: missing"},
      {"short_images", "/observations/images/cam_high: expected uint8 RGB images, one per action"},
      {"image_channels", "/observations/images/cam_high: expected"},
      {"qpos_rows", "joint positions, one row per action"}};
  std::string bad;
  for (size_t i = 0; i < cases.size(); ++i)
    bad += (i ? "," : "") + cases[i].first + "@" + std::to_string(i + 1);
  make("--episodes " + std::to_string(cases.size() + 2) + " --height 16 --width 24 --bad " + bad);
  const std::string in = "ingest aloha " + quote(raw_.string()) + " ";
  auto r = cli(in + quote(out_.string()));
  EXPECT_EQ(r.rc, 1) << r.out << r.err;
  EXPECT_NE(r.err.find("episode_1.hdf5"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find(cases[0].second), std::string::npos) << r.err;
  expect_skipped(cli(in + quote((tmp_ / "skip").string()) + " --skip-bad --json"), cases, 2);
}

TEST_F(AlohaTest, BadJpegEpisodesFailNamingFileFrameAndField) {
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"--bad-len episode_1:1:2", "camera 'cam_left_wrist' frame 2: length"},
      {"--bad-jpeg episode_2:2:3", "cam_right_wrist: frame 3: not a decodable JPEG"}};
  make("--episodes 4 --height 16 --width 24");
  compress(cases[0].first + " " + cases[1].first);
  const std::string in = "ingest aloha " + quote(jpeg_.string()) + " ";
  auto r = cli(in + quote(out_.string()));
  EXPECT_EQ(r.rc, 1) << r.out << r.err;
  EXPECT_NE(r.err.find("compress_len"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("padded length"), std::string::npos) << r.err;
  expect_skipped(cli(in + quote((tmp_ / "skip").string()) + " --skip-bad --json"), cases, 2);
}

TEST_F(AlohaTest, WrongCameraOrderIsCaughtByTheJpegEndMarker) {
  make("--episodes 1");
  compress();
  auto r = cli("ingest aloha " + quote(jpeg_.string()) + " " + quote(out_.string()) +
               " --camera-order cam_right_wrist,cam_left_wrist,cam_high");
  EXPECT_EQ(r.rc, 1) << r.out << r.err;
  EXPECT_NE(r.err.find("JPEG end marker"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("--camera-order"), std::string::npos) << r.err;
}

TEST_F(AlohaTest, TruncatedEpisodeIsAnErrorNamingIt) {
  make("--episodes 2");
  const auto file = raw_ / "episode_1.hdf5";
  std::filesystem::resize_file(file, std::filesystem::file_size(file) / 2);
  auto r = cli("ingest aloha " + quote(raw_.string()) + " " + quote(out_.string()));
  EXPECT_EQ(r.rc, 1) << r.out << r.err;
  EXPECT_NE(r.err.find("episode_1.hdf5"), std::string::npos) << r.err;
  AlohaOptions options;
  options.dir = raw_;
  auto source = make_aloha_source(options);
  ASSERT_TRUE(source.ok());
  IngestOptions io;
  io.skip_bad = true;
  auto summary = run_ingest(**source, tmp_ / "skip", io);
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  EXPECT_EQ(summary->episodes_written, 1);
  ASSERT_EQ(summary->skipped.size(), 1u);
  EXPECT_EQ(summary->skipped[0].key, "episode_1");
  EXPECT_NE(summary->skipped[0].reason.find("episode_1.hdf5"), std::string::npos);
}

TEST_F(AlohaTest, ResumesAndShardsMergeToTheFullRun) {
  make("--episodes 3 --height 16 --width 24");
  const std::string in = "ingest aloha " + quote(raw_.string()) + " ";
  auto run = [&](const std::string& args) {
    auto r = cli(args);
    EXPECT_EQ(r.rc, 0) << args << "\n" << r.out << r.err;
  };
  const auto full = tmp_ / "full", resumed = tmp_ / "resumed";
  AlohaOptions options;
  options.dir = raw_;
  ASSERT_TRUE(ingest(options, full));
  run(in + quote(resumed.string()) + " --max-episodes 1");
  run(in + quote(resumed.string()));
  pmp::testing::expect_same_content(full, resumed);
  const auto s0 = tmp_ / "s0", s1 = tmp_ / "s1", merged = tmp_ / "merged";
  run(in + quote(s0.string()) + " --shard 0/2");
  run(in + quote(s1.string()) + " --shard 1/2");
  ASSERT_TRUE(formats::merge_datasets(merged, {s0, s1}).ok());
  pmp::testing::expect_same_content(full, merged);
}

}  // namespace
}  // namespace pmp::ingest
