// The viewer's HTTP API, through cpp-httplib's client against a real ViewServer: every
// endpoint's answer checked against the values pmp's writers stored, every error's status and
// message, path traversal, the token, the Host check, a corrupt block and concurrent clients.
#include "pmp/view/server.hpp"

#include <httplib.h>

#include <atomic>
#include <cmath>
#include <cstring>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <thread>

#include "pmp/evaluate/rollout.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/formats/synthetic.hpp"
#include "pmp/preprocess/pointmap.hpp"
#include "pmp/preprocess/sampling.hpp"
#include "test_support.hpp"
#include "view_fixtures.hpp"

namespace pmp::view {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using testing::TempDir;

class ViewServerTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new TempDir();
    testing::write_view_fixture(dir_->path());
    ViewOptions o;
    o.root = dir_->path();
    o.port = 0;
    auto s = ViewServer::start(o);
    ASSERT_TRUE(s.ok()) << s.status().message;
    server_ = s->release();
    for (const auto& src : server_->sources()) ids_[src.relative] = src.id;
  }
  static void TearDownTestSuite() {
    delete server_;
    delete dir_;
  }

  static httplib::Result get(const std::string& path) {
    httplib::Client c("127.0.0.1", server_->port());
    c.set_read_timeout(60);
    return c.Get(path.c_str());
  }
  static json get_json(const std::string& path, int expect = 200) {
    auto r = get(path);
    EXPECT_TRUE(r) << path;
    if (!r) return {};
    EXPECT_EQ(r->status, expect) << path << ": " << r->body;
    EXPECT_EQ(r->get_header_value("Content-Type"), "application/json") << path;
    return json::parse(r->body);
  }
  static std::string ds(const std::string& name) { return "/api/ds/" + std::to_string(ids_[name]); }
  static formats::SyntheticEpisode episode(bool pointmaps, int index) {
    return formats::make_synthetic_episode(testing::view_synthetic_options(pointmaps), index);
  }

  static inline TempDir* dir_ = nullptr;
  static inline ViewServer* server_ = nullptr;
  static inline std::map<std::string, int> ids_;
};

TEST_F(ViewServerTest, FindsEveryDatasetRunAndEvaluationUnderTheRoot) {
  const json j = get_json("/api/sources");
  ASSERT_EQ(j["sources"].size(), 4u) << j.dump();
  std::map<std::string, std::string> kinds;
  for (const auto& s : j["sources"]) kinds[s["path"]] = s["kind"];
  EXPECT_EQ(kinds["dataset"], "dataset");
  EXPECT_EQ(kinds["raw"], "dataset");
  EXPECT_EQ(kinds["run"], "run");
  EXPECT_EQ(kinds["run/eval"], "eval");
  // The root alone is one source when it is a dataset.
  auto single = discover_sources(dir_->path() / "dataset");
  ASSERT_TRUE(single.ok());
  ASSERT_EQ(single->size(), 1u);
  EXPECT_EQ((*single)[0].relative, ".");
  // A folder with nothing to show is refused with its name.
  TempDir empty;
  auto none = discover_sources(empty.path());
  ASSERT_FALSE(none.ok());
  EXPECT_EQ(none.status().code, StatusCode::kNotFound);
  EXPECT_NE(none.status().message.find(empty.path().string()), std::string::npos);
}

TEST_F(ViewServerTest, ServesThePageAndThreeJsFromTheBinary) {
  auto page = get("/");
  ASSERT_TRUE(page);
  EXPECT_EQ(page->status, 200);
  EXPECT_NE(page->body.find("<script src=\"app.js\">"), std::string::npos);
  EXPECT_NE(page->get_header_value("Content-Security-Policy").find("default-src 'self'"),
            std::string::npos);
  auto three = get("/three.min.js");
  ASSERT_TRUE(three);
  EXPECT_EQ(three->status, 200);
  EXPECT_EQ(three->body.size(), fs::file_size("/usr/share/javascript/three/build/three.min.js"));
  for (const char* f : {"/app.js", "/style.css", "/OrbitControls.js"}) {
    auto r = get(f);
    ASSERT_TRUE(r) << f;
    EXPECT_EQ(r->status, 200) << f;
    EXPECT_GT(r->body.size(), 100u) << f;
  }
  auto missing = get("/nothing.js");
  ASSERT_TRUE(missing);
  EXPECT_EQ(missing->status, 404);
}

TEST_F(ViewServerTest, InfoListsStreamsWithStorageFacts) {
  const json j = get_json(ds("dataset") + "/info");
  EXPECT_EQ(j["episodes"], 5);
  std::set<std::string> names;
  for (const auto& s : j["streams"]) {
    names.insert(s["name"]);
    EXPECT_GT(s["stored_bytes"].get<uint64_t>(), 0u) << s.dump();
  }
  EXPECT_TRUE(names.count("rgb/static") && names.count("pointmap/gripper") &&
              names.count("actions"));
  EXPECT_EQ(j["rate_hz"], 0.0);  // synthetic data records no ingest rate
  const auto plots = j["plot_streams"].get<std::vector<std::string>>();
  EXPECT_NE(std::find(plots.begin(), plots.end(), "actions"), plots.end());
  EXPECT_EQ(std::find(plots.begin(), plots.end(), "rgb/static"), plots.end());
}

