// Writer/reader round trips, versions, appends, statistics, bad input, corruption, crashes.
#include "pmp/formats/dataset.hpp"

#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <random>
#include <set>
#include <thread>

#include "dataset_fixtures.hpp"
#include "pmp/formats/codec.hpp"
#include "test_support.hpp"

namespace pmp::formats {
namespace {

namespace fs = std::filesystem;
using pmp::testing::TempDir;
using namespace pmp::formats::fixtures;

TEST(DatasetTest, EveryDtypeCodecAndFilterRoundTripsAcrossManyChunks) {
  std::vector<StreamSpec> specs;
  const DType dtypes[] = {DType::kUInt8, DType::kUInt16,  DType::kInt16,   DType::kInt32,
                          DType::kInt64, DType::kFloat16, DType::kFloat32, DType::kFloat64};
  const Codec codecs[] = {Codec::kNone, Codec::kZstd, Codec::kLz4};
  const Filter filters[] = {Filter::kNone, Filter::kShuffle, Filter::kDelta, Filter::kDeltaShuffle};
  int i = 0;
  for (DType dt : dtypes)
    for (Codec c : codecs)
      for (Filter f : filters) {
        std::vector<int64_t> shape = (i % 3 == 0)   ? std::vector<int64_t>{}
                                     : (i % 3 == 1) ? std::vector<int64_t>{5}
                                                    : std::vector<int64_t>{3, 2, 2};
        specs.push_back(
            spec("s" + std::to_string(i++) + "/" + std::string(dtype_name(dt)), dt, shape, c, f));
      }
  TempDir dir;
  WriterOptions options;
  options.chunk_bytes = 4096;  // many chunks per episode
  write_episodes(dir / "ds", specs, {0, 1, 37, 120}, options);
  auto d = Dataset::open(dir / "ds");
  ASSERT_TRUE(d.ok()) << d.status().message;
  ASSERT_EQ((*d)->episodes().size(), 4u);
  EXPECT_EQ((*d)->total_steps(), 158);
  for (int e = 0; e < 4; ++e) expect_content(**d, specs, e, e);
  EXPECT_GT((*d)->episodes()[3].blocks.at(specs[0].name).size(), 1u);
}

TEST(DatasetTest, ImageCodecsRoundTripLosslessStreamsExactly) {
  StreamSpec rgb = spec("rgb/static", DType::kUInt8, {12, 16, 3}, Codec::kPng);
  StreamSpec depth = spec("depth/static", DType::kUInt16, {12, 16}, Codec::kPng);
  depth.attrs = {{"depth_scale", 0.001}};
  StreamSpec mono = spec("mask/static", DType::kUInt8, {12, 16}, Codec::kPng);
  TempDir dir;
  write_episodes(dir / "ds", {rgb, depth, mono}, {9, 4});
  auto d = Dataset::open(dir / "ds");
  ASSERT_TRUE(d.ok()) << d.status().message;
  expect_content(**d, {rgb, depth, mono}, 0, 0);
  expect_content(**d, {rgb, depth, mono}, 1, 1);
  EXPECT_DOUBLE_EQ((*d)->stream("depth/static")->attrs.at("depth_scale").get<double>(), 0.001);
}

TEST(DatasetTest, RandomStepRangesAcrossChunkBordersMatchTheWholeEpisode) {
  std::vector<StreamSpec> specs = {
      spec("actions", DType::kFloat32, {7}),
      spec("pointmap/cam", DType::kFloat32, {4, 5, 3}, Codec::kLz4, Filter::kShuffle)};
  TempDir dir;
  WriterOptions options;
  options.chunk_bytes = 1000;
  write_episodes(dir / "ds", specs, {200}, options);
  for (size_t cache : {size_t(0), size_t(1) << 20}) {
    auto d = Dataset::open(dir / "ds", {.version = -1, .cache_bytes = cache});
    ASSERT_TRUE(d.ok());
    std::mt19937 rng(7);
    for (const auto& s : specs) {
      const auto whole = content(s, s.name.size(), 200);
      const auto sb = size_t(s.step_bytes());
      for (int trial = 0; trial < 300; ++trial) {
        int64_t a = rng() % 201, b = rng() % 201;
        if (a > b) std::swap(a, b);
        std::vector<uint8_t> out(size_t(b - a) * sb);
        Status st = (*d)->read(0, s.name, a, b, out.data(), out.size());
        ASSERT_TRUE(st.ok()) << st.message;
        ASSERT_TRUE(std::equal(out.begin(), out.end(), whole.begin() + a * int64_t(sb)))
            << s.name << " [" << a << "," << b << ")";
      }
    }
  }
}

TEST(DatasetTest, ConcurrentReadersGetTheSameBytes) {
  std::vector<StreamSpec> specs = {spec("state", DType::kFloat32, {16})};
  TempDir dir;
  WriterOptions options;
  options.chunk_bytes = 512;
  write_episodes(dir / "ds", specs, {300}, options);
  auto d = Dataset::open(dir / "ds", {.version = -1, .cache_bytes = 8192});
  ASSERT_TRUE(d.ok());
  const auto whole = content(specs[0], specs[0].name.size(), 300);
  std::atomic<int> mismatches{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t)
    threads.emplace_back([&, t] {
      std::mt19937 rng(t);
      std::vector<uint8_t> out(64 * 10);
      for (int i = 0; i < 500; ++i) {
        const int64_t a = rng() % 290;
        if (!(*d)->read(0, "state", a, a + 10, out.data(), out.size()).ok() ||
            !std::equal(out.begin(), out.end(), whole.begin() + a * 64))
          ++mismatches;
      }
    });
  for (auto& th : threads) th.join();
  EXPECT_EQ(mismatches.load(), 0);
}

TEST(DatasetTest, EpisodeWritersInParallelThreadsWriteWholeEpisodes) {
  const StreamSpec image = spec("rgb/cam", DType::kUInt8, {16, 16, 3});
  const StreamSpec state = spec("state", DType::kFloat32, {4});
  TempDir dir;
  WriterOptions options;
  options.chunk_bytes = 4096;  // many chunks per episode, so blocks of threads interleave
  options.commit_every_episodes = 3;
  options.checkpoint_every_commits = 1;  // the writer swaps its table while others write
  auto w = DatasetWriter::open(dir / "ds", options);
  ASSERT_TRUE(w.ok());
  ASSERT_TRUE((*w)->declare_stream(image).ok() && (*w)->declare_stream(state).ok());
  // The same key cannot be open twice.
  {
    auto a = (*w)->begin_episode("same", {"state"});
    ASSERT_TRUE(a.ok());
    auto b = (*w)->begin_episode("same", {"state"});
    ASSERT_FALSE(b.ok());
    EXPECT_NE(b.status().message.find("being written"), std::string::npos);
  }  // abandoned: the key is free again
  std::vector<std::thread> threads;
  std::atomic<int> failures{0};
  for (int t = 0; t < 4; ++t)
    threads.emplace_back([&, t] {
      for (int e = 0; e < 3; ++e) {
        const int id = 10 * t + e, steps = 40 + id;
        auto ep = (*w)->begin_episode("ep" + std::to_string(id), {"rgb/cam", "state"});
        if (!ep.ok()) {
          ++failures;
          continue;
        }
        const auto rgb = content(image, uint64_t(id), steps);
        const auto st = content(state, uint64_t(id) + 1000, steps);
        for (int s = 0; s < steps; ++s)  // step by step, interleaving with other threads
          if (!(*ep)->append("rgb/cam", rgb.data() + s * 768, 768).ok() ||
              !(*ep)->append("state", st.data() + s * 16, 16).ok())
            ++failures;
        if (!(*ep)->finish().ok()) ++failures;
      }
    });
  for (auto& th : threads) th.join();
  ASSERT_EQ(failures.load(), 0);
  ASSERT_TRUE((*w)->close().ok());
  auto d = Dataset::open(dir / "ds");
  ASSERT_TRUE(d.ok());
  ASSERT_EQ((*d)->episodes().size(), 12u);
  for (const auto& e : (*d)->episodes()) {
    const int id = std::stoi(e.key.substr(2));
    ASSERT_EQ(e.num_steps, 40 + id);
    auto rgb = (*d)->read_array(e.index, "rgb/cam");
    auto st = (*d)->read_array(e.index, "state");
    ASSERT_TRUE(rgb.ok() && st.ok());
    EXPECT_EQ(rgb->bytes, content(image, uint64_t(id), e.num_steps)) << e.key;
    EXPECT_EQ(st->bytes, content(state, uint64_t(id) + 1000, e.num_steps)) << e.key;
  }
  EXPECT_EQ((*d)->verify([](const std::string& p) { ADD_FAILURE() << p; }), 0);
}

TEST(DatasetTest, AppendingMakesANewVersionWhileOldReadersKeepReadingTheirs) {
  std::vector<StreamSpec> specs = {spec("actions", DType::kFloat32, {3})};
  TempDir dir;
  write_episodes(dir / "ds", specs, {10, 11});
  auto v_old = Dataset::open(dir / "ds");
  ASSERT_TRUE(v_old.ok());
  const int64_t old_version = (*v_old)->version();
  write_episodes(dir / "ds", specs, {12}, {}, /*first_index=*/2);
  auto v_new = Dataset::open(dir / "ds");
  ASSERT_TRUE(v_new.ok());
  EXPECT_GT((*v_new)->version(), old_version);
  EXPECT_EQ((*v_old)->episodes().size(), 2u);
  EXPECT_EQ((*v_new)->episodes().size(), 3u);
  expect_content(**v_old, specs, 1, 1);
  expect_content(**v_new, specs, 2, 2);
  auto pinned = Dataset::open(dir / "ds", {.version = old_version});
  ASSERT_TRUE(pinned.ok()) << pinned.status().message;
  EXPECT_EQ((*pinned)->episodes().size(), 2u);
  EXPECT_EQ(list_versions(dir / "ds").back(), (*v_new)->version());
}

TEST(DatasetTest, ExtendingAnEpisodeAddsAStreamAndKeepsTheSourceStreams) {
  std::vector<StreamSpec> specs = {spec("depth/cam", DType::kFloat32, {4, 4})};
  TempDir dir;
  write_episodes(dir / "ds", specs, {6, 7});
  StreamSpec extra =
      spec("pointmap/cam", DType::kFloat16, {4, 4, 3}, Codec::kZstd, Filter::kShuffle);
  {
    auto w = DatasetWriter::open(dir / "ds");
    ASSERT_TRUE(w.ok());
    ASSERT_TRUE((*w)->declare_stream(extra).ok());
    for (int e = 0; e < 2; ++e) {
      auto ep = (*w)->extend_episode(e, {extra.name});
      ASSERT_TRUE(ep.ok()) << ep.status().message;
      const auto bytes = content(extra, uint64_t(e) * 1000 + extra.name.size(), 6 + e);
      ASSERT_TRUE((*ep)->append(extra.name, bytes.data(), bytes.size()).ok());
      ASSERT_TRUE((*ep)->finish().ok());
    }
    auto again = (*w)->extend_episode(0, {extra.name});
    EXPECT_EQ(again.status().code, StatusCode::kAlreadyExists);
    ASSERT_TRUE((*w)->close().ok());
  }
  auto d = Dataset::open(dir / "ds");
  ASSERT_TRUE(d.ok());
  for (int e = 0; e < 2; ++e) expect_content(**d, {specs[0], extra}, e, e);
  EXPECT_EQ((*d)->manifest().stats.at(extra.name).channels.size(), 3u);
}

TEST(DatasetTest, StatisticsMergedOverAppendsMatchADirectComputation) {
  std::vector<StreamSpec> specs = {spec("actions", DType::kFloat32, {4})};
  TempDir dir;
  write_episodes(dir / "ds", specs, {50, 17});
  write_episodes(dir / "ds", specs, {33}, {}, 2);
  write_episodes(dir / "ds", specs, {8, 90}, {}, 3);
  auto d = Dataset::open(dir / "ds");
  ASSERT_TRUE(d.ok());
  const auto& stats = (*d)->manifest().stats.at("actions");
  ASSERT_EQ(stats.channels.size(), 4u);
  for (int c = 0; c < 4; ++c) {
    std::vector<double> values;
    for (int e = 0; e < 5; ++e) {
      auto a = (*d)->read_array(e, "actions");
      ASSERT_TRUE(a.ok());
      auto f = a->as<float>();
      for (size_t i = size_t(c); i < f.size(); i += 4) values.push_back(f[i]);
    }
    double mean = 0;
    for (double v : values) mean += v;
    mean /= double(values.size());
    double var = 0;
    for (double v : values) var += (v - mean) * (v - mean);
    var /= double(values.size());
    const auto& ch = stats.channels[size_t(c)];
    EXPECT_EQ(ch.count, values.size());
    EXPECT_NEAR(ch.mean, mean, 1e-9 * std::max(1.0, std::abs(mean)));
    EXPECT_NEAR(ch.std(), std::sqrt(var), 1e-9 * std::max(1.0, std::sqrt(var)));
    EXPECT_EQ(ch.min, *std::min_element(values.begin(), values.end()));
    EXPECT_EQ(ch.max, *std::max_element(values.begin(), values.end()));
    std::sort(values.begin(), values.end());
    const double median = values[size_t(0.5 * double(values.size() - 1))];
    EXPECT_NEAR(ch.sketch.quantile(0.5), median, 0.011 * std::abs(median) + 1e-6);
  }
}

TEST(DatasetTest, BadWritesAreRejectedWithMessagesNamingTheStream) {
  TempDir dir;
  auto w = DatasetWriter::open(dir / "ds");
  ASSERT_TRUE(w.ok());
  EXPECT_FALSE((*w)->declare_stream(spec("rgb/cam", DType::kFloat32, {4, 4, 3})).ok());
  EXPECT_FALSE((*w)->declare_stream(spec("bad name!", DType::kFloat32, {4})).ok());
  ASSERT_TRUE((*w)->declare_stream(spec("actions", DType::kFloat32, {4})).ok());
  ASSERT_TRUE((*w)->declare_stream(spec("state", DType::kFloat32, {2})).ok());
  Status redeclare = (*w)->declare_stream(spec("actions", DType::kFloat32, {5}));
  EXPECT_FALSE(redeclare.ok());
  EXPECT_NE(redeclare.message.find("actions"), std::string::npos);
  EXPECT_FALSE((*w)->begin_episode("e", {"nope"}).ok());
  {
    auto ep = (*w)->begin_episode("e", {"actions", "state"});
    ASSERT_TRUE(ep.ok());
    float v[5] = {};
    Status s = (*ep)->append("actions", v, sizeof v);  // 5 floats: not whole 4-float steps
    EXPECT_EQ(s.code, StatusCode::kInvalidArgument);
    EXPECT_NE(s.message.find("'actions'"), std::string::npos) << s.message;
    EXPECT_NE(s.message.find("'e'"), std::string::npos) << s.message;
    ASSERT_TRUE((*ep)->append("actions", v, 4 * sizeof(float)).ok());
    Status mismatch = (*ep)->finish();  // state has 0 steps, actions 1
    EXPECT_EQ(mismatch.code, StatusCode::kInvalidArgument);
    EXPECT_NE(mismatch.message.find("state"), std::string::npos);
  }
  {
    auto ep = (*w)->begin_episode("e2", {"actions"});
    ASSERT_TRUE(ep.ok());
    float v[4] = {};
    ASSERT_TRUE((*ep)->append("actions", v, sizeof v).ok());
    (*ep)->set_language({{0, 3, "too long", "t", {}}});
    EXPECT_FALSE((*ep)->finish().ok());
  }
  ASSERT_TRUE((*w)->close().ok());
  auto d = Dataset::open(dir / "ds");
  ASSERT_TRUE(d.ok());
  EXPECT_TRUE((*d)->episodes().empty());  // nothing half-written became visible
}

TEST(DatasetTest, BadReadsAreRejected) {
  std::vector<StreamSpec> specs = {spec("actions", DType::kFloat32, {2})};
  TempDir dir;
  write_episodes(dir / "ds", specs, {5});
  auto d = Dataset::open(dir / "ds");
  ASSERT_TRUE(d.ok());
  std::vector<uint8_t> buf(64);
  EXPECT_EQ((*d)->read(3, "actions", 0, 1, buf.data(), 8).code, StatusCode::kNotFound);
  EXPECT_EQ((*d)->read(0, "state", 0, 1, buf.data(), 8).code, StatusCode::kNotFound);
  EXPECT_EQ((*d)->read(0, "actions", 2, 6, buf.data(), 32).code, StatusCode::kInvalidArgument);
  EXPECT_EQ((*d)->read(0, "actions", 0, 2, buf.data(), 8).code, StatusCode::kInvalidArgument);
  EXPECT_EQ(Dataset::open(dir / "missing").status().code, StatusCode::kNotFound);
}

TEST(DatasetTest, ASecondWriterIsTurnedAwayWhileTheFirstHoldsTheLock) {
  TempDir dir;
  auto first = DatasetWriter::open(dir / "ds");
  ASSERT_TRUE(first.ok());
  auto second = DatasetWriter::open(dir / "ds");
  EXPECT_EQ(second.status().code, StatusCode::kBusy);
  ASSERT_TRUE((*first)->close().ok());
  EXPECT_TRUE(DatasetWriter::open(dir / "ds").ok());
}

/// The newest committed index file: versions/v<N>.pmpm (format 1) or log/v<N>.pmpl.
fs::path newest_index_file(const fs::path& ds, int format) {
  const auto versions = list_versions(ds);
  char name[32];
  std::snprintf(name, sizeof name, format == 1 ? "versions/v%08lld.pmpm" : "log/v%08lld.pmpl",
                static_cast<long long>(versions.back()));
  return ds / name;
}

TEST(DatasetTest, AManifestOrLogRecordFromANewerFormatVersionIsRefused) {
  std::vector<StreamSpec> specs = {spec("actions", DType::kFloat32, {2})};
  for (int format : {1, 2}) {
    TempDir dir;
    WriterOptions options;
    options.format_version = format;
    write_episodes(dir / "ds", specs, {3}, options);
    const fs::path file = newest_index_file(dir / "ds", format);
    std::ifstream in(file, std::ios::binary);
    std::string text((std::istreambuf_iterator<char>(in)), {});
    in.close();
    const std::string body = text.substr(text.find('\n') + 1);
    char header[96];
    std::snprintf(header, sizeof header, "%s %d %zu %08x\n", format == 1 ? "PMPM" : "PMPL",
                  kFormatVersion + 1, body.size(), crc32c(body.data(), body.size()));
    std::ofstream(file, std::ios::binary | std::ios::trunc) << header << body;
    auto d = Dataset::open(dir / "ds");
    EXPECT_EQ(d.status().code, StatusCode::kUnsupported) << format;
    EXPECT_NE(d.status().message.find("newer"), std::string::npos) << d.status().message;
  }
}

TEST(DatasetTest, EpisodeContextNamesDatasetIndexAndKey) {
  EXPECT_EQ(episode_label(3, "pick-7"), "episode 3 ('pick-7')");
  EXPECT_EQ(episode_context(fs::path("/data/ds"), 3, "pick-7"),
            "dataset /data/ds: episode 3 ('pick-7')");
  std::vector<StreamSpec> specs = {spec("actions", DType::kFloat32, {2})};
  TempDir dir;
  write_episodes(dir / "ds", specs, {3, 2});
  auto d = Dataset::open(dir / "ds");
  ASSERT_TRUE(d.ok());
  const EpisodeInfo& e = (*d)->episodes()[1];
  EXPECT_EQ(episode_context(**d, e), "dataset " + (dir / "ds").string() + ": episode 1 ('ep1')");
}

TEST(DatasetTest, AMissingDataFileIsNamedWithEpisodeStreamAndChunk) {
  std::vector<StreamSpec> specs = {spec("actions", DType::kFloat32, {2})};
  TempDir dir;
  write_episodes(dir / "ds", specs, {3});
  for (const auto& f : fs::directory_iterator(dir / "ds" / "data")) fs::remove(f.path());
  auto d = Dataset::open(dir / "ds");
  ASSERT_TRUE(d.ok());
  auto a = (*d)->read_array(0, "actions");
  ASSERT_FALSE(a.ok());
  const std::string& m = a.status().message;
  EXPECT_NE(m.find("episode 0 ('ep0')"), std::string::npos) << m;
  EXPECT_NE(m.find("'actions'"), std::string::npos) << m;
  EXPECT_NE(m.find("steps [0, 3)"), std::string::npos) << m;
  EXPECT_NE(m.find("missing"), std::string::npos) << m;
  std::vector<std::string> problems;
  EXPECT_EQ((*d)->verify([&](const std::string& p) { problems.push_back(p); }), 1);
}

// --- corruption --------------------------------------------------------------------------------

/// Copies a dataset directory.

/// True if opening or fully reading (and verifying) the dataset reports a problem.
bool detects_problem(const fs::path& path, const std::vector<StreamSpec>& specs) {
  auto d = Dataset::open(path, {.version = -1, .cache_bytes = 0});
  if (!d.ok()) return true;
  if ((*d)->verify([](const std::string&) {}) > 0) return true;
  for (const auto& e : (*d)->episodes())
    for (const auto& s : specs)
      if (!(*d)->read_array(e.index, s.name).ok()) return true;
  return false;
}

class CorruptionTest : public ::testing::Test {
 protected:
  void SetUp() override {
    specs_ = {spec("actions", DType::kFloat32, {7}),
              spec("rgb/cam", DType::kUInt8, {8, 8, 3}, Codec::kPng),
              spec("depth/cam", DType::kFloat32, {8, 8}, Codec::kZstd, Filter::kShuffle),
              spec("timestamp", DType::kInt64, {}, Codec::kLz4, Filter::kDelta)};
    WriterOptions options;
    options.chunk_bytes = 2048;
    options.keep_versions = 1;  // a single manifest, so a damaged one cannot fall back
    write_episodes(dir_ / "pristine", specs_, {12, 20}, options);
  }
  TempDir dir_;
  std::vector<StreamSpec> specs_;
};

TEST_F(CorruptionTest, EveryFlippedBitInAnyFileIsDetected) {
  const auto files = files_of(dir_ / "pristine");
  ASSERT_GE(files.size(), 2u);
  std::mt19937_64 rng(42);
  int cases = 0;
  for (int trial = 0; trial < 300; ++trial) {
    copy_tree(dir_ / "pristine", dir_ / "work");
    const auto rel = fs::relative(files[rng() % files.size()], dir_ / "pristine");
    const fs::path target = dir_ / "work" / rel;
    std::fstream f(target, std::ios::in | std::ios::out | std::ios::binary);
    const auto size = fs::file_size(target);
    const auto offset = static_cast<std::streamoff>(rng() % size);
    f.seekg(offset);
    char c = 0;
    f.read(&c, 1);
    c = static_cast<char>(c ^ (1 << (rng() % 8)));
    f.seekp(offset);
    f.write(&c, 1);
    f.close();
    ASSERT_TRUE(detects_problem(dir_ / "work", specs_))
        << "undetected bit flip in " << rel << " at offset " << offset;
    ++cases;
  }
  EXPECT_EQ(cases, 300);
}

TEST_F(CorruptionTest, EveryTruncationOfAnyFileIsDetected) {
  const auto files = files_of(dir_ / "pristine");
  std::mt19937_64 rng(43);
  for (int trial = 0; trial < 150; ++trial) {
    copy_tree(dir_ / "pristine", dir_ / "work");
    const auto rel = fs::relative(files[rng() % files.size()], dir_ / "pristine");
    const fs::path target = dir_ / "work" / rel;
    const auto size = fs::file_size(target);
    const auto new_size = rng() % size;
    fs::resize_file(target, new_size);
    ASSERT_TRUE(detects_problem(dir_ / "work", specs_))
        << "undetected truncation of " << rel << " to " << new_size << " bytes";
  }
}

TEST_F(CorruptionTest, ABitFlipInABlockIsReportedWithItsEpisodeStreamAndFile) {
  copy_tree(dir_ / "pristine", dir_ / "work");
  auto d = Dataset::open(dir_ / "work");
  ASSERT_TRUE(d.ok());
  const BlockRef b = (*d)->episodes()[1].blocks.at("depth/cam").back();
  const fs::path file = dir_ / "work" / "data" / (*d)->manifest().files[b.file];
  {
    std::fstream f(file, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(static_cast<std::streamoff>(b.offset + b.size / 2));
    f.put('\x5a');
  }
  auto fresh = Dataset::open(dir_ / "work", {.version = -1, .cache_bytes = 0});
  ASSERT_TRUE(fresh.ok());
  auto a = (*fresh)->read_array(1, "depth/cam");
  ASSERT_FALSE(a.ok());
  EXPECT_EQ(a.status().code, StatusCode::kCorrupt);
  const std::string& m = a.status().message;
  EXPECT_NE(m.find("episode 1 ('ep1')"), std::string::npos) << m;
  EXPECT_NE(m.find("stream 'depth/cam'"), std::string::npos) << m;
  EXPECT_NE(m.find((*d)->manifest().files[b.file]), std::string::npos) << m;
  EXPECT_NE(m.find("checksum"), std::string::npos) << m;
}

// --- crashes -----------------------------------------------------------------------------------

/// The job a crash test interrupts: writes episodes ep0..ep{n-1}, skipping committed ones.
void resumable_job(const fs::path& path, const std::vector<StreamSpec>& specs, int episodes) {
  WriterOptions options;
  options.chunk_bytes = 4096;
  write_or_exit(path, specs, episodes, options);
}

TEST(CrashTest, AWriterKilledAtRandomPointsAlwaysLeavesTheLastCommitAndResumes) {
  const std::vector<StreamSpec> specs = {
      spec("actions", DType::kFloat32, {7}),
      spec("depth/cam", DType::kFloat32, {32, 32}, Codec::kZstd, Filter::kShuffle)};
  constexpr int kEpisodes = 12;
  TempDir dir;
  std::mt19937_64 rng(2024);
  // Kill moments are spread over the time an uninterrupted job takes.
  const auto start = std::chrono::steady_clock::now();
  resumable_job(dir / "reference", specs, kEpisodes);
  const auto job_us = std::chrono::duration_cast<std::chrono::microseconds>(
                          std::chrono::steady_clock::now() - start)
                          .count();
  int interrupted = 0;  // kills that found the job unfinished
  std::set<size_t> seen_episode_counts;
  for (int trial = 0; trial < 25; ++trial) {
    const fs::path path = dir / ("ds" + std::to_string(trial));
    // Kill the job at random moments, several times, then let it finish.
    for (int kill = 0; kill < 4; ++kill) {
      if (run_and_kill([&] { resumable_job(path, specs, kEpisodes); }, rng, job_us)) ++interrupted;
      // Whatever happened, the dataset opens at a committed version whose episodes are intact.
      if (list_versions(path).empty()) continue;
      auto d = Dataset::open(path, {.version = -1, .cache_bytes = 0});
      ASSERT_TRUE(d.ok()) << d.status().message;
      seen_episode_counts.insert((*d)->episodes().size());
      for (const auto& e : (*d)->episodes()) {
        ASSERT_EQ(e.key, "ep" + std::to_string(e.index));
        expect_content(**d, specs, e.index, int(e.index));
      }
      ASSERT_EQ((*d)->verify([](const std::string& p) { ADD_FAILURE() << p; }), 0);
    }
    resumable_job(path, specs, kEpisodes);
    auto d = Dataset::open(path);
    ASSERT_TRUE(d.ok()) << d.status().message;
    ASSERT_EQ((*d)->episodes().size(), size_t(kEpisodes));
    for (int e = 0; e < kEpisodes; ++e) expect_content(**d, specs, e, e);
    // What the killed runs left is reported, and repair removes it without touching the data.
    std::vector<std::string> actions;
    ASSERT_TRUE(repair_dataset(path, [&](const std::string& a) { actions.push_back(a); }).ok());
    EXPECT_TRUE(uncommitted_files(path).empty());
    auto repaired = Dataset::open(path);
    ASSERT_TRUE(repaired.ok());
    for (int e = 0; e < kEpisodes; ++e) expect_content(**repaired, specs, e, e);
  }
  std::printf(
      "%d of 100 kills interrupted the job (%lld us uninterrupted); %zu distinct "
      "committed episode counts seen\n",
      interrupted, static_cast<long long>(job_us), seen_episode_counts.size());
  EXPECT_GE(interrupted, 10);                 // else the kills came too late to test anything
  EXPECT_GE(seen_episode_counts.size(), 3u);  // kills landed at many points of the job
}

TEST(RepairTest, AnUnreadableNewestManifestOrLogRecordIsSetAsideSoThePreviousVersionOpens) {
  std::vector<StreamSpec> specs = {spec("actions", DType::kFloat32, {2})};
  for (int format : {1, 2}) {
    TempDir dir;
    WriterOptions options;
    options.format_version = format;
    write_episodes(dir / "ds", specs, {3, 4}, options);  // one commit per episode: versions 1..3
    const auto versions = list_versions(dir / "ds");
    ASSERT_GE(versions.size(), 2u);
    const fs::path newest = newest_index_file(dir / "ds", format);
    fs::resize_file(newest, fs::file_size(newest) / 2);
    EXPECT_EQ(Dataset::open(dir / "ds").status().code, StatusCode::kCorrupt);
    std::vector<std::string> actions;
    ASSERT_TRUE(
        repair_dataset(dir / "ds", [&](const std::string& a) { actions.push_back(a); }).ok());
    ASSERT_FALSE(actions.empty());
    EXPECT_NE(actions.front().find("moved unreadable"), std::string::npos) << actions.front();
    EXPECT_NE(actions.front().find(newest.filename().string()), std::string::npos)
        << actions.front();
    auto d = Dataset::open(dir / "ds");
    ASSERT_TRUE(d.ok()) << d.status().message;
    EXPECT_EQ((*d)->version(), versions[versions.size() - 2]);
  }
}

}  // namespace
}  // namespace pmp::formats
