// Farthest point sampling, KNN, fused clouds and PLY export (preprocess/sampling.hpp, ply.hpp).
#include "pmp/preprocess/sampling.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <random>
#include <set>
#include <sstream>

#include "pmp/formats/synthetic.hpp"
#include "pmp/preprocess/ply.hpp"
#include "test_support.hpp"

namespace pmp::preprocess {
namespace {

std::vector<float> random_cloud(size_t n, uint32_t seed, float scale = 1.0f) {
  std::mt19937 gen(seed);
  std::uniform_real_distribution<float> u(-scale, scale);
  std::vector<float> p(3 * n);
  for (auto& v : p) v = u(gen);
  return p;
}

/// The valid points of step 0 of every camera of a synthetic episode: a real-looking cloud.
std::vector<float> synthetic_cloud(int size, int cameras) {
  formats::SyntheticOptions o;
  o.width = o.height = size;
  o.steps = 2;
  o.cameras = {"static", "gripper", "left"};
  o.cameras.resize(static_cast<size_t>(cameras));
  const auto ep = formats::make_synthetic_episode(o, 0);
  std::vector<float> p;
  for (const auto& cam : o.cameras) {
    const auto xyz = ep.streams.at("pointmap/" + cam).as<float>();
    const auto valid = ep.streams.at("pointmap_valid/" + cam).as<uint8_t>();
    for (size_t i = 0; i < static_cast<size_t>(size * size); ++i)
      if (valid[i]) p.insert(p.end(), xyz.begin() + 3 * i, xyz.begin() + 3 * i + 3);
  }
  return p;
}

std::vector<int64_t> fps(std::span<const float> p, int64_t n, int64_t start, Backend b,
                         int threads = 0) {
  auto r = farthest_point_sampling(p, n, start, b, {.threads = threads});
  EXPECT_TRUE(r.ok()) << r.status().message;
  return r.ok() ? *r : std::vector<int64_t>{};
}

float d2(std::span<const float> p, size_t i, const float* q) {
  const float dx = p[3 * i] - q[0], dy = p[3 * i + 1] - q[1], dz = p[3 * i + 2] - q[2];
  return (dx * dx + dy * dy) + dz * dz;
}

std::vector<int64_t> brute_knn(std::span<const float> p, std::span<const float> q, int64_t k) {
  const size_t n = p.size() / 3;
  std::vector<int64_t> out;
  for (size_t i = 0; i < q.size() / 3; ++i) {
    std::vector<std::pair<float, int64_t>> all(n);
    for (size_t j = 0; j < n; ++j) all[j] = {d2(p, j, q.data() + 3 * i), int64_t(j)};
    std::partial_sort(all.begin(), all.begin() + k, all.end());
    for (int64_t j = 0; j < k; ++j) out.push_back(all[static_cast<size_t>(j)].second);
  }
  return out;
}

/// Rows equal as sets; where they differ, only by points tied with the k-th distance.
void expect_same_neighbours(std::span<const float> p, std::span<const float> q,
                            const std::vector<int64_t>& a, const std::vector<int64_t>& b,
                            int64_t k) {
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < q.size() / 3; ++i) {
    std::set<int64_t> sa(a.begin() + i * k, a.begin() + (i + 1) * k);
    std::set<int64_t> sb(b.begin() + i * k, b.begin() + (i + 1) * k);
    if (sa == sb) continue;
    const float kth = d2(p, static_cast<size_t>(a[(i + 1) * k - 1]), q.data() + 3 * i);
    for (auto j : sa) {
      if (!sb.count(j)) {
        EXPECT_EQ(d2(p, static_cast<size_t>(j), q.data() + 3 * i), kth);
      }
    }
  }
}

TEST(SamplingTest, PmpAndPclFpsSelectTheSameIndicesOnRandomClouds) {
  for (uint32_t seed = 0; seed < 4; ++seed) {
    const size_t n = 1000 + 3000 * seed;
    const auto p = random_cloud(n, seed);
    const int64_t start = seed * 7 % static_cast<int64_t>(n);
    const auto ref = fps(p, 200, start, Backend::kPcl);
    ASSERT_EQ(ref.size(), 200u);
    EXPECT_EQ(ref[0], start);
    EXPECT_EQ(fps(p, 200, start, Backend::kPmp), ref) << "seed " << seed;
    EXPECT_EQ(fps(p, 200, start, Backend::kPmp, 1), ref) << "one thread, seed " << seed;
    EXPECT_EQ(fps(p, 200, start, Backend::kPmp, 3), ref) << "three threads, seed " << seed;
  }
}

TEST(SamplingTest, PmpAndPclFpsSelectTheSameIndicesOnASyntheticPointMapCloud) {
  const auto p = synthetic_cloud(64, 3);
  ASSERT_GT(p.size() / 3, 5000u);
  const auto ref = fps(p, 512, 0, Backend::kPcl);
  EXPECT_EQ(fps(p, 512, 0, Backend::kPmp), ref);
  EXPECT_EQ(fps(p, 512, 0, Backend::kPmp, 2), ref);
}

TEST(SamplingTest, FpsOfEveryPointAndOfDuplicatesMatchesPcl) {
  auto p = random_cloud(50, 3);
  p.insert(p.end(), p.begin(), p.begin() + 30);  // 10 duplicated points
  const auto ref = fps(p, 60, 5, Backend::kPcl);
  EXPECT_EQ(fps(p, 60, 5, Backend::kPmp), ref);
  const auto all = fps(p, 60, 5, Backend::kPmp);
  EXPECT_EQ(std::set<int64_t>(all.begin(), all.end()).size(), 60u);
}

TEST(SamplingTest, FpsIsDeterministicAndStartsAtTheStartIndex) {
  const auto p = random_cloud(40000, 11);
  const auto a = fps(p, 300, 123, Backend::kPmp);
  EXPECT_EQ(a[0], 123);
  EXPECT_EQ(fps(p, 300, 123, Backend::kPmp), a);
  EXPECT_EQ(fps(p, 300, 123, Backend::kPmp, 2), a);
  EXPECT_NE(fps(p, 300, 0, Backend::kPmp), a);
}

TEST(SamplingTest, FpsTiesGoToTheLowestIndex) {
  // A 1-D grid: from point 0 the farthest is unique, then many points tie.
  std::vector<float> p;
  for (int i = 0; i < 9; ++i) p.insert(p.end(), {float(i), 0, 0});
  const auto ref = fps(p, 5, 4, Backend::kPcl);
  EXPECT_EQ(ref, (std::vector<int64_t>{4, 0, 8, 2, 6}));
  EXPECT_EQ(fps(p, 5, 4, Backend::kPmp), ref);
}

TEST(SamplingTest, FpsBreaksTiesOfFloatDistancesAsPclDoes) {
  // Squared distances 4 and 4 + 1 ulp have the same float square root (2): PCL sees a tie
  // and takes the lower index, although point 1 is farther in squared distance.
  const float e = 0.00069053f;
  const std::vector<float> p = {2, 0, 0, 2, e, 0, 0, 0, 0, 0.5f, 0.5f, 0};
  const float a = d2(p, 0, &p[6]), b = d2(p, 1, &p[6]);
  ASSERT_LT(a, b);
  ASSERT_EQ(std::sqrt(a), std::sqrt(b));
  const auto ref = fps(p, 3, 2, Backend::kPcl);
  EXPECT_EQ(ref, (std::vector<int64_t>{2, 0, 3}));
  EXPECT_EQ(fps(p, 3, 2, Backend::kPmp), ref);
}

TEST(SamplingTest, FpsRejectsBadArguments) {
  const auto p = random_cloud(10, 1);
  EXPECT_FALSE(farthest_point_sampling(p, 11, 0).ok());
  EXPECT_FALSE(farthest_point_sampling(p, 3, 10).ok());
  EXPECT_FALSE(farthest_point_sampling(std::span(p).first(29), 3, 0).ok());
  EXPECT_TRUE(farthest_point_sampling(p, 0, 0)->empty());
}

TEST(SamplingTest, KnnNeighbourSetsEqualPclAndBruteForce) {
  for (uint32_t seed = 0; seed < 3; ++seed) {
    const auto p = seed == 2 ? synthetic_cloud(64, 3) : random_cloud(5000 + 5000 * seed, seed);
    const auto q_idx = fps(p, 100, 0, Backend::kPmp);
    std::vector<float> q;
    for (auto i : q_idx) q.insert(q.end(), p.begin() + 3 * i, p.begin() + 3 * i + 3);
    auto extra = random_cloud(20, 99, 2.0f);  // queries that are not points, some outside
    q.insert(q.end(), extra.begin(), extra.end());
    const int64_t k = 32;
    auto mine = knn(p, q, k);
    auto ref = knn(p, q, k, Backend::kPcl);
    ASSERT_TRUE(mine.ok()) << mine.status().message;
    ASSERT_TRUE(ref.ok()) << ref.status().message;
    const auto brute = brute_knn(p, q, k);
    expect_same_neighbours(p, q, *mine, *ref, k);
    expect_same_neighbours(p, q, *mine, brute, k);
    for (size_t i = 0; i < q_idx.size(); ++i) EXPECT_EQ((*mine)[i * k], q_idx[i]);
    // Sorted by distance.
    for (size_t i = 0; i < q.size() / 3; ++i)
      for (int64_t j = 1; j < k; ++j)
        EXPECT_LE(d2(p, static_cast<size_t>((*mine)[i * k + j - 1]), q.data() + 3 * i),
                  d2(p, static_cast<size_t>((*mine)[i * k + j]), q.data() + 3 * i));
  }
}

TEST(SamplingTest, KnnWithKAboveTheCloudSizeIsAnError) {
  const auto p = random_cloud(10, 1);
  const std::vector<float> q = {0, 0, 0};
  const auto r = knn(p, q, 11);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message.find("1 <= k <= N"), std::string::npos);
  EXPECT_FALSE(knn(p, q, 0).ok());
  auto all = knn(p, q, 10);
  ASSERT_TRUE(all.ok());
  EXPECT_EQ(std::set<int64_t>(all->begin(), all->end()).size(), 10u);
}