TEST_F(ViewServerTest, EpisodeListPagesAndFilters) {
  json j = get_json(ds("dataset") + "/episodes?offset=1&limit=2");
  EXPECT_EQ(j["total"], 5);
  ASSERT_EQ(j["episodes"].size(), 2u);
  EXPECT_EQ(j["episodes"][0]["index"], 1);
  EXPECT_EQ(j["episodes"][0]["key"], episode(true, 1).key);
  EXPECT_EQ(j["episodes"][0]["num_steps"], 7);
  EXPECT_EQ(j["episodes"][0]["task"], "pick_up");
  EXPECT_EQ(j["episodes"][0]["success"], true);
  // Lengths 6, 7, 8, 6, 7 steps.
  j = get_json(ds("dataset") + "/episodes?min_len=7");
  EXPECT_EQ(j["total"], 3);
  j = get_json(ds("dataset") + "/episodes?max_len=6");
  EXPECT_EQ(j["total"], 2);
  j = get_json(ds("dataset") + "/episodes?success=0");
  EXPECT_EQ(j["total"], 0);
  j = get_json(ds("dataset") + "/episodes?task=pick_up&success=1");
  EXPECT_EQ(j["total"], 5);
  j = get_json(ds("dataset") + "/episodes?task=nothing");
  EXPECT_EQ(j["total"], 0);
  // Instruction text and key, case-insensitive.
  j = get_json(ds("dataset") + "/episodes?q=" + episode(true, 3).key);
  ASSERT_EQ(j["total"], 1);
  EXPECT_EQ(j["episodes"][0]["index"], 3);
  const std::string word = episode(true, 2).language[0].text.substr(0, 9);  // "pick up t"
  j = get_json(ds("dataset") + "/episodes?q=" + std::string("PICK%20UP%20T"));
  EXPECT_EQ(j["total"], 5) << word;
  // Page of a filter: total counts every match, the page holds `limit`.
  j = get_json(ds("dataset") + "/episodes?min_len=7&offset=1&limit=1");
  EXPECT_EQ(j["total"], 3);
  ASSERT_EQ(j["episodes"].size(), 1u);
  EXPECT_EQ(j["episodes"][0]["index"], 2);
}

TEST_F(ViewServerTest, BadQueriesGet400WithTheParameterNamed) {
  struct Case {
    std::string path;
    int status;
    std::string words;
  };
  const std::vector<Case> cases = {
      {ds("dataset") + "/episodes?limit=0", 400, "'limit'"},
      {ds("dataset") + "/episodes?limit=abc", 400, "expected an integer"},
      {ds("dataset") + "/episodes?offset=-1", 400, "'offset'"},
      {ds("dataset") + "/episode/9", 404, "episode 9 does not exist"},
      {ds("dataset") + "/episode/x", 400, "episode: expected an integer"},
      {ds("dataset") + "/episode/0/image?camera=static&kind=rgb", 400, "'step' is required"},
      {ds("dataset") + "/episode/0/image?camera=static&kind=rgb&step=6", 400, "'step'"},
      {ds("dataset") + "/episode/0/image?camera=static&kind=rgb&step=-1", 400, "'step'"},
      {ds("dataset") + "/episode/0/image?camera=nope&kind=rgb&step=0", 404, "no camera 'nope'"},
      {ds("dataset") + "/episode/0/image?camera=static&kind=ir&step=0", 400, "'kind'"},
      {ds("dataset") + "/episode/0/image?step=0", 400, "'camera' is required"},
      {ds("dataset") + "/episode/0/series?streams=nope", 404, "no stream 'nope'"},
      {ds("dataset") + "/episode/0/series?streams=rgb/static", 400, "not a plottable stream"},
      {ds("dataset") + "/episode/0/cloud?step=0&kind=patches", 404, "pmp preprocess"},
      {ds("dataset") + "/episode/0/cloud?step=0&kind=mesh", 400, "'kind'"},
      {ds("dataset") + "/episode/0/cloud?step=0&max_points=0", 400, "'max_points'"},
      {"/api/ds/99/info", 404, "source 99 does not exist"},
      {"/api/ds/" + std::to_string(ids_["run"]) + "/info", 404, "is a run, not a dataset"},
      {"/api/run/" + std::to_string(ids_["dataset"]), 404, "is a dataset, not a run"},
      {"/api/nothing", 404, "no API endpoint"},
  };
  for (const auto& c : cases) {
    auto r = get(c.path);
    ASSERT_TRUE(r) << c.path;
    EXPECT_EQ(r->status, c.status) << c.path << ": " << r->body;
    const json j = json::parse(r->body, nullptr, false);
    ASSERT_TRUE(j.is_object()) << c.path << ": " << r->body;
    EXPECT_NE(j.value("error", "").find(c.words), std::string::npos) << c.path << ": " << r->body;
  }
  // Read-only: other methods are refused.
  httplib::Client client("127.0.0.1", server_->port());
  auto post = client.Post("/api/sources", "{}", "application/json");
  ASSERT_TRUE(post);
  EXPECT_EQ(post->status, 405);
}

