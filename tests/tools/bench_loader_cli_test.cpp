// `pmp bench loader` run as a user runs it, with tiny sizes.
#include <gtest/gtest.h>

#include <cstdlib>
#include <nlohmann/json.hpp>

#include "pmp_runner.hpp"
#include "test_support.hpp"

namespace pmp {
namespace {

using pmp::testing::Outcome;

class BenchLoaderCliTest : public ::testing::Test {
 protected:
  void SetUp() override {
    binary_ = pmp::testing::pmp_binary();
    ASSERT_FALSE(binary_.empty()) << pmp::testing::kNoPmpBinary;
  }
  Outcome pmp(const std::string& args) const {
    return pmp::testing::run_pmp(binary_, dir_.path(), args);
  }
  std::string tiny() const {
    return "bench loader --batch 8 --steps 2 --episodes 3 --episode-steps 6 --static-size 20 "
           "--gripper-size 12 --cache-mib 0.05 --baseline-samples 8 --dir " +
           pmp::testing::quote((dir_ / "work").string());
  }
  pmp::testing::TempDir dir_;
  std::string binary_;
};

TEST_F(BenchLoaderCliTest, ReportsEveryCaseAsJson) {
  const Outcome r = pmp(tiny() + " --workers 1,2 --json");
  ASSERT_EQ(r.rc, 0) << r.out << r.err;
  const auto j = nlohmann::json::parse(r.out);
  ASSERT_EQ(j["cases"].size(), 4u);  // stored and on the fly, 1 and 2 workers
  for (const auto& c : j["cases"]) {
    EXPECT_EQ(c["samples"], 8 + 5);  // 21 per epoch: warm-up 8, then 8 and the last 5
    EXPECT_GT(c["samples_per_s"].get<double>(), 0);
    EXPECT_GT(c["mb_per_s"].get<double>(), 0);
    EXPECT_GT(c["vs_baseline"].get<double>(), 0);
  }
  EXPECT_GT(j["baseline"]["samples_per_s"].get<double>(), 0);
  EXPECT_EQ(j["samples_per_epoch"], 6 + 7 + 8);
}

TEST_F(BenchLoaderCliTest, TableAndOptions) {
  Outcome r = pmp(tiny() + " --workers 2 --on-the-fly");
  ASSERT_EQ(r.rc, 0) << r.out << r.err;
  EXPECT_NE(r.out.find("on-the-fly point maps, 2 workers"), std::string::npos) << r.out;
  EXPECT_EQ(r.out.find("stored point maps,"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("baseline"), std::string::npos);
  EXPECT_NE(r.out.find("training steps/s"), std::string::npos);
  r = pmp(tiny() + " --workers 1,x");
  EXPECT_EQ(r.rc, 2) << r.err;
  EXPECT_NE(r.err.find("--workers"), std::string::npos) << r.err;
  r = pmp(tiny() + " --stored --on-the-fly");
  EXPECT_EQ(r.rc, 2) << r.err;
}

}  // namespace
}  // namespace pmp
