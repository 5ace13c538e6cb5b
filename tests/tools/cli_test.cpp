// Runs the pmp binary (PMP_BINARY) on a small dataset written here and checks what it prints,
// writes and exits with.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "pmp/formats/dataset.hpp"
#include "pmp/formats/npy.hpp"
#include "pmp_runner.hpp"

namespace pmp {
namespace {

namespace fs = std::filesystem;
using formats::DType;
using nlohmann::json;

using pmp::testing::Outcome;
using pmp::testing::quote;
using pmp::testing::read_all;

std::vector<std::string> lines(const std::string& s) {
  std::vector<std::string> out;
  std::istringstream in(s);
  for (std::string line; std::getline(in, line);) out.push_back(line);
  return out;
}

constexpr const char* kSubcommands[] = {"inspect", "verify", "compact",
                                        "upgrade", "export", "render"};

/// A two-episode dataset with one camera, written with DatasetWriter so the test depends on
/// nothing but the format library.
class CliTest : public ::testing::Test {
 protected:
  void SetUp() override {
    binary_ = pmp::testing::pmp_binary();
    ASSERT_FALSE(binary_.empty()) << pmp::testing::kNoPmpBinary;
    std::random_device rd;
    dir_ = fs::temp_directory_path() /
           ("pmp-cli-test-" + std::to_string(::getpid()) + "-" + std::to_string(rd()));
    fs::create_directories(dir_);
    dataset_ = dir_ / "ds";
    write_dataset();
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  void write_dataset() {
    formats::WriterOptions options;
    options.chunk_bytes = 1000;           // two steps per chunk: several blocks per stream
    options.commit_every_episodes = 100;  // one version holding both episodes
    options.writer = "cli_test";
    auto writer = formats::DatasetWriter::open(dataset_, options);
    ASSERT_TRUE(writer.ok()) << writer.status().message;
    auto& w = **writer;
    formats::StreamSpec rgb{.name = "rgb/cam", .dtype = DType::kUInt8, .shape = {8, 8, 3}};
    formats::StreamSpec depth{.name = "depth/cam",
                              .dtype = DType::kFloat32,
                              .shape = {8, 8},
                              .filter = formats::Filter::kShuffle};
    formats::StreamSpec actions{.name = "actions", .dtype = DType::kFloat32, .shape = {4}};
    for (const auto& spec : {rgb, depth, actions}) ASSERT_TRUE(w.declare_stream(spec).ok());
    w.set_attrs({{"source", "cli_test"}});
    const std::vector<std::pair<std::string, int>> episodes = {{"ep-a", 6}, {"ep-b", 5}};
    for (size_t e = 0; e < episodes.size(); ++e) {
      auto ep = w.begin_episode(episodes[e].first, {"rgb/cam", "depth/cam", "actions"});
      ASSERT_TRUE(ep.ok()) << ep.status().message;
      const int steps = episodes[e].second;
      for (int t = 0; t < steps; ++t) {
        std::vector<uint8_t> image(8 * 8 * 3);
        for (size_t i = 0; i < image.size(); ++i) image[i] = uint8_t(i * 5 + t * 11 + e * 3);
        std::vector<float> d(8 * 8);
        for (int i = 0; i < 64; ++i) d[size_t(i)] = i == 0 ? 0.0f : 0.5f + 0.01f * i + 0.1f * t;
        std::vector<float> a = {0.1f * t, 1.0f, -1.0f * float(e), 2.5f};
        ASSERT_TRUE((*ep)->append("rgb/cam", std::span<const uint8_t>(image)).ok());
        ASSERT_TRUE((*ep)->append("depth/cam", std::span<const float>(d)).ok());
        ASSERT_TRUE((*ep)->append("actions", std::span<const float>(a)).ok());
      }
      // ep-b's calibration differs; "wrist" has intrinsics but no streams (ep-a only).
      (*ep)->set_camera(
          "cam",
          {.fx = 10, .fy = 10, .cx = 4.0 + 0.5 * double(e), .cy = 4, .width = 8, .height = 8});
      if (e == 0)
        (*ep)->set_camera("wrist", {.fx = 5, .fy = 5, .cx = 3, .cy = 2, .width = 6, .height = 4});
      (*ep)->set_language({{.start = 0, .end = steps, .text = "pick up the cube", .task = "pick"},
                           {.start = 0,
                            .end = 2,
                            .text = "reach",
                            .task = "reach",
                            .embedding = {0.1f, 0.2f, 0.3f}}});
      (*ep)->set_metadata({{"robot", "sim"}, {"success", e == 0}});
      const pmp::Status s = (*ep)->finish();
      ASSERT_TRUE(s.ok()) << s.message;
    }
    const pmp::Status s = w.close();
    ASSERT_TRUE(s.ok()) << s.message;
  }

  /// Runs pmp with `args` (already shell-quoted where needed).
  Outcome pmp(const std::string& args) const { return testing::run_pmp(binary_, dir_, args); }
  std::string ds() const { return quote(dataset_.string()); }

  std::string binary_;
  fs::path dir_, dataset_;
};

// --- help and usage ---------------------------------------------------------------------------

TEST_F(CliTest, HelpListsSubcommands) {
  const Outcome r = pmp("--help");
  EXPECT_EQ(r.rc, 0) << r.err;
  for (const char* sub : kSubcommands) EXPECT_NE(r.out.find(sub), std::string::npos) << sub;
}

TEST_F(CliTest, EverySubcommandHasHelp) {
  // Every subcommand the top-level help lists, not only the ones this file is about.
  std::set<std::string> subs(std::begin(kSubcommands), std::end(kSubcommands));
  bool in_list = false;
  for (const auto& line : lines(pmp("--help").out)) {
    if (line.rfind("Subcommands:", 0) == 0) {
      in_list = true;
    } else if (in_list && line.size() > 2 && line[0] == ' ' && line[2] != ' ') {
      subs.insert(line.substr(2, line.find(' ', 2) - 2));
    } else if (in_list && line.empty()) {
      in_list = false;
    }
  }
  for (const auto& sub : subs) {
    const Outcome r = pmp(sub + " --help");
    EXPECT_EQ(r.rc, 0) << sub << ": " << r.err;
    EXPECT_NE(r.out.find(sub), std::string::npos) << sub << ": " << r.out;
    EXPECT_GT(r.out.size(), 60u) << sub;
  }
}

TEST_F(CliTest, UsageErrorsExit2) {
  EXPECT_EQ(pmp("--no-such-flag").rc, 2);
  EXPECT_EQ(pmp("inspect " + ds() + " --no-such-flag").rc, 2);
  EXPECT_EQ(pmp("inspect").rc, 2);                                      // DATASET is required
  EXPECT_EQ(pmp("export " + ds() + " --episode 0 --out x.npy").rc, 2);  // no --stream
  EXPECT_EQ(pmp("render " + ds() + " --episode 0 --frame abc --out x.png").rc, 2);
}

// --- inspect ----------------------------------------------------------------------------------

TEST_F(CliTest, InspectMissingDatasetIsOneLineNamingIt) {
  const std::string missing = (dir_ / "no-such-dataset").string();
  const Outcome r = pmp("inspect " + quote(missing));
  EXPECT_EQ(r.rc, 1);
  const auto err = lines(r.err);
  ASSERT_EQ(err.size(), 1u) << r.err;
  EXPECT_EQ(err[0].rfind("pmp: error: ", 0), 0u) << err[0];
  EXPECT_NE(err[0].find(missing), std::string::npos) << err[0];
  EXPECT_TRUE(r.out.empty());
}

TEST_F(CliTest, InspectText) {
  const Outcome r = pmp("inspect " + ds());
  ASSERT_EQ(r.rc, 0) << r.err;
  for (const char* want : {"episodes  2, 11 steps", "rgb/cam", "depth/cam", "actions", "uint8",
                           "[8,8,3]", "ep-a", "ep-b", "robot=sim", "pick", "statistics", "cameras",
                           "intrinsics differ", "wrist", "cli_test"})
    EXPECT_NE(r.out.find(want), std::string::npos) << want << "\n" << r.out;
  EXPECT_EQ(r.out.find("warning"), std::string::npos) << r.out;
}

TEST_F(CliTest, InspectJson) {
  const Outcome r = pmp("inspect --json " + ds());
  ASSERT_EQ(r.rc, 0) << r.err;
  const json j = json::parse(r.out);  // throws, failing the test, if it is not one object
  EXPECT_EQ(j["dataset"], dataset_.string());
  EXPECT_EQ(j["version"], 1);
  EXPECT_EQ(j["versions"], json::array({1}));
  EXPECT_EQ(j["episodes"], 2);
  EXPECT_EQ(j["total_steps"], 11);
  EXPECT_EQ(j["writer"], "cli_test");
  EXPECT_GT(j["on_disk_bytes"].get<uint64_t>(), 0u);
  EXPECT_TRUE(j["uncommitted_files"].empty());

  std::set<std::string> names;
  for (const auto& s : j["streams"]) {
    names.insert(s["name"]);
    EXPECT_GT(s["stored_bytes"].get<uint64_t>(), 0u);
    EXPECT_EQ(s["episodes"], 2);
    EXPECT_EQ(s["blocks"], 6);  // chunks of two steps: 3 + 3
  }
  EXPECT_EQ(names, (std::set<std::string>{"actions", "depth/cam", "rgb/cam"}));
  const auto& rgb = *std::find_if(j["streams"].begin(), j["streams"].end(),
                                  [](const json& s) { return s["name"] == "rgb/cam"; });
  EXPECT_EQ(rgb["dtype"], "uint8");
  EXPECT_EQ(rgb["shape"], json::array({8, 8, 3}));
  EXPECT_EQ(rgb["raw_bytes"], 11 * 192);

  ASSERT_EQ(j["cameras"].size(), 2u);
  const auto& cam = j["cameras"][0];
  EXPECT_EQ(cam["name"], "cam");
  EXPECT_EQ(cam["streams"], json::array({"depth/cam", "rgb/cam"}));
  EXPECT_TRUE(cam["intrinsics_differ"].get<bool>());
  EXPECT_EQ(cam["episodes_with_intrinsics"], 2);
  ASSERT_EQ(cam["intrinsics"].size(), 2u);
  EXPECT_EQ(cam["intrinsics"][0]["episodes"], 1);
  EXPECT_EQ(cam["intrinsics"][0]["intrinsics"]["fx"], 10.0);
  EXPECT_EQ(cam["intrinsics"][1]["intrinsics"]["cx"], 4.5);
  const auto& wrist = j["cameras"][1];
  EXPECT_EQ(wrist["name"], "wrist");
  EXPECT_FALSE(wrist["intrinsics_differ"].get<bool>());
  EXPECT_EQ(wrist["episodes_with_intrinsics"], 1);
  EXPECT_TRUE(wrist["streams"].empty());

  EXPECT_EQ(j["language"]["segments"], 4);
  EXPECT_EQ(j["language"]["tasks"], json({{"pick", 2}, {"reach", 2}}));
  ASSERT_EQ(j["episode_list"].size(), 2u);
  const auto& ep = j["episode_list"][1];
  EXPECT_EQ(ep["key"], "ep-b");
  EXPECT_EQ(ep["num_steps"], 5);
  EXPECT_EQ(ep["metadata"], json({{"robot", "sim"}, {"success", false}}));
  EXPECT_EQ(ep["language"][1]["embedding_dims"], 3);
  EXPECT_FALSE(ep["language"][1].contains("embedding"));

  const auto& actions = j["statistics"]["actions"];
  ASSERT_EQ(actions.size(), 4u);
  EXPECT_EQ(actions[1]["count"], 11);
  EXPECT_DOUBLE_EQ(actions[1]["mean"].get<double>(), 1.0);
  EXPECT_DOUBLE_EQ(actions[3]["max"].get<double>(), 2.5);
  EXPECT_NEAR(actions[3]["p50"].get<double>(), 2.5, 2.5 * 0.01);
}

TEST_F(CliTest, InspectOlderVersion) {
  {  // a second commit adds an episode
    auto w = formats::DatasetWriter::open(dataset_);
    ASSERT_TRUE(w.ok()) << w.status().message;
    auto ep = (*w)->begin_episode("ep-c", {"actions"});
    ASSERT_TRUE(ep.ok());
    const float a[4] = {1, 2, 3, 4};
    ASSERT_TRUE((*ep)->append("actions", a, sizeof a).ok());
    ASSERT_TRUE((*ep)->finish().ok());
    ASSERT_TRUE((*w)->close().ok());
  }
  const json latest = json::parse(pmp("inspect --json " + ds()).out);
  EXPECT_EQ(latest["version"], 2);
  EXPECT_EQ(latest["episodes"], 3);
  const Outcome r = pmp("inspect --json --version 1 " + ds());
  ASSERT_EQ(r.rc, 0) << r.err;
  const json old = json::parse(r.out);
  EXPECT_EQ(old["version"], 1);
  EXPECT_EQ(old["episodes"], 2);
  EXPECT_EQ(old["versions"], json::array({1, 2}));
  EXPECT_EQ(pmp("inspect --version 7 " + ds()).rc, 1);
}

// --- export -----------------------------------------------------------------------------------

TEST_F(CliTest, ExportMatchesReadArray) {
  auto dataset = formats::Dataset::open(dataset_);
  ASSERT_TRUE(dataset.ok());
  const auto& d = **dataset;
  const fs::path out = dir_ / "out.npy";
  for (const char* stream : {"rgb/cam", "depth/cam", "actions"}) {
    for (const char* episode : {"1", "ep-b"}) {  // by index and by key
      SCOPED_TRACE(std::string(stream) + " episode " + episode);
      Outcome r = pmp("export " + ds() + " --episode " + episode + " --stream " + stream +
                      " --out " + quote(out.string()));
      ASSERT_EQ(r.rc, 0) << r.err;
      auto expected = d.read_array(1, stream);
      ASSERT_TRUE(expected.ok());
      auto got = formats::read_npy(out);
      ASSERT_TRUE(got.ok()) << got.status().message;
      EXPECT_EQ(got->dtype, expected->dtype);
      EXPECT_EQ(got->shape, expected->shape);
      EXPECT_EQ(got->bytes, expected->bytes);

      r = pmp("export " + ds() + " -e " + episode + " -s " + stream + " --frame 3 -o " +
              quote(out.string()));
      ASSERT_EQ(r.rc, 0) << r.err;
      auto frame = d.read_array(1, stream, 3, 4);
      ASSERT_TRUE(frame.ok());
      frame->shape.erase(frame->shape.begin());
      got = formats::read_npy(out);
      ASSERT_TRUE(got.ok()) << got.status().message;
      EXPECT_EQ(got->shape, frame->shape);
      EXPECT_EQ(got->bytes, frame->bytes);
    }
  }
}

TEST_F(CliTest, ExportErrorsNameDatasetEpisodeAndStream) {
  const std::string out = quote((dir_ / "x.npy").string());
  Outcome r = pmp("export " + ds() + " --episode ep-a --stream pointmap/cam --out " + out);
  EXPECT_EQ(r.rc, 1);
  EXPECT_EQ(lines(r.err).size(), 1u) << r.err;
  for (const std::string& want :
       {dataset_.string(), std::string("ep-a"), std::string("pointmap/cam")})
    EXPECT_NE(r.err.find(want), std::string::npos) << want << ": " << r.err;

  r = pmp("export " + ds() + " --episode nope --stream actions --out " + out);
  EXPECT_EQ(r.rc, 1);
  EXPECT_NE(r.err.find("'nope'"), std::string::npos) << r.err;
  EXPECT_EQ(pmp("export " + ds() + " --episode 2 --stream actions --out " + out).rc, 1);

  r = pmp("export " + ds() + " --episode 1 --stream actions --frame 5 --out " + out);
  EXPECT_EQ(r.rc, 1);
  EXPECT_NE(r.err.find("frame 5"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("ep-b"), std::string::npos) << r.err;
  EXPECT_FALSE(fs::exists(dir_ / "x.npy"));
}

// --- render -----------------------------------------------------------------------------------

TEST_F(CliTest, RenderWritesPng) {
  const fs::path out = dir_ / "frame.png";
  const Outcome r =
      pmp("render " + ds() + " --episode ep-a --frame 2 --out " + quote(out.string()));
  ASSERT_EQ(r.rc, 0) << r.err;
  const std::string png = read_all(out);
  ASSERT_GT(png.size(), 1000u);
  EXPECT_EQ(png.substr(0, 8), "\x89PNG\r\n\x1a\n");
  // IHDR: big-endian width and height at bytes 16 and 20. Two columns (cam, and wrist drawn as
  // "no rgb"/"no depth" tiles) by two rows (rgb, depth), images scaled to at least 192 high.
  auto be32 = [&](size_t at) {
    return uint32_t(uint8_t(png[at])) << 24 | uint32_t(uint8_t(png[at + 1])) << 16 |
           uint32_t(uint8_t(png[at + 2])) << 8 | uint32_t(uint8_t(png[at + 3]));
  };
  EXPECT_EQ(png.substr(12, 4), "IHDR");
  EXPECT_GE(be32(16), 2 * 192u);
  EXPECT_GE(be32(20), 2 * 192u);

  EXPECT_EQ(pmp("render " + ds() + " --episode 0 --frame 6 --out " + quote(out.string())).rc, 1);
  EXPECT_EQ(pmp("render " + ds() + " --episode 0 --out " + quote(out.string())).rc, 2);
}

// --- verify -----------------------------------------------------------------------------------

TEST_F(CliTest, VerifyCleanDataset) {
  const Outcome r = pmp("verify " + ds());
  EXPECT_EQ(r.rc, 0) << r.out << r.err;
  EXPECT_EQ(r.out.rfind("ok: 2 episodes, 18 blocks, ", 0), 0u) << r.out;
  const json j = json::parse(pmp("verify --json " + ds()).out);
  EXPECT_TRUE(j["ok"].get<bool>());
  EXPECT_EQ(j["blocks"], 18);
}

TEST_F(CliTest, VerifyFindsAFlippedByte) {
  std::string file;
  {
    auto dataset = formats::Dataset::open(dataset_);
    ASSERT_TRUE(dataset.ok());
    const auto& m = (*dataset)->manifest();
    const formats::BlockRef& b = m.episodes[1].blocks.at("depth/cam")[1];
    file = m.files[b.file];
    std::fstream f(dataset_ / "data" / file, std::ios::in | std::ios::out | std::ios::binary);
    const auto at = static_cast<std::streamoff>(b.offset + b.size / 2);
    f.seekg(at);
    char c = 0;
    f.read(&c, 1);
    c = static_cast<char>(c ^ 0x10);
    f.seekp(at);
    f.write(&c, 1);
    ASSERT_TRUE(f.good());
  }
  const Outcome r = pmp("verify " + ds());
  EXPECT_EQ(r.rc, 1);
  const auto problems = lines(r.out);
  ASSERT_EQ(problems.size(), 1u) << r.out;
  for (const std::string& want : {std::string("episode 1"), std::string("ep-b"),
                                  std::string("'depth/cam'"), file, std::string("checksum")})
    EXPECT_NE(problems[0].find(want), std::string::npos) << want << ": " << problems[0];
  EXPECT_NE(r.err.find("1 problem in " + dataset_.string()), std::string::npos) << r.err;

  const Outcome rj = pmp("verify --json " + ds());
  EXPECT_EQ(rj.rc, 1);
  const json j = json::parse(rj.out);
  EXPECT_FALSE(j["ok"].get<bool>());
  ASSERT_EQ(j["problems"].size(), 1u);
  EXPECT_NE(j["problems"][0].get<std::string>().find(file), std::string::npos);
}

TEST_F(CliTest, VerifyReportsAndRepairsLeftoverFiles) {
  const fs::path leftover = dataset_ / "data" / "v00000002-deadbeef-0000.pmpd";
  std::ofstream(leftover) << "PMPDATA half-written";
  ASSERT_TRUE(fs::exists(leftover));

  Outcome r = pmp("verify " + ds());
  EXPECT_EQ(r.rc, 0) << r.out << r.err;  // a warning, not a problem: readers ignore it
  EXPECT_NE(r.out.find("warning: uncommitted file " + leftover.string()), std::string::npos)
      << r.out;
  EXPECT_NE(pmp("inspect " + ds()).out.find("warning"), std::string::npos);

  r = pmp("verify --repair " + ds());
  EXPECT_EQ(r.rc, 0) << r.out << r.err;
  EXPECT_NE(r.out.find("removed uncommitted " + leftover.string()), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(leftover));
  r = pmp("verify " + ds());
  EXPECT_EQ(r.rc, 0);
  EXPECT_EQ(r.out.find("warning"), std::string::npos) << r.out;
}

TEST_F(CliTest, VerifyRepairSetsAsideAnUnreadableNewestManifest) {
  {
    auto w = formats::DatasetWriter::open(dataset_);
    ASSERT_TRUE(w.ok());
    auto ep = (*w)->begin_episode("ep-c", {"actions"});
    ASSERT_TRUE(ep.ok());
    const float a[4] = {1, 2, 3, 4};
    ASSERT_TRUE((*ep)->append("actions", a, sizeof a).ok());
    ASSERT_TRUE((*ep)->finish().ok());
    ASSERT_TRUE((*w)->close().ok());
  }
  const fs::path v2 = dataset_ / "log" / "v00000002.pmpl";
  ASSERT_TRUE(fs::exists(v2));
  fs::resize_file(v2, fs::file_size(v2) / 2);  // a torn log record

  Outcome r = pmp("verify " + ds());
  EXPECT_EQ(r.rc, 1);
  EXPECT_NE(r.out.find("problem: "), std::string::npos) << r.out;
  EXPECT_EQ(pmp("inspect " + ds()).rc, 1);

  r = pmp("verify --repair " + ds());
  EXPECT_EQ(r.rc, 1) << r.out;  // the problem was found (and repaired)
  EXPECT_NE(r.out.find("repair: moved unreadable " + v2.string()), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(v2));
  r = pmp("verify " + ds());
  EXPECT_EQ(r.rc, 0) << r.out;
  EXPECT_NE(r.out.find("ok: 2 episodes"), std::string::npos) << r.out;
}

TEST_F(CliTest, VerifyFindsADamagedCheckpoint) {
  ASSERT_EQ(pmp("compact " + ds()).rc, 0);
  const fs::path checkpoint = dataset_ / "checkpoints" / "v00000001.pmpc";
  ASSERT_TRUE(fs::exists(checkpoint));
  {
    std::fstream f(checkpoint, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(std::streamoff(fs::file_size(checkpoint) - 3));  // in the heap: an episode's aux
    f.put('#');
  }
  const Outcome r = pmp("verify " + ds());
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_NE(r.out.find("checkpoint " + checkpoint.string() + ": heap checksum mismatch"),
            std::string::npos)
      << r.out;
}

TEST_F(CliTest, InspectPagesThroughEpisodesAndShowsTheIndex) {
  Outcome r = pmp("inspect --offset 1 --max-episodes 1 " + ds());
  ASSERT_EQ(r.rc, 0) << r.err;
  EXPECT_NE(r.out.find("ep-b"), std::string::npos) << r.out;
  EXPECT_EQ(r.out.find("ep-a"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("episodes 1..1 of 2 shown"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("index     "), std::string::npos) << r.out;
  r = pmp("inspect --json --offset 1 " + ds());
  ASSERT_EQ(r.rc, 0) << r.err;
  const json j = json::parse(r.out);
  EXPECT_EQ(j["episode_list_offset"], 1);
  ASSERT_EQ(j["episode_list"].size(), 1u);
  EXPECT_EQ(j["episode_list"][0]["key"], "ep-b");
  EXPECT_EQ(j["storage"]["format_version"], 2);
  EXPECT_EQ(j["storage"]["tail_records"], 1);
}

TEST_F(CliTest, UpgradeAndCompactAFormat1Dataset) {
  const fs::path old = dir_ / "old";
  {
    formats::WriterOptions options;
    options.format_version = 1;
    auto w = formats::DatasetWriter::open(old, options);
    ASSERT_TRUE(w.ok());
    ASSERT_TRUE(
        (*w)->declare_stream({.name = "actions", .dtype = DType::kFloat32, .shape = {4}}).ok());
    for (int e = 0; e < 3; ++e) {
      auto ep = (*w)->begin_episode("ep" + std::to_string(e), {"actions"});
      ASSERT_TRUE(ep.ok());
      const float a[8] = {1, 2, 3, 4, 5, 6, 7, float(e)};
      ASSERT_TRUE((*ep)->append("actions", a, sizeof a).ok());
      ASSERT_TRUE((*ep)->finish().ok());
    }
    ASSERT_TRUE((*w)->close().ok());
  }
  const std::string path = quote(old.string());
  Outcome r = pmp("inspect " + path);
  ASSERT_EQ(r.rc, 0) << r.err;
  EXPECT_NE(r.out.find("format-1 manifests (`pmp upgrade` converts them)"), std::string::npos)
      << r.out;
  const std::string before =
      pmp("export " + path + " -e 2 -s actions -o " + quote((dir_ / "a.npy").string())).out;
  r = pmp("upgrade --json " + path);
  ASSERT_EQ(r.rc, 0) << r.err;
  json j = json::parse(r.out);
  EXPECT_EQ(j["from_format"], 1);
  EXPECT_EQ(j["to_format"], 2);
  EXPECT_EQ(j["episodes"], 3);
  EXPECT_EQ(j["storage"]["tail_records"], 0);
  EXPECT_FALSE(fs::exists(old / "versions" / "v00000003.pmpm"));
  r = pmp("upgrade " + path);
  EXPECT_EQ(r.rc, 0);
  EXPECT_NE(r.out.find("format 2 already; nothing to do"), std::string::npos) << r.out;
  EXPECT_EQ(pmp("verify " + path).rc, 0);
  EXPECT_EQ(pmp("export " + path + " -e 2 -s actions -o " + quote((dir_ / "b.npy").string())).rc,
            0);
  EXPECT_EQ(read_all(dir_ / "a.npy"), read_all(dir_ / "b.npy"));
  // Two more commits, then compact folds them.
  for (int e = 3; e < 5; ++e) {
    auto w = formats::DatasetWriter::open(old);
    ASSERT_TRUE(w.ok());
    auto ep = (*w)->begin_episode("ep" + std::to_string(e), {"actions"});
    ASSERT_TRUE(ep.ok());
    const float a[4] = {1, 2, 3, float(e)};
    ASSERT_TRUE((*ep)->append("actions", a, sizeof a).ok());
    ASSERT_TRUE((*ep)->finish().ok());
    ASSERT_TRUE((*w)->close().ok());
  }
  r = pmp("compact --json " + path);
  ASSERT_EQ(r.rc, 0) << r.err;
  j = json::parse(r.out);
  EXPECT_EQ(j["before"]["tail_records"], 2);
  EXPECT_EQ(j["after"]["tail_records"], 0);
  EXPECT_EQ(j["after"]["checkpoint_version"], 5);
  r = pmp("inspect --json " + path);
  ASSERT_EQ(r.rc, 0);
  EXPECT_EQ(json::parse(r.out)["episodes"], 5);
  EXPECT_EQ(pmp("compact " + quote((dir_ / "missing").string())).rc, 1);
}

TEST_F(CliTest, BenchScaleMeasuresBothFormatsNextToTheFsyncFloor) {
  const Outcome r =
      pmp("bench scale --sizes 30 60 --old-max 30 --commits 3 --merge-shards 3 "
          "--merge-shard-episodes 4 --json");
  ASSERT_EQ(r.rc, 0) << r.err;
  const json j = json::parse(r.out);
  EXPECT_GT(j["fsync_floor_ms"].get<double>(), 0);
  ASSERT_EQ(j["points"].size(), 3u);  // format 2 at 30 and 60, format 1 at 30
  EXPECT_EQ(j["points"][0]["format"], 2);
  EXPECT_EQ(j["points"][1]["episodes"], 60);
  EXPECT_EQ(j["points"][2]["format"], 1);
  EXPECT_EQ(j["merge"]["episodes"], 12);
  EXPECT_GT(j["merge"]["merge_ms"].get<double>(), 0);
  for (const auto& p : j["points"]) {
    EXPECT_GT(p["commit_ms"].get<double>(), 0);
    EXPECT_GT(p["open_ms"].get<double>(), 0);
    EXPECT_GT(p["index_bytes"].get<double>(), 0);
  }
}

}  // namespace
}  // namespace pmp
