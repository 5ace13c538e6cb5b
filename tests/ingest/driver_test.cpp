// run_ingest and merge_datasets with a small in-test source: episode order under parallel
// conversion, resume after cancellation, skip-bad, shards + merge equal to one full run.
#include "pmp/ingest/driver.hpp"

#include <gtest/gtest.h>

#include <chrono>
#include <random>
#include <set>
#include <stdexcept>
#include <thread>

#include "pmp/formats/dataset.hpp"
#include "test_support.hpp"

namespace pmp::ingest {
namespace {

namespace fs = std::filesystem;
using formats::Dataset;
using formats::DType;
using formats::StreamSpec;

/// Episodes "ep<i>" of 3 + i % 5 steps; actions[2] = (i, step), state[1] = 10 i + step.
/// Conversion sleeps a random few ms so that parallel workers finish out of order.
class CountingSource : public Source {
 public:
  CountingSource(int episodes, std::set<int> failing = {}, std::set<int> throwing = {})
      : episodes_(episodes), failing_(std::move(failing)), throwing_(std::move(throwing)) {}

  std::string name() const override { return "counting"; }
  pmp::Result<std::vector<SourceEpisode>> list_episodes() override {
    std::vector<SourceEpisode> out;
    for (int i = 0; i < episodes_; ++i)
      out.push_back({"ep" + std::to_string(i), "input/ep" + std::to_string(i), steps(i)});
    return out;
  }
  pmp::Result<std::vector<StreamSpec>> streams() override {
    StreamSpec actions{.name = "actions", .dtype = DType::kFloat32, .shape = {2}};
    StreamSpec state{.name = "state", .dtype = DType::kFloat32, .shape = {1}};
    return std::vector<StreamSpec>{actions, state};
  }
  nlohmann::json attrs() const override { return {{"option", option}}; }
  pmp::Result<EpisodeReport> convert(const SourceEpisode& episode,
                                     formats::EpisodeWriter& out) override {
    const int i = std::stoi(episode.key.substr(2));
    {
      thread_local std::mt19937 rng(std::random_device{}());
      std::this_thread::sleep_for(std::chrono::milliseconds(rng() % 6));
    }
    if (throwing_.count(i)) throw std::runtime_error("decoder exploded");
    if (failing_.count(i))
      return pmp::make_error(pmp::StatusCode::kCorrupt,
                             episode.origin + ": field 'actions' is truncated");
    for (int t = 0; t < steps(i); ++t) {
      const float a[2] = {float(i), float(t)};
      const float s = float(10 * i + t);
      PMP_RETURN_IF_ERROR(out.append("actions", a, sizeof a));
      PMP_RETURN_IF_ERROR(out.append("state", &s, sizeof s));
    }
    out.set_metadata({{"index", i}});
    EpisodeReport report;
    report.frames = steps(i);
    report.details = {{"steps", steps(i)}};
    if (i == 1) report.warnings.push_back("one dropped frame");
    return report;
  }
  static int steps(int i) { return 3 + i % 5; }

  int option = 1;

