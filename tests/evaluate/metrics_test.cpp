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
  const auto j = e.to_json();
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
