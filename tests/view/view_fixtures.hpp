// Datasets, runs and evaluations for the viewer's tests, written by pmp's own writers so that
// the expected values are known exactly.
#pragma once

#include <filesystem>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "pmp/evaluate/results.hpp"
#include "pmp/formats/synthetic.hpp"
#include "test_support.hpp"

namespace pmp::testing {

/// Small synthetic episodes: 5 episodes of 6-8 steps, cameras static and gripper, 16x12.
inline formats::SyntheticOptions view_synthetic_options(bool pointmaps) {
  formats::SyntheticOptions o;
  o.episodes = 5;
  o.steps = 6;
  o.width = 16;
  o.height = 12;
  o.pointmaps = pointmaps;
  return o;
}

/// root/dataset (stored point maps), root/raw (depth only: point maps computed by the
/// viewer), root/run (metrics, config, a checkpoint file), root/run/eval (results.json and a
/// rollout picture).
inline void write_view_fixture(const std::filesystem::path& root) {
  namespace fs = std::filesystem;
  ASSERT_TRUE(
      formats::write_synthetic_dataset(root / "dataset", view_synthetic_options(true)).ok());
  ASSERT_TRUE(formats::write_synthetic_dataset(root / "raw", view_synthetic_options(false)).ok());
  fs::create_directories(root / "run" / "checkpoints");
  {
    std::ofstream m(root / "run" / "metrics.jsonl");
    for (int step = 1; step <= 30; ++step) {
      m << "{\"step\":" << step << ",\"loss\":" << 1.0 / step << ",\"lr\":0.001";
      if (step % 10 == 0) m << ",\"val_loss\":" << 2.0 / step;
      m << "}\n";
    }
    m << "{\"step\":31,\"loss\":";  // a run still writing its last line
  }
  std::ofstream(root / "run" / "config.json")
      << "{\"policy\": {\"variant\": \"pmp\"}, \"steps\": 30}";
  std::ofstream(root / "run" / "checkpoints" / "step_30.pt") << "not a real checkpoint";
  fs::create_directories(root / "run" / "eval" / "rollouts");
  evaluate::EvalResults results;
  results.variant = "pmp";
  for (int i = 0; i < 4; ++i) {
    evaluate::EpisodeOutcome e;
    e.task = i < 2 ? "open_drawer" : "pick_color";
    e.seed = 100 + uint64_t(i);
    e.success = i != 1;
    e.steps = 10 + i;
    results.episodes.push_back(e);
  }
  results.rollouts.push_back({"open_drawer", 100, true, {"rollouts/open_drawer_100_front.png"}});
  evaluate::finalize(results);
  evaluate::write_results(results, root / "run" / "eval" / "results.json");
  // A 2x1 picture: red, green.
  cv::Mat picture(1, 2, CV_8UC3);
  picture.at<cv::Vec3b>(0, 0) = {0, 0, 255};
  picture.at<cv::Vec3b>(0, 1) = {0, 255, 0};
  ASSERT_TRUE(cv::imwrite(
      (root / "run" / "eval" / "rollouts" / "open_drawer_100_front.png").string(), picture));
}

}  // namespace pmp::testing
