// `pmp preprocess DATASET pointmaps` and `pmp preprocess DATASET stats`: point maps from depth
// and normalisers from statistics (preprocess/pointmap.hpp, preprocess/normalizers.hpp). The
// other preprocess subcommands register themselves through the hooks in cli.hpp.
#include <cmath>
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "cli.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/preprocess/normalizers.hpp"
#include "pmp/preprocess/pointmap.hpp"

namespace pmp::cli {

namespace {

namespace pre = pmp::preprocess;

std::vector<std::string> split(const std::string& text, char sep = ',') {
  std::vector<std::string> out;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, sep))
    if (!item.empty()) out.push_back(item);
  return out;
}

struct PointmapArgs {
  std::string dataset;
  std::string cameras, frame = "world", base_transform, box, size, dtype = "float32";
  std::string depth_prefix = "depth";
  double min_depth = 0, max_depth = INFINITY;
  bool json = false;
};

struct StatsArgs {
  std::string dataset, streams;
  bool json = false, dry_run = false;
};

/// A missing DATASET is a usage error (exit 2), as CLI11 reports other missing arguments.
std::string stat_text(double v) { return number_text(v, 5); }

void register_pointmaps(CLI::App* pre_app) {
  auto* sub = pre_app->add_subcommand("pointmaps", "Point maps from depth, intrinsics and poses");
  auto a = std::make_shared<PointmapArgs>();
  sub->add_option("dataset", a->dataset, "Dataset directory (or give it before 'pointmaps')");
  sub->add_option("--cameras", a->cameras,
                  "Comma-separated cameras (default: every camera "
                  "with a depth stream)");
  sub->add_option("--frame", a->frame,
                  "Output frame: world (extrinsics), base "
                  "(--base-transform * extrinsics) or camera (no poses)")
      ->check(CLI::IsMember({"world", "base", "camera"}));
  sub->add_option("--base-transform", a->base_transform,
                  "World-to-base transform: 16 numbers, row-major 4x4, comma- or "
                  "space-separated (needed for --frame base)");
  sub->add_option("--min-depth", a->min_depth, "Metres; nearer pixels are masked (default 0)")
      ->check(CLI::NonNegativeNumber);
  sub->add_option("--max-depth", a->max_depth, "Metres; farther pixels are masked (default none)")
      ->check(CLI::PositiveNumber);
  sub->add_option("--box", a->box,
                  "Workspace crop in the output frame, metres: "
                  "xmin,ymin,zmin,xmax,ymax,zmax");
  sub->add_option("--size", a->size, "Resize to WxH: outputs go to a new camera <cam>_WxH");
  sub->add_option("--dtype", a->dtype, "float32 (default) or float16")
      ->check(CLI::IsMember({"float32", "float16"}));
  sub->add_option("--depth-prefix", a->depth_prefix,
                  "Read <prefix>/<cam> instead of depth/<cam> (e.g. depth_filled)");
  sub->add_flag("--json", a->json, "Print the summary as JSON");
  sub->footer(
      "For every camera with a depth stream, intrinsics and extrinsics/<cam> (camera-to-world per "
      "step, OpenCV axes; intrinsics.convention 'opengl' means an OpenGL camera pose), writes "
      "pointmap/<cam> [H,W,3] (metres in the chosen frame; masked points are 0) and "
      "pointmap_valid/<cam> [H,W] (1 = valid). Pixels with depth <= 0, NaN, outside "
      "[--min-depth, --max-depth] or outside --box are masked. With --size WxH, depth is resized "
      "nearest-neighbour (no new values), RGB with area interpolation and the intrinsics are "
      "rescaled, all under the new camera <cam>_WxH, so pixels stay aligned; the source streams "
      "stay. Every episode's inputs are checked before anything is written; episodes are then "
      "committed one at a time, so an interrupted run resumes and a re-run adds nothing.");
  set_body(sub, [a, pre_app] {
    pre::PointmapJobOptions o;
    const std::string dataset = preprocess_dataset(pre_app, a->dataset, "pointmaps");
    o.cameras = split(a->cameras);
    o.frame = a->frame;
    if (!a->base_transform.empty()) {
      const auto m = parse_numbers(a->base_transform, "--base-transform", 16);
      Pose t;
      std::copy(m.begin(), m.end(), t.begin());
      o.base_transform = t;
    }
    if (o.frame == "base" && !o.base_transform)
      throw UserError("--frame base needs --base-transform (16 numbers, world to base)");
    o.min_depth = float(a->min_depth);
    o.max_depth = float(a->max_depth);
    if (!a->box.empty()) {
      o.box = parse_box(a->box, "--box");
    }
    if (!a->size.empty()) {
      const auto x = a->size.find_first_of("xX");
      int w = 0, h = 0;
      try {
        if (x != std::string::npos) {
          w = std::stoi(a->size.substr(0, x));
          h = std::stoi(a->size.substr(x + 1));
        }
      } catch (const std::exception&) {
      }
      if (w <= 0 || h <= 0 || w > 16384 || h > 16384)
        throw UserError("--size must be WxH, e.g. 128x128, not '" + a->size + "'");
      o.size = std::make_pair(w, h);
    }
    o.dtype = a->dtype == "float16" ? pre::PointDType::kFloat16 : pre::PointDType::kFloat32;
    o.depth_prefix = a->depth_prefix;
    auto bar = std::make_shared<ProgressBar>("pointmaps", 0);
    o.progress = [&bar](size_t done, size_t total) {
      if (done == 1) bar = std::make_shared<ProgressBar>("pointmaps", total);
      bar->update(done);
    };
    const auto r = check(pre::compute_pointmaps(dataset, o));
    bar.reset();
    if (a->json) {
      nlohmann::json j = {{"dataset", dataset},
                          {"cameras", r.cameras},
                          {"streams", r.streams},
                          {"episodes_written", r.episodes_written},
                          {"version_before", r.version_before},
                          {"version_after", r.version_after},
                          {"points", r.points},
                          {"valid_points", r.valid_points}};
      std::printf("%s\n", j.dump(2).c_str());
      return kExitOk;
    }
    std::string streams;
    for (const auto& s : r.streams) streams += (streams.empty() ? "" : ", ") + s;
    if (r.episodes_written == 0) {
      std::printf("%s: every episode already has %s; nothing to do (version %lld)\n",
                  dataset.c_str(), streams.c_str(), static_cast<long long>(r.version_after));
      return kExitOk;
    }
    std::printf("%s: wrote %s for %lld episodes (version %lld -> %lld)\n", dataset.c_str(),
                streams.c_str(), static_cast<long long>(r.episodes_written),
                static_cast<long long>(r.version_before), static_cast<long long>(r.version_after));
    std::printf("  frame %s, %lld points, %.1f %% valid\n", o.frame.c_str(),
                static_cast<long long>(r.points),
                r.points ? 100.0 * double(r.valid_points) / double(r.points) : 0.0);
    return kExitOk;
  });
}

