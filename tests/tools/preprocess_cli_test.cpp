// `pmp preprocess ...`, `pmp export-ply` and `pmp bench` run as a user runs them.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>

#include "pmp/formats/dataset.hpp"
#include "pmp/formats/synthetic.hpp"
#include "pmp_runner.hpp"
#include "test_support.hpp"

namespace pmp {
namespace {

using pmp::testing::Outcome;
using pmp::testing::quote;

class PreprocessCliTest : public ::testing::Test {
 protected:
  void SetUp() override {
    binary_ = pmp::testing::pmp_binary();
    ASSERT_FALSE(binary_.empty()) << pmp::testing::kNoPmpBinary;
    options_.episodes = 2;
    options_.steps = 5;
    options_.width = 32;
    options_.height = 24;
    options_.pointmaps = false;  // pmp preprocess computes them
    formats::WriterOptions w;
    w.commit_every_episodes = 100;
    ASSERT_TRUE(formats::write_synthetic_dataset(dir_ / "ds", options_, w).ok());
  }
  Outcome pmp(const std::string& args) const {
    return pmp::testing::run_pmp(binary_, dir_.path(), args);
  }
  std::string ds() const { return quote((dir_ / "ds").string()); }
  int64_t version() const { return (*formats::Dataset::open(dir_ / "ds"))->version(); }

  pmp::testing::TempDir dir_;
  std::string binary_;
  formats::SyntheticOptions options_;
};

TEST_F(PreprocessCliTest, EveryOperationRunsAndAddsItsStreams) {
  for (const std::string op :
       {"fill-depth", "pointmaps --max-depth 2.9", "pointcloud --points 64 --color",
        "patches --centers 8 --k 4", "stats"}) {
    const Outcome r = pmp("preprocess " + ds() + " " + op);
    ASSERT_EQ(r.rc, 0) << op << "\n" << r.out << r.err;
  }
  auto d = formats::Dataset::open(dir_ / "ds");
  ASSERT_TRUE(d.ok());
  const auto& e = (*d)->episodes()[1];
  for (const char* s : {"depth_filled/static", "pointmap/static", "pointmap_valid/gripper",
                        "pointcloud", "patches", "patch_centers"})
    EXPECT_TRUE(e.has_stream(s)) << s;
  EXPECT_EQ((*d)->stream("pointcloud")->shape, (std::vector<int64_t>{64, 6}));
  EXPECT_EQ((*d)->stream("patches")->shape, (std::vector<int64_t>{8, 4, 3}));
  ASSERT_TRUE((*d)->manifest().attrs.contains("normalizers"));
  EXPECT_TRUE((*d)->manifest().attrs["normalizers"].contains("actions"));

  // The point maps the command computed are the generator's own (exact geometry).
  formats::SyntheticOptions with = options_;
  with.pointmaps = true;
  const auto truth = formats::make_synthetic_episode(with, 1);
  const auto got = (*d)->read_array(1, "pointmap/gripper");
  ASSERT_TRUE(got.ok());
  const auto a = got->as<float>(), b = truth.streams.at("pointmap/gripper").as<float>();
  ASSERT_EQ(a.size(), b.size());
  double worst = 0;
  for (size_t i = 0; i < a.size(); ++i) worst = std::max(worst, double(std::abs(a[i] - b[i])));
  EXPECT_LT(worst, 1e-4);

  const Outcome ply = pmp("export-ply " + ds() + " --episode 0 --frame 2 --out " +
                          quote((dir_ / "s.ply").string()));
  ASSERT_EQ(ply.rc, 0) << ply.err;
  EXPECT_EQ(pmp::testing::read_all(dir_ / "s.ply").rfind("ply\n", 0), 0u);
  EXPECT_EQ(pmp("verify " + ds()).rc, 0);
}

TEST_F(PreprocessCliTest, ARerunAddsNothing) {
  ASSERT_EQ(pmp("preprocess " + ds() + " pointmaps").rc, 0);
  const int64_t v = version();
  const Outcome again = pmp("preprocess " + ds() + " pointmaps");
  EXPECT_EQ(again.rc, 0) << again.err;
  EXPECT_EQ(version(), v);
}

TEST_F(PreprocessCliTest, BadInputExitsOneNamingTheProblemAndWritesNothing) {
  const int64_t v = version();
  const Outcome r = pmp("preprocess " + ds() + " pointcloud");  // no point maps yet
  EXPECT_EQ(r.rc, 1);
  EXPECT_NE(r.err.find("pointmaps"), std::string::npos) << r.err;
  EXPECT_EQ(version(), v);
  const Outcome missing = pmp("preprocess " + quote((dir_ / "nope").string()) + " pointmaps");
  EXPECT_EQ(missing.rc, 1);
  EXPECT_NE(missing.err.find("nope"), std::string::npos) << missing.err;
  EXPECT_EQ(pmp("preprocess fill-depth").rc, 2);  // no DATASET: a usage error
  EXPECT_EQ(pmp("preprocess " + ds() + " pointmaps --dtype float64").rc, 2);
}

TEST_F(PreprocessCliTest, EveryPreprocessAndBenchCommandHasHelp) {
  for (const std::string sub :
       {"preprocess", "preprocess pointmaps", "preprocess fill-depth", "preprocess pointcloud",
        "preprocess patches", "preprocess stats", "export-ply", "bench", "bench format",
        "bench pointmap", "bench fill-depth", "bench sampling", "generate synthetic", "demo",
        "info"}) {
    const Outcome r = pmp(sub + " --help");
    EXPECT_EQ(r.rc, 0) << sub << ": " << r.err;
    EXPECT_FALSE(r.out.empty()) << sub;
  }
}

}  // namespace
}  // namespace pmp
