// `pmp report` from recorded metrics: hand-written metrics.jsonl and results.json fixtures.
#include "pmp/evaluate/report.hpp"

#include <gtest/gtest.h>

#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "pmp/plot/plot.hpp"
#include "test_support.hpp"

namespace pmp::evaluate {
namespace {

namespace fs = std::filesystem;

void write_text(const fs::path& path, const std::string& text) {
  fs::create_directories(path.parent_path());
  std::ofstream(path, std::ios::binary) << text;
}

/// metrics.jsonl as the trainer writes it: a row per step, validation every 5 steps.
std::string metrics_jsonl(double scale, bool truncated_tail) {
  std::string out;
  for (int step = 1; step <= 20; ++step) {
    out += "{\"step\": " + std::to_string(step) + ", \"loss\": " + std::to_string(scale / step) +
           ", \"lr\": 0.0001, \"step_s\": 0.5, \"samples_per_s\": 64";
    if (step % 5 == 0)
      out += ", \"validated\": true, \"val_loss\": " + std::to_string(scale * 1.2 / step) +
             ", \"val_action_mse\": " + std::to_string(0.5 / step);
    else
      out += ", \"validated\": false, \"val_loss\": 0, \"val_action_mse\": 0";
    out += "}\n";
  }
  if (truncated_tail) out += "{\"step\": 21, \"lo";  // a run still writing
  return out;
}

/// results.json for two tasks with the given successes out of 10, written by hand.
std::string results_json(const std::string& variant, int colour_ok, int geometry_ok,
                         bool with_rollout) {
  nlohmann::json episodes = nlohmann::json::array();
  for (int i = 0; i < 10; ++i) {
    // Closest approaches of 1..10 cm (pmp) or 2..20 cm (others): medians 5.5 and 11.0.
    episodes.push_back({{"task", "pick_color"},
                        {"seed", i},
                        {"success", i < colour_ok},
                        {"steps", 50},
                        {"seconds", 1.0},
                        {"target_distance_m", (variant == "pmp" ? 0.01 : 0.02) * (i + 1)}});
    episodes.push_back({{"task", "pick_shape"},
                        {"seed", i},
                        {"success", i < geometry_ok},
                        {"steps", 70},
                        {"seconds", 1.0}});
  }
  auto stats = [](const char* task, const char* cat, int ok) {
    const Interval ci = wilson_interval(ok, 10);
    return nlohmann::json{{"task", task},    {"category", cat},  {"max_steps", 100},
                          {"episodes", 10},  {"successes", ok},  {"success_rate", ok / 10.0},
                          {"ci_low", ci.lo}, {"ci_high", ci.hi}, {"mean_steps", 60}};
  };
  const Interval avg = wilson_interval(colour_ok + geometry_ok, 20);
  nlohmann::json j = {
      {"format", "pmp-eval-results"},
      {"version", 1},
      {"variant", variant},
      {"policy", "checkpoint"},
      {"checkpoint", {{"step", 20}}},
      {"settings", {{"episodes", 10}, {"threads", 2}}},
      {"tasks",
       {stats("pick_color", "colour", colour_ok), stats("pick_shape", "geometry", geometry_ok)}},
      {"average",
       {{"episodes", 20},
        {"successes", colour_ok + geometry_ok},
        {"success_rate", (colour_ok + geometry_ok) / 20.0},
        {"ci_low", avg.lo},
        {"ci_high", avg.hi}}},
      {"episodes", episodes},
      {"latency_ms",
       {{"act",
         {{"count", 40},
          {"min", 5},
          {"median", 6},
          {"mean", 6.5},
          {"p90", 8},
          {"p99", 9.5},
          {"max", 10}}},
        {"model", nullptr}}},
      {"chain",
       {{"length", 5},
        {"chains", 2},
        {"average_length", 1.5},
        {"success_at", {1.0, 0.5, 0.0, 0.0, 0.0}},
        {"sequences",
         {{{"seed", 1}, {"tasks", {"pick_color", "pick_shape"}}, {"outcomes", {true, false}}},
          {{"seed", 2},
           {"tasks", {"pick_color", "pick_shape", "pick_color"}},
           {"outcomes", {true, true, false}}}}}}},
      {"rollouts", nlohmann::json::array()},
      {"offline", {{"denoising_loss", 0.05}, {"action_mse", 0.01}}},
      {"elapsed_s", 12.5}};
  if (with_rollout)
    j["rollouts"].push_back({{"task", "pick_color"},
                             {"seed", 0},
                             {"success", true},
                             {"files", {"rollouts/pick_color_0_front.png"}}});
  return j.dump(1);
}

class ReportTest : public ::testing::Test {
 protected:
  void SetUp() override {
    write_text(dir_ / "runs/pmp/metrics.jsonl", metrics_jsonl(1.0, false));
    write_text(dir_ / "runs/pmp/eval/results.json", results_json("pmp", 9, 8, true));
    fs::create_directories(dir_ / "runs/pmp/eval/rollouts");
    plot::write_png(plot::Image(48, 32, {10, 200, 30}),
                    dir_ / "runs/pmp/eval/rollouts/pick_color_0_front.png");
    write_text(dir_ / "runs/rgb/metrics.jsonl", metrics_jsonl(2.0, true));
    write_text(dir_ / "runs/rgb/eval/results.json", results_json("rgb", 8, 3, false));
  }
  testing::TempDir dir_;
};

TEST_F(ReportTest, BuildsMarkdownHtmlAndPlotsFromRecordedMetrics) {
  ReportOptions options;
  options.inputs = {dir_ / "runs/pmp", dir_ / "runs/rgb"};
  options.out = dir_ / "report";
  const ReportSummary s = write_report(options);
  EXPECT_EQ(s.variants, (std::vector<std::string>{"pmp", "rgb"}));
  const std::string md = testing::read_all(s.markdown);
  const std::string html = testing::read_all(s.html);
  ASSERT_FALSE(md.empty());
  EXPECT_NE(html.find("<table>"), std::string::npos);

  // The paper's layout: variants as columns, tasks as rows, averages last.
  EXPECT_NE(md.find("| Task | Category | pmp | rgb |"), std::string::npos) << md;
  const Interval ci = wilson_interval(9, 10);
  char cell[64];
  std::snprintf(cell, sizeof cell, "90.0 [%.1f, %.1f]", ci.lo * 100, ci.hi * 100);
  const size_t colour_row = md.find("| pick_color | colour | " + std::string(cell));
  const size_t geometry_row = md.find("| pick_shape | geometry |");
  const size_t average_row = md.find("| **Average** |");
  ASSERT_NE(colour_row, std::string::npos) << md;
  ASSERT_NE(geometry_row, std::string::npos);
  ASSERT_NE(average_row, std::string::npos);
  EXPECT_LT(colour_row, geometry_row);
  EXPECT_LT(geometry_row, average_row);
  EXPECT_NE(md.find("**geometry tasks (average)**"), std::string::npos);
  // Average = mean of the task rates: pmp (0.9 + 0.8) / 2, rgb (0.8 + 0.3) / 2.
  EXPECT_DOUBLE_EQ(s.category_rates.at("all").at("pmp"), 0.85);
  EXPECT_DOUBLE_EQ(s.category_rates.at("all").at("rgb"), 0.55);
  EXPECT_DOUBLE_EQ(s.category_rates.at("geometry").at("rgb"), 0.3);
  // The comparison per category is stated.
  EXPECT_NE(md.find("geometry tasks: pmp 80.0 % > rgb 30.0 %"), std::string::npos) << md;
  // Chains, latency, offline metrics, training.
  EXPECT_NE(md.find("| pmp | 2 | 100.0 % | 50.0 % |"), std::string::npos) << md;
  EXPECT_NE(md.find("| rgb | 40 | 6.00 | 9.50 |"), std::string::npos) << md;
  EXPECT_NE(md.find("denoising_loss"), std::string::npos);
  EXPECT_NE(md.find("| pmp | 20 |"), std::string::npos);  // 20 steps trained
  // Closest approach: only pick_color names a target in these results.
  const size_t closest = md.find("## Closest approach to the target");
  ASSERT_NE(closest, std::string::npos) << md;
  EXPECT_NE(md.find("| pick_color | 5.5 | 11.0 |", closest), std::string::npos) << md;
  EXPECT_EQ(md.find("| pick_shape | – | – |", closest), std::string::npos) << md;

  // The plots exist, decode and are referenced from both documents.
  for (const char* png : {"success.png", "loss.png", "val_loss.png", "val_action_mse.png",
                          "chains.png", "rollouts/pmp/pick_color_0_front.png"}) {
    const cv::Mat image = cv::imread((options.out / png).string());
    EXPECT_FALSE(image.empty()) << png;
    EXPECT_NE(md.find(std::string("](") + png + ")"), std::string::npos) << png;
    EXPECT_NE(html.find(std::string("src=\"") + png + "\""), std::string::npos) << png;
  }
  // The loss chart draws both variants in their palette colours.
  const cv::Mat loss = cv::imread((options.out / "loss.png").string());
  for (size_t v = 0; v < 2; ++v) {
    const auto c = plot::series_color(v);
    int count = 0;
    for (int y = 0; y < loss.rows; ++y)
      for (int x = 0; x < loss.cols; ++x) {
        const auto& px = loss.at<cv::Vec3b>(y, x);  // BGR
        count += px[2] == c[0] && px[1] == c[1] && px[0] == c[2];
      }
    EXPECT_GT(count, 200) << "variant " << v;
  }
  // rgb's metrics ended in a half-written line: skipped with a warning naming it.
  ASSERT_EQ(s.warnings.size(), 1u);
  EXPECT_NE(s.warnings[0].find("rgb/metrics.jsonl: line 21"), std::string::npos) << s.warnings[0];
}

TEST_F(ReportTest, MetricsKeepValidationOnlyWhereItWasComputed) {
  const auto rows = read_metrics(dir_ / "runs/pmp/metrics.jsonl");
  ASSERT_EQ(rows.size(), 20u);
  EXPECT_TRUE(std::isnan(rows[0].val_loss));  // "validated": false
  EXPECT_DOUBLE_EQ(rows[4].val_loss, 1.2 / 5);
  EXPECT_DOUBLE_EQ(rows[19].loss, 1.0 / 20);
}

TEST_F(ReportTest, BadInputsAreNamed) {
  // A broken line that is not the last one is an error naming the file and line.
  write_text(dir_ / "runs/bad/metrics.jsonl", "{\"step\": 1, \"loss\": 1}\n{oops\n{\"step\": 3}\n");
  try {
    read_metrics(dir_ / "runs/bad/metrics.jsonl");
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("bad/metrics.jsonl: line 2"), std::string::npos)
        << e.what();
  }
  write_text(dir_ / "runs/bad2/metrics.jsonl", "{\"loss\": 1}\n");
  EXPECT_THROW(read_metrics(dir_ / "runs/bad2/metrics.jsonl"), std::runtime_error);
  // A directory with neither metrics nor results.
  fs::create_directories(dir_ / "empty");
  ReportOptions options;
  options.inputs = {dir_ / "empty"};
  options.out = dir_ / "out";
  try {
    write_report(options);
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("empty: neither a training run"), std::string::npos);
  }
  EXPECT_FALSE(fs::exists(dir_ / "out/report.md"));
  // Two inputs with the same label.
  options.inputs = {dir_ / "runs/pmp", dir_ / "runs/pmp/eval"};
  EXPECT_THROW(write_report(options), std::invalid_argument);
  // A results file with a wrong field names it.
  write_text(dir_ / "runs/broken/results.json",
             "{\"format\": \"pmp-eval-results\", \"version\": 1}");
  options.inputs = {dir_ / "runs/broken"};
  try {
    write_report(options);
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("missing field 'variant'"), std::string::npos) << e.what();
  }
}

TEST_F(ReportTest, ReportsFromEvaluationsAloneOrTrainingAlone) {
  ReportOptions options;
  options.inputs = {dir_ / "runs/rgb/eval"};
  options.out = dir_ / "eval-only";
  const ReportSummary a = write_report(options);
  EXPECT_EQ(a.variants[0], "rgb");  // the results' own label
  EXPECT_TRUE(fs::exists(dir_ / "eval-only/success.png"));
  EXPECT_FALSE(fs::exists(dir_ / "eval-only/loss.png"));
  fs::remove(dir_ / "runs/pmp/eval/results.json");
  options.inputs = {dir_ / "runs/pmp"};
  options.labels = {"PMP (Cat)"};
  options.out = dir_ / "train-only";
  const ReportSummary b = write_report(options);
  EXPECT_EQ(b.variants[0], "PMP (Cat)");
  EXPECT_TRUE(fs::exists(dir_ / "train-only/loss.png"));
  EXPECT_FALSE(fs::exists(dir_ / "train-only/success.png"));
}

}  // namespace
}  // namespace pmp::evaluate
