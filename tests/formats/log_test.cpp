// Format 2: log records, checkpoints, pruning, upgrade from format 1, merge of many shards,
// crashes during checkpoints and compaction, and the equivalence of any write history with
// writing the same content in one go.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <fstream>
#include <map>
#include <random>
#include <set>
#include <thread>

#include "dataset_fixtures.hpp"
#include "test_support.hpp"

namespace pmp::formats {
namespace {

namespace fs = std::filesystem;
using pmp::testing::TempDir;
using namespace pmp::formats::fixtures;

const std::vector<StreamSpec>& small_specs() {
  static const std::vector<StreamSpec> specs = {
      spec("actions", DType::kFloat32, {7}),
      spec("depth/cam", DType::kFloat32, {6, 6}, Codec::kZstd, Filter::kShuffle)};
  return specs;
}

/// Everything a reader can observe about a version except where the blocks are stored: keys,
/// steps, metadata, cameras, language, the decoded bytes of every stream, and statistics.
std::string observable(const Dataset& d) {
  nlohmann::json out = nlohmann::json::array();
  for (const auto& e : d.episodes()) {
    nlohmann::json ep = {{"key", e.key}, {"steps", e.num_steps}, {"metadata", e.metadata}};
    for (const auto& [name, c] : e.cameras) ep["cameras"][name] = {c.fx, c.fy, c.cx, c.cy, c.width};
    for (const auto& l : e.language)
      ep["language"].push_back({l.start, l.end, l.text, l.embedding});
    for (const auto& [stream, _] : e.blocks) {
      auto a = d.read_array(e.index, stream);
      EXPECT_TRUE(a.ok()) << a.status().message;
      if (a.ok()) ep["streams"][stream] = crc32c(a->bytes.data(), a->bytes.size());
    }
    out.push_back(std::move(ep));
  }
  // Statistics: counts, extremes and sketches exactly; mean and M2 to 10 digits, since merging
  // per-commit sums in another grouping changes their last bits.
  nlohmann::json stats = nlohmann::json::object();
  for (const auto& [name, s] : d.manifest().stats) {
    for (const auto& c : s.channels) {
      char moments[64];
      std::snprintf(moments, sizeof moments, "%.10g %.10g", c.mean, c.m2);
      stats[name].push_back({c.count, c.nonfinite, c.min, c.max, moments, c.sketch.to_json()});
    }
  }
  return nlohmann::json{{"episodes", out}, {"stats", stats}, {"attrs", d.manifest().attrs}}.dump();
}

std::string observable(const fs::path& path, int64_t version = -1) {
  auto d = Dataset::open(path, {.version = version, .cache_bytes = 0});
  EXPECT_TRUE(d.ok()) << d.status().message;
  return d.ok() ? observable(**d) : std::string("<does not open>");
}

TEST(LogTest, ACommitWritesOnlyWhatItAddsWhateverTheDatasetsSize) {
  TempDir dir;
  WriterOptions options;
  options.checkpoint_every_commits = 1000000;  // keep every record to look at
  options.checkpoint_every_bytes = uint64_t(1) << 40;
  std::vector<int64_t> steps(300, 3);
  write_episodes(dir / "ds", small_specs(), steps, options);
  // Record 1 also declares the streams; records 2 and 300 each add one episode.
  const auto second = fs::file_size(dir / "ds" / "log" / "v00000002.pmpl");
  const auto last = fs::file_size(dir / "ds" / "log" / "v00000300.pmpl");
  EXPECT_LT(double(last), 1.1 * double(second)) << second << " vs " << last << " bytes";
  EXPECT_EQ(list_versions(dir / "ds").size(), 300u);
  const StorageInfo info = storage_info(dir / "ds");
  EXPECT_EQ(info.format_version, 2);
  EXPECT_EQ(info.tail_records, 300);
  EXPECT_EQ(info.checkpoint_version, 0);
}

TEST(LogTest, CheckpointsBoundTheTailAndEveryKeptVersionOpensAsItWasCommitted) {
  TempDir dir;
  WriterOptions options;
  options.checkpoint_every_commits = 8;
  options.keep_versions = 16;
  // Snapshot each version's observable state right after it was committed.
  std::map<int64_t, std::string> committed;
  {
    auto w = DatasetWriter::open(dir / "ds", options);
    ASSERT_TRUE(w.ok());
    for (const auto& s : small_specs()) ASSERT_TRUE((*w)->declare_stream(s).ok());
  }
  for (int i = 0; i < 40; ++i) {
    write_episodes(dir / "ds", small_specs(), {int64_t(4 + i % 5)}, options, i);
    const auto versions = list_versions(dir / "ds");
    committed[versions.back()] = observable(dir / "ds");
  }
  const StorageInfo info = storage_info(dir / "ds");
  EXPECT_LT(info.tail_records, 8);
  EXPECT_GT(info.checkpoint_version, 0);
  const auto versions = list_versions(dir / "ds");
  EXPECT_GE(versions.size(), 16u);
  EXPECT_LT(versions.size(), 40u);  // pruned
  for (int64_t v : versions) {
    if (!committed.count(v)) continue;
    EXPECT_EQ(observable(dir / "ds", v), committed[v]) << "version " << v;
  }
  auto d = Dataset::open(dir / "ds");
  ASSERT_TRUE(d.ok());
  ASSERT_EQ((*d)->episodes().size(), 40u);
  for (int e = 0; e < 40; ++e) expect_content(**d, small_specs(), e, e);
  EXPECT_EQ((*d)->episodes().key(17), "ep17");
  ASSERT_NE((*d)->manifest().find_episode("ep33"), nullptr);
  EXPECT_EQ((*d)->manifest().find_episode("ep33")->index, 33);
  EXPECT_EQ((*d)->manifest().find_episode("ep40"), nullptr);
}

TEST(LogTest, ACheckpointOfADatasetWithoutEpisodesOpensAndTakesAppends) {
  TempDir dir;
  {
    auto w = DatasetWriter::open(dir / "ds");
    ASSERT_TRUE(w.ok());
    for (const auto& s : small_specs()) ASSERT_TRUE((*w)->declare_stream(s).ok());
    (*w)->set_attrs({{"robot", "none yet"}});
    ASSERT_TRUE((*w)->close().ok());
  }
  auto compacted = compact_dataset(dir / "ds");
  ASSERT_TRUE(compacted.ok()) << compacted.status().message;
  EXPECT_EQ(compacted->checkpoint_version, 1);
  auto d = Dataset::open(dir / "ds");
  ASSERT_TRUE(d.ok()) << d.status().message;
  EXPECT_TRUE((*d)->episodes().empty());
  EXPECT_EQ((*d)->manifest().attrs["robot"], "none yet");
  EXPECT_EQ((*d)->manifest().streams.size(), 2u);
  write_episodes(dir / "ds", small_specs(), {4});
  auto after = Dataset::open(dir / "ds");
  ASSERT_TRUE(after.ok());
  ASSERT_EQ((*after)->episodes().size(), 1u);
  expect_content(**after, small_specs(), 0, 0);
}

TEST(LogTest, AReaderKeepsItsVersionWhileTheWriterCheckpointsAndPrunesItAway) {
  TempDir dir;
  WriterOptions options;
  options.checkpoint_every_commits = 4;
  options.keep_versions = 2;
  write_episodes(dir / "ds", small_specs(), {5, 6, 7, 8}, options);  // checkpoint at v4
  auto reader = Dataset::open(dir / "ds", {.version = -1, .cache_bytes = 0});
  ASSERT_TRUE(reader.ok());
  const int64_t version = (*reader)->version();
  std::vector<int64_t> more(24, 5);
  write_episodes(dir / "ds", small_specs(), more, options, 4);
  EXPECT_FALSE(fs::exists(dir / "ds" / "checkpoints" / "v00000004.pmpc"));  // pruned
  EXPECT_EQ((*reader)->version(), version);
  ASSERT_EQ((*reader)->episodes().size(), 4u);
  for (int e = 0; e < 4; ++e) expect_content(**reader, small_specs(), e, e);  // decoded only now
  auto now = Dataset::open(dir / "ds");
  ASSERT_TRUE(now.ok());
  EXPECT_EQ((*now)->episodes().size(), 28u);
}

TEST(LogTest, OpensRacingAWriterThatCheckpointsAndPrunesEveryCommitAlwaysSucceed) {
  TempDir dir;
  WriterOptions options;
  options.checkpoint_every_commits = 1;  // a checkpoint and a prune after every commit
  options.keep_versions = 1;
  write_episodes(dir / "ds", small_specs(), {3}, options);
  std::atomic<bool> done{false};
  std::thread writer([&] {
    std::vector<int64_t> steps(60, 3);
    write_episodes(dir / "ds", small_specs(), steps, options, 1);
    done = true;
  });
  int opens = 0;
  size_t last_count = 0;
  while (!done || opens < 5) {
    auto d = Dataset::open(dir / "ds", {.version = -1, .cache_bytes = 0});
    ASSERT_TRUE(d.ok()) << "open " << opens << ": " << d.status().message;
    const size_t n = (*d)->episodes().size();
    ASSERT_GE(n, last_count);  // versions only move forward
    last_count = n;
    expect_content(**d, small_specs(), int64_t(n) - 1, int(n) - 1);
    ++opens;
  }
  writer.join();
  auto final_state = Dataset::open(dir / "ds");
  ASSERT_TRUE(final_state.ok());
  EXPECT_EQ((*final_state)->episodes().size(), 61u);
  std::printf("%d opens raced the writer\n", opens);
}

TEST(LogTest, DamagedLogRecordsAndCheckpointsAreReportedAndNeverReadAsWrongData) {
  TempDir dir;
  WriterOptions options;
  options.checkpoint_every_commits = 3;
  write_episodes(dir / "pristine", small_specs(), {4, 5, 6, 7, 8, 9, 10, 11}, options);
  const std::string truth = observable(dir / "pristine");
  std::vector<fs::path> index_files;
  for (const auto& f : files_of(dir / "pristine"))
    if (f.parent_path().filename() != "data") index_files.push_back(f);
  ASSERT_GE(index_files.size(), 4u);
  std::mt19937_64 rng(7);
  int refused = 0, fell_back = 0;
  for (int trial = 0; trial < 200; ++trial) {
    copy_tree(dir / "pristine", dir / "work");
    const auto rel = fs::relative(index_files[rng() % index_files.size()], dir / "pristine");
    const fs::path target = dir / "work" / rel;
    const auto size = fs::file_size(target);
    if (trial % 2 == 0) {  // flip one bit
      std::fstream f(target, std::ios::in | std::ios::out | std::ios::binary);
      const auto offset = std::streamoff(rng() % size);
      f.seekg(offset);
      char c = 0;
      f.read(&c, 1);
      c = char(c ^ (1 << (rng() % 8)));
      f.seekp(offset);
      f.write(&c, 1);
    } else {
      fs::resize_file(target, rng() % size);
    }
    // The damage is always found by verify_index, and an open either refuses or (a damaged
    // checkpoint with an older one and the log behind it) gives exactly the committed content.
    EXPECT_GT(verify_index(dir / "work", [](const std::string&) {}), 0) << rel;
    auto d = Dataset::open(dir / "work", {.version = -1, .cache_bytes = 0});
    if (!d.ok()) {
      EXPECT_TRUE(d.status().code == StatusCode::kCorrupt ||
                  d.status().code == StatusCode::kUnsupported)
          << d.status().message;
      ++refused;
      continue;
    }
    ++fell_back;
    EXPECT_EQ(observable(**d), truth) << "damaged " << rel;
  }
  std::printf("%d damaged datasets refused, %d opened through an older checkpoint\n", refused,
              fell_back);
  EXPECT_GT(refused, 0);
}

TEST(UpgradeTest, AFormat1DatasetReadsTheSameBeforeAndAfterUpgradeWithItsDataUntouched) {
  TempDir dir;
  WriterOptions v1;
  v1.format_version = 1;
  write_episodes(dir / "ds", small_specs(), {5, 9, 3}, v1);
  {  // an extended episode, as pmp preprocess makes
    auto w = DatasetWriter::open(dir / "ds", v1);
    ASSERT_TRUE(w.ok());
    const StreamSpec extra = spec("extra", DType::kFloat32, {2});
    ASSERT_TRUE((*w)->declare_stream(extra).ok());
    auto ep = (*w)->extend_episode(1, {"extra"});
    ASSERT_TRUE(ep.ok());
    const auto bytes = content(extra, 99, 9);
    ASSERT_TRUE((*ep)->append("extra", bytes.data(), bytes.size()).ok());
    ASSERT_TRUE((*ep)->finish().ok());
    ASSERT_TRUE((*w)->close().ok());
  }
  ASSERT_EQ(storage_info(dir / "ds").format_version, 1);
  const std::string before = observable(dir / "ds");
  std::map<std::string, uintmax_t> data_before;
  for (const auto& f : fs::directory_iterator(dir / "ds" / "data"))
    data_before[f.path().filename().string()] = f.file_size();
  const int64_t version = list_versions(dir / "ds").back();

  auto report = upgrade_dataset(dir / "ds");
  ASSERT_TRUE(report.ok()) << report.status().message;
  EXPECT_EQ(report->from_format, 1);
  EXPECT_EQ(report->to_format, 2);
  EXPECT_EQ(report->version, version);
  EXPECT_EQ(report->episodes, 3);
  EXPECT_GE(report->manifests_removed, 1);
  EXPECT_EQ(storage_info(dir / "ds").format_version, 2);
  EXPECT_EQ(observable(dir / "ds"), before);
  std::map<std::string, uintmax_t> data_after;
  for (const auto& f : fs::directory_iterator(dir / "ds" / "data"))
    data_after[f.path().filename().string()] = f.file_size();
  EXPECT_EQ(data_after, data_before);
  auto again = upgrade_dataset(dir / "ds");  // nothing left to do
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(again->manifests_removed, 0);
  // A format-2 writer appends to it; a format-1 writer is refused.
  write_episodes(dir / "ds", small_specs(), {4}, {}, 3);
  auto d = Dataset::open(dir / "ds");
  ASSERT_TRUE(d.ok());
  EXPECT_EQ((*d)->episodes().size(), 4u);
  expect_content(**d, small_specs(), 3, 3);
  EXPECT_FALSE(DatasetWriter::open(dir / "ds", v1).ok());
}

TEST(UpgradeTest, AWriterOpeningAFormat1DatasetUpgradesItFirst) {
  TempDir dir;
  WriterOptions v1;
  v1.format_version = 1;
  write_episodes(dir / "ds", small_specs(), {5, 6}, v1);
  const std::string before = observable(dir / "ds");
  write_episodes(dir / "ds", small_specs(), {7}, {}, 2);
  EXPECT_EQ(storage_info(dir / "ds").format_version, 2);
  EXPECT_FALSE(fs::exists(dir / "ds" / "versions" / "v00000002.pmpm"));
  auto d = Dataset::open(dir / "ds");
  ASSERT_TRUE(d.ok());
  for (int e = 0; e < 3; ++e) expect_content(**d, small_specs(), e, e);
  auto old = Dataset::open(dir / "ds", {.version = 2, .cache_bytes = 0});
  ASSERT_TRUE(old.ok()) << old.status().message;
  EXPECT_EQ(observable(**old), before);
}

// A format-1 dataset written by pmp before format 2 existed, checked in: it must keep opening
// with the same content (write_episodes' keys, metadata, language and stream content).
TEST(UpgradeTest, TheCheckedInFormat1DatasetOpensAndUpgrades) {
  const fs::path fixture = fs::path(PMP_SOURCE_DIR) / "tests" / "formats" / "data" / "format1";
  ASSERT_TRUE(fs::exists(fixture / "versions")) << fixture;
  auto d = Dataset::open(fixture);
  ASSERT_TRUE(d.ok()) << d.status().message;
  EXPECT_EQ((*d)->manifest().format_version, 1);
  ASSERT_EQ((*d)->episodes().size(), 3u);
  for (int e = 0; e < 3; ++e) expect_content(**d, small_specs(), e, e);
  EXPECT_EQ((*d)->episodes()[1].language.front().text, "pick up the cube");
  EXPECT_EQ(verify_index(fixture, [](const std::string& p) { ADD_FAILURE() << p; }), 0);
  TempDir dir;
  copy_tree(fixture, dir / "ds");
  const std::string before = observable(dir / "ds");
  ASSERT_TRUE(upgrade_dataset(dir / "ds").ok());
  EXPECT_EQ(observable(dir / "ds"), before);
}

// Writes the fixture above (run once with --gtest_also_run_disabled_tests; PMP_FIXTURE_OUT
// names the directory).
TEST(UpgradeTest, DISABLED_WriteTheFormat1Fixture) {
  const char* out = std::getenv("PMP_FIXTURE_OUT");
  ASSERT_NE(out, nullptr);
  WriterOptions v1;
  v1.format_version = 1;
  v1.keep_versions = 1;
  write_episodes(out, small_specs(), {5, 9, 3}, v1);
}

TEST(MergeTest, ManyShardsWithCheckpointsAndTailsMergeIntoTheSameContent) {
  TempDir dir;
  constexpr int kShards = 20, kPerShard = 5;
  std::vector<fs::path> shards;
  for (int k = 0; k < kShards; ++k) {
    WriterOptions options;
    options.checkpoint_every_commits = 2 + k % 4;  // some end on a checkpoint, some on a tail
    std::vector<int64_t> steps;
    for (int i = 0; i < kPerShard; ++i) steps.push_back(3 + (k + i) % 4);
    shards.push_back(dir / ("shard" + std::to_string(k)));
    write_episodes(shards.back(), small_specs(), steps, options, k * kPerShard);
    if (k % 3 == 0) ASSERT_TRUE(compact_dataset(shards.back()).ok());
  }
  auto report = merge_datasets(dir / "merged", shards);
  ASSERT_TRUE(report.ok()) << report.status().message;
  EXPECT_EQ(report->episodes, kShards * kPerShard);
  auto d = Dataset::open(dir / "merged");
  ASSERT_TRUE(d.ok()) << d.status().message;
  ASSERT_EQ((*d)->episodes().size(), size_t(kShards * kPerShard));
  for (int e = 0; e < kShards * kPerShard; ++e) {
    EXPECT_EQ((*d)->episodes()[size_t(e)].key, "ep" + std::to_string(e));
    expect_content(**d, small_specs(), e, e);
  }
  EXPECT_EQ(storage_info(dir / "merged").tail_records, 0);  // one checkpoint, nothing to replay
  const auto& stats = (*d)->manifest().stats.at("actions").channels.front();
  EXPECT_EQ(stats.count, [&] {
    uint64_t n = 0;
    for (const auto& e : (*d)->episodes()) n += uint64_t(e.num_steps);
    return n;
  }());
}

// --- any history equals writing in one go ---------------------------------------------------

/// One step of a write history.
struct Op {
  enum Kind { kAppend, kExtend, kCommit, kReopen, kCompact } kind;
  int episode = 0;
};

const StreamSpec& extra_spec() {
  static const StreamSpec s = spec("extra", DType::kFloat32, {3});
  return s;
}

/// Applies ops in order; appends and extends are committed by the writer's own schedule, by
/// kCommit, or at kReopen/kCompact (close).
void run_history(const fs::path& path, const std::vector<Op>& ops, WriterOptions options) {
  std::unique_ptr<DatasetWriter> w;
  auto open = [&] {
    auto opened = DatasetWriter::open(path, options);
    ASSERT_TRUE(opened.ok()) << opened.status().message;
    w = std::move(opened).value();
    for (const auto& s : small_specs()) ASSERT_TRUE(w->declare_stream(s).ok());
    ASSERT_TRUE(w->declare_stream(extra_spec()).ok());
  };
  open();
  std::vector<std::string> names;
  for (const auto& s : small_specs()) names.push_back(s.name);
  for (const Op& op : ops) {
    switch (op.kind) {
      case Op::kAppend: {
        auto ep = w->begin_episode("ep" + std::to_string(op.episode), names);
        ASSERT_TRUE(ep.ok()) << ep.status().message;
        const int64_t steps = 3 + op.episode % 5;
        for (const auto& s : small_specs()) {
          const auto bytes = content(s, uint64_t(op.episode) * 1000 + s.name.size(), steps);
          ASSERT_TRUE((*ep)->append(s.name, bytes.data(), bytes.size()).ok());
        }
        (*ep)->set_metadata({{"index", op.episode}});
        ASSERT_TRUE((*ep)->finish().ok());
        break;
      }
      case Op::kExtend: {
        const EpisodeInfo* e = w->manifest().find_episode("ep" + std::to_string(op.episode));
        ASSERT_NE(e, nullptr);
        auto ep = w->extend_episode(e->index, {extra_spec().name});
        ASSERT_TRUE(ep.ok()) << ep.status().message;
        const auto bytes = content(extra_spec(), uint64_t(op.episode) + 7, e->num_steps);
        ASSERT_TRUE((*ep)->append(extra_spec().name, bytes.data(), bytes.size()).ok());
        (*ep)->set_camera("extra", {10, 10, 2, 2, 4, 4, "none", {}, "opencv"});
        ASSERT_TRUE((*ep)->finish().ok());
        break;
      }
      case Op::kCommit:
        ASSERT_TRUE(w->commit().ok());
        break;
      case Op::kReopen:
        ASSERT_TRUE(w->close().ok());
        open();
        break;
      case Op::kCompact:
        ASSERT_TRUE(w->close().ok());
        ASSERT_TRUE(compact_dataset(path).ok());
        open();
        break;
    }
  }
  ASSERT_TRUE(w->close().ok());
}

TEST(PropertyTest, AnyHistoryOfAppendsExtendsCommitsAndCheckpointsEqualsWritingInOneGo) {
  for (uint64_t seed = 1; seed <= 12; ++seed) {
    std::mt19937_64 rng(seed);
    std::vector<Op> ops;
    std::vector<int> appended, extendable;
    int next = 0;
    for (int i = 0; i < 40; ++i) {
      const auto r = rng() % 10;
      if (r < 5 || appended.empty()) {
        ops.push_back({Op::kAppend, next});
        appended.push_back(next);
        extendable.push_back(next++);
      } else if (r < 7 && !extendable.empty()) {
        const size_t k = rng() % extendable.size();
        ops.push_back({Op::kExtend, extendable[k]});
        extendable.erase(extendable.begin() + std::ptrdiff_t(k));
      } else if (r == 7) {
        ops.push_back({Op::kCommit});
      } else if (r == 8) {
        ops.push_back({Op::kReopen});
      } else {
        ops.push_back({Op::kCompact});
      }
    }
    // The same appends and extends in the same order, one writer session, one commit.
    std::vector<Op> one_go;
    for (const Op& op : ops)
      if (op.kind == Op::kAppend || op.kind == Op::kExtend) one_go.push_back(op);
    TempDir dir;
    WriterOptions history_options;
    history_options.commit_every_episodes = 1 + int(rng() % 3);
    history_options.checkpoint_every_commits = 1 + int(rng() % 4);
    history_options.keep_versions = 1 + int(rng() % 3);
    run_history(dir / "history", ops, history_options);
    WriterOptions one_options;
    one_options.commit_every_episodes = 1 << 20;
    run_history(dir / "one", one_go, one_options);
    ASSERT_EQ(observable(dir / "history"), observable(dir / "one")) << "seed " << seed;
    EXPECT_EQ(verify_index(dir / "history", [](const std::string& p) { ADD_FAILURE() << p; }), 0);
  }
}

// --- crashes during checkpoints and compaction ----------------------------------------------

/// Writes ep0..ep{n-1} with a checkpoint every other commit, skipping committed keys, then
/// compacts: a kill lands in commits, checkpoints, pruning and compaction alike.
void checkpointing_job(const fs::path& path, int episodes) {
  WriterOptions options;
  options.chunk_bytes = 2048;
  options.checkpoint_every_commits = 2;
  options.keep_versions = 2;
  write_or_exit(path, small_specs(), episodes, options);
  if (!compact_dataset(path).ok()) _exit(9);
}

TEST(CrashTest, KillsDuringCheckpointsAndCompactionLeaveTheLastCommitAndResumeIdentically) {
  constexpr int kEpisodes = 16;
  TempDir dir;
  const auto start = std::chrono::steady_clock::now();
  checkpointing_job(dir / "reference", kEpisodes);
  const auto job_us = std::chrono::duration_cast<std::chrono::microseconds>(
                          std::chrono::steady_clock::now() - start)
                          .count();
  const std::string reference = observable(dir / "reference");
  std::mt19937_64 rng(99);
  int interrupted = 0;
  for (int trial = 0; trial < 12; ++trial) {
    const fs::path path = dir / ("ds" + std::to_string(trial));
    for (int kill = 0; kill < 4; ++kill) {
      if (run_and_kill([&] { checkpointing_job(path, kEpisodes); }, rng, job_us)) ++interrupted;
      if (list_versions(path).empty()) continue;
      auto d = Dataset::open(path, {.version = -1, .cache_bytes = 0});
      ASSERT_TRUE(d.ok()) << d.status().message;
      for (const auto& e : (*d)->episodes()) {
        ASSERT_EQ(e.key, "ep" + std::to_string(e.index));
        expect_content(**d, small_specs(), e.index, int(e.index));
      }
    }
    checkpointing_job(path, kEpisodes);
    ASSERT_EQ(observable(path), reference) << "trial " << trial;
    std::vector<std::string> actions;
    ASSERT_TRUE(repair_dataset(path, [&](const std::string& a) { actions.push_back(a); }).ok());
    EXPECT_TRUE(uncommitted_files(path).empty());
    EXPECT_EQ(verify_index(path, [](const std::string& p) { ADD_FAILURE() << p; }), 0);
    EXPECT_EQ(observable(path), reference);
  }
  std::printf("%d of 48 kills interrupted the job (%lld us uninterrupted)\n", interrupted,
              static_cast<long long>(job_us));
  EXPECT_GE(interrupted, 6);
}

TEST(WriterTest, CommitEverySecondsCommitsOnceThatMuchTimePassed) {
  TempDir dir;
  WriterOptions options;
  options.commit_every_episodes = 1000;
  options.commit_every_seconds = 0.02;
  auto w = DatasetWriter::open(dir / "ds", options);
  ASSERT_TRUE(w.ok());
  for (const auto& s : small_specs()) ASSERT_TRUE((*w)->declare_stream(s).ok());
  for (int i = 0; i < 4; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(40));  // > commit_every_seconds
    auto ep = (*w)->begin_episode("ep" + std::to_string(i), {"actions", "depth/cam"});
    ASSERT_TRUE(ep.ok());
    for (const auto& s : small_specs()) {
      const auto bytes = content(s, uint64_t(i) * 1000 + s.name.size(), 3);
      ASSERT_TRUE((*ep)->append(s.name, bytes.data(), bytes.size()).ok());
    }
    ASSERT_TRUE((*ep)->finish().ok());
    EXPECT_EQ(list_versions(dir / "ds").size(), size_t(i + 1));  // committed by the clock
  }
  ASSERT_TRUE((*w)->close().ok());
}

}  // namespace
}  // namespace pmp::formats