 private:
  int episodes_;
  std::set<int> failing_, throwing_;
};

/// Checks that `path` holds exactly the episodes `expected` (in order) with correct content.
void expect_episodes(const fs::path& path, const std::vector<int>& expected) {
  auto ds = Dataset::open(path);
  ASSERT_TRUE(ds.ok()) << ds.status().message;
  const auto& episodes = (*ds)->episodes();
  ASSERT_EQ(episodes.size(), expected.size());
  for (size_t k = 0; k < expected.size(); ++k) {
    const int i = expected[k];
    EXPECT_EQ(episodes[k].key, "ep" + std::to_string(i));
    ASSERT_EQ(episodes[k].num_steps, CountingSource::steps(i));
    auto actions = (*ds)->read_array(int64_t(k), "actions");
    auto state = (*ds)->read_array(int64_t(k), "state");
    ASSERT_TRUE(actions.ok() && state.ok());
    for (int t = 0; t < CountingSource::steps(i); ++t) {
      EXPECT_EQ(actions->as<float>()[2 * t], float(i));
      EXPECT_EQ(actions->as<float>()[2 * t + 1], float(t));
      EXPECT_EQ(state->as<float>()[t], float(10 * i + t));
    }
    EXPECT_EQ(episodes[k].metadata["index"], i);
  }
}

std::vector<int> range(int n) {
  std::vector<int> v(n);
  for (int i = 0; i < n; ++i) v[i] = i;
  return v;
}

TEST(IngestDriver, ParallelConversionKeepsListOrder) {
  testing::TempDir dir;
  CountingSource source(14);
  IngestOptions options;
  options.threads = 4;
  auto summary = run_ingest(source, dir / "ds", options);
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  EXPECT_EQ(summary->episodes_written, 14);
  int64_t frames = 0;
  for (int i = 0; i < 14; ++i) frames += CountingSource::steps(i);
  EXPECT_EQ(summary->frames_written, frames);
  EXPECT_EQ(summary->details.size(), 14u);
  ASSERT_EQ(summary->warnings.size(), 1u);
  EXPECT_EQ(summary->warnings[0], "ep1: one dropped frame");
  expect_episodes(dir / "ds", range(14));
  auto ds = Dataset::open(dir / "ds");
  EXPECT_EQ((*ds)->manifest().attrs["source"], "counting");
  EXPECT_EQ((*ds)->manifest().writer, "pmp ingest counting");
  EXPECT_TRUE(formats::uncommitted_files(dir / "ds").empty());
}

TEST(IngestDriver, CancelledRunResumesWithoutDuplicates) {
  testing::TempDir dir;
  CountingSource source(10);
  std::atomic<bool> cancel{false};
  IngestOptions options;
  options.threads = 2;
  options.cancel = &cancel;
  options.progress = [&](const IngestProgress& p) {
    if (p.episodes_done >= 3) cancel.store(true);
  };
  auto first = run_ingest(source, dir / "ds", options);
  ASSERT_TRUE(first.ok()) << first.status().message;
  EXPECT_TRUE(first->cancelled);
  EXPECT_GE(first->episodes_written, 3);
  EXPECT_LT(first->episodes_written, 10);

  cancel.store(false);
  options.progress = {};
  auto second = run_ingest(source, dir / "ds", options);
  ASSERT_TRUE(second.ok()) << second.status().message;
  EXPECT_FALSE(second->cancelled);
  EXPECT_EQ(second->episodes_present, first->episodes_written);
  EXPECT_EQ(first->episodes_written + second->episodes_written, 10);
  expect_episodes(dir / "ds", range(10));
  // Nothing the interrupted run left behind is referenced or needed.
  EXPECT_TRUE(formats::uncommitted_files(dir / "ds").empty() ||
              Dataset::open(dir / "ds")->get()->verify([](const std::string&) {}) == 0);
}

TEST(IngestDriver, FailingEpisodeStopsWithItsNameOrIsSkipped) {
  testing::TempDir dir;
  {
    CountingSource source(8, {5});
    IngestOptions options;
    options.threads = 3;
    auto result = run_ingest(source, dir / "stop", options);
    ASSERT_FALSE(result.ok());
    const auto& msg = result.status().message;
    EXPECT_NE(msg.find("episode 'ep5'"), std::string::npos) << msg;
    EXPECT_NE(msg.find("input/ep5"), std::string::npos) << msg;
    EXPECT_NE(msg.find("field 'actions'"), std::string::npos) << msg;
    // Everything before the bad episode is committed; nothing after it.
    expect_episodes(dir / "stop", range(5));
  }
  {
    CountingSource source(8, {2, 5}, {6});
    IngestOptions options;
    options.threads = 3;
    options.skip_bad = true;
    auto result = run_ingest(source, dir / "skip", options);
    ASSERT_TRUE(result.ok()) << result.status().message;
    ASSERT_EQ(result->skipped.size(), 3u);
    EXPECT_EQ(result->skipped[0].key, "ep2");
    EXPECT_EQ(result->skipped[1].key, "ep5");
    EXPECT_EQ(result->skipped[2].key, "ep6");
    EXPECT_NE(result->skipped[2].reason.find("decoder exploded"), std::string::npos);
    EXPECT_EQ(result->frames_skipped,
              CountingSource::steps(2) + CountingSource::steps(5) + CountingSource::steps(6));
    expect_episodes(dir / "skip", {0, 1, 3, 4, 7});
    const auto json = result->to_json();
    EXPECT_EQ(json["episodes_skipped"], 3);
    EXPECT_EQ(json["skipped"][1]["origin"], "input/ep5");
  }
}

TEST(IngestDriver, ResumeWithOtherSourceOptionsIsRefused) {
  testing::TempDir dir;
  CountingSource source(3);
  ASSERT_TRUE(run_ingest(source, dir / "ds", {}).ok());
  source.option = 2;
  auto again = run_ingest(source, dir / "ds", {});
  ASSERT_FALSE(again.ok());
  EXPECT_NE(again.status().message.find("other source options"), std::string::npos);
}

TEST(IngestDriver, ShardsMergeIntoTheFullDataset) {
  testing::TempDir dir;
  std::vector<fs::path> shards;
  for (int s = 0; s < 3; ++s) {
    CountingSource source(11);
    IngestOptions options;
    options.shard_index = s;
    options.shard_count = 3;
    options.threads = 2;
    shards.push_back(dir / ("shard" + std::to_string(s)));
    auto r = run_ingest(source, shards.back(), options);
    ASSERT_TRUE(r.ok()) << r.status().message;
    EXPECT_EQ(r->episodes_listed, 11);
    EXPECT_EQ(r->episodes_in_shard, s < 2 ? 4 : 3);
  }
  CountingSource full_source(11);
  ASSERT_TRUE(run_ingest(full_source, dir / "full", {}).ok());

  auto merged = formats::merge_datasets(dir / "merged", shards);
  ASSERT_TRUE(merged.ok()) << merged.status().message;
  EXPECT_EQ(merged->episodes, 11);
  EXPECT_EQ(merged->files_linked + merged->files_copied, 3);
  expect_episodes(dir / "merged", {0, 3, 6, 9, 1, 4, 7, 10, 2, 5, 8});
  auto m = Dataset::open(dir / "merged");
  auto f = Dataset::open(dir / "full");
  EXPECT_EQ((*m)->verify([](const std::string& p) { ADD_FAILURE() << p; }), 0);
  // Statistics merge exactly (up to rounding) to those of one full run.
  for (const char* stream : {"actions", "state"}) {
    const auto& ms = (*m)->manifest().stats.at(stream);
    const auto& fs_ = (*f)->manifest().stats.at(stream);
    ASSERT_EQ(ms.channels.size(), fs_.channels.size());
    for (size_t c = 0; c < ms.channels.size(); ++c) {
      EXPECT_EQ(ms.channels[c].count, fs_.channels[c].count);
      EXPECT_NEAR(ms.channels[c].mean, fs_.channels[c].mean, 1e-9);
      EXPECT_EQ(ms.channels[c].min, fs_.channels[c].min);
      EXPECT_EQ(ms.channels[c].max, fs_.channels[c].max);
    }
  }
  EXPECT_EQ((*m)->manifest().attrs["merged_from"].size(), 3u);
}

TEST(IngestDriver, MergeRefusesDuplicatesConflictsAndNonEmptyOutput) {
  testing::TempDir dir;
  CountingSource source(2);
  ASSERT_TRUE(run_ingest(source, dir / "a", {}).ok());
  auto dup = formats::merge_datasets(dir / "out1", {dir / "a", dir / "a"});
  ASSERT_FALSE(dup.ok());
  EXPECT_NE(dup.status().message.find("'ep0'"), std::string::npos) << dup.status().message;
  EXPECT_TRUE(formats::list_versions(dir / "out1").empty());

  {  // same stream name, other shape
    auto w = formats::DatasetWriter::open(dir / "b");
    ASSERT_TRUE(w.ok());
    ASSERT_TRUE(
        (*w)->declare_stream({.name = "actions", .dtype = DType::kFloat32, .shape = {3}}).ok());
    ASSERT_TRUE((*w)->commit().ok());
  }
  auto conflict = formats::merge_datasets(dir / "out2", {dir / "a", dir / "b"});
  ASSERT_FALSE(conflict.ok());
  EXPECT_NE(conflict.status().message.find("stream 'actions'"), std::string::npos);

  auto nonempty = formats::merge_datasets(dir / "a", {dir / "b"});
  ASSERT_FALSE(nonempty.ok());
  EXPECT_NE(nonempty.status().message.find("not empty"), std::string::npos);
}

/// One episode of an rgb/cam stream (PNG, as every source writes RGB) and actions.
class RgbSource : public Source {
 public:
  std::string name() const override { return "rgb"; }
  pmp::Result<std::vector<SourceEpisode>> list_episodes() override {
    return std::vector<SourceEpisode>{{"ep0", "input/ep0", 3}};
  }
  pmp::Result<std::vector<StreamSpec>> streams() override {
    StreamSpec rgb{.name = "rgb/cam", .dtype = DType::kUInt8, .shape = {4, 6, 3}};
    rgb.codec = formats::Codec::kPng;
    StreamSpec actions{.name = "actions", .dtype = DType::kFloat32, .shape = {1}};
    return std::vector<StreamSpec>{rgb, actions};
  }
  pmp::Result<EpisodeReport> convert(const SourceEpisode&, formats::EpisodeWriter& out) override {
    for (int t = 0; t < 3; ++t) {
      uint8_t image[4 * 6 * 3];
      for (size_t i = 0; i < sizeof image; ++i) image[i] = uint8_t(i * 7 + t);
      const float a = float(t);
      PMP_RETURN_IF_ERROR(out.append("rgb/cam", image, sizeof image));
      PMP_RETURN_IF_ERROR(out.append("actions", &a, sizeof a));
    }
    return EpisodeReport{.frames = 3};
  }
};

TEST(IngestDriver, RgbCodecOverrideChangesOnlyTheRgbStreams) {
  testing::TempDir dir;
  RgbSource source;
  IngestOptions options;
  options.rgb_codec = formats::Codec::kLz4;
  auto summary = run_ingest(source, dir / "ds", options);
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(dir / "ds");
  ASSERT_TRUE(ds.ok());
  EXPECT_EQ((*ds)->stream("rgb/cam")->codec, formats::Codec::kLz4);
  EXPECT_EQ((*ds)->stream("actions")->codec, StreamSpec{}.codec);
  auto rgb = (*ds)->read_array(0, "rgb/cam");
  ASSERT_TRUE(rgb.ok());
  for (int t = 0; t < 3; ++t)
    for (size_t i = 0; i < 72; ++i) ASSERT_EQ(rgb->bytes[size_t(t) * 72 + i], uint8_t(i * 7 + t));
}

TEST(IngestDriver, ParseShard) {
  EXPECT_EQ(*parse_shard("0/1"), std::pair(0, 1));
  EXPECT_EQ(*parse_shard("3/4"), std::pair(3, 4));
  for (const char* bad : {"4/4", "-1/2", "1", "a/b", "1/0", "1/2x", ""})
    EXPECT_FALSE(parse_shard(bad).ok()) << bad;
  EXPECT_NE(parse_shard("4/4").status().message.find("'4/4'"), std::string::npos);
}

}  // namespace
}  // namespace pmp::ingest
