// formats::summarize(): the typed record `pmp inspect` prints, checked against the index it is
// built from, and to_json(), the object `pmp inspect --json` prints.
#include "pmp/formats/summary.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <span>
#include <string>
#include <vector>

#include "pmp/formats/dataset.hpp"
#include "pmp/formats/synthetic.hpp"
#include "test_support.hpp"

namespace pmp::formats {
namespace {

namespace fs = std::filesystem;

using testing::TempDir;

constexpr int kEpisodes = 5;

SyntheticOptions small_options() {
  SyntheticOptions o;
  o.episodes = kEpisodes;
  o.steps = 6;
  o.width = 16;
  o.height = 12;
  o.cameras = {"static"};
  o.pointmaps = false;
  return o;
}

/// A small synthetic dataset, several blocks per stream (small chunks), opened.
class SummaryTest : public ::testing::Test {
 protected:
  void SetUp() override {
    WriterOptions writer;
    writer.chunk_bytes = 2000;
    const Status s = write_synthetic_dataset(dir_.path() / "ds", small_options(), writer);
    ASSERT_TRUE(s.ok()) << s.message;
    auto opened = Dataset::open(dir_.path() / "ds");
    ASSERT_TRUE(opened.ok()) << opened.status().message;
    ds_ = *opened;
  }

  DatasetSummary summary(const SummaryOptions& options = {}) const {
    auto s = summarize(*ds_, options);
    EXPECT_TRUE(s.ok()) << s.status().message;
    return s.ok() ? *s : DatasetSummary{};
  }