TEST_F(ViewServerTest, EpisodeDescribesCamerasLanguageAndPlots) {
  const json j = get_json(ds("raw") + "/episode/2");
  const auto expected = episode(false, 2);
  EXPECT_EQ(j["key"], expected.key);
  EXPECT_EQ(j["num_steps"], 8);
  ASSERT_EQ(j["cameras"].size(), 2u);
  const json& cam = j["cameras"][1];  // sorted: gripper, static
  EXPECT_EQ(cam["name"], "static");
  EXPECT_TRUE(cam["rgb"].get<bool>() && cam["depth"].get<bool>() && cam["extrinsics"].get<bool>());
  EXPECT_FALSE(cam["pointmap"].get<bool>());
  EXPECT_TRUE(cam["pointmap_computed"].get<bool>());
  EXPECT_EQ(cam["intrinsics"]["fx"], expected.cameras.at("static").fx);
  ASSERT_EQ(j["language"].size(), expected.language.size());
  EXPECT_EQ(j["language"][1]["text"], expected.language[1].text);
  EXPECT_EQ(j["language"][1]["start"], expected.language[1].start);
}

TEST_F(ViewServerTest, CameraImagesDecodeToTheStoredPixels) {
  const auto expected = episode(true, 1);
  const formats::Array& rgb = expected.streams.at("rgb/static");
  const int64_t h = rgb.shape[1], w = rgb.shape[2];
  for (int step : {0, 4}) {
    for (const char* format : {"png", "jpeg"}) {
      auto r = get(ds("dataset") + "/episode/1/image?camera=static&kind=rgb&step=" +
                   std::to_string(step) + "&format=" + format);
      ASSERT_TRUE(r);
      ASSERT_EQ(r->status, 200) << r->body;
      EXPECT_EQ(r->get_header_value("Content-Type"),
                std::string(format) == "png" ? "image/png" : "image/jpeg");
      const std::vector<uint8_t> bytes(r->body.begin(), r->body.end());
      const cv::Mat bgr = cv::imdecode(bytes, cv::IMREAD_COLOR);
      ASSERT_EQ(bgr.rows, h);
      ASSERT_EQ(bgr.cols, w);
      int worst = 0;
      double total = 0;
      for (int64_t v = 0; v < h; ++v)
        for (int64_t u = 0; u < w; ++u)
          for (int c = 0; c < 3; ++c) {
            const uint8_t want = rgb.bytes[size_t(((step * h + v) * w + u) * 3 + c)];
            const uint8_t got = bgr.at<cv::Vec3b>(int(v), int(u))[2 - c];
            worst = std::max(worst, std::abs(int(want) - int(got)));
            total += std::abs(int(want) - int(got));
          }
      if (std::string(format) == "png") {
        EXPECT_EQ(worst, 0);
      } else {  // lossy (and chroma-subsampled on a 16x12 picture), but the same picture
        EXPECT_LT(total / double(h * w * 3), 12.0);
      }
    }
  }
}

TEST_F(ViewServerTest, DepthReportsItsRangeAndPointMapsAreComputedWhenNotStored) {
  const auto expected = episode(false, 0);
  const formats::Array& depth = expected.streams.at("depth/static");
  const int64_t h = depth.shape[1], w = depth.shape[2];
  const auto d = depth.as<float>();
  float lo = 1e9f, hi = 0;
  for (int64_t i = 0; i < h * w; ++i)
    if (d[size_t(2 * h * w + i)] > 0) {
      lo = std::min(lo, d[size_t(2 * h * w + i)]);
      hi = std::max(hi, d[size_t(2 * h * w + i)]);
    }
  auto r = get(ds("raw") + "/episode/0/image?camera=static&kind=depth&step=2");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_NEAR(std::stod(r->get_header_value("X-Pmp-Min")), lo, 1e-4);
  EXPECT_NEAR(std::stod(r->get_header_value("X-Pmp-Max")), hi, 1e-4);

  // The computed point map equals unprojecting the stored depth with the stored pose.
  const formats::Array& pose_array = expected.streams.at("extrinsics/static");
  Pose pose;
  for (int i = 0; i < 16; ++i) pose[size_t(i)] = pose_array.as<double>()[size_t(2 * 16 + i)];
  std::vector<float> xyz(size_t(h * w * 3));
  std::vector<uint8_t> valid(size_t(h * w));
  const int64_t count = preprocess::unproject_depth(
      &d[size_t(2 * h * w)], expected.cameras.at("static"), pose, {}, xyz.data(), valid.data());
  float xlo = 1e9f, xhi = -1e9f;
  for (int64_t i = 0; i < h * w; ++i)
    if (valid[size_t(i)]) {
      xlo = std::min(xlo, xyz[size_t(3 * i)]);
      xhi = std::max(xhi, xyz[size_t(3 * i)]);
    }
  r = get(ds("raw") + "/episode/0/image?camera=static&kind=pointmap&step=2");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(r->get_header_value("X-Pmp-Computed"), "1");
  EXPECT_EQ(r->get_header_value("X-Pmp-Valid"), std::to_string(count));
  const std::string range = r->get_header_value("X-Pmp-Range");
  EXPECT_NEAR(std::stod(range.substr(0, range.find(','))), xlo, 1e-4) << range;
  EXPECT_NEAR(std::stod(range.substr(range.find(',') + 1)), xhi, 1e-4) << range;
  // The stored point map is used where there is one.
  r = get(ds("dataset") + "/episode/0/image?camera=static&kind=pointmap&step=2");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->get_header_value("X-Pmp-Computed"), "0");
  // The mask: white where valid.
  r = get(ds("raw") + "/episode/0/image?camera=static&kind=valid&step=2");
  ASSERT_TRUE(r);
  const cv::Mat mask =
      cv::imdecode(std::vector<uint8_t>(r->body.begin(), r->body.end()), cv::IMREAD_GRAYSCALE);
  ASSERT_EQ(mask.total(), size_t(h * w));
  EXPECT_EQ(cv::countNonZero(mask), count);
}

