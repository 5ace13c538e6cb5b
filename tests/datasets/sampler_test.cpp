// Sample index, epoch order, shards, episode selection and positions.
#include "pmp/datasets/sampler.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <map>
#include <numeric>
#include <set>

#include "datasets/loader_fixtures.hpp"
#include "test_support.hpp"

namespace pmp::datasets {
namespace {

using pmp::testing::TempDir;

std::shared_ptr<const SampleIndex> units_index(const std::vector<int64_t>& sizes) {
  std::vector<SampleUnit> units;
  for (size_t i = 0; i < sizes.size(); ++i) units.push_back({int64_t(i), 0, sizes[i]});
  return std::make_shared<const SampleIndex>(std::move(units));
}

std::vector<int64_t> whole_epoch(const EpochOrder& order) {
  std::vector<int64_t> out(size_t(order.size()));
  order.fill(0, out);
  return out;
}

TEST(EpochOrder, EveryModeVisitsEverySampleExactlyOnce) {
  const auto index = units_index({5, 1, 7, 3, 4, 9, 2, 6, 8});
  for (auto mode : {ShuffleMode::kNone, ShuffleMode::kChunkBuffer, ShuffleMode::kFullRandom}) {
    for (int64_t epoch : {0, 1, 5}) {
      const EpochOrder order(index, mode, 3, 11, epoch);
      auto seen = whole_epoch(order);
      std::sort(seen.begin(), seen.end());
      std::vector<int64_t> want(size_t(index->size()));
      std::iota(want.begin(), want.end(), 0);
      EXPECT_EQ(seen, want) << int(mode) << " epoch " << epoch;
    }
  }
}

TEST(EpochOrder, IsAPureFunctionOfSeedAndEpoch) {
  const auto index = units_index({50, 30, 70, 20});
  for (auto mode : {ShuffleMode::kChunkBuffer, ShuffleMode::kFullRandom}) {
    const auto a = whole_epoch(EpochOrder(index, mode, 2, 3, 4));
    EXPECT_EQ(a, whole_epoch(EpochOrder(index, mode, 2, 3, 4)));
    EXPECT_NE(a, whole_epoch(EpochOrder(index, mode, 2, 3, 5)));  // another epoch
    EXPECT_NE(a, whole_epoch(EpochOrder(index, mode, 2, 4, 4)));  // another seed
    // Any sub-range equals the same range of the whole order (workers fill pieces).
    std::vector<int64_t> piece(37);
    EpochOrder(index, mode, 2, 3, 4).fill(61, piece);
    EXPECT_TRUE(std::equal(piece.begin(), piece.end(), a.begin() + 61));
  }
}

TEST(EpochOrder, ChunkBufferStaysInsideWindowsOfChunks) {
  // 12 units of 10 samples, windows of 3 units: every run of 30 positions holds samples of
  // exactly 3 units, so a reader touches 3 chunks at a time.
  const auto index = units_index(std::vector<int64_t>(12, 10));
  const EpochOrder order(index, ShuffleMode::kChunkBuffer, 3, 1, 0);
  const auto all = whole_epoch(order);
  for (size_t w = 0; w < 4; ++w) {
    std::set<int64_t> units;
    for (size_t i = w * 30; i < (w + 1) * 30; ++i) units.insert(all[i] / 10);
    EXPECT_EQ(units.size(), 3u) << "window " << w;
  }
  // And it does shuffle: not the storage order.
  std::vector<int64_t> identity(all.size());
  std::iota(identity.begin(), identity.end(), 0);
  EXPECT_NE(all, identity);
}

TEST(ShardRange, RanksAreDisjointCompleteAndBalanced) {
  for (int64_t n : {0, 1, 7, 100, 101, 1000003}) {
    for (int world : {1, 2, 3, 8}) {
      int64_t next = 0, lo = n, hi = 0;
      for (int r = 0; r < world; ++r) {
        const ShardRange s = shard_range(n, world, r);
        EXPECT_EQ(s.begin, next) << n << " " << world << " " << r;
        next = s.end;
        lo = std::min(lo, s.size());
        hi = std::max(hi, s.size());
      }
      EXPECT_EQ(next, n);
      EXPECT_LE(hi - lo, 1);
    }
  }
}

TEST(Position, JsonRoundTripAndErrors) {
  const Position p{7, 3, 1234};
  auto back = Position::from_json(p.to_json());
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(*back, p);
  auto bad = Position::from_json({{"epoch", -1}});
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message.find("epoch: expected an integer >= 0, got -1"),
            std::string::npos);
  EXPECT_FALSE(Position::from_json({{"sample", 1}}).ok());
}

class IdDatasetTest : public ::testing::Test {
 protected:
  void SetUp() override {
    testing::write_id_dataset(dir_ / "ds", {9, 5, 12, 3}, 4);
    auto ds = formats::Dataset::open(dir_ / "ds");
    ASSERT_TRUE(ds.ok()) << ds.status().message;
    ds_ = *ds;
  }
  SampleIndex build(IndexOptions o) {
    if (o.episodes.empty()) o.episodes = {0, 1, 2, 3};
    if (o.unit_stream.empty()) o.unit_stream = "id";
    auto index = SampleIndex::build(*ds_, o);
    EXPECT_TRUE(index.ok()) << index.status().message;
    return index.ok() ? std::move(index).value() : SampleIndex();
  }
  TempDir dir_;
  std::shared_ptr<formats::Dataset> ds_;
};

TEST_F(IdDatasetTest, IndexHoldsEveryStepOnceAndUnitsFollowChunks) {
  const SampleIndex index = build({});
  EXPECT_EQ(index.size(), 9 + 5 + 12 + 3);
  std::set<std::pair<int64_t, int64_t>> seen;
  for (int64_t f = 0; f < index.size(); ++f) {
    const SampleRef r = index.at(f);
    EXPECT_TRUE(seen.insert({r.episode, r.step}).second);
    EXPECT_LT(r.step, ds_->episodes()[size_t(r.episode)].num_steps);
  }
  for (const auto& u : index.units()) EXPECT_LE(u.end - u.begin, 4);  // one chunk each
}

TEST_F(IdDatasetTest, WithoutPaddingOnlyFullWindowsAreSamples) {
  IndexOptions o;
  o.pad_windows = false;
  o.min_offset = -1;
  o.max_offset = 2;
  const SampleIndex index = build(o);
  // Episode of n steps: steps 1 .. n - 3 -> n - 3 samples.
  EXPECT_EQ(index.size(), (9 - 3) + (5 - 3) + (12 - 3) + 0);
  for (int64_t f = 0; f < index.size(); ++f) {
    const SampleRef r = index.at(f);
    EXPECT_GE(r.step, 1);
    EXPECT_LE(r.step + 2, ds_->episodes()[size_t(r.episode)].num_steps - 1);
  }
}

TEST_F(IdDatasetTest, LanguageOnlyKeepsCoveredSteps) {
  IndexOptions o;
  o.language_only = true;
  const SampleIndex index = build(o);
  EXPECT_EQ(index.size(), (9 - 1) + (5 - 1) + (12 - 1) + (3 - 1));  // step n/2 is uncovered
  for (int64_t f = 0; f < index.size(); ++f) {
    const SampleRef r = index.at(f);
    EXPECT_NE(covering_segment(ds_->episodes()[size_t(r.episode)], r.step), nullptr);
  }
}

TEST_F(IdDatasetTest, SelectionByIndexKeyMetadataAndSplit) {
  LoaderConfig c;
  c.episode_indices = {3};
  c.episode_keys = {"ep1"};
  EXPECT_EQ(*select_episodes(*ds_, c), (std::vector<int64_t>{1, 3}));
  c = {};
  c.metadata_filter = {{"success", true}};
  EXPECT_EQ(*select_episodes(*ds_, c), (std::vector<int64_t>{0, 2}));
  c.metadata_filter = {{"task", {"task1", "task0"}}};
  EXPECT_EQ(*select_episodes(*ds_, c), (std::vector<int64_t>{0, 1, 3}));
  c = {};
  c.val_fraction = 0.25;
  c.split = SplitPart::kTrain;
  const auto train = *select_episodes(*ds_, c);
  c.split = SplitPart::kVal;
  const auto val = *select_episodes(*ds_, c);
  EXPECT_EQ(train.size(), 3u);
  EXPECT_EQ(val.size(), 1u);
  std::set<int64_t> all(train.begin(), train.end());
  all.insert(val.begin(), val.end());
  EXPECT_EQ(all.size(), 4u);

  c = {};
  c.episode_keys = {"nope"};
  auto bad = select_episodes(*ds_, c);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message.find("'nope'"), std::string::npos);
  c = {};
  c.metadata_filter = {{"success", "maybe"}};
  EXPECT_FALSE(select_episodes(*ds_, c).ok());
}

}  // namespace
}  // namespace pmp::datasets