TEST(SamplingTest, FpsPaddedRepeatsTheSelectionForSmallClouds) {
  const auto p = random_cloud(5, 2);
  auto r = fps_padded(p, 12);
  ASSERT_TRUE(r.ok());
  ASSERT_EQ(r->size(), 12u);
  for (size_t i = 5; i < 12; ++i) EXPECT_EQ((*r)[i], (*r)[i % 5]);
  EXPECT_FALSE(fps_padded({}, 4).ok());
}

class CloudDatasetTest : public ::testing::Test {
 protected:
  void SetUp() override {
    options_.episodes = 2;
    options_.steps = 3;
    options_.width = options_.height = 32;
    options_.pointmaps = true;
    ASSERT_TRUE(formats::write_synthetic_dataset(path(), options_).ok());
  }
  std::filesystem::path path() const { return dir_ / "ds"; }
  testing::TempDir dir_;
  formats::SyntheticOptions options_;
};

TEST_F(CloudDatasetTest, PointcloudAddsANewVersionWithTheRightShapesInsideTheBox) {
  const int64_t before = (*formats::Dataset::open(path()))->version();
  PointCloudOptions o;
  o.points = 256;
  o.source.color = true;
  o.source.box = Box3{{-0.3f, -0.3f, -0.05f}, {0.3f, 0.3f, 0.5f}};
  auto r = add_pointcloud_stream(path(), o);
  ASSERT_TRUE(r.ok()) << r.status().message;
  EXPECT_EQ(*r, 2);
  auto ds = *formats::Dataset::open(path());
  EXPECT_GT(ds->version(), before);
  ASSERT_NE(ds->stream("pointcloud"), nullptr);
  EXPECT_EQ(ds->stream("pointcloud")->shape, (std::vector<int64_t>{256, 6}));
  for (const auto& e : ds->episodes()) {
    auto a = ds->read_array(e.index, "pointcloud");
    ASSERT_TRUE(a.ok()) << a.status().message;
    EXPECT_EQ(a->shape, (std::vector<int64_t>{e.num_steps, 256, 6}));
    const auto v = a->as<float>();
    for (size_t i = 0; i < v.size(); i += 6) {
      const auto& b = *o.source.box;
      for (int c = 0; c < 3; ++c) {
        EXPECT_GE(v[i + c], float(b.min[size_t(c)]));
        EXPECT_LE(v[i + c], float(b.max[size_t(c)]));
        EXPECT_GE(v[i + 3 + c], 0.0f);
        EXPECT_LE(v[i + 3 + c], 1.0f);
      }
    }
  }
  // Re-running finds nothing to do.
  EXPECT_EQ(*add_pointcloud_stream(path(), o), 0);
}

