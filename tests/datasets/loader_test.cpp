// The streaming reader end to end: windows and pads, every sample once, shards, resumption
// with 1 and 2 workers, errors, normalisation, language, on-the-fly point maps, augmentation.
#include "pmp/datasets/loader.hpp"

#include <gtest/gtest.h>

#include <chrono>
#include <fstream>
#include <future>
#include <map>
#include <set>

#include "datasets/loader_fixtures.hpp"
#include "pmp/datasets/augment.hpp"
#include "pmp/preprocess/normalizers.hpp"
#include "pmp/preprocess/pointmap.hpp"
#include "test_support.hpp"

namespace pmp::datasets {
namespace {

namespace fs = std::filesystem;
using pmp::testing::TempDir;
using testing::drain;
using testing::fingerprint;
using testing::id_config;

const std::vector<int64_t> kSteps = {9, 5, 12, 3, 7};

class LoaderTest : public ::testing::Test {
 protected:
  void SetUp() override { testing::write_id_dataset(path(), kSteps, 4); }
  fs::path path() const { return dir_ / "ds"; }
  std::unique_ptr<Loader> open(const LoaderConfig& c, std::optional<Position> start = {}) {
    auto l = Loader::open(path(), c, start);
    EXPECT_TRUE(l.ok()) << l.status().message;
    return l.ok() ? std::move(l).value() : nullptr;
  }
  TempDir dir_;
};

TEST_F(LoaderTest, EverySampleExactlyOncePerEpochInEveryMode) {
  for (auto mode : {ShuffleMode::kNone, ShuffleMode::kChunkBuffer, ShuffleMode::kFullRandom}) {
    for (int workers : {1, 2}) {
      LoaderConfig c = id_config(4, workers);
      c.shuffle = mode;
      c.epochs = 2;
      auto loader = open(c);
      ASSERT_TRUE(loader);
      std::map<int64_t, std::set<std::pair<int64_t, int64_t>>> per_epoch;
      for (const Batch& b : drain(*loader)) {
        const auto id = b.at("id").as<int64_t>();  // {B, 2, 2}: history 2 of (episode, step)
        for (int64_t i = 0; i < b.size; ++i) {
          const int64_t e = id[size_t(i * 4 + 2)], t = id[size_t(i * 4 + 3)];  // offset 0
          EXPECT_EQ(e, b.samples[size_t(i)].episode);
          EXPECT_EQ(t, b.samples[size_t(i)].step);
          EXPECT_TRUE(per_epoch[b.epoch].insert({e, t}).second) << "duplicate " << e << "," << t;
        }
      }
      ASSERT_EQ(per_epoch.size(), 2u);
      for (const auto& [epoch, seen] : per_epoch) {
        EXPECT_EQ(seen.size(), size_t(9 + 5 + 12 + 3 + 7)) << int(mode) << " " << epoch;
      }
    }
  }
}

TEST_F(LoaderTest, WindowsStayInTheirEpisodeAndPadAtBothEnds) {
  LoaderConfig c = id_config(5, 2, /*history=*/3, /*chunk=*/4);
  c.shuffle = ShuffleMode::kFullRandom;
  auto loader = open(c);
  ASSERT_TRUE(loader);
  int64_t starts = 0, ends = 0;
  for (const Batch& b : drain(*loader)) {
    const auto id = b.at("id").as<int64_t>();             // {B, 3, 2}
    const auto id_pad = b.at("id_is_pad").as<uint8_t>();  // {B, 3}
    const auto act = b.at("actions").as<float>();         // {B, 4, 3}
    const auto act_pad = b.at("actions_is_pad").as<uint8_t>();
    const auto obs = b.at("obs").as<uint8_t>();  // {B, 3, 4, 4}
    ASSERT_EQ(b.at("id").shape, (std::vector<int64_t>{b.size, 3, 2}));
    ASSERT_EQ(b.at("obs").shape, (std::vector<int64_t>{b.size, 3, 4, 4}));
    for (int64_t i = 0; i < b.size; ++i) {
      const auto [e, t] = b.samples[size_t(i)];
      const int64_t n = kSteps[size_t(e)];
      for (int64_t j = 0; j < 3; ++j) {  // offsets -2, -1, 0
        const int64_t want = t - 2 + j;
        const int64_t clamped = std::max<int64_t>(want, 0);
        EXPECT_EQ(id[size_t((i * 3 + j) * 2)], e);
        EXPECT_EQ(id[size_t((i * 3 + j) * 2 + 1)], clamped);
        EXPECT_EQ(id_pad[size_t(i * 3 + j)], want < 0 ? 1 : 0);
        EXPECT_EQ(obs[size_t((i * 3 + j) * 16 + 5)], uint8_t(clamped % 251));
      }
      for (int64_t j = 0; j < 4; ++j) {  // offsets 0..3
        const int64_t want = t + j;
        const int64_t clamped = std::min(want, n - 1);
        EXPECT_EQ(act[size_t((i * 4 + j) * 3)], float(e));
        EXPECT_EQ(act[size_t((i * 4 + j) * 3 + 1)], float(clamped));
        EXPECT_EQ(act_pad[size_t(i * 4 + j)], want >= n ? 1 : 0);
      }
      starts += t == 0;
      ends += t == n - 1;
    }
  }
  EXPECT_EQ(starts, int64_t(kSteps.size()));
  EXPECT_EQ(ends, int64_t(kSteps.size()));
}

TEST_F(LoaderTest, RankShardsAreDisjointAndComplete) {
  for (int world : {2, 3}) {
    std::set<std::pair<int64_t, int64_t>> all;
    int64_t total = 0;
    for (int rank = 0; rank < world; ++rank) {
      LoaderConfig c = id_config(4, 2);
      c.world_size = world;
      c.rank = rank;
      auto loader = open(c);
      ASSERT_TRUE(loader);
      for (const Batch& b : drain(*loader))
        for (const auto& s : b.samples) {
          EXPECT_TRUE(all.insert({s.episode, s.step}).second) << "rank " << rank;
          ++total;
        }
      EXPECT_EQ(loader->total_samples(), 36);
    }
    EXPECT_EQ(total, 36) << world;
    EXPECT_EQ(all.size(), 36u);
  }
}

TEST_F(LoaderTest, RestoredPositionContinuesTheSameSequenceWithAnyWorkerCount) {
  LoaderConfig c = id_config(5, 1);
  c.epochs = 3;
  auto reference = open(c);
  ASSERT_TRUE(reference);
  std::vector<uint64_t> want;
  std::vector<Position> after;
  while (auto b = reference->next()) {
    want.push_back(fingerprint(*b));
    after.push_back(reference->position());
  }
  ASSERT_EQ(want.size(), size_t(3 * ((36 + 4) / 5)));
  EXPECT_EQ(after[7], (Position{0, 1, 0}));  // end of epoch 0 rolls over to epoch 1
  for (int workers : {1, 2}) {
    c.workers = workers;
    auto full = open(c);
    std::vector<uint64_t> got;
    for (const Batch& b : drain(*full)) got.push_back(fingerprint(b));
    EXPECT_EQ(got, want) << workers << " workers";
    for (size_t cut : {size_t(3), size_t(8), size_t(12)}) {
      const Position p = Position::from_json(after[cut - 1].to_json()).value();
      auto resumed = open(c, p);
      ASSERT_TRUE(resumed);
      std::vector<uint64_t> rest;
      for (const Batch& b : drain(*resumed)) rest.push_back(fingerprint(b));
      EXPECT_EQ(rest, std::vector<uint64_t>(want.begin() + long(cut), want.end()))
          << workers << " workers, cut " << cut;
    }
  }
  // A position in the middle of a batch continues from that sample.
  c.workers = 2;
  auto mid = open(c, Position{0, 0, 7});
  auto b = mid->next();
  ASSERT_TRUE(b);
  EXPECT_EQ(b->first_sample, 7);
  auto wrong_seed = Loader::open(path(), c, Position{1, 0, 0});
  EXPECT_FALSE(wrong_seed.ok());
}

TEST_F(LoaderTest, DropLastAndBatchCounts) {
  LoaderConfig c = id_config(5, 2);
  c.drop_last = true;
  auto loader = open(c);
  ASSERT_TRUE(loader);
  EXPECT_EQ(loader->batches_per_epoch(), 7);
  const auto batches = drain(*loader);
  ASSERT_EQ(batches.size(), 7u);
  for (const auto& b : batches) EXPECT_EQ(b.size, 5);
  EXPECT_TRUE(batches.back().last_in_epoch);
}

TEST_F(LoaderTest, ACorruptChunkSurfacesAsAnErrorAndDoesNotHang) {
  // Flip bytes in the block holding steps [4, 8) of "obs" in episode 2.
  {
    auto ds = formats::Dataset::open(path());
    ASSERT_TRUE(ds.ok());
    const auto& e = (*ds)->episodes()[2];
    const formats::BlockRef& b = e.blocks.at("obs")[1];
    const fs::path file = path() / "data" / (*ds)->manifest().files[b.file];
    std::fstream f(file, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(std::streamoff(b.offset + b.size / 2));
    const char garbage[2] = {'\x5a', '\xa5'};
    f.write(garbage, 2);
  }
  for (int workers : {1, 2}) {
    auto run = std::async(std::launch::async, [&] {
      LoaderConfig c = id_config(3, workers);
      c.epochs = 0;  // endless: only the error can end it
      auto loader = Loader::open(path(), c);
      if (!loader.ok()) return std::string("open failed: ") + loader.status().message;
      std::string message;
      try {
        for (int i = 0; i < 1000; ++i) (*loader)->next();
        return std::string("no error after 1000 batches");
      } catch (const LoaderError& e) {
        message = e.what();
      }
      try {  // stays failed
        (*loader)->next();
        return std::string("second next() returned");
      } catch (const LoaderError&) {
      }
      return message;  // ~Loader joins the workers
    });
    ASSERT_EQ(run.wait_for(std::chrono::seconds(30)), std::future_status::ready)
        << "loader hung after a corrupt chunk";
    const std::string message = run.get();
    for (const char* part :
         {"dataset ", "episode 2 ('ep2')", "stream 'obs'", "chunk steps [4, 8)", "checksum"})
      EXPECT_NE(message.find(part), std::string::npos) << part << " not in: " << message;
  }
}

TEST_F(LoaderTest, BadConfigurationsAreNamed) {
  struct Case {
    std::function<void(LoaderConfig&)> change;
    std::string says;
  };
  const Case cases[] = {
      {[](LoaderConfig& c) { c.observations = {"rgb/static"}; },
       "loader key 'rgb/static': no such stream"},
      {[](LoaderConfig& c) { c.observations = {"pointmap/static"}; },
       "needs a float32 or uint16 [H,W] stream 'depth/static'"},
      {[](LoaderConfig& c) { c.normalize["actions"] = NormMode::kMinMax; },
       "stores no normalizers"},
      {[](LoaderConfig& c) { c.normalize["obs"] = NormMode::kMinMax; },
       "'normalize.obs': key is uint8; only float keys are normalised"},
      {[](LoaderConfig& c) { c.episode_indices = {99}; }, "names episode 99"},
      {[](LoaderConfig& c) {
         c.world_size = 64;
         c.rank = 0;
       },
       "none for rank 0 of 64"},
      {[](LoaderConfig& c) {
         c.batch_size = 40;
         c.drop_last = true;
       },
       "fewer than batch_size 40"},
  };
  for (const auto& k : cases) {
    LoaderConfig c = id_config(4, 1);
    k.change(c);
    auto l = Loader::open(path(), c);
    ASSERT_FALSE(l.ok()) << k.says;
    EXPECT_NE(l.status().message.find(k.says), std::string::npos) << l.status().message;
  }
}

TEST_F(LoaderTest, NormalisationRoundTripsThroughTheInverse) {
  {
    auto ds = formats::Dataset::open(path());
    auto n = preprocess::compute_normalizers(**ds, {"actions"});
    ASSERT_TRUE(n.ok()) << n.status().message;
    ASSERT_TRUE(preprocess::store_normalizers(path(), *n).ok());
  }
  // uint8 keys cannot be normalised.
  LoaderConfig bad = id_config(4, 1);
  bad.normalize["obs"] = NormMode::kMinMax;
  auto l = Loader::open(path(), bad);
  ASSERT_FALSE(l.ok());
  EXPECT_NE(l.status().message.find("only float keys"), std::string::npos);

  for (auto mode : {NormMode::kMinMax, NormMode::kMeanStd}) {
    LoaderConfig c = id_config(6, 2);
    c.shuffle = ShuffleMode::kNone;
    c.normalize["actions"] = mode;
    auto loader = open(c);
    ASSERT_TRUE(loader);
    // The inverse survives serialisation (a checkpoint carries it to the policy).
    const auto inverse = Normalization::from_json(loader->normalization().to_json()).value();
    float lo = 1e9f, hi = -1e9f;
    for (const Batch& b : drain(*loader)) {
      const Tensor& t = b.at("actions");
      std::vector<float> values(t.as<float>().begin(), t.as<float>().end());
      for (float v : values) {
        lo = std::min(lo, v);
        hi = std::max(hi, v);
      }
      inverse.invert("actions", values);
      for (int64_t i = 0; i < b.size; ++i) {
        const auto [e, s] = b.samples[size_t(i)];
        for (int64_t j = 0; j < 3; ++j) {
          const float step = float(std::min<int64_t>(s + j, kSteps[size_t(e)] - 1));
          const float* row = values.data() + (i * 3 + j) * 3;
          EXPECT_NEAR(row[0], float(e), 1e-4);
          EXPECT_NEAR(row[1], step, 1e-4);
          EXPECT_NEAR(row[2], float(e) * 1000 + step, 2e-3);
        }
      }
    }
    if (mode == NormMode::kMinMax) {
      EXPECT_NEAR(lo, -1.0f, 1e-5);
      EXPECT_NEAR(hi, 1.0f, 1e-5);
    }
  }
}

TEST_F(LoaderTest, LanguageOfTheCoveringSegmentAndLanguageOnlySampling) {
  LoaderConfig c = id_config(4, 2);
  c.language_only = true;
  auto loader = open(c);
  ASSERT_TRUE(loader);
  int64_t count = 0;
  for (const Batch& b : drain(*loader)) {
    const auto emb = b.at("language_embedding").as<float>();  // {B, 2}
    const auto pad = b.at("language_is_pad").as<uint8_t>();
    for (int64_t i = 0; i < b.size; ++i) {
      const auto [e, t] = b.samples[size_t(i)];
      const int64_t half = kSteps[size_t(e)] / 2;
      ASSERT_NE(t, half);  // uncovered
      const bool first = t < half;
      EXPECT_EQ(b.text[size_t(i)], first ? "first half" : "second half");
      EXPECT_EQ(b.task[size_t(i)], first ? "first" : "second");
      EXPECT_EQ(emb[size_t(2 * i)], first ? 1.0f : 2.0f);
      EXPECT_EQ(emb[size_t(2 * i + 1)], float(e));
      EXPECT_EQ(pad[size_t(i)], 0);
      ++count;
    }
  }
  EXPECT_EQ(count, 36 - 5);
  // Without language_only the uncovered step is a sample with an empty, padded instruction.
  c.language_only = false;
  auto all = open(c);
  int64_t uncovered = 0;
  for (const Batch& b : drain(*all))
    for (int64_t i = 0; i < b.size; ++i)
      if (b.at("language_is_pad").as<uint8_t>()[size_t(i)]) {
        EXPECT_EQ(b.text[size_t(i)], "");
        ++uncovered;
      }
  EXPECT_EQ(uncovered, 5);
}

TEST_F(LoaderTest, ChunkBufferDecodesEachBlockAboutOnce) {
  LoaderConfig c = id_config(4, 2, 1, 1);
  c.observations = {"obs"};
  c.action = "";
  c.shuffle_chunks = 2;
  auto loader = open(c);
  ASSERT_TRUE(loader);
  drain(*loader);
  const LoaderStats s = loader->stats();
  EXPECT_EQ(s.samples, 36);
  EXPECT_EQ(s.decoded_bytes, 36 * 16);  // every obs block once, none twice
}

TEST_F(LoaderTest, BlankKeysArriveAsZerosAndAnUnknownOneIsNamed) {
  LoaderConfig c = id_config(4, 1, 1, 2);
  c.epochs = 1;
  c.blank = {"obs"};
  auto loader = open(c);
  ASSERT_TRUE(loader);
  int64_t nonzero_steps = 0;
  for (const Batch& b : drain(*loader)) {
    for (uint8_t v : b.at("obs").as<uint8_t>()) EXPECT_EQ(v, 0);
    const auto id = b.at("id").as<int64_t>();  // untouched: {B, 1, 2} = (episode, step)
    for (int64_t i = 0; i < b.size; ++i) nonzero_steps += id[size_t(2 * i + 1)] % 251 != 0;
  }
  EXPECT_GT(nonzero_steps, 20);  // the obs bytes would have been step % 251, mostly non-zero
  c.blank = {"rgb/"};
  auto bad = Loader::open(path(), c);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message.find("loader.blank: 'rgb/' matches no key"), std::string::npos)
      << bad.status().message;
  // Round trip through the configuration JSON.
  c.blank = {"obs", "rgb/"};
  const auto back = LoaderConfig::from_json(c.to_json());
  ASSERT_TRUE(back.ok()) << back.status().message;
  EXPECT_EQ(back->blank, c.blank);
}

/// Mean and fewest distinct episodes per full batch over one epoch.
std::pair<double, int64_t> distinct_episodes_per_batch(Loader& loader) {
  double total = 0;
  int64_t fewest = 1 << 30, batches = 0;
  for (const Batch& b : drain(loader)) {
    if (b.last_in_epoch) continue;  // the short last batch
    std::set<int64_t> episodes;
    for (const SampleRef& r : b.samples) episodes.insert(r.episode);
    total += double(episodes.size());
    fewest = std::min(fewest, int64_t(episodes.size()));
    ++batches;
  }
  return {batches ? total / double(batches) : 0.0, fewest};
}

// With the old window of 4 chunks, a batch of 64 on one-chunk episodes (the demo's
// 24-step demonstrations) held ~5 episodes; the sized window gives >= 32 within the cache.
TEST(LoaderShuffle, SizedWindowDrawsABatchOfManyDistinctEpisodesWithinTheCache) {
  TempDir dir;
  const fs::path ds = dir / "ds";
  testing::write_id_dataset(ds, std::vector<int64_t>(300, 24), /*steps_per_chunk=*/32);
  LoaderConfig c = id_config(64, 2, 1, 4);
  c.epochs = 1;
  c.shuffle_chunks = 0;
  auto sized = Loader::open(ds, c);
  ASSERT_TRUE(sized.ok()) << sized.status().message;
  EXPECT_EQ((*sized)->stats().shuffle_window_chunks, 128);  // 2 x batch: the cache holds them
  const auto [mean, fewest] = distinct_episodes_per_batch(**sized);
  EXPECT_GE(mean, 40.0);
  EXPECT_GE(fewest, 32);
  // Every block is still decoded about once per epoch (the window fits the cache).
  const LoaderStats s = (*sized)->stats();
  EXPECT_LE(s.decoded_bytes, int64_t(300 * 24 * (16 + 12 + 16) * 5 / 4)) << s.decoded_bytes;

  // A fixed window of 4 chunks: what was measured before.
  c.shuffle_chunks = 4;
  auto fixed = Loader::open(ds, c);
  ASSERT_TRUE(fixed.ok());
  EXPECT_LE(distinct_episodes_per_batch(**fixed).first, 8.0);

  // A cache that holds 20 episodes' chunks caps the window at 10 (half the cache), not 128.
  c.shuffle_chunks = 0;
  c.cache_bytes = 20 * 24 * (16 + 12 + 16);
  auto capped = Loader::open(ds, c);
  ASSERT_TRUE(capped.ok());
  EXPECT_EQ((*capped)->stats().shuffle_window_chunks, 10);
}

// --- RGB-D datasets ------------------------------------------------------------------------------

class RgbdLoaderTest : public ::testing::Test {
 protected:
  TempDir dir_;
  static LoaderConfig rgbd_config() {
    LoaderConfig c;
    c.observations = {"rgb/static",  "pointmap/static",  "pointmap_valid/static",
                      "rgb/gripper", "pointmap/gripper", "depth/gripper",
                      "state"};
    c.action_chunk = 4;
    c.batch_size = 6;
    c.workers = 2;
    c.epochs = 1;
    c.shuffle = ShuffleMode::kNone;
    return c;
  }
  /// Every batch of a small synthetic RGB-D dataset (stored point maps) with rgbd_config().
  std::vector<Batch> plain_rgbd_batches(const fs::path& ds) {
    testing::write_small_synthetic(ds, /*pointmaps=*/true);
    auto loader = Loader::open(ds, rgbd_config());
    EXPECT_TRUE(loader.ok()) << loader.status().message;
    return loader.ok() ? drain(**loader) : std::vector<Batch>{};
  }
};

TEST_F(RgbdLoaderTest, OnTheFlyPointMapsEqualStoredOnes) {
  const fs::path ds = dir_ / "ds";
  testing::write_small_synthetic(ds, /*pointmaps=*/false);
  LoaderConfig c = rgbd_config();
  std::vector<Batch> computed;
  {
    auto loader = Loader::open(ds, c);  // pointmaps "auto": absent, so computed
    ASSERT_TRUE(loader.ok()) << loader.status().message;
    EXPECT_TRUE((*loader)->layout()[1].on_the_fly);
    computed = drain(**loader);
  }
  ASSERT_TRUE(preprocess::compute_pointmaps(ds, {}).ok());
  auto stored_loader = Loader::open(ds, c);
  ASSERT_TRUE(stored_loader.ok()) << stored_loader.status().message;
  EXPECT_FALSE((*stored_loader)->layout()[1].on_the_fly);
  const auto stored = drain(**stored_loader);
  ASSERT_EQ(computed.size(), stored.size());
  ASSERT_FALSE(stored.empty());
  for (size_t i = 0; i < stored.size(); ++i)
    for (const char* key : {"pointmap/static", "pointmap_valid/static", "pointmap/gripper"}) {
      const Tensor& a = computed[i].at(key);
      const Tensor& b = stored[i].at(key);
      ASSERT_EQ(a.shape, b.shape) << key;
      ASSERT_EQ(a.bytes, b.bytes);
      EXPECT_EQ(std::memcmp(a.data, b.data, a.bytes), 0) << key << " batch " << i;
    }
  // Forcing "on_the_fly" on the materialised dataset gives the same again.
  c.pointmaps = PointmapSource::kOnTheFly;
  auto forced = Loader::open(ds, c);
  ASSERT_TRUE(forced.ok());
  const auto again = drain(**forced);
  EXPECT_EQ(fingerprint(again[0]), fingerprint(stored[0]));
}

TEST_F(RgbdLoaderTest, ShiftMovesRgbAndPointMapOfAViewTogether) {
  const fs::path ds = dir_ / "ds";
  const auto plain = plain_rgbd_batches(ds);
  ASSERT_FALSE(plain.empty());
  LoaderConfig c = rgbd_config();
  c.augment.shift_pad = {{"static", 3}, {"gripper", 2}};
  auto aug_loader = Loader::open(ds, c);
  ASSERT_TRUE(aug_loader.ok());
  const auto aug = drain(**aug_loader);
  ASSERT_EQ(plain.size(), aug.size());
  const int h = 12, w = 16;
  int moved = 0;
  for (size_t bi = 0; bi < aug.size(); ++bi) {
    for (int64_t i = 0; i < aug[bi].size; ++i) {
      const uint64_t seed = sample_seed(c.seed, aug[bi].epoch, aug[bi].flat_samples[size_t(i)]);
      for (const auto& [cam, pad] : c.augment.shift_pad) {
        const ShiftOffset o = draw_shift(seed, cam, pad);
        moved += o.dx != pad || o.dy != pad;
        // Every image key of the camera equals the unaugmented frame shifted by that one
        // offset: RGB pixel (u, v) and point (u, v) still come from the same source pixel.
        for (const std::string kind : {"rgb/", "pointmap/", "pointmap_valid/", "depth/"}) {
          const std::string key = kind + cam;
          if (!aug[bi].has(key)) continue;
          const Tensor& a = aug[bi].at(key);
          const Tensor& p = plain[bi].at(key);
          const size_t frame = a.bytes / size_t(a.shape[0]);
          std::vector<uint8_t> want(frame);
          shift_image(static_cast<const uint8_t*>(p.data) + size_t(i) * frame, want.data(), h, w,
                      frame / size_t(h * w), pad, o);
          EXPECT_EQ(std::memcmp(static_cast<const uint8_t*>(a.data) + size_t(i) * frame,
                                want.data(), frame),
                    0)
              << key << " batch " << bi << " sample " << i;
        }
      }
      // Non-image keys are untouched.
      const Tensor& sa = aug[bi].at("state");
      EXPECT_EQ(std::memcmp(sa.data, plain[bi].at("state").data, sa.bytes), 0);
    }
  }
  EXPECT_GT(moved, 0);
}

TEST_F(RgbdLoaderTest, WorkspaceMapsPointMapsIntoTheBoxAndClampsTheRest) {
  const fs::path ds = dir_ / "ds";
  const auto plain = plain_rgbd_batches(ds);
  ASSERT_FALSE(plain.empty());
  LoaderConfig c = rgbd_config();
  // A box through the middle of the scene's points, so some land inside and some clamp.
  double lo[3] = {1e9, 1e9, 1e9}, hi[3] = {-1e9, -1e9, -1e9};
  for (const float *p = plain[0].at("pointmap/static").as<float>().data(),
                   *end = p + plain[0].at("pointmap/static").as<float>().size();
       p < end; p += 3)
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], double(p[a]));
      hi[a] = std::max(hi[a], double(p[a]));
    }
  Box3 box;
  for (int a = 0; a < 3; ++a) {
    box.min[size_t(a)] = lo[a] + 0.25 * (hi[a] - lo[a]);
    box.max[size_t(a)] = hi[a] - 0.25 * (hi[a] - lo[a]);
  }
  c.workspace = box;
  auto loader = Loader::open(ds, c);
  ASSERT_TRUE(loader.ok()) << loader.status().message;
  const auto boxed = drain(**loader);
  ASSERT_EQ(boxed.size(), plain.size());
  int inside = 0, clamped = 0;
  for (size_t bi = 0; bi < boxed.size(); ++bi)
    for (const char* key : {"pointmap/static", "pointmap/gripper"}) {
      const auto got = boxed[bi].at(key).as<float>();
      const auto raw = plain[bi].at(key).as<float>();
      ASSERT_EQ(got.size(), raw.size());
      for (size_t i = 0; i < got.size(); ++i) {
        const size_t a = i % 3;
        const double t = 2 * (raw[i] - box.min[a]) / (box.max[a] - box.min[a]) - 1;
        EXPECT_NEAR(got[i], std::clamp(t, -1.0, 1.0), 1e-5) << key << " value " << i;
        (std::abs(t) < 1 ? inside : clamped)++;
      }
    }
  EXPECT_GT(inside, 0);
  EXPECT_GT(clamped, 0);
  // Other keys are as stored, and the checkpoint's copy of the normaliser does the same.
  EXPECT_EQ(
      std::memcmp(boxed[0].at("state").data, plain[0].at("state").data, boxed[0].at("state").bytes),
      0);
  const auto copy = Normalization::from_json((*loader)->normalization().to_json());
  ASSERT_TRUE(copy.ok()) << copy.status().message;
  EXPECT_EQ(copy->mode("pointmap/gripper"), NormMode::kBox);
  std::vector<float> far = {1e3f, -1e3f, float(0.5 * (box.min[2] + box.max[2]))};
  copy->apply("pointmap/gripper", far);
  EXPECT_EQ(far[0], 1.0f);
  EXPECT_EQ(far[1], -1.0f);
  EXPECT_NEAR(far[2], 0.0f, 1e-5);

  // The configuration: read from JSON, written back, and its errors name the field.
  auto parsed = LoaderConfig::from_json(
      nlohmann::json::parse(R"({"workspace": {"min": [0, -1, -0.5], "max": [1, 1, 0.5]}})"));
  ASSERT_TRUE(parsed.ok()) << parsed.status().message;
  EXPECT_EQ(parsed->workspace->max[1], 1.0);
  EXPECT_EQ(parsed->to_json()["workspace"]["min"][2], -0.5);
  EXPECT_TRUE(LoaderConfig::from_json(nlohmann::json::parse(R"({"workspace": null})"))
                  ->to_json()["workspace"]
                  .is_null());
  for (const char* text : {R"({"workspace": {"min": [0, 0, 0], "max": [1, 0, 1]}})",
                           R"({"workspace": {"min": [0, 0], "max": [1, 1, 1]}})",
                           R"({"workspace": {"max": [1, 1, 1]}})",
                           R"({"workspace": {"min": [0, 0, 0], "max": [1, 1, 1], "pad": 1}})"}) {
    auto r = LoaderConfig::from_json(nlohmann::json::parse(text));
    ASSERT_FALSE(r.ok()) << text;
    EXPECT_NE(r.status().message.find("workspace"), std::string::npos) << r.status().message;
  }
  LoaderConfig both = c;
  both.normalize["pointmap/static"] = NormMode::kMeanStd;
  const auto status = both.validate();
  ASSERT_FALSE(status.ok());
  EXPECT_NE(status.message.find("normalize.pointmap/static"), std::string::npos);
}