TEST_F(ViewServerTest, CloudHoldsEveryValidPointWithItsColour) {
  const auto expected = episode(true, 3);
  const formats::Array& pm = expected.streams.at("pointmap/static");
  const formats::Array& valid = expected.streams.at("pointmap_valid/static");
  const formats::Array& rgb = expected.streams.at("rgb/static");
  const int64_t pixels = pm.shape[1] * pm.shape[2];
  const int step = 1;
  std::vector<std::array<float, 6>> want;
  for (int64_t i = 0; i < pixels; ++i)
    if (valid.bytes[size_t(step * pixels + i)]) {
      std::array<float, 6> p;
      for (int c = 0; c < 3; ++c) {
        p[size_t(c)] = pm.as<float>()[size_t((step * pixels + i) * 3 + c)];
        p[size_t(3 + c)] = rgb.bytes[size_t((step * pixels + i) * 3 + c)];
      }
      want.push_back(p);
    }
  auto r = get(ds("dataset") + "/episode/3/cloud?step=1&cameras=static");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200) << r->body;
  const size_t n = std::stoul(r->get_header_value("X-Pmp-Points"));
  ASSERT_EQ(n, want.size());
  ASSERT_EQ(r->body.size(), n * 15);
  EXPECT_EQ(r->get_header_value("X-Pmp-Cameras"), "static:" + std::to_string(n));
  std::vector<float> xyz(n * 3);
  std::memcpy(xyz.data(), r->body.data(), n * 12);
  for (size_t i = 0; i < n; ++i)
    for (int c = 0; c < 3; ++c) {
      ASSERT_EQ(xyz[3 * i + size_t(c)], want[i][size_t(c)]) << i;
      ASSERT_EQ(uint8_t(r->body[n * 12 + 3 * i + size_t(c)]), want[i][size_t(3 + c)]) << i;
    }
  // Both cameras, thinned by a stride to the limit.
  r = get(ds("dataset") + "/episode/3/cloud?step=1&max_points=40");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200);
  EXPECT_LE(std::stoul(r->get_header_value("X-Pmp-Points")), 40u);
  EXPECT_GT(std::stoi(r->get_header_value("X-Pmp-Stride")), 1);
  EXPECT_NE(r->get_header_value("X-Pmp-Cameras").find("gripper:"), std::string::npos);
}

TEST_F(ViewServerTest, SeriesAndStepMatchTheStoredStreams) {
  const auto expected = episode(true, 2);
  const json j = get_json(ds("dataset") + "/episode/2/series?streams=actions,state");
  const formats::Array& actions = expected.streams.at("actions");
  const int64_t a = actions.shape[1];
  const json& values = j["streams"]["actions"]["values"];
  ASSERT_EQ(values.size(), size_t(a));
  ASSERT_EQ(values[0].size(), 8u);
  for (int64_t t = 0; t < 8; ++t)
    for (int64_t c = 0; c < a; ++c)
      EXPECT_FLOAT_EQ(values[size_t(c)][size_t(t)].get<float>(),
                      actions.as<float>()[size_t(t * a + c)]);
  EXPECT_EQ(j["streams"]["actions"]["names"].size(), size_t(a));
  EXPECT_TRUE(j["streams"].contains("state"));

  const json s = get_json(ds("dataset") + "/episode/2/step?step=5");
  const auto pose = expected.streams.at("extrinsics/gripper").as<double>();
  const auto got = s["cameras"]["gripper"]["extrinsics"].get<std::vector<double>>();
  ASSERT_EQ(got.size(), 16u);
  for (size_t i = 0; i < 16; ++i) EXPECT_DOUBLE_EQ(got[i], float(pose[5 * 16 + i]));
  ASSERT_EQ(s["language"].size(), 1u);
  EXPECT_EQ(s["language"][0]["text"], expected.language[1].text);  // step 5 of 8: the second half
}

