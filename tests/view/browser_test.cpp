// The page in a real browser: `pmp view` on a synthetic dataset, loaded by headless Chromium
// (Debian's package, driven by --dump-dom and --screenshot), and checked for what a person
// would see: the episode list, a camera image decoded to the stored pixels, the points drawn
// in the 3D view, the action plot, and a screenshot that is not blank where the panels are.
#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <regex>
#include <set>
#include <thread>

#include "pmp/formats/synthetic.hpp"
#include "tools/pmp_runner.hpp"
#include "view_fixtures.hpp"

extern char** environ;

namespace pmp::testing {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

/// `pmp view ROOT --port 0 --json` as a child process; the URL comes from its first line.
class ViewProcess {
 public:
  ViewProcess(const fs::path& root, const fs::path& scratch) {
    const std::string out = (scratch / "view.out").string();
    const std::string binary = pmp_binary();
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_addopen(&actions, 1, out.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    posix_spawn_file_actions_addopen(&actions, 2, (scratch / "view.err").c_str(),
                                     O_WRONLY | O_CREAT | O_TRUNC, 0644);
    const std::string root_text = root.string();
    const char* argv[] = {binary.c_str(), "view", root_text.c_str(), "--port", "0",
                          "--json",       nullptr};
    if (posix_spawn(&pid_, binary.c_str(), &actions, nullptr, const_cast<char**>(argv), environ) !=
        0)
      pid_ = -1;
    posix_spawn_file_actions_destroy(&actions);
    for (int i = 0; i < 300 && pid_ > 0; ++i) {
      const std::string text = read_all(out);
      if (text.find('\n') != std::string::npos) {
        info = json::parse(text.substr(0, text.find('\n')), nullptr, false);
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  }
  ~ViewProcess() {
    if (pid_ <= 0) return;
    kill(pid_, SIGTERM);
    int status = 0;
    waitpid(pid_, &status, 0);
  }
  std::string url() const { return info.is_object() ? info.value("url", "") : ""; }
  json info;

 private:
  pid_t pid_ = -1;
};

/// Chromium flags: headless, no sandbox (tests may run as root), WebGL through SwiftShader
/// (no GPU), a fixed window so the two runs lay the page out alike.
std::string chromium(const std::string& mode, const std::string& url, const fs::path& scratch) {
  const std::string command =
      quote(PMP_CHROMIUM) +
      " --headless --no-sandbox --disable-gpu-sandbox --enable-unsafe-swiftshader "
      "--use-angle=swiftshader --no-first-run --disable-extensions --hide-scrollbars "
      "--user-data-dir=" +
      quote((scratch / "profile").string()) +
      " --window-size=1400,2000 --virtual-time-budget=15000 " + mode + " " + quote(url) + " 2>" +
      quote((scratch / "chromium.err").string());
  std::string out;
  if (FILE* p = popen(command.c_str(), "r")) {
    char buf[65536];
    size_t n;
    while ((n = fread(buf, 1, sizeof buf, p)) > 0) out.append(buf, n);
    pclose(p);
  }
  return out;
}

std::string unescape_html(std::string s) {
  const std::pair<const char*, const char*> entities[] = {
      {"&quot;", "\""}, {"&lt;", "<"}, {"&gt;", ">"}, {"&#39;", "'"}, {"&amp;", "&"}};
  for (const auto& [from, to] : entities)
    for (size_t at = s.find(from); at != std::string::npos; at = s.find(from, at + 1))
      s.replace(at, std::strlen(from), to);
  return s;
}

TEST(ViewBrowserTest, APersonSeesTheEpisodeCamerasPointsAndPlots) {
  ASSERT_FALSE(pmp_binary().empty()) << kNoPmpBinary;
  ASSERT_TRUE(std::string(PMP_CHROMIUM).size() > 0 && fs::exists(PMP_CHROMIUM))
      << "headless Chromium (Debian package chromium) is needed: run scripts/setup.sh";
  TempDir dir;
  write_view_fixture(dir.path());
  ViewProcess view(dir / "dataset", dir.path());
  ASSERT_FALSE(view.url().empty()) << read_all(dir / "view.err");
  const int episode = 2, step = 3;
  const std::string url =
      view.url() + "#source=0&episode=" + std::to_string(episode) + "&step=" + std::to_string(step);

  const std::string dom = chromium("--dump-dom", url, dir.path());
  std::smatch m;
  ASSERT_TRUE(std::regex_search(dom, m, std::regex(R"(<pre id="pmp-status"[^>]*>([^<]*)</pre>)")))
      << dom.substr(0, 2000) << read_all(dir / "chromium.err");
  const json status = json::parse(unescape_html(m[1]), nullptr, false);
  ASSERT_TRUE(status.is_object()) << m[1];
  EXPECT_TRUE(status["ready"].get<bool>()) << status.dump();
  EXPECT_TRUE(status["errors"].empty()) << status.dump();
  // The episode list.
  EXPECT_EQ(status["episodes_total"], 5);
  EXPECT_EQ(status["episodes_listed"], 5);
  EXPECT_EQ(std::regex_search(dom, std::regex("<li data-index=")), true);
  EXPECT_EQ(status["episode"], episode);
  EXPECT_EQ(status["step"], step);
  // The RGB image the browser decoded: the stored pixels of that step.
  const auto expected = make_synthetic_episode(view_synthetic_options(true), episode);
  const formats::Array& rgb = expected.streams.at("rgb/static");
  const int64_t h = rgb.shape[1], w = rgb.shape[2];
  const json& image = status["images"]["static/rgb"];
  ASSERT_TRUE(image.is_object()) << status.dump();
  EXPECT_EQ(image["width"], w);
  EXPECT_EQ(image["height"], h);
  EXPECT_EQ(image["step"], step);
  for (int c = 0; c < 3; ++c) {
    EXPECT_EQ(image["top_left"][c], rgb.bytes[size_t(step * h * w * 3 + c)]) << c;
    EXPECT_EQ(image["centre"][c], rgb.bytes[size_t(((step * h + h / 2) * w + w / 2) * 3 + c)]) << c;
  }
  for (const char* kind : {"static/depth", "static/pointmap", "static/valid", "gripper/rgb"})
    EXPECT_TRUE(status["images"].contains(kind)) << kind;
  // The 3D view drew every valid point of both cameras.
  EXPECT_TRUE(status["webgl"].get<bool>()) << read_all(dir / "chromium.err");
  int64_t valid = 0;
  for (const char* cam : {"pointmap_valid/static", "pointmap_valid/gripper"}) {
    const formats::Array& v = expected.streams.at(cam);
    for (int64_t i = 0; i < h * w; ++i) valid += v.bytes[size_t(step * h * w + i)] != 0;
  }
  EXPECT_EQ(status["points"], valid);
  // The action plot, named by channel.
  ASSERT_TRUE(status["plots"].contains("actions")) << status.dump();
  EXPECT_EQ(status["plots"]["actions"]["channels"].size(), 8u);
  EXPECT_EQ(status["plots"]["actions"]["steps"], expected.streams.at("actions").shape[0]);

  // The screenshot: not blank, and each panel's area holds a picture, not a flat fill.
  const fs::path png = dir / "page.png";
  chromium("--screenshot=" + png.string(), url, dir.path());
  const cv::Mat shot = cv::imread(png.string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(shot.empty()) << read_all(dir / "chromium.err");
  cv::Scalar mean, stddev;
  cv::meanStdDev(shot, mean, stddev);
  EXPECT_GT(stddev[0] + stddev[1] + stddev[2], 10.0);
  for (const char* panel :
       {"episode-panel", "timeline-panel", "cameras-panel", "scene-panel", "plots-panel"}) {
    const json& r = status["panels"][panel];
    ASSERT_TRUE(r.is_object()) << panel << " missing: " << status["panels"].dump();
    cv::Rect rect(r["x"], r["y"], r["w"], r["h"]);
    rect &= cv::Rect(0, 0, shot.cols, shot.rows);
    ASSERT_GT(rect.area(), 1000) << panel;
    cv::meanStdDev(shot(rect), mean, stddev);
    EXPECT_GT(stddev[0] + stddev[1] + stddev[2], 6.0) << panel << " looks blank";
  }
  // The 3D canvas shows points: many distinct colours inside the scene panel.
  const json& scene = status["panels"]["scene-panel"];
  cv::Rect rect(scene["x"], scene["y"], scene["w"], scene["h"]);
  rect &= cv::Rect(0, 0, shot.cols, shot.rows);
  std::set<int> colours;
  const cv::Mat area = shot(rect);
  for (int y = 0; y < area.rows; y += 2)
    for (int x = 0; x < area.cols; x += 2) {
      const cv::Vec3b p = area.at<cv::Vec3b>(y, x);
      colours.insert(p[0] << 16 | p[1] << 8 | p[2]);
    }
  EXPECT_GT(colours.size(), 50u);
}

TEST(ViewBrowserTest, RunAndEvaluationPagesRender) {
  ASSERT_FALSE(pmp_binary().empty()) << kNoPmpBinary;
  ASSERT_TRUE(fs::exists(PMP_CHROMIUM)) << "headless Chromium is needed: run scripts/setup.sh";
  TempDir dir;
  write_view_fixture(dir.path());
  ViewProcess view(dir.path(), dir.path());
  ASSERT_FALSE(view.url().empty()) << read_all(dir / "view.err");
  std::map<std::string, int> ids;
  for (const auto& s : view.info["sources"]) ids[s["path"]] = s["id"];
  auto status_of = [&](int source) {
    const std::string dom =
        chromium("--dump-dom", view.url() + "#source=" + std::to_string(source), dir.path());
    std::smatch m;
    EXPECT_TRUE(
        std::regex_search(dom, m, std::regex(R"(<pre id="pmp-status"[^>]*>([^<]*)</pre>)")));
    return json::parse(unescape_html(m[1]), nullptr, false);
  };
  const json run = status_of(ids["run"]);
  ASSERT_TRUE(run.is_object());
  EXPECT_TRUE(run["errors"].empty()) << run.dump();
  EXPECT_EQ(run["run"]["rows"], 30);
  EXPECT_EQ(run["run"]["checkpoints"], 1);
  const json ev = status_of(ids["run/eval"]);
  ASSERT_TRUE(ev.is_object());
  EXPECT_TRUE(ev["errors"].empty()) << ev.dump();
  EXPECT_EQ(ev["eval"]["episodes"], 4);
  EXPECT_EQ(ev["eval"]["tasks"], 2);
  EXPECT_DOUBLE_EQ(ev["eval"]["success_rate"].get<double>(), 0.75);
}

TEST(ViewCliTest, RefusalsAreOneLineWithTheReasonAndAnExitCode) {
  ASSERT_FALSE(pmp_binary().empty()) << kNoPmpBinary;
  TempDir dir;
  // Nothing to show.
  fs::create_directories(dir / "empty");
  Outcome r =
      run_pmp(pmp_binary(), dir.path(), "view " + quote((dir / "empty").string()) + " --port 0");
  EXPECT_EQ(r.rc, 1) << r.err;
  EXPECT_NE(r.err.find("no dataset, training run"), std::string::npos) << r.err;
  r = run_pmp(pmp_binary(), dir.path(), "view " + quote((dir / "missing").string()));
  EXPECT_EQ(r.rc, 1) << r.err;
  EXPECT_NE(r.err.find("no such directory"), std::string::npos) << r.err;
  // Off loopback without a token: a usage error.
  write_view_fixture(dir / "fixture");
  r = run_pmp(pmp_binary(), dir.path(),
              "view " + quote((dir / "fixture" / "dataset").string()) + " --host 0.0.0.0 --port 0");
  EXPECT_EQ(r.rc, 2) << r.err;
  EXPECT_NE(r.err.find("--token"), std::string::npos) << r.err;
  // A port in use.
  ViewProcess first(dir / "fixture" / "dataset", dir.path());
  ASSERT_FALSE(first.url().empty());
  r = run_pmp(pmp_binary(), dir.path(),
              "view " + quote((dir / "fixture" / "dataset").string()) + " --port " +
                  std::to_string(first.info["port"].get<int>()));
  EXPECT_EQ(r.rc, 1) << r.err;
  EXPECT_NE(r.err.find("cannot listen"), std::string::npos) << r.err;
  // --help names the command's job.
  r = run_pmp(pmp_binary(), dir.path(), "view --help");
  EXPECT_EQ(r.rc, 0);
  EXPECT_NE(r.out.find("--token"), std::string::npos);
}

}  // namespace
}  // namespace pmp::testing
