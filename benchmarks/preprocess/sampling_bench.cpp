// `pmp bench sampling`: pmp vs PCL farthest point sampling and KNN (sampling_bench.hpp).
#include "preprocess/sampling_bench.hpp"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <set>
#include <thread>

#include "bench_util.hpp"
#include "pmp/formats/synthetic.hpp"
#include "pmp/preprocess/sampling.hpp"

namespace pmp::bench {

namespace {

using preprocess::Backend;

using bench::median_ms;

}  // namespace

std::vector<float> make_sampling_cloud(int views, int size) {
  formats::SyntheticOptions o;
  o.width = o.height = size;
  o.steps = 4;
  o.cameras.clear();
  const char* names[] = {"static", "gripper"};
  for (int v = 0; v < views; ++v)
    o.cameras.push_back(v < 2 ? names[v] : "view" + std::to_string(v));
  const auto ep = formats::make_synthetic_episode(o, 0);
  const auto want = static_cast<size_t>(views) * static_cast<size_t>(size * size);
  const auto pixels = static_cast<size_t>(size * size);
  std::vector<float> p;
  // Step 0 first; later steps only top up pixels that were invalid (sky) at step 0.
  for (size_t t = 0; t < static_cast<size_t>(o.steps) && p.size() / 3 < want; ++t)
    for (const auto& cam : o.cameras) {
      const auto xyz = ep.streams.at("pointmap/" + cam).as<float>();
      const auto valid = ep.streams.at("pointmap_valid/" + cam).as<uint8_t>();
      for (size_t i = t * pixels; i < (t + 1) * pixels && p.size() / 3 < want; ++i)
        if (valid[i]) p.insert(p.end(), xyz.begin() + 3 * i, xyz.begin() + 3 * i + 3);
    }
  return p;
}

bool SamplingBenchReport::passed() const {
  return fps_identical && knn_identical && fps_ratio() >= options.target_fps_ratio &&
         knn_ratio() >= options.target_knn_ratio;
}

nlohmann::ordered_json SamplingBenchReport::to_json() const {
  return {{"points", points},
          {"hardware_threads", threads},
          {"runs", options.runs},
          {"fps",
           {{"samples", options.samples},
            {"pmp_ms", fps_pmp_ms},
            {"pcl_ms", fps_pcl_ms},
            {"ratio", fps_ratio()},
            {"target_ratio", options.target_fps_ratio},
            {"identical", fps_identical}}},
          {"knn",
           {{"centers", options.centers},
            {"k", options.k},
            {"pmp_ms", knn_pmp_ms},
            {"pcl_ms", knn_pcl_ms},
            {"ratio", knn_ratio()},
            {"target_ratio", options.target_knn_ratio},
            {"identical", knn_identical}}},
          {"passed", passed()}};
}

std::string SamplingBenchReport::table() const {
  char buf[1024];
  std::snprintf(buf, sizeof buf,
                "sampling: %lld points (%d views x %dx%d), %d hardware threads, median of %d runs\n"
                "  %-26s %10s %10s %8s %8s  %s\n"
                "  %-26s %10.2f %10.2f %7.1fx %7.1fx  %s\n"
                "  %-26s %10.2f %10.2f %7.1fx %7.1fx  %s\n",
                static_cast<long long>(points), options.views, options.size, options.size, threads,
                options.runs, "case", "pmp ms", "pcl ms", "ratio", "target", "same selection",
                ("fps to " + std::to_string(options.samples)).c_str(), fps_pmp_ms, fps_pcl_ms,
                fps_ratio(), options.target_fps_ratio, fps_identical ? "yes" : "NO",
                ("knn " + std::to_string(options.centers) + " x " + std::to_string(options.k) +
                 " (build+query)")
                    .c_str(),
                knn_pmp_ms, knn_pcl_ms, knn_ratio(), options.target_knn_ratio,
                knn_identical ? "yes" : "NO");
  return buf;
}

pmp::Result<SamplingBenchReport> run_sampling_bench(const SamplingBenchOptions& options) {
  SamplingBenchReport rep;
  rep.options = options;
  rep.threads = static_cast<int>(std::thread::hardware_concurrency());
  auto say = [&](const std::string& s) {
    if (options.progress) options.progress(s);
  };
  say("rendering the cloud");
  const std::vector<float> cloud = make_sampling_cloud(options.views, options.size);
  rep.points = static_cast<int64_t>(cloud.size() / 3);
  const preprocess::SamplingOptions so{.threads = options.threads};

  // One untimed call each: PCL's start-seed search and page faults are not what is measured.
  auto pmp_sel = preprocess::farthest_point_sampling(cloud, options.samples, 0, Backend::kPmp, so);
  if (!pmp_sel.ok()) return pmp_sel.status();
  auto pcl_sel = preprocess::farthest_point_sampling(cloud, options.samples, 0, Backend::kPcl);
  if (!pcl_sel.ok()) return pcl_sel.status();
  rep.fps_identical = *pmp_sel == *pcl_sel;
  say("fps: pmp");
  rep.fps_pmp_ms = median_ms(options.runs, [&] {
    (void)preprocess::farthest_point_sampling(cloud, options.samples, 0, Backend::kPmp, so);
  });
  say("fps: pcl");
  rep.fps_pcl_ms = median_ms(options.runs, [&] {
    (void)preprocess::farthest_point_sampling(cloud, options.samples, 0, Backend::kPcl);
  });

  std::vector<float> queries;
  const int64_t nc = std::min<int64_t>(options.centers, static_cast<int64_t>(pmp_sel->size()));
  for (int64_t i = 0; i < nc; ++i) {
    const auto s = static_cast<size_t>((*pmp_sel)[static_cast<size_t>(i)]);
    queries.insert(queries.end(), cloud.begin() + 3 * s, cloud.begin() + 3 * s + 3);
  }
  auto pmp_nn = preprocess::knn(cloud, queries, options.k, Backend::kPmp, so);
  if (!pmp_nn.ok()) return pmp_nn.status();
  auto pcl_nn = preprocess::knn(cloud, queries, options.k, Backend::kPcl);
  if (!pcl_nn.ok()) return pcl_nn.status();
  rep.knn_identical = true;
  const auto k = static_cast<size_t>(options.k);
  auto sq = [&](size_t point, size_t query) {
    const float dx = cloud[3 * point] - queries[3 * query];
    const float dy = cloud[3 * point + 1] - queries[3 * query + 1];
    const float dz = cloud[3 * point + 2] - queries[3 * query + 2];
    return (dx * dx + dy * dy) + dz * dz;
  };
  for (size_t i = 0; i < static_cast<size_t>(nc); ++i) {
    const std::set<int64_t> a(pmp_nn->begin() + i * k, pmp_nn->begin() + (i + 1) * k);
    const std::set<int64_t> b(pcl_nn->begin() + i * k, pcl_nn->begin() + (i + 1) * k);
    // Points tied with the k-th distance may be swapped (the cloud has duplicate points).
    const float kth = sq(static_cast<size_t>((*pmp_nn)[(i + 1) * k - 1]), i);
    for (int64_t j : a)
      if (!b.count(j) && sq(static_cast<size_t>(j), i) != kth) rep.knn_identical = false;
  }
  say("knn: pmp");
  rep.knn_pmp_ms = median_ms(options.runs * 4, [&] {
    (void)preprocess::knn(cloud, queries, options.k, Backend::kPmp, so);
  });
  say("knn: pcl");
  rep.knn_pcl_ms = median_ms(
      options.runs * 4, [&] { (void)preprocess::knn(cloud, queries, options.k, Backend::kPcl); });
  return rep;
}

}  // namespace pmp::bench
