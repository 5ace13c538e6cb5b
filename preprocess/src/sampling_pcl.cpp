// The PCL reference behind preprocess/sampling.hpp. PCL headers stay in this file: they
// compile slowly and must not leak into pmp's public headers.
#include <pcl/filters/farthest_point_sampling.h>
#include <pcl/kdtree/kdtree_flann.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>

#include <algorithm>
#include <map>
#include <mutex>
#include <random>
#include <utility>

#include "pmp/preprocess/sampling.hpp"

namespace pmp::preprocess::detail {

namespace {

pcl::PointCloud<pcl::PointXYZ>::Ptr to_cloud(std::span<const float> points) {
  auto cloud = std::make_shared<pcl::PointCloud<pcl::PointXYZ>>();
  const size_t n = points.size() / 3;
  cloud->resize(n);
  for (size_t i = 0; i < n; ++i)
    (*cloud)[i] = pcl::PointXYZ(points[3 * i], points[3 * i + 1], points[3 * i + 2]);
  return cloud;
}

/// The first index pcl::FarthestPointSampling picks for `seed` on a cloud of `size` points:
/// the same draw as its applyFilter (mt19937 seeded, uniform over [0, size-1]).
pcl::index_t pcl_first_index(unsigned seed, size_t size) {
  std::mt19937 gen(seed);
  std::uniform_int_distribution<pcl::index_t> dis(0, static_cast<pcl::index_t>(size - 1));
  return dis(gen);
}

/// A seed that makes PCL start at `start`. PCL takes no start index, only a seed for a random
/// start; searching the seed (rather than permuting the cloud) keeps every other point's index,
/// so PCL's lowest-index tie rule stays the same. Cached: the search is ~N mt19937 seedings.
unsigned seed_for_start(size_t size, int64_t start) {
  static std::mutex mutex;
  static std::map<std::pair<size_t, int64_t>, unsigned> cache;
  std::lock_guard lock(mutex);
  const auto key = std::make_pair(size, start);
  if (auto it = cache.find(key); it != cache.end()) return it->second;
  unsigned seed = 0;
  while (pcl_first_index(seed, size) != start) ++seed;  // each index has probability 1/size
  cache.emplace(key, seed);
  return seed;
}

}  // namespace

std::vector<int64_t> fps_pcl(std::span<const float> points, int64_t n_samples,
                             int64_t start_index) {
  const size_t n = points.size() / 3;
  if (n_samples == 0) return {};
  if (n == 1) return {0};
  // PCL returns the input order unchanged when asked for every point, so ask for N-1 and add
  // the one point left: that is what FPS selects last.
  const bool all = static_cast<size_t>(n_samples) == n;
  pcl::FarthestPointSampling<pcl::PointXYZ> fps;
  fps.setInputCloud(to_cloud(points));
  fps.setSample(all ? n - 1 : static_cast<size_t>(n_samples));
  fps.setSeed(seed_for_start(n, start_index));
  pcl::Indices indices;
  fps.filter(indices);
  std::vector<int64_t> out(indices.begin(), indices.end());
  if (all) {
    std::vector<bool> taken(n, false);
    for (auto i : out) taken[static_cast<size_t>(i)] = true;
    for (size_t i = 0; i < n; ++i)
      if (!taken[i]) out.push_back(static_cast<int64_t>(i));
  }
  return out;
}

std::vector<int64_t> knn_pcl(std::span<const float> points, std::span<const float> queries,
                             int64_t k) {
  pcl::KdTreeFLANN<pcl::PointXYZ> tree;  // sorted results by default
  tree.setInputCloud(to_cloud(points));
  const size_t q = queries.size() / 3;
  const auto kk = static_cast<size_t>(k);
  std::vector<int64_t> out(q * kk);
  pcl::Indices indices;
  std::vector<float> sq;
  std::vector<std::pair<float, int64_t>> row(kk);
  for (size_t i = 0; i < q; ++i) {
    const pcl::PointXYZ p(queries[3 * i], queries[3 * i + 1], queries[3 * i + 2]);
    tree.nearestKSearch(p, static_cast<int>(k), indices, sq);
    // FLANN orders equal distances arbitrarily; pmp's contract is ties by index.
    for (size_t j = 0; j < kk; ++j) row[j] = {sq[j], indices[j]};
    std::sort(row.begin(), row.end());
    for (size_t j = 0; j < kk; ++j) out[i * kk + j] = row[j].second;
  }
  return out;
}

}  // namespace pmp::preprocess::detail
