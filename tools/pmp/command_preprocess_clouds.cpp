// `pmp preprocess DATASET pointcloud`, `pmp preprocess DATASET patches` and `pmp export-ply`:
// fused, FPS-sampled point clouds of each step (preprocess/sampling.hpp, preprocess/ply.hpp).
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <memory>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "cli.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/preprocess/ply.hpp"
#include "pmp/preprocess/sampling.hpp"

namespace pmp::cli {

namespace {

namespace pre = pmp::preprocess;

struct CloudArgs {
  std::string dataset;
  std::vector<std::string> cameras;
  std::string box;
  int64_t points = 1024;
  bool color = false;
  int64_t centers = 256;
  int64_t k = 32;
};

void add_source_options(CLI::App* sub, CloudArgs& a) {
  sub->add_option("DATASET", a.dataset, "Dataset directory (or give it before the operation)");
  sub->add_option("--cameras", a.cameras,
                  "Cameras to fuse, comma-separated (default: every camera with pointmap/<cam>)")
      ->delimiter(',');
  sub->add_option("--box", a.box,
                  "Keep only points inside xmin,ymin,zmin,xmax,ymax,zmax (world frame, metres)");
}

pre::CloudSource source_of(const CloudArgs& a) {
  pre::CloudSource s;
  s.cameras = a.cameras;
  if (!a.box.empty()) s.box = parse_box(a.box, "--box");
  s.color = a.color;
  return s;
}

void report(const char* op, const std::string& path, int64_t episodes, const char* streams) {
  if (episodes == 0) {
    std::printf("%s: nothing to do, every episode of %s holds %s already\n", op, path.c_str(),
                streams);
    return;
  }
  std::printf("%s: added %s to %lld episodes; version %lld\n", op, streams,
              static_cast<long long>(episodes),
              static_cast<long long>(check(formats::Dataset::open(path))->version()));
}

}  // namespace

void register_preprocess_clouds(CLI::App* preprocess) {
  {
    auto* sub = preprocess->add_subcommand(
        "pointcloud", "Fused, farthest-point-sampled cloud of each step, into `pointcloud`");
    sub->footer(
        "Per step, fuses the valid points of pointmap/<camera> of every chosen camera "
        "(pointmap_valid/<camera> as the mask; float32 or float16 point maps, world frame), "
        "keeps those inside --box, and selects N of them by farthest point sampling from the "
        "first fused point (cameras in order, pixels row-major). A step with fewer than N "
        "points repeats its selection from the start; a step with none is an error. Writes "
        "stream `pointcloud` float32 [N,3] (xyz metres) or, with --color, [N,6] (xyz, then "
        "rgb/<camera> of the same pixel / 255) as a new dataset version, episode by episode "
        "(an interrupted run resumes). Needs point maps: run `pmp preprocess DATASET "
        "pointmaps` first. Progress goes to stderr.");
    auto a = std::make_shared<CloudArgs>();
    add_source_options(sub, *a);
    sub->add_option("--points", a->points, "N, points per step (default 1024)")
        ->check(CLI::Range(int64_t{1}, int64_t{1} << 24));
    sub->add_flag("--color", a->color, "Append rgb/255 of each point: [N,6]");
    set_body(sub, [preprocess, a] {
      const std::string path = preprocess_dataset(preprocess, a->dataset, "pointcloud");
      pre::PointCloudOptions o;
      o.source = source_of(*a);
      o.points = a->points;
      std::optional<ProgressBar> bar;
      o.progress = [&bar](size_t done, size_t total) {
        if (!bar) bar.emplace("pointcloud", total);
        bar->update(done);
      };
      const int64_t n = check(pre::add_pointcloud_stream(path, o));
      bar.reset();
      report("pointcloud", path, n, "pointcloud");
      return kExitOk;
    });
  }
  {
    auto* sub = preprocess->add_subcommand(
        "patches", "FPS centres and their k nearest neighbours, into `patches`");
    sub->footer(
        "Per step, fuses the cloud as `pointcloud` does (without colour), selects C centres by "
        "farthest point sampling from the first point (repeating the selection when the step "
        "has fewer than C points), and finds each centre's K nearest fused points (nearest "
        "first, ties by index; repeated cyclically when the step has fewer than K points). "
        "Writes `patch_centers` float32 [C,3] (world frame, metres) and `patches` float32 "
        "[C,K,3] (neighbour minus centre, metres) as a new dataset version. Needs point maps: "
        "run `pmp preprocess DATASET pointmaps` first. Progress goes to stderr.");
    auto a = std::make_shared<CloudArgs>();
    add_source_options(sub, *a);
    sub->add_option("--centers", a->centers, "C, patches per step (default 256)")
        ->check(CLI::Range(int64_t{1}, int64_t{1} << 20));
    sub->add_option("--k", a->k, "K, points per patch (default 32)")
        ->check(CLI::Range(int64_t{1}, int64_t{1} << 16));
    set_body(sub, [preprocess, a] {
      const std::string path = preprocess_dataset(preprocess, a->dataset, "patches");
      pre::PatchOptions o;
      o.source = source_of(*a);
      o.centers = a->centers;
      o.k = a->k;
      std::optional<ProgressBar> bar;
      o.progress = [&bar](size_t done, size_t total) {
        if (!bar) bar.emplace("patches", total);
        bar->update(done);
      };
      const int64_t n = check(pre::add_patch_streams(path, o));
      bar.reset();
      report("patches", path, n, "patches and patch_centers");
      return kExitOk;
    });
  }
}

void register_export_ply(CLI::App& app) {
  auto* sub = app.add_subcommand("export-ply", "Write one step's fused coloured cloud as PLY");
  sub->footer(
      "Fuses the valid points of pointmap/<camera> of every chosen camera at one step (world "
      "frame, metres), coloured from rgb/<camera>, and writes them as a binary little-endian "
      "PLY (float x y z, uchar red green blue) that MeshLab, Blender or CloudCompare open. "
      "The file is written to a temporary name and renamed, so it is never half-written.");
  auto a = std::make_shared<CloudArgs>();
  auto episode = std::make_shared<std::string>();
  auto frame = std::make_shared<int64_t>(0);
  auto out = std::make_shared<std::string>();
  add_source_options(sub, *a);
  sub->get_option("DATASET")->required()->description("Dataset directory");
  sub->add_option("--episode", *episode, "Episode index or key")->required();
  sub->add_option("--frame", *frame, "Step within the episode (default 0)")
      ->check(CLI::NonNegativeNumber);
  sub->add_option("--out", *out, "Output .ply file")->required();
  set_body(sub, [a, episode, frame, out] {
    a->color = true;
    auto ds = check(formats::Dataset::open(a->dataset));
    const auto& e = resolve_episode(*ds, *episode);
    const pre::FusedCloud cloud = check(pre::fuse_step_cloud(*ds, e, *frame, source_of(*a)));
    check(pre::write_ply(*out, cloud.xyz, cloud.rgb));
    std::printf("export-ply: %lld points of episode %lld step %lld -> %s\n",
                static_cast<long long>(cloud.size()), static_cast<long long>(e.index),
                static_cast<long long>(*frame), out->c_str());
    return kExitOk;
  });
}

}  // namespace pmp::cli