TEST_F(CloudDatasetTest, PointcloudOfTheWholeCloudMatchesFpsOfTheFusedStep) {
  PointCloudOptions o;
  o.points = 64;
  o.source.cameras = {"static"};
  ASSERT_TRUE(add_pointcloud_stream(path(), o).ok());
  auto ds = *formats::Dataset::open(path());
  EXPECT_EQ(ds->stream("pointcloud")->shape, (std::vector<int64_t>{64, 3}));
  const auto& e = ds->episodes()[1];
  auto cloud = fuse_step_cloud(*ds, e, 2, o.source);
  ASSERT_TRUE(cloud.ok());
  const auto sel = *farthest_point_sampling(cloud->xyz, 64, 0);
  auto a = ds->read_array(e.index, "pointcloud", 2, 3);
  ASSERT_TRUE(a.ok());
  const auto v = a->as<float>();
  for (size_t i = 0; i < 64; ++i)
    for (size_t c = 0; c < 3; ++c)
      EXPECT_EQ(v[3 * i + c], cloud->xyz[3 * static_cast<size_t>(sel[i]) + c]);
}

TEST_F(CloudDatasetTest, PatchesAddCentresAndCentreRelativeNeighbours) {
  PatchOptions o;
  o.centers = 16;
  o.k = 8;
  auto r = add_patch_streams(path(), o);
  ASSERT_TRUE(r.ok()) << r.status().message;
  auto ds = *formats::Dataset::open(path());
  EXPECT_EQ(ds->stream("patches")->shape, (std::vector<int64_t>{16, 8, 3}));
  EXPECT_EQ(ds->stream("patch_centers")->shape, (std::vector<int64_t>{16, 3}));
  auto patches = *ds->read_array(0, "patches");
  auto centers = *ds->read_array(0, "patch_centers");
  EXPECT_EQ(patches.shape, (std::vector<int64_t>{3, 16, 8, 3}));
  EXPECT_EQ(centers.shape, (std::vector<int64_t>{3, 16, 3}));
  const auto pv = patches.as<float>();
  for (size_t c = 0; c < 3 * 16; ++c)  // the nearest neighbour of a centre is itself
    for (size_t a = 0; a < 3; ++a) EXPECT_EQ(pv[c * 8 * 3 + a], 0.0f);
}