TEST_F(ViewServerTest, VerifyRunsInTheBackgroundAndReportsTheOutcome) {
  json j;
  for (int i = 0; i < 600; ++i) {
    j = get_json(ds("dataset") + "/verify");
    if (j["state"] == "done") break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_EQ(j["state"], "done");
  EXPECT_EQ(j["problem_count"], 0);
  EXPECT_GT(j["chunks_total"].get<int>(), 0);
  EXPECT_EQ(j["chunks_done"], j["chunks_total"]);
}

TEST_F(ViewServerTest, RunAndEvaluationPages) {
  const json run = get_json("/api/run/" + std::to_string(ids_["run"]));
  EXPECT_EQ(run["metrics"]["rows"], 30);
  EXPECT_EQ(run["metrics"]["bad_lines"], 1);  // the unfinished last line
  const json& loss = run["metrics"]["columns"]["loss"];
  ASSERT_EQ(loss.size(), 30u);
  EXPECT_NEAR(loss[29].get<double>(), 1.0 / 30, 1e-6);
  const json& val = run["metrics"]["columns"]["val_loss"];
  EXPECT_TRUE(val[0].is_null());
  EXPECT_DOUBLE_EQ(val[9].get<double>(), 0.2);
  EXPECT_EQ(run["config"]["steps"], 30);
  ASSERT_EQ(run["checkpoints"].size(), 1u);
  EXPECT_EQ(run["checkpoints"][0]["step"], 30);

  const json ev = get_json("/api/eval/" + std::to_string(ids_["run/eval"]));
  EXPECT_EQ(ev["variant"], "pmp");
  EXPECT_EQ(ev["episodes"].size(), 4u);
  EXPECT_DOUBLE_EQ(ev["average"]["success_rate"].get<double>(), 0.75);
  ASSERT_EQ(ev["tasks"].size(), 2u);
  ASSERT_EQ(ev["media"].size(), 1u);
  ASSERT_EQ(ev["media"][0]["files"].size(), 1u);
  const std::string file = ev["media"][0]["files"][0];
  auto png = get("/api/file/" + std::to_string(ids_["run/eval"]) + "?path=" + file);
  ASSERT_TRUE(png);
  ASSERT_EQ(png->status, 200);
  EXPECT_EQ(png->get_header_value("Content-Type"), "image/png");
  const cv::Mat m =
      cv::imdecode(std::vector<uint8_t>(png->body.begin(), png->body.end()), cv::IMREAD_COLOR);
  ASSERT_EQ(m.cols, 2);
  EXPECT_EQ(m.at<cv::Vec3b>(0, 0), cv::Vec3b(0, 0, 255));
}

TEST_F(ViewServerTest, FilesOutsideTheSourceAreRefused) {
  const std::string base = "/api/file/" + std::to_string(ids_["run/eval"]) + "?path=";
  // A link inside the source that points out of it.
  std::error_code ec;
  fs::create_symlink("/etc/passwd", dir_->path() / "run" / "eval" / "rollouts" / "link.png", ec);
  ASSERT_FALSE(ec) << ec.message();
  const std::vector<std::pair<std::string, int>> cases = {
      {"../../dataset/log", 403},
      {"..%2F..%2F..%2F..%2F..%2F..%2Fetc%2Fpasswd", 403},
      {"%2Fetc%2Fpasswd", 403},
      {"rollouts/link.png", 403},
      {"rollouts/none.png", 404},
      {"results.json", 415},
      {"", 400},
  };
  for (const auto& [path, status] : cases) {
    auto r = get(base + path);
    ASSERT_TRUE(r) << path;
    EXPECT_EQ(r->status, status) << path << ": " << r->body;
    EXPECT_EQ(r->body.find("root:"), std::string::npos) << path;
  }
}

TEST_F(ViewServerTest, ForeignHostNamesAreRefusedWithoutAToken) {
  httplib::Client c("127.0.0.1", server_->port());
  auto r = c.Get("/api/sources", {{"Host", "evil.example:80"}});
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 403);
  r = c.Get("/api/sources", {{"Host", "localhost:" + std::to_string(server_->port())}});
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200);
}