TEST_F(RgbdLoaderTest, JitterAndNoiseAreSeededPerSampleNotPerWorker) {
  const fs::path ds = dir_ / "ds";
  testing::write_small_synthetic(ds, /*pointmaps=*/true);
  LoaderConfig c = rgbd_config();
  c.shuffle = ShuffleMode::kFullRandom;
  c.augment.shift_pad["*"] = 2;
  c.augment.brightness = c.augment.contrast = c.augment.saturation = 0.3f;
  c.augment.point_noise_std = 0.01f;
  std::vector<std::vector<uint64_t>> runs;
  for (int workers : {1, 2}) {
    c.workers = workers;
    auto loader = Loader::open(ds, c);
    ASSERT_TRUE(loader.ok());
    std::vector<uint64_t> prints;
    for (const Batch& b : drain(**loader)) prints.push_back(fingerprint(b));
    runs.push_back(prints);
  }
  EXPECT_EQ(runs[0], runs[1]);
  c.seed = 1;
  auto other = Loader::open(ds, c);
  EXPECT_NE(fingerprint(*(*other)->next()), runs[0][0]);
}

}  // namespace
TEST_F(RgbdLoaderTest, RelativeActionsAreActionMinusTheCurrentStateWithTheirOwnStatistics) {
  const fs::path ds = dir_ / "ds";
  testing::write_small_synthetic(ds, /*pointmaps=*/false);
  {
    auto d = formats::Dataset::open(ds);
    auto n = preprocess::compute_normalizers(**d, {"actions", "state"});
    ASSERT_TRUE(n.ok()) << n.status().message;
    ASSERT_TRUE(preprocess::store_normalizers(ds, *n).ok());
  }
  auto dataset = formats::Dataset::open(ds);
  ASSERT_TRUE(dataset.ok());
  LoaderConfig c;
  c.observations = {"state"};
  c.action_chunk = 4;
  c.batch_size = 5;
  c.workers = 2;
  c.epochs = 1;
  c.shuffle = ShuffleMode::kNone;
  c.normalize = {{"actions", NormMode::kMinMax}, {"state", NormMode::kMeanStd}};
  c.relative_actions = 2;
  auto loader = Loader::open(ds, c);
  ASSERT_TRUE(loader.ok()) << loader.status().message;
  const Normalization& norm = (*loader)->normalization();
  // What the trainer stores in checkpoints is what the reader applies.
  auto for_reader = Normalization::for_reader(**dataset, c);
  ASSERT_TRUE(for_reader.ok()) << for_reader.status().message;
  EXPECT_EQ(for_reader->to_json(), norm.to_json());
  const size_t a_dims = norm.dims("actions");
  ASSERT_GE(a_dims, 3u);
  float lo = 1e9f, hi = -1e9f;
  int64_t checked = 0;
  for (const Batch& b : drain(**loader)) {
    const Tensor& t = b.at("actions");
    std::vector<float> values(t.as<float>().begin(), t.as<float>().end());
    for (float v : values) lo = std::min(lo, v), hi = std::max(hi, v);
    norm.invert("actions", values);
    for (int64_t i = 0; i < b.size; ++i) {
      const auto [e, s] = b.samples[size_t(i)];
      const auto actions = (*dataset)->read_array(e, "actions").value();
      const auto state = (*dataset)->read_array(e, "state").value();
      const auto a = actions.as<float>();
      const auto st = state.as<float>();
      const int64_t n = (*dataset)->episodes()[size_t(e)].num_steps;
      const size_t s_dims = st.size() / size_t(n);
      for (int64_t j = 0; j < 4; ++j) {
        const auto at = size_t(std::min<int64_t>(s + j, n - 1));
        for (size_t d = 0; d < a_dims; ++d) {
          const float want = a[at * a_dims + d] - (d < 2 ? st[size_t(s) * s_dims + d] : 0.0f);
          EXPECT_NEAR(values[size_t((i * 4 + j) * int64_t(a_dims)) + d], want, 1e-4)
              << "episode " << e << " step " << s << " offset " << j << " dim " << d;
        }
      }
      ++checked;
    }
  }
  EXPECT_GT(checked, 10);
  // Min-max over exactly the values the reader yields: the range is [-1, 1].
  EXPECT_NEAR(lo, -1.0f, 1e-5);
  EXPECT_NEAR(hi, 1.0f, 1e-5);

  LoaderConfig no_state = c;
  no_state.observations = {};
  no_state.normalize.erase("state");
  auto bad = Loader::open(ds, no_state);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message.find("'relative_actions' needs \"state\" among the observations"),
            std::string::npos)
      << bad.status().message;
  LoaderConfig too_many = c;
  too_many.relative_actions = 1000;
  bad = Loader::open(ds, too_many);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message.find("relative_actions"), std::string::npos)
      << bad.status().message;
}

}  // namespace pmp::datasets
