// Wilson intervals, per-task aggregation and chain scores on hand-made outcomes.
#include "pmp/evaluate/metrics.hpp"

#include <gtest/gtest.h>

#include <cmath>

#include "pmp/evaluate/results.hpp"

namespace pmp::evaluate {
namespace {

TEST(MetricsTest, WilsonIntervalMatchesHandComputedValues) {
  // 8 of 10: p = 0.8, z = 1.96: centre = (0.8 + 0.19208) / 1.38415 = 0.716754,
  // half = 1.96 / 1.38415 * sqrt(0.016 + 0.0096040) = 0.226548 -> [0.4902, 0.9433].
  const Interval a = wilson_interval(8, 10);
  EXPECT_NEAR(a.lo, 0.4902, 1e-4);
  EXPECT_NEAR(a.hi, 0.9433, 1e-4);
  // 0 of 10: [0, z²/(n + z²)] = [0, 0.2775]; 10 of 10 mirrors it.
  const Interval none = wilson_interval(0, 10);
  EXPECT_EQ(none.lo, 0.0);
  EXPECT_NEAR(none.hi, 3.8415 / 13.8415, 1e-4);
  const Interval all = wilson_interval(10, 10);
  EXPECT_EQ(all.hi, 1.0);
  EXPECT_NEAR(all.lo, 1 - 3.8415 / 13.8415, 1e-4);
  // 50 of 100: symmetric about 0.5, [0.4038, 0.5962].
  const Interval half = wilson_interval(50, 100);
  EXPECT_NEAR(half.lo, 0.4038, 1e-4);
  EXPECT_NEAR(half.hi, 0.5962, 1e-4);
}

TEST(MetricsTest, WilsonIntervalNarrowsWithMoreTrialsAndContainsTheRate) {
  double last_width = 2;
  for (int64_t n : {4, 16, 64, 256, 1024}) {
    const Interval ci = wilson_interval(n * 3 / 4, n);
    EXPECT_LE(ci.lo, 0.75);
    EXPECT_GE(ci.hi, 0.75);
    EXPECT_LT(ci.hi - ci.lo, last_width);
    last_width = ci.hi - ci.lo;
  }
  EXPECT_LT(last_width, 0.06);
}

TEST(MetricsTest, WilsonIntervalOfNothingIsEverythingAndBadCountsThrow) {
  const Interval ci = wilson_interval(0, 0);
  EXPECT_EQ(ci.lo, 0.0);
  EXPECT_EQ(ci.hi, 1.0);
  EXPECT_THROW(wilson_interval(3, 2), std::invalid_argument);
  EXPECT_THROW(wilson_interval(-1, 2), std::invalid_argument);
}

TEST(MetricsTest, TasksAreSummarisedInFirstSeenOrderAndAveragedUnweighted) {
  std::vector<EpisodeOutcome> episodes;
  // task b: 1 of 2 (steps 10, 30); task a: 4 of 4 (steps 20 each).
  episodes.push_back({"b", 0, true, 10, 0});
  episodes.push_back({"a", 0, true, 20, 0});
  episodes.push_back({"b", 1, false, 30, 0});
  for (int i = 1; i < 4; ++i) episodes.push_back({"a", uint64_t(i), true, 20, 0});
  const auto tasks = summarize_by_task(episodes);
  ASSERT_EQ(tasks.size(), 2u);
  EXPECT_EQ(tasks[0].task, "b");
  EXPECT_EQ(tasks[0].stats.successes, 1);
  EXPECT_EQ(tasks[0].stats.episodes, 2);
  EXPECT_DOUBLE_EQ(tasks[0].stats.rate, 0.5);
  EXPECT_DOUBLE_EQ(tasks[0].stats.mean_steps, 20);
  EXPECT_DOUBLE_EQ(tasks[0].stats.mean_steps_success, 10);
  EXPECT_DOUBLE_EQ(tasks[1].stats.rate, 1.0);
  // The average is the mean of the task rates (0.75), not the pooled 5 / 6.
  const SuccessStats avg = average_over_tasks(tasks);
  EXPECT_DOUBLE_EQ(avg.rate, 0.75);
  EXPECT_EQ(avg.successes, 5);
  EXPECT_EQ(avg.episodes, 6);
  EXPECT_DOUBLE_EQ(summarize(episodes).rate, 5.0 / 6.0);
}

TEST(MetricsTest, ChainsScoreTheSuccessesInARowUntilTheFirstFailure) {
  // CALVIN scoring: completed = leading successes; later entries do not count.
  const std::vector<std::vector<bool>> chains = {
      {true, true, true, true, true},  // 5
      {true, true, false},             // 2
      {false},                         // 0
      {true, false, true, true},       // 1 (the two after the failure are ignored)
  };
  EXPECT_EQ(completed_in_a_row(chains[3]), 1);
  const ChainStats s = score_chains(chains, 5);
  EXPECT_EQ(s.chains, 4);
  EXPECT_DOUBLE_EQ(s.average_length, (5 + 2 + 0 + 1) / 4.0);
  ASSERT_EQ(s.success_at.size(), 5u);
  EXPECT_DOUBLE_EQ(s.success_at[0], 3 / 4.0);
  EXPECT_DOUBLE_EQ(s.success_at[1], 2 / 4.0);
  EXPECT_DOUBLE_EQ(s.success_at[2], 1 / 4.0);
  EXPECT_DOUBLE_EQ(s.success_at[4], 1 / 4.0);
  // The average length is the area under the "k in a row" curve.
  double area = 0;
  for (double v : s.success_at) area += v;
  EXPECT_DOUBLE_EQ(area, s.average_length);
  EXPECT_THROW(score_chains({{true, true, true}}, 2), std::invalid_argument);
  EXPECT_THROW(score_chains({}, 0), std::invalid_argument);
  EXPECT_DOUBLE_EQ(score_chains({}, 5).average_length, 0.0);
}

TEST(MetricsTest, DistributionUsesNearestRankPercentiles) {
  std::vector<double> v;
  for (int i = 100; i >= 1; --i) v.push_back(i);  // unsorted input
  const Distribution d = distribution(v);
  EXPECT_EQ(d.count, 100);
  EXPECT_DOUBLE_EQ(d.min, 1);
  EXPECT_DOUBLE_EQ(d.max, 100);
  EXPECT_DOUBLE_EQ(d.median, 50.5);
  EXPECT_DOUBLE_EQ(d.mean, 50.5);
  EXPECT_DOUBLE_EQ(d.p90, 90);
  EXPECT_DOUBLE_EQ(d.p99, 99);
  EXPECT_EQ(distribution({}).count, 0);
}

TEST(MetricsTest, ResultsRoundTripThroughJsonAndBadFieldsAreNamed) {
  EvalResults r;
  r.variant = "pmp";
  r.episodes = {{"pick", 1, true, 12, 0.5}, {"pick", 2, false, 80, 0.9}, {"open", 3, true, 40, 1}};
  r.chains = {{7, {"pick", "open"}, {true, false}}};
  r.episodes[1].probe_abs_error = {0.02, 0.03};
  r.episodes[1].probe_abs_error_first = {0.05, 0.07};
  r.act_ms = distribution({1, 2, 3});
  finalize(r, {"open", "pick"}, {{"pick", {"colour", 80}}, {"open", {"articulated", 120}}});
  ASSERT_EQ(r.tasks.size(), 2u);
  EXPECT_EQ(r.tasks[0].task, "open");  // the given order
  EXPECT_EQ(r.tasks[1].category, "colour");
  EXPECT_EQ(r.tasks[1].max_steps, 80);
  ASSERT_TRUE(r.chain.has_value());
  EXPECT_DOUBLE_EQ(r.chain->average_length, 1.0);
  const EvalResults back = results_from_json(to_json(r), "results.json");
  EXPECT_EQ(to_json(back), to_json(r));
  EXPECT_EQ(back.episodes[1].probe_abs_error_first, (std::vector<double>{0.05, 0.07}));
  EXPECT_FALSE(to_json(r)["episodes"][0].contains("probe_abs_error"));

  nlohmann::json j = to_json(r);
  j["tasks"][1]["successes"] = 5;  // more successes than episodes
  try {
    results_from_json(j, "x/results.json");
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("x/results.json: tasks[1] ('pick')"), std::string::npos)
        << e.what();
  }
  j = to_json(r);
  j["episodes"][0].erase("success");
  try {
    results_from_json(j, "r.json");
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("episodes[0]: missing field 'success'"), std::string::npos)
        << e.what();
  }
  EXPECT_THROW(results_from_json({{"format", "something else"}}, "r.json"), std::invalid_argument);
}

