// `pmp bench view` run as a user runs it, on a tiny dataset: every request kind answered,
// with figures that mean what they say.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include "test_support.hpp"
#include "tools/pmp_runner.hpp"

namespace pmp {
namespace {

TEST(BenchViewTest, EveryRequestKindIsTimedAgainstDirectDecoding) {
  ASSERT_FALSE(testing::pmp_binary().empty()) << testing::kNoPmpBinary;
  testing::TempDir dir;
  const auto r = testing::run_pmp(
      testing::pmp_binary(), dir.path(),
      "bench view --json --episodes 12 --steps 4 --size 16 --requests 20 --clients 3 --dir " +
          testing::quote((dir / "data").string()));
  ASSERT_EQ(r.rc, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_TRUE(j["passed"].get<bool>());
  EXPECT_EQ(j["image"], "16x16");
  ASSERT_EQ(j["cases"].size(), 6u);
  for (const auto& c : j["cases"]) {
    EXPECT_EQ(c["failures"], 0) << c.dump();
    EXPECT_GT(c["served_ms"].get<double>(), 0) << c.dump();
    EXPECT_GT(c["concurrent_per_s"].get<double>(), 0) << c.dump();
    EXPECT_GT(c["bytes"].get<int64_t>(), 0) << c.dump();
  }
  // The cloud holds both cameras' valid points: 15 bytes per point, at most 2 x 16 x 16.
  EXPECT_LE(j["cases"][4]["bytes"].get<int64_t>(), 2 * 16 * 16 * 15);
  EXPECT_GT(j["cases"][4]["bytes"].get<int64_t>(), 0);
  // A second run reuses the dataset.
  const auto again = testing::run_pmp(
      testing::pmp_binary(), dir.path(),
      "bench view --json --episodes 12 --steps 4 --size 16 --requests 5 --clients 2 --dir " +
          testing::quote((dir / "data").string()));
  ASSERT_EQ(again.rc, 0) << again.err;
}

}  // namespace
}  // namespace pmp
