// The shared preprocess driver: skipping finished episodes, refusing partial outputs, and
// writing nothing on bad input.
#include "pmp/preprocess/pipeline.hpp"

#include <gtest/gtest.h>

#include <string>
#include <vector>

#include "pmp/formats/synthetic.hpp"
#include "test_support.hpp"

namespace pmp::preprocess {
namespace {

using formats::Array;
using formats::DType;
using formats::EpisodeInfo;
using formats::StreamSpec;
using pmp::testing::TempDir;

StreamSpec scalar(const std::string& name) {
  StreamSpec s;
  s.name = name;
  s.dtype = DType::kFloat32;
  s.shape = {};
  return s;
}

/// Writes the episode index at every step of each requested stream.
EpisodeFunction fill(const std::vector<std::string>& names, int* calls = nullptr) {
  return [names, calls](const formats::Dataset&, const EpisodeInfo& e) -> Result<EpisodeOutputs> {
    if (calls) ++*calls;
    EpisodeOutputs out;
    for (const auto& n : names) {
      Array a;
      a.dtype = DType::kFloat32;
      a.shape = {e.num_steps};
      a.bytes.resize(size_t(e.num_steps) * 4);
      for (auto& v : a.as_mutable<float>()) v = float(e.index);
      out.streams[n] = std::move(a);
    }
    return out;
  };
}

void make_dataset(const std::filesystem::path& path, int episodes = 3) {
  formats::SyntheticOptions o;
  o.episodes = episodes;
  o.steps = 4;
  o.width = o.height = 8;
  o.cameras = {"static"};
  o.pointmaps = false;
  ASSERT_TRUE(formats::write_synthetic_dataset(path, o).ok());
}

int64_t latest(const std::filesystem::path& path) { return formats::list_versions(path).back(); }

TEST(Pipeline, AddsStreamsToEveryEpisodeAndSkipsDoneEpisodesOnReRun) {
  TempDir dir;
  make_dataset(dir / "ds");
  int calls = 0;
  auto r = add_streams(dir / "ds", {scalar("a")}, fill({"a"}, &calls));
  ASSERT_TRUE(r.ok()) << r.status().message;
  EXPECT_EQ(*r, 3);
  EXPECT_EQ(calls, 3);
  const int64_t v = latest(dir / "ds");
  auto again = add_streams(dir / "ds", {scalar("a")}, fill({"a"}, &calls));
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(*again, 0);
  EXPECT_EQ(calls, 3);
  EXPECT_EQ(latest(dir / "ds"), v);
  auto ds = formats::Dataset::open(dir / "ds");
  ASSERT_TRUE(ds.ok());
  EXPECT_EQ((*ds)->read_array(2, "a")->as<float>()[0], 2.0f);
}

TEST(Pipeline, AnInterruptedRunResumesWhereItStopped) {
  TempDir dir;
  make_dataset(dir / "ds");
  const int64_t before = latest(dir / "ds");
  // Fails on episode 1: episode 0 stays committed.
  auto failing = [&](const formats::Dataset& d, const EpisodeInfo& e) -> Result<EpisodeOutputs> {
    if (e.index == 1) return pmp::make_error(pmp::StatusCode::kInvalidArgument, "boom");
    return fill({"a"})(d, e);
  };
  auto r = add_streams(dir / "ds", {scalar("a")}, failing);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message.find("dataset " + (dir / "ds").string()), std::string::npos);
  EXPECT_NE(r.status().message.find("boom"), std::string::npos);
  EXPECT_EQ(latest(dir / "ds"), before + 1);
  int calls = 0;
  auto resumed = add_streams(dir / "ds", {scalar("a")}, fill({"a"}, &calls));
  ASSERT_TRUE(resumed.ok()) << resumed.status().message;
  EXPECT_EQ(*resumed, 2);
  EXPECT_EQ(calls, 2);
}

TEST(Pipeline, AFailureOnTheFirstEpisodeCommitsNothing) {
  TempDir dir;
  make_dataset(dir / "ds");
  const int64_t before = latest(dir / "ds");
  auto failing = [](const formats::Dataset&, const EpisodeInfo&) -> Result<EpisodeOutputs> {
    return pmp::make_error(pmp::StatusCode::kInvalidArgument, "bad input");
  };
  EXPECT_FALSE(add_streams(dir / "ds", {scalar("a")}, failing).ok());
  EXPECT_EQ(latest(dir / "ds"), before);
  auto ds = formats::Dataset::open(dir / "ds");
  EXPECT_EQ((*ds)->stream("a"), nullptr);
}

TEST(Pipeline, RejectsEpisodesThatHoldOnlySomeOfTheOutputs) {
  TempDir dir;
  make_dataset(dir / "ds");
  ASSERT_TRUE(add_streams(dir / "ds", {scalar("a")}, fill({"a"})).ok());
  const int64_t v = latest(dir / "ds");
  auto r = add_streams(dir / "ds", {scalar("a"), scalar("b")}, fill({"a", "b"}));
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code, pmp::StatusCode::kAlreadyExists);
  EXPECT_NE(r.status().message.find("already has 'a'"), std::string::npos) << r.status().message;
  EXPECT_EQ(latest(dir / "ds"), v);
}