TEST(MetricsTest, TypedCheckpointSettingsAndOfflineRecordsRoundTrip) {
  EvalResults r;
  r.variant = "pmp";
  r.checkpoint.emplace();
  r.checkpoint->run_dir = "/runs/pmp";
  r.checkpoint->file = "/runs/pmp/checkpoints/step_40.pt";
  r.checkpoint->step = 40;
  r.checkpoint->variant = "pmp";
  r.checkpoint->dataset.emplace();
  r.checkpoint->dataset->fingerprint = "00ff00ff00ff00ff";
  r.checkpoint->dataset->episodes = 8;
  r.checkpoint->dataset->source_json = R"({"kind":"sim","tasks":["pick"]})";
  r.settings.tasks = {"pick"};
  r.settings.episodes = 3;
  r.settings.seed = 100;
  r.settings.image_width = 64;
  r.settings.image_height = 48;
  r.settings.execute = 5;
  r.settings.ensemble = -0.3;
  r.settings.samples = 4;
  r.settings.sample_reduce = "medoid";
  r.settings.medoid_neighbours = 2;
  r.settings.expert_noise = 0.5;
  OfflineMetrics& o = r.offline.emplace();
  o.dataset = "/data/d";
  o.split = "val";
  o.batches = 2;
  o.checkpoint_step = 40;
  o.normalization_matches = true;
  o.held_out.samples = 64;
  o.held_out.denoising_loss = 0.25;
  o.held_out.action_mse = 0.125;
  o.held_out.chunks.actions = 640;
  o.held_out.chunks.action_rms = 0.5;
  o.held_out.chunks.rms_per_index = {0.25, std::nan("")};  // index 1: never counted
  o.probe.emplace().all = {{0.01, 0.02}, {0.005, 0.01}, 64};
  o.probe->per_task["pick"] = o.probe->all;
  o.ablation.emplace().input = "rgb";
  o.ablation->metrics.denoising_loss = 0.5;
  o.ablation->loss_ratio = 2;

  const nlohmann::json j = to_json(r);
  // The keys results.json has always had.
  EXPECT_EQ(j["checkpoint"]["step"], 40);
  EXPECT_EQ(j["checkpoint"]["dataset"]["source"]["tasks"][0], "pick");
  EXPECT_FALSE(j["checkpoint"].contains("server"));
  EXPECT_EQ(j["settings"]["image_size"], nlohmann::json({64, 48}));
  EXPECT_EQ(j["settings"]["noise"], 0.5);
  EXPECT_EQ(j["settings"]["medoid_neighbours"], 2);
  EXPECT_FALSE(j["settings"].contains("temperature"));  // the default is not recorded
  EXPECT_FALSE(j["settings"].contains("binary_gripper"));
  EXPECT_EQ(j["offline"]["denoising_loss"], 0.25);
  EXPECT_TRUE(j["offline"]["rms_per_index"][1].is_null());
  EXPECT_EQ(j["offline"]["probe"]["per_task"]["pick"]["samples"], 64);
  EXPECT_EQ(j["offline"]["ablation"]["loss_ratio"], 2.0);

  const EvalResults back = results_from_json(j, "results.json");
  EXPECT_EQ(to_json(back), j);
  ASSERT_TRUE(back.checkpoint && back.checkpoint->dataset);
  EXPECT_EQ(back.checkpoint->dataset->source_json, r.checkpoint->dataset->source_json);
  EXPECT_EQ(back.settings.ensemble, -0.3);
  ASSERT_TRUE(back.offline && back.offline->probe && back.offline->ablation);
  EXPECT_TRUE(std::isnan(back.offline->held_out.chunks.rms_per_index[1]));
  EXPECT_TRUE(std::isnan(back.offline->held_out.action_mse_dataset_units));  // null
  EXPECT_EQ(back.offline->normalization_matches, true);
  // The report's columns: the measured scalars only, in a fixed order.
  const auto scalars = scalar_metrics(*back.offline);
  ASSERT_GE(scalars.size(), 3u);
  EXPECT_EQ(scalars[0].first, "denoising_loss");
  EXPECT_EQ(scalars[1].first, "action_mse");
  EXPECT_EQ(scalars[2].first, "action_rms");

  // A partial record (hand-written, or an older pmp's) reads with defaults; a wrong type is named.
  const OfflineMetrics partial =
      offline_metrics_from_json({{"denoising_loss", 0.05}}, "r.json: offline");
  EXPECT_EQ(partial.held_out.denoising_loss, 0.05);
  EXPECT_TRUE(std::isnan(partial.held_out.action_mse));
  EXPECT_EQ(scalar_metrics(partial).size(), 1u);
  nlohmann::json bad = j;
  bad["offline"]["probe"]["per_task"]["pick"]["samples"] = "many";
  try {
    results_from_json(bad, "r.json");
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("r.json: offline.probe.per_task.pick.samples"),
              std::string::npos)
        << e.what();
  }
  bad = j;
  bad["checkpoint"]["step"] = "forty";
  EXPECT_THROW(results_from_json(bad, "r.json"), std::invalid_argument);
  bad = j;
  bad["settings"]["execute"] = "all";
  EXPECT_THROW(results_from_json(bad, "r.json"), std::invalid_argument);
}