TEST_F(ViewServerTest, CorruptBlockIsAnErrorAnswerAndTheServerKeepsServing) {
  TempDir copy;
  fs::copy(dir_->path() / "raw", copy.path() / "raw", fs::copy_options::recursive);
  // Flip bytes inside the first block of episode 1's rgb/static.
  uint64_t offset = 0;
  std::string file;
  {
    auto opened = formats::Dataset::open(copy.path() / "raw");
    ASSERT_TRUE(opened.ok());
    const auto& e = (*opened)->episodes()[1];
    const formats::BlockRef& b = e.blocks.at("rgb/static").front();
    offset = b.offset + b.size / 2;
    file = (*opened)->manifest().files.at(b.file);
  }
  {
    std::fstream f(copy.path() / "raw" / "data" / file,
                   std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(std::streamoff(offset));
    const char junk[4] = {'\x55', '\x66', '\x77', '\x11'};
    f.write(junk, 4);
  }
  ViewOptions o;
  o.root = copy.path();
  o.port = 0;
  auto s = ViewServer::start(o);
  ASSERT_TRUE(s.ok()) << s.status().message;
  httplib::Client c("127.0.0.1", (*s)->port());
  auto bad = c.Get("/api/ds/0/episode/1/image?camera=static&kind=rgb&step=0");
  ASSERT_TRUE(bad);
  EXPECT_EQ(bad->status, 500);
  const json j = json::parse(bad->body);
  EXPECT_NE(j["error"].get<std::string>().find("rgb/static"), std::string::npos) << j.dump();
  EXPECT_NE(j["error"].get<std::string>().find("episode 1"), std::string::npos) << j.dump();
  auto good = c.Get("/api/ds/0/episode/0/image?camera=static&kind=rgb&step=0");
  ASSERT_TRUE(good);
  EXPECT_EQ(good->status, 200);
  // Verification finds it too.
  json v;
  for (int i = 0; i < 600; ++i) {
    auto r = c.Get("/api/ds/0/verify");
    ASSERT_TRUE(r);
    v = json::parse(r->body);
    if (v["state"] == "done") break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_GE(v["problem_count"].get<int>(), 1);
}

TEST_F(ViewServerTest, ANewerVersionIsShownAndCachedAnswersRevalidate) {
  TempDir copy;
  fs::copy(dir_->path() / "raw", copy.path() / "raw", fs::copy_options::recursive);
  ViewOptions o;
  o.root = copy.path() / "raw";
  o.port = 0;
  auto s = ViewServer::start(o);
  ASSERT_TRUE(s.ok()) << s.status().message;
  httplib::Client c("127.0.0.1", (*s)->port());
  const std::string image = "/api/ds/0/episode/0/image?camera=static&kind=pointmap&step=1";
  auto before = c.Get(image.c_str());
  ASSERT_TRUE(before);
  ASSERT_EQ(before->status, 200);
  EXPECT_EQ(before->get_header_value("X-Pmp-Computed"), "1");
  // The browser asks again with the ETag it holds: 304, no body.
  const std::string etag = before->get_header_value("ETag");
  ASSERT_FALSE(etag.empty());
  EXPECT_EQ(before->get_header_value("Cache-Control"), "no-cache");
  auto again = c.Get(image.c_str(), {{"If-None-Match", etag}});
  ASSERT_TRUE(again);
  EXPECT_EQ(again->status, 304);
  EXPECT_TRUE(again->body.empty());

  // `pmp preprocess pointmaps` while the page is open: the next request shows the new version.
  auto job = preprocess::compute_pointmaps(copy.path() / "raw", {});
  ASSERT_TRUE(job.ok()) << job.status().message;
  std::this_thread::sleep_for(std::chrono::milliseconds(1100));
  auto episode = c.Get("/api/ds/0/episode/0");
  ASSERT_TRUE(episode);
  const json e = json::parse(episode->body);
  EXPECT_TRUE(e["cameras"][1]["pointmap"].get<bool>()) << e["cameras"].dump();
  auto after = c.Get(image.c_str(), {{"If-None-Match", etag}});
  ASSERT_TRUE(after);
  ASSERT_EQ(after->status, 200);  // a stored point map now (equal values, another answer)
  EXPECT_EQ(after->get_header_value("X-Pmp-Computed"), "0");
}

TEST_F(ViewServerTest, SampledCloudsAndPatchesAreServedFromTheirStreams) {
  TempDir copy;
  fs::copy(dir_->path() / "dataset", copy.path() / "dataset", fs::copy_options::recursive);
  preprocess::PointCloudOptions pc;
  pc.points = 64;
  pc.source.color = true;
  ASSERT_TRUE(preprocess::add_pointcloud_stream(copy.path() / "dataset", pc).ok());
  preprocess::PatchOptions po;
  po.centers = 8;
  po.k = 4;
  ASSERT_TRUE(preprocess::add_patch_streams(copy.path() / "dataset", po).ok());
  auto opened = formats::Dataset::open(copy.path() / "dataset");
  ASSERT_TRUE(opened.ok());
  auto cloud = (*opened)->read_array(1, "pointcloud", 2, 3);
  auto centers = (*opened)->read_array(1, "patch_centers", 2, 3);
  auto patches = (*opened)->read_array(1, "patches", 2, 3);
  ASSERT_TRUE(cloud.ok() && centers.ok() && patches.ok());

  ViewOptions o;
  o.root = copy.path() / "dataset";
  o.port = 0;
  auto s = ViewServer::start(o);
  ASSERT_TRUE(s.ok()) << s.status().message;
  httplib::Client c("127.0.0.1", (*s)->port());
  const json e = json::parse(c.Get("/api/ds/0/episode/1")->body);
  EXPECT_TRUE(e["clouds"]["pointcloud"].get<bool>());
  EXPECT_TRUE(e["clouds"]["patches"].get<bool>());

  auto r = c.Get("/api/ds/0/episode/1/cloud?step=2&kind=pointcloud");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200) << r->body;
  ASSERT_EQ(r->get_header_value("X-Pmp-Points"), "64");
  ASSERT_EQ(r->body.size(), 64u * 15);
  const auto v = cloud->as<float>();  // [64, 6]: xyz, rgb/255
  for (size_t i = 0; i < 64; ++i) {
    float p[3];
    std::memcpy(p, r->body.data() + 12 * i, 12);
    for (int k = 0; k < 3; ++k) ASSERT_EQ(p[k], v[6 * i + size_t(k)]) << i;
    for (int k = 0; k < 3; ++k)
      ASSERT_NEAR(uint8_t(r->body[64 * 12 + 3 * i + size_t(k)]), v[6 * i + 3 + size_t(k)] * 255,
                  0.6)
          << i;
  }
  // Patches: centre + offset, every patch's points.
  r = c.Get("/api/ds/0/episode/1/cloud?step=2&kind=patches");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200) << r->body;
  ASSERT_EQ(r->get_header_value("X-Pmp-Points"), "32");
  float p[3];
  std::memcpy(p, r->body.data() + 12 * 5, 12);  // patch 1, neighbour 1
  for (int k = 0; k < 3; ++k)
    EXPECT_FLOAT_EQ(
        p[k], centers->as<float>()[3 + size_t(k)] + patches->as<float>()[(4 + 1) * 3 + size_t(k)]);
  // The depth legend.
  auto legend = c.Get("/api/colormap.png");
  ASSERT_TRUE(legend);
  const cv::Mat m = cv::imdecode(std::vector<uint8_t>(legend->body.begin(), legend->body.end()),
                                 cv::IMREAD_COLOR);
  ASSERT_EQ(m.cols, 256);
  ASSERT_EQ(m.rows, 1);
  EXPECT_NE(m.at<cv::Vec3b>(0, 0), m.at<cv::Vec3b>(0, 255));  // near and far differ
}