TEST(Pipeline, ValidateAllFirstWritesNothingWhenAnyEpisodeFails) {
  TempDir dir;
  make_dataset(dir / "ds");
  const int64_t before = latest(dir / "ds");
  PipelineOptions o;
  o.validate_all_first = true;
  auto failing = [&](const formats::Dataset& d, const EpisodeInfo& e) -> Result<EpisodeOutputs> {
    if (e.index == 2) return pmp::make_error(pmp::StatusCode::kInvalidArgument, "last");
    return fill({"a"})(d, e);
  };
  EXPECT_FALSE(add_streams(dir / "ds", {scalar("a")}, failing, o).ok());
  EXPECT_EQ(latest(dir / "ds"), before);
  // Success commits all episodes as one new version.
  auto r = add_streams(dir / "ds", {scalar("a")}, fill({"a"}), o);
  ASSERT_TRUE(r.ok()) << r.status().message;
  EXPECT_EQ(latest(dir / "ds"), before + 1);
}

TEST(Pipeline, OutputsOfTheWrongShapeOrUndeclaredNamesAreRefused) {
  TempDir dir;
  make_dataset(dir / "ds");
  const int64_t before = latest(dir / "ds");
  auto wrong = [](const formats::Dataset&, const EpisodeInfo& e) -> Result<EpisodeOutputs> {
    EpisodeOutputs out;
    Array a;
    a.dtype = DType::kFloat32;
    a.shape = {e.num_steps + 1};
    a.bytes.resize(size_t(e.num_steps + 1) * 4);
    out.streams["a"] = a;
    return out;
  };
  auto r = add_streams(dir / "ds", {scalar("a")}, wrong);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message.find("wrong dtype or shape"), std::string::npos);
  auto extra = add_streams(dir / "ds", {scalar("a")}, fill({"a", "z"}));
  ASSERT_FALSE(extra.ok());
  EXPECT_NE(extra.status().message.find("'z'"), std::string::npos);
  EXPECT_EQ(latest(dir / "ds"), before);
}

TEST(Pipeline, ReportsProgressPerEpisode) {
  TempDir dir;
  make_dataset(dir / "ds");
  std::vector<std::pair<size_t, size_t>> seen;
  PipelineOptions o;
  o.progress = [&](size_t done, size_t total) { seen.emplace_back(done, total); };
  ASSERT_TRUE(add_streams(dir / "ds", {scalar("a")}, fill({"a"}), o).ok());
  const std::vector<std::pair<size_t, size_t>> want = {{1, 3}, {2, 3}, {3, 3}};
  EXPECT_EQ(seen, want);
}

}  // namespace
}  // namespace pmp::preprocess