TEST(ChunkErrorsTest, SplitsErrorIntoAlongAndAcrossThePath) {
  // A straight demonstrated path in 2-D: (0,0), (1,0), (2,0); the third step is padding.
  const std::vector<float> truth = {0, 0, 1, 0, 2, 0, 2, 0};
  const bool keep[] = {true, true, true, false};
  // Predictions late on the path (timing) and one off it by 0.5.
  const std::vector<float> pred = {0.5f, 0, 1.5f, 0, 2, 0.5f, 9, 9};
  ChunkErrors e(4, 2);
  e.add(pred.data(), truth.data(), keep);
  EXPECT_EQ(e.count(), 3);
  // Squared errors 0.25, 0.25, 0.25: rms 0.5. The first two lie on the path (across 0), the
  // third is 0.5 from the path's end point (across 0.5, along 0).
  EXPECT_NEAR(e.rms(), 0.5, 1e-9);
  EXPECT_NEAR(e.across_rms(), std::sqrt(0.25 / 3), 1e-9);
  EXPECT_NEAR(e.along_rms(), std::sqrt(0.5 / 3), 1e-9);
  const auto j = to_json(e.summary());
  ASSERT_EQ(j["rms_per_index"].size(), 4u);
  EXPECT_NEAR(j["rms_per_index"][0].get<double>(), 0.5, 1e-9);
  EXPECT_NEAR(j["across_path_rms_per_index"][0].get<double>(), 0.0, 1e-9);
  EXPECT_NEAR(j["across_path_rms_per_index"][2].get<double>(), 0.5, 1e-9);
  EXPECT_TRUE(j["rms_per_index"][3].is_null());  // only padding at k = 3
  // Per dimension: x errors 0.5, 0.5, 0 -> sqrt(0.5/3); y errors 0, 0, 0.5 -> sqrt(0.25/3).
  EXPECT_NEAR(j["rms_per_dimension"][0].get<double>(), std::sqrt(0.5 / 3), 1e-9);
  EXPECT_NEAR(j["rms_per_dimension"][1].get<double>(), std::sqrt(0.25 / 3), 1e-9);
  EXPECT_THROW(ChunkErrors(0, 2), std::invalid_argument);
}

}  // namespace
}  // namespace pmp::evaluate