TEST_F(ViewServerTest, ManyClientsAtOnceAllGetCorrectAnswers) {
  const auto expected = episode(true, 4);
  const formats::Array& rgb = expected.streams.at("rgb/gripper");
  const int64_t h = rgb.shape[1], w = rgb.shape[2];
  std::atomic<int> failures{0}, done{0};
  std::vector<std::thread> clients;
  for (int t = 0; t < 12; ++t)
    clients.emplace_back([&, t] {
      httplib::Client c("127.0.0.1", server_->port());
      c.set_read_timeout(60);
      for (int i = 0; i < 30; ++i) {
        const int step = (t + i) % 7;
        const std::string path =
            ds("dataset") + "/episode/4/" +
            (i % 3 == 0 ? "cloud?step=" + std::to_string(step)
                        : "image?camera=gripper&kind=rgb&step=" + std::to_string(step));
        auto r = c.Get(path.c_str());
        if (!r || r->status != 200) {
          ++failures;
          continue;
        }
        if (i % 3 != 0) {
          const cv::Mat bgr =
              cv::imdecode(std::vector<uint8_t>(r->body.begin(), r->body.end()), cv::IMREAD_COLOR);
          const size_t px = size_t(((step * h + h / 2) * w + w / 2) * 3);
          if (bgr.rows != h || bgr.at<cv::Vec3b>(int(h / 2), int(w / 2))[2] != rgb.bytes[px])
            ++failures;
        }
        ++done;
      }
    });
  for (auto& c : clients) c.join();
  EXPECT_EQ(failures.load(), 0);
  EXPECT_EQ(done.load(), 12 * 30);
}

TEST(ViewServerOptionsTest, TokenGuardsTheApiAndIsNeededOffLoopback) {
  TempDir dir;
  ASSERT_TRUE(
      formats::write_synthetic_dataset(dir / "d", testing::view_synthetic_options(true)).ok());
  ViewOptions o;
  o.root = dir / "d";
  o.port = 0;
  o.host = "0.0.0.0";
  auto refused = ViewServer::start(o);
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.status().code, StatusCode::kInvalidArgument);
  EXPECT_NE(refused.status().message.find("--token"), std::string::npos);

  o.token = "s3cret";
  auto s = ViewServer::start(o);
  ASSERT_TRUE(s.ok()) << s.status().message;
  EXPECT_NE((*s)->url().find("?token=s3cret"), std::string::npos);
  httplib::Client c("127.0.0.1", (*s)->port());
  auto r = c.Get("/api/sources");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 401);
  r = c.Get("/api/sources?token=wrong");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 401);
  r = c.Get("/api/sources?token=s3cret");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200);
  r = c.Get("/api/sources", {{"X-Pmp-Token", "s3cret"}});
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200);
  r = c.Get("/");  // the page itself holds no data
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200);

  // A port in use is an error, not a second server sharing it.
  ViewOptions busy = o;
  busy.port = (*s)->port();
  auto clash = ViewServer::start(busy);
  ASSERT_FALSE(clash.ok());
  EXPECT_EQ(clash.status().code, StatusCode::kIoError);
  EXPECT_NE(clash.status().message.find("--port 0"), std::string::npos);
}