  TempDir dir_;
  std::shared_ptr<Dataset> ds_;
};

TEST_F(SummaryTest, DescribesTheOpenedVersion) {
  const DatasetSummary s = summary();
  const Manifest& m = ds_->manifest();
  EXPECT_EQ(s.path, ds_->path().string());
  EXPECT_EQ(s.version, m.version);
  EXPECT_EQ(s.format_version, 2);
  EXPECT_EQ(s.writer, m.writer);
  EXPECT_EQ(s.created_utc, m.created_utc);
  EXPECT_EQ(s.versions, list_versions(ds_->path()));
  EXPECT_EQ(s.episode_count, kEpisodes);
  EXPECT_EQ(s.total_steps, ds_->total_steps());
  EXPECT_EQ(nlohmann::json::parse(s.attrs_json), m.attrs);
  EXPECT_TRUE(s.uncommitted_files.empty());
}

TEST_F(SummaryTest, StreamByteTotalsAreTheSumsOfTheirBlocks) {
  const DatasetSummary s = summary();
  const Manifest& m = ds_->manifest();
  ASSERT_EQ(s.streams.size(), m.streams.size());
  for (const StreamSummary& stream : s.streams) {
    SCOPED_TRACE(stream.name);
    uint64_t stored = 0, raw = 0;
    int64_t blocks = 0, episodes = 0;
    for (const EpisodeInfo& e : ds_->episodes()) {
      const auto it = e.blocks.find(stream.name);
      if (it == e.blocks.end()) continue;
      ++episodes;
      for (const BlockRef& b : it->second) {
        stored += b.size;
        raw += b.raw_size;
        ++blocks;
      }
    }
    EXPECT_EQ(stream.stored_bytes, stored);
    EXPECT_EQ(stream.raw_bytes, raw);
    EXPECT_EQ(stream.blocks, blocks);
    EXPECT_EQ(stream.episodes, kEpisodes);
    // Raw bytes are every step of every episode, uncompressed.
    const StreamSpec& spec = m.streams.at(stream.name);
    EXPECT_EQ(stream.raw_bytes, uint64_t(ds_->total_steps() * spec.step_bytes()));
    EXPECT_EQ(stream.dtype, dtype_name(spec.dtype));
    EXPECT_EQ(stream.codec, codec_name(spec.codec));
    EXPECT_EQ(stream.filter, filter_name(spec.filter));
    EXPECT_EQ(stream.shape, spec.shape);
    ASSERT_TRUE(stream.ratio.has_value());
    EXPECT_DOUBLE_EQ(*stream.ratio, double(raw) / double(stored));
  }
  // Small chunks: at least one stream is split into more blocks than there are episodes.
  EXPECT_TRUE(std::any_of(s.streams.begin(), s.streams.end(),
                          [](const StreamSummary& x) { return x.blocks > kEpisodes; }));
}

TEST_F(SummaryTest, EpisodePageHoldsTheRequestedRange) {
  DatasetSummary s = summary({.offset = 1, .limit = 2});
  EXPECT_EQ(s.episode_page.offset, 1);
  ASSERT_EQ(s.episode_page.episodes.size(), 2u);
  EXPECT_EQ(s.episode_page.episodes[0].index, 1);
  EXPECT_EQ(s.episode_page.episodes[1].index, 2);
  EXPECT_EQ(s.episode_page.episodes[1].key, ds_->episodes()[2].key);
  EXPECT_EQ(s.episode_page.episodes[1].num_steps, ds_->episodes()[2].num_steps);

  s = summary({.offset = 2, .limit = 0});  // 0: to the end
  EXPECT_EQ(s.episode_page.offset, 2);
  EXPECT_EQ(s.episode_page.episodes.size(), size_t(kEpisodes - 2));

  s = summary();  // the text default: 50 episodes from the first
  EXPECT_EQ(s.episode_page.offset, 0);
  EXPECT_EQ(s.episode_page.episodes.size(), size_t(kEpisodes));

  s = summary({.offset = 100, .limit = 3});  // past the end: empty, offset clamped
  EXPECT_EQ(s.episode_page.offset, kEpisodes);
  EXPECT_TRUE(s.episode_page.episodes.empty());
}

TEST_F(SummaryTest, ListedEpisodesCarryTheirStreamsCamerasLanguageAndMetadata) {
  const DatasetSummary s = summary({.limit = 0});
  ASSERT_EQ(s.episode_page.episodes.size(), size_t(kEpisodes));
  for (const EpisodeSummary& e : s.episode_page.episodes) {
    const EpisodeInfo& info = ds_->episodes()[size_t(e.index)];
    EXPECT_EQ(e.streams.size(), info.blocks.size());
    EXPECT_EQ(e.cameras, std::vector<std::string>{"static"});
    EXPECT_EQ(nlohmann::json::parse(e.metadata_json), info.metadata);
    ASSERT_EQ(e.language.size(), info.language.size());
    for (size_t i = 0; i < e.language.size(); ++i) {
      EXPECT_EQ(e.language[i].start, info.language[i].start);
      EXPECT_EQ(e.language[i].end, info.language[i].end);
      EXPECT_EQ(e.language[i].task, info.language[i].task);
      EXPECT_EQ(e.language[i].embedding_dims, int64_t(info.language[i].embedding.size()));
    }
  }
}

TEST_F(SummaryTest, CamerasAndLanguageCoverAnEvenSample) {
  int64_t all_segments = 0;
  for (const EpisodeInfo& e : ds_->episodes()) all_segments += int64_t(e.language.size());

  DatasetSummary s = summary({.summary_episodes = 0});  // 0: every episode
  EXPECT_EQ(s.summary_episodes, kEpisodes);
  EXPECT_EQ(s.language.segments, all_segments);
  ASSERT_EQ(s.cameras.size(), 1u);
  EXPECT_EQ(s.cameras[0].name, "static");
  EXPECT_EQ(s.cameras[0].episodes_with_intrinsics, kEpisodes);
  EXPECT_FALSE(s.cameras[0].intrinsics_differ);
  ASSERT_EQ(s.cameras[0].intrinsics.size(), 1u);
  EXPECT_EQ(s.cameras[0].intrinsics[0].intrinsics.width, 16);
  EXPECT_EQ(s.cameras[0].intrinsics[0].intrinsics.height, 12);
  // Every "<kind>/static" stream belongs to the camera.
  EXPECT_EQ(s.cameras[0].streams,
            (std::vector<std::string>{"depth/static", "extrinsics/static", "rgb/static"}));

  s = summary({.summary_episodes = 2});  // episodes 0 and 2 of 5
  EXPECT_EQ(s.summary_episodes, 2);
  EXPECT_EQ(s.cameras[0].episodes_with_intrinsics, 2);
  EXPECT_EQ(s.language.segments,
            int64_t(ds_->episodes()[0].language.size() + ds_->episodes()[2].language.size()));
  int64_t by_task = 0;
  for (const auto& [task, count] : s.language.tasks) by_task += count;
  EXPECT_EQ(by_task, s.language.segments);
}

TEST_F(SummaryTest, StatisticsAreTheStoredOnesWithQuantilesInsideTheRange) {
  const DatasetSummary s = summary();
  const Manifest& m = ds_->manifest();
  ASSERT_EQ(s.statistics.size(), m.stats.size());
  ASSERT_FALSE(s.statistics.empty());
  for (const StreamStatistics& stream : s.statistics) {
    SCOPED_TRACE(stream.stream);
    const StreamStats& stored = m.stats.at(stream.stream);
    ASSERT_EQ(stream.channels.size(), stored.channels.size());
    for (size_t c = 0; c < stream.channels.size(); ++c) {
      const ChannelSummary& ch = stream.channels[c];
      EXPECT_EQ(ch.channel, int64_t(c));
      EXPECT_EQ(ch.count, stored.channels[c].count);
      EXPECT_EQ(ch.nonfinite, stored.channels[c].nonfinite);
      EXPECT_EQ(ch.mean, stored.channels[c].mean);
      EXPECT_EQ(ch.std, stored.channels[c].std());
      EXPECT_EQ(ch.min, stored.channels[c].min);
      EXPECT_EQ(ch.max, stored.channels[c].max);
      for (double q : {ch.p01, ch.p50, ch.p99}) {
        EXPECT_GE(q, ch.min);
        EXPECT_LE(q, ch.max);
      }
      EXPECT_LE(ch.p01, ch.p50);
      EXPECT_LE(ch.p50, ch.p99);
    }
  }
}

TEST_F(SummaryTest, StorageIsTheIndexOnDiskAndUncommittedFilesAreListed) {
  std::ofstream(ds_->path() / "data" / "stray.pmpd") << "left by a crashed writer";
  const DatasetSummary s = summary();
  const StorageInfo info = storage_info(ds_->path());
  EXPECT_EQ(s.storage.format_version, info.format_version);
  EXPECT_EQ(s.storage.latest_version, info.latest_version);
  EXPECT_EQ(s.storage.tail_records, info.tail_records);
  EXPECT_EQ(s.storage.index_bytes, info.index_bytes);
  EXPECT_GT(s.storage.index_bytes, 0u);
  uint64_t stored = 0;
  for (const StreamSummary& x : s.streams) stored += x.stored_bytes;
  EXPECT_GE(s.on_disk_bytes, stored + s.storage.index_bytes);
  EXPECT_EQ(s.uncommitted_files, std::vector<std::string>{"data/stray.pmpd"});
}

TEST_F(SummaryTest, NegativeOptionsAreInvalidArguments) {
  for (const SummaryOptions& o : {SummaryOptions{.offset = -1}, SummaryOptions{.limit = -1},
                                  SummaryOptions{.summary_episodes = -1}}) {
    const auto s = summarize(*ds_, o);
    ASSERT_FALSE(s.ok());
    EXPECT_EQ(s.status().code, StatusCode::kInvalidArgument);
    EXPECT_NE(s.status().message.find(ds_->path().string()), std::string::npos);
  }
}

TEST_F(SummaryTest, JsonHasTheInspectFieldsInOrderWithTheRecordsValues) {
  const DatasetSummary s = summary({.offset = 1, .limit = 1});
  const nlohmann::ordered_json j = to_json(s);
  std::vector<std::string> keys;
  for (const auto& [key, _] : j.items()) keys.push_back(key);
  EXPECT_EQ(keys, (std::vector<std::string>{"dataset", "version", "format_version", "created_utc",
                                            "writer", "versions", "uncommitted_files", "episodes",
                                            "total_steps", "on_disk_bytes", "storage", "attrs",
                                            "streams", "summary_episodes", "cameras", "language",
                                            "episode_list_offset", "episode_list", "statistics"}));
  EXPECT_EQ(j["episodes"], kEpisodes);
  EXPECT_EQ(j["on_disk_bytes"], s.on_disk_bytes);
  EXPECT_EQ(j["attrs"], nlohmann::ordered_json::parse(s.attrs_json));
  ASSERT_EQ(j["streams"].size(), s.streams.size());
  EXPECT_EQ(j["streams"][0]["name"], s.streams[0].name);
  EXPECT_EQ(j["streams"][0]["stored_bytes"], s.streams[0].stored_bytes);
  EXPECT_EQ(j["streams"][0]["ratio"], *s.streams[0].ratio);
  EXPECT_EQ(j["episode_list_offset"], 1);
  ASSERT_EQ(j["episode_list"].size(), 1u);
  EXPECT_EQ(j["episode_list"][0]["key"], s.episode_page.episodes[0].key);
  EXPECT_TRUE(j["episode_list"][0]["metadata"].is_object());
  EXPECT_EQ(j["statistics"].size(), s.statistics.size());
  EXPECT_EQ(j["cameras"][0]["intrinsics"][0]["intrinsics"]["fx"],
            s.cameras[0].intrinsics[0].intrinsics.fx);
}

/// A hand-written dataset: one camera whose calibration changes between episodes, one camera
/// with intrinsics but no streams, a stream no episode holds, and non-finite values.
TEST(SummaryOfAHandWrittenDatasetTest, DistinctIntrinsicsAreListedOnceWithTheirEpisodeCounts) {
  TempDir dir;
  const fs::path path = dir.path() / "ds";
  {
    auto writer = DatasetWriter::open(path);
    ASSERT_TRUE(writer.ok()) << writer.status().message;
    auto& w = **writer;
    ASSERT_TRUE(
        w.declare_stream({.name = "rgb/cam", .dtype = DType::kUInt8, .shape = {2, 2, 3}}).ok());
    ASSERT_TRUE(w.declare_stream({.name = "actions", .dtype = DType::kFloat32, .shape = {2}}).ok());
    ASSERT_TRUE(w.declare_stream({.name = "unused", .dtype = DType::kInt64}).ok());
    for (int e = 0; e < 3; ++e) {
      auto ep = w.begin_episode("ep" + std::to_string(e), {"rgb/cam", "actions"});
      ASSERT_TRUE(ep.ok()) << ep.status().message;
      const std::vector<uint8_t> image(2 * 2 * 3 * 4, uint8_t(e));
      const std::vector<float> actions = {1, 2, 3, 4, NAN, 6, 7, 8};
      ASSERT_TRUE((*ep)->append("rgb/cam", std::span<const uint8_t>(image)).ok());
      ASSERT_TRUE((*ep)->append("actions", std::span<const float>(actions)).ok());
      // Episode 2's calibration differs from that of episodes 0 and 1.
      (*ep)->set_camera(
          "cam", {.fx = 10, .fy = 10, .cx = e == 2 ? 1.5 : 1.0, .cy = 1, .width = 2, .height = 2});
      if (e == 0) (*ep)->set_camera("wrist", {.fx = 5, .fy = 5, .width = 4, .height = 4});
      (*ep)->set_language({{.start = 0, .end = 4, .text = "wave", .task = ""}});
      const Status s = (*ep)->finish();
      ASSERT_TRUE(s.ok()) << s.message;
    }
    ASSERT_TRUE(w.close().ok());
  }
  auto ds = Dataset::open(path);
  ASSERT_TRUE(ds.ok()) << ds.status().message;
  auto summary = summarize(**ds);
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  const DatasetSummary& s = *summary;

  ASSERT_EQ(s.cameras.size(), 2u);
  const CameraSummary& cam = s.cameras[0];
  EXPECT_EQ(cam.name, "cam");
  EXPECT_EQ(cam.streams, std::vector<std::string>{"rgb/cam"});
  EXPECT_TRUE(cam.intrinsics_differ);
  EXPECT_EQ(cam.episodes_with_intrinsics, 3);
  ASSERT_EQ(cam.intrinsics.size(), 2u);
  EXPECT_EQ(cam.intrinsics[0].episodes, 2);  // first met first
  EXPECT_EQ(cam.intrinsics[0].intrinsics.cx, 1.0);
  EXPECT_EQ(cam.intrinsics[1].episodes, 1);
  EXPECT_EQ(cam.intrinsics[1].intrinsics.cx, 1.5);
  const CameraSummary& wrist = s.cameras[1];
  EXPECT_EQ(wrist.name, "wrist");
  EXPECT_TRUE(wrist.streams.empty());
  EXPECT_FALSE(wrist.intrinsics_differ);
  EXPECT_EQ(wrist.episodes_with_intrinsics, 1);

  EXPECT_EQ(s.language.segments, 3);
  EXPECT_EQ(s.language.tasks, (std::map<std::string, int64_t>{{"", 3}}));

  // A declared stream no episode holds: nothing stored, so no ratio (null in JSON).
  const auto unused = std::find_if(s.streams.begin(), s.streams.end(),
                                   [](const StreamSummary& x) { return x.name == "unused"; });
  ASSERT_NE(unused, s.streams.end());
  EXPECT_EQ(unused->stored_bytes, 0u);
  EXPECT_EQ(unused->episodes, 0);
  EXPECT_EQ(unused->blocks, 0);
  EXPECT_FALSE(unused->ratio.has_value());
  EXPECT_TRUE(unused->shape.empty());
  const nlohmann::ordered_json j = to_json(s);
  EXPECT_TRUE(j["streams"][size_t(unused - s.streams.begin())]["ratio"].is_null());

  // The NaN in channel 0 of "actions" is counted apart from the finite values.
  const auto actions =
      std::find_if(s.statistics.begin(), s.statistics.end(),
                   [](const StreamStatistics& x) { return x.stream == "actions"; });
  ASSERT_NE(actions, s.statistics.end());
  ASSERT_EQ(actions->channels.size(), 2u);
  EXPECT_EQ(actions->channels[0].nonfinite, 3u);
  EXPECT_EQ(actions->channels[0].count, 9u);
  EXPECT_EQ(actions->channels[1].nonfinite, 0u);
  EXPECT_EQ(actions->channels[1].max, 8.0);
}

}  // namespace
}  // namespace pmp::formats