void register_stats(CLI::App* pre_app) {
  auto* sub = pre_app->add_subcommand("stats", "Per-dimension statistics and normalisers");
  auto a = std::make_shared<StatsArgs>();
  sub->add_option("dataset", a->dataset, "Dataset directory (or give it before 'stats')");
  sub->add_option("--streams", a->streams,
                  "Comma-separated streams (default: actions, state and every pointmap/<cam>)");
  sub->add_flag("--json", a->json, "Print the normalisers as JSON");
  sub->add_flag("--dry-run", a->dry_run, "Print only; do not store them in the dataset");
  sub->footer(
      "Computes count, mean, std, min, max (exact, two passes) and q01/q99 (quantile sketch, "
      "0.5 % relative error) per dimension; point-map coordinates count only where "
      "pointmap_valid is 1. Stores normalisers in the dataset attrs under \"normalizers\" as a "
      "new version: min-max to [-1, 1] (y = x * scale + offset) and mean-std (y = (x - mean) / "
      "std).");
  set_body(sub, [a, pre_app] {
    const std::string dataset = preprocess_dataset(pre_app, a->dataset, "stats");
    auto ds = check(formats::Dataset::open(dataset));
    auto streams = a->streams.empty() ? pre::default_stat_streams(*ds) : split(a->streams);
    if (streams.empty()) throw UserError("dataset " + dataset + ": no streams to describe");
    const auto n = check(pre::compute_normalizers(*ds, streams));
    const int64_t before = ds->version();
    ds.reset();
    int64_t version = before;
    if (!a->dry_run) version = check(pre::store_normalizers(dataset, n));
    if (a->json) {
      std::printf("%s\n", nlohmann::json({{"dataset", dataset},
                                          {"version", version},
                                          {"normalizers", pre::to_json(n)}})
                              .dump(2)
                              .c_str());
      return kExitOk;
    }
    std::printf("%-24s %3s %10s %10s %10s %10s %10s %10s %10s\n", "stream", "dim", "count", "mean",
                "std", "min", "max", "q01", "q99");
    for (const auto& [name, sn] : n.streams)
      for (size_t c = 0; c < sn.dims.size(); ++c) {
        const auto& s = sn.dims[c];
        std::printf("%-24s %3zu %10llu %10s %10s %10s %10s %10s %10s\n", name.c_str(), c,
                    static_cast<unsigned long long>(s.count), stat_text(s.mean).c_str(),
                    stat_text(s.std).c_str(), stat_text(s.min).c_str(), stat_text(s.max).c_str(),
                    stat_text(s.q01).c_str(), stat_text(s.q99).c_str());
      }
    if (a->dry_run)
      std::printf("not stored (--dry-run)\n");
    else
      std::printf("stored under attrs.normalizers (version %lld -> %lld)\n",
                  static_cast<long long>(before), static_cast<long long>(version));
    return kExitOk;
  });
}

}  // namespace

void register_preprocess(CLI::App& app) {
  auto* pre_app = app.add_subcommand("preprocess", "Compute point maps, clouds and statistics");
  pre_app->require_subcommand(0, 1);
  // `pmp preprocess DATASET <op>`: the dataset may come before the operation (as in the docs)
  // or after it. Other subcommands can read it with pre_app->get_option("dataset").
  pre_app->add_option("dataset", "Dataset directory (read by the operations)");
  register_pointmaps(pre_app);
  register_stats(pre_app);
  register_preprocess_fill_depth(pre_app);
  register_preprocess_clouds(pre_app);
}

}  // namespace pmp::cli