TEST(ViewServerRecordingsTest, StepOfARecordedRolloutCarriesThePlanInForce) {
  TempDir dir;
  evaluate::SuiteOptions s;
  s.tasks = {"pick_color"};
  s.episodes = 1;
  s.env.width = 16;
  s.env.height = 12;
  s.rollout.max_steps = 5;
  s.media_dir = dir / "eval" / "rollouts";
  s.recordings_dir = dir / "eval" / "recordings";
  evaluate::EvalResults results = evaluate::evaluate_suite(
      s, [](int) { return std::make_unique<evaluate::ExpertController>(); });
  evaluate::write_results(results, dir / "eval" / "results.json");
  ViewOptions o;
  o.root = dir / "eval";
  o.port = 0;
  auto server = ViewServer::start(o);
  ASSERT_TRUE(server.ok()) << server.status().message;
  ASSERT_EQ((*server)->sources().size(), 2u);  // the eval and its recordings
  const Source& rec = (*server)->sources()[1];
  EXPECT_EQ(rec.relative, "recordings");
  auto opened = formats::Dataset::open(rec.path);
  ASSERT_TRUE(opened.ok());
  auto plan = (*opened)->read_array(0, "plan_tcp", 2, 3);
  ASSERT_TRUE(plan.ok());
  httplib::Client c("127.0.0.1", (*server)->port());
  auto r = c.Get("/api/ds/1/episode/0/step?step=2");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200) << r->body;
  const json j = json::parse(r->body);
  ASSERT_TRUE(j["plan"].is_object()) << j.dump();
  ASSERT_EQ(j["plan"]["points"].size(), 1u);  // the expert plans one action at a time
  for (int k = 0; k < 3; ++k)
    EXPECT_FLOAT_EQ(j["plan"]["points"][0][size_t(k)].get<float>(), plan->as<float>()[size_t(k)]);
  EXPECT_TRUE(j["plan"]["planned_here"].get<bool>());
  EXPECT_EQ(j["ee"]["stream"], "tcp");  // the recorded TCP is the end effector drawn
}

TEST(ViewServerEndEffectorTest, PositionAndOrientationFromAnXyzRotationStream) {
  TempDir dir;
  {
    auto w = formats::DatasetWriter::open(dir / "d");
    ASSERT_TRUE(w.ok());
    formats::StreamSpec spec;
    spec.name = "ee_pose";
    spec.shape = {9};
    spec.attrs = {{"columns", {"x", "y", "z", "r11", "r21", "r31", "r12", "r22", "r32"}}};
    ASSERT_TRUE((*w)->declare_stream(spec).ok());
    auto ep = (*w)->begin_episode("e0", {"ee_pose"});
    ASSERT_TRUE(ep.ok());
    // A quarter turn about z: the gripper's x axis points along world y.
    const std::vector<float> rows = {0.1f, 0.2f, 0.3f, 0, 1, 0, -1, 0, 0,
                                     0.4f, 0.5f, 0.6f, 0, 1, 0, -1, 0, 0};
    ASSERT_TRUE((*ep)->append<float>("ee_pose", rows).ok());
    ASSERT_TRUE((*ep)->finish().ok());
    ASSERT_TRUE((*w)->close().ok());
  }
  ViewOptions o;
  o.root = dir / "d";
  o.port = 0;
  auto server = ViewServer::start(o);
  ASSERT_TRUE(server.ok()) << server.status().message;
  httplib::Client c("127.0.0.1", (*server)->port());
  auto r = c.Get("/api/ds/0/episode/0/step?step=1");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200) << r->body;
  const json ee = json::parse(r->body)["ee"];
  EXPECT_EQ(ee["stream"], "ee_pose");
  EXPECT_FLOAT_EQ(ee["position"][0].get<float>(), 0.4f);
  EXPECT_FLOAT_EQ(ee["position"][2].get<float>(), 0.6f);
  // Row-major: columns x = (0, 1, 0), y = (-1, 0, 0), z = x cross y = (0, 0, 1).
  const std::vector<double> want = {0, -1, 0, 1, 0, 0, 0, 0, 1};
  ASSERT_EQ(ee["rotation"].size(), 9u);
  for (size_t i = 0; i < 9; ++i) EXPECT_NEAR(ee["rotation"][i].get<double>(), want[i], 1e-6) << i;
}

TEST(ViewServerOptionsTest, LoopbackNames) {
  EXPECT_TRUE(is_loopback_host("127.0.0.1"));
  EXPECT_TRUE(is_loopback_host("localhost"));
  EXPECT_TRUE(is_loopback_host("::1"));
  EXPECT_FALSE(is_loopback_host("0.0.0.0"));
  EXPECT_FALSE(is_loopback_host("192.168.1.4"));
}

}  // namespace
}  // namespace pmp::view