TEST_F(CloudDatasetTest, MissingPointMapsNameTheCameraAndThePointmapsCommand) {
  PointCloudOptions o;
  o.source.cameras = {"nowhere"};
  auto r = add_pointcloud_stream(path(), o);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message.find("pointmap/nowhere"), std::string::npos);
  EXPECT_NE(r.status().message.find("pointmaps"), std::string::npos);
  EXPECT_NE(r.status().message.find(path().string()), std::string::npos);
}

TEST_F(CloudDatasetTest, AnEmptyBoxIsAnErrorNamingTheEpisodeAndStep) {
  PointCloudOptions o;
  o.source.box = Box3{{10, 10, 10}, {11, 11, 11}};
  auto r = add_pointcloud_stream(path(), o);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message.find("episode 0"), std::string::npos);
  EXPECT_NE(r.status().message.find("step 0"), std::string::npos);
}

TEST(PlyTest, WrittenCloudReadsBackWithItsHeaderAndBinaryBody) {
  testing::TempDir dir;
  const auto xyz = random_cloud(100, 5);
  std::vector<uint8_t> rgb(300);
  for (size_t i = 0; i < rgb.size(); ++i) rgb[i] = static_cast<uint8_t>(i * 7);
  const auto path = dir / "cloud.ply";
  ASSERT_TRUE(write_ply(path, xyz, rgb).ok());

  std::ifstream in(path, std::ios::binary);
  std::string line, header;
  std::vector<std::string> lines;
  while (std::getline(in, line)) {
    lines.push_back(line);
    if (line == "end_header") break;
  }
  ASSERT_GE(lines.size(), 4u);
  EXPECT_EQ(lines[0], "ply");
  EXPECT_EQ(lines[1], "format binary_little_endian 1.0");
  std::vector<std::string> props;
  int64_t count = -1;
  for (const auto& l : lines) {
    std::istringstream s(l);
    std::string word, type, name;
    s >> word;
    if (word == "element") s >> type >> count;
    if (word == "property") {
      s >> type >> name;
      props.push_back(type + " " + name);
    }
  }
  EXPECT_EQ(count, 100);
  EXPECT_EQ(props, (std::vector<std::string>{"float x", "float y", "float z", "uchar red",
                                             "uchar green", "uchar blue"}));
  std::vector<char> body((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  ASSERT_EQ(body.size(), 100u * 15);
  for (size_t i = 0; i < 100; ++i) {
    float v[3];
    std::memcpy(v, body.data() + 15 * i, 12);
    for (size_t c = 0; c < 3; ++c) EXPECT_EQ(v[c], xyz[3 * i + c]);
    for (size_t c = 0; c < 3; ++c)
      EXPECT_EQ(static_cast<uint8_t>(body[15 * i + 12 + c]), rgb[3 * i + c]);
  }
  // Nothing temporary is left beside it.
  EXPECT_EQ(std::distance(std::filesystem::directory_iterator(dir.path()),
                          std::filesystem::directory_iterator()),
            1);
  EXPECT_FALSE(write_ply(dir / "bad.ply", std::span(xyz).first(10)).ok());
}

}  // namespace
}  // namespace pmp::preprocess
