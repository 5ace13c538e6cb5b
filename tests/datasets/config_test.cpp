// LoaderConfig: key resolution, validation and JSON.
#include "pmp/datasets/config.hpp"

#include <gtest/gtest.h>

#include <cmath>

namespace pmp::datasets {
namespace {

using nlohmann::json;

TEST(LoaderConfig, KeysTakeHistoryChunkAndOverrides) {
  LoaderConfig c;
  c.observations = {"rgb/static", "state"};
  c.history = 2;
  c.action = "actions";
  c.action_chunk = 3;
  c.offsets["state"] = {0, -3, -3};
  c.offsets["timestamp"] = {0};
  const auto keys = c.keys();
  ASSERT_EQ(keys.size(), 4u);
  EXPECT_EQ(keys[0].stream, "rgb/static");
  EXPECT_EQ(keys[0].offsets, (std::vector<int64_t>{-1, 0}));
  EXPECT_EQ(keys[1].stream, "state");
  EXPECT_EQ(keys[1].offsets, (std::vector<int64_t>{-3, 0}));  // sorted, deduplicated
  EXPECT_EQ(keys[2].stream, "actions");
  EXPECT_EQ(keys[2].offsets, (std::vector<int64_t>{0, 1, 2}));
  EXPECT_EQ(keys[3].stream, "timestamp");
}

TEST(LoaderConfig, JsonRoundTripKeepsEveryField) {
  LoaderConfig c;
  c.observations = {"rgb/gripper"};
  c.history = 3;
  c.action = "actions";
  c.action_chunk = 7;
  c.offsets["state"] = {-1, 0};
  c.normalize["actions"] = NormMode::kMeanStd;
  c.batch_size = 5;
  c.drop_last = true;
  c.workers = 3;
  c.prefetch_batches = 6;
  c.cache_bytes = 12345;
  c.shuffle = ShuffleMode::kFullRandom;
  c.shuffle_chunks = 9;
  c.seed = 42;
  c.epochs = 2;
  c.world_size = 4;
  c.rank = 3;
  c.episode_indices = {1, 2};
  c.episode_keys = {"ep7"};
  c.metadata_filter = {{"success", true}};
  c.val_fraction = 0.25;
  c.split_seed = 9;
  c.split = SplitPart::kVal;
  c.language_only = true;
  c.language = false;
  c.pad_windows = false;
  c.pointmaps = PointmapSource::kOnTheFly;
  c.min_depth = 0.5f;
  c.augment.shift_pad = {{"static", 10}, {"*", 4}};
  c.augment.brightness = 0.2f;
  c.augment.point_noise_std = 0.01f;
  const json j = c.to_json();
  auto back = LoaderConfig::from_json(j);
  ASSERT_TRUE(back.ok()) << back.status().message;
  EXPECT_EQ(back->to_json(), j);
  EXPECT_TRUE(std::isinf(back->max_depth));
  EXPECT_EQ(back->augment.pad_for("static"), 10);
  EXPECT_EQ(back->augment.pad_for("gripper"), 4);
  EXPECT_EQ(back->episode_keys, std::vector<std::string>{"ep7"});
}

TEST(LoaderConfig, ShiftPadAcceptsOneNumberForEveryCamera) {
  auto c = LoaderConfig::from_json({{"augment", {{"shift_pad", 4}}}});
  ASSERT_TRUE(c.ok()) << c.status().message;
  EXPECT_EQ(c->augment.pad_for("anything"), 4);
  EXPECT_TRUE(c->augment.enabled());
}

TEST(LoaderConfig, BadFieldsAreNamed) {
  struct Case {
    json j;
    std::string says;
  };
  const Case cases[] = {
      {{{"batch_size", "x"}}, "batch_size: expected an integer >= 1, got \"x\""},
      {{{"batch_size", 0}}, "batch_size: expected an integer >= 1, got 0"},
      {{{"batchsize", 4}}, "'batchsize' is not a known field"},
      {{{"shuffle", "random"}}, "'shuffle' must be one of none, chunk_buffer, full_random"},
      {{{"normalize", {{"actions", "zscore"}}}}, "'normalize.actions' must be one of"},
      {{{"normalize", {{"state", "min_max"}}}, {"observations", json::array({"rgb/static"})}},
       "'normalize.state' names a key that is not read"},
      {{{"world_size", 2}, {"rank", 2}}, "'rank' must be in [0, world_size = 2)"},
      {{{"augment", {{"shift", 3}}}}, "'augment.shift' is not a known field"},
      {{{"offsets", {{"state", json::array()}}}}, "'offsets.state' must be a non-empty array"},
      {{{"split", "val"}}, "'split' is \"val\" but val_fraction is 0"},
      {{{"observations", json::array({"x_is_pad"})}, {"action", nullptr}},
       "'x_is_pad' ends in _is_pad"},
  };
  for (const auto& c : cases) {
    auto r = LoaderConfig::from_json(c.j);
    ASSERT_FALSE(r.ok()) << c.j.dump();
    EXPECT_NE(r.status().message.find(c.says), std::string::npos)
        << c.j.dump() << " -> " << r.status().message;
    EXPECT_EQ(r.status().message.rfind("loader config: ", 0), 0u) << r.status().message;
  }
}

TEST(LoaderConfig, DefaultsAreValid) {
  EXPECT_TRUE(LoaderConfig{}.validate().ok());
  auto c = LoaderConfig::from_json(json::object());
  ASSERT_TRUE(c.ok());
  EXPECT_EQ(c->batch_size, 128);
  EXPECT_EQ(c->action_chunk, 10);
  EXPECT_EQ(c->history, 1);
}

}  // namespace
}  // namespace pmp::datasets
