// `pmp preprocess fill-depth`: repairs depth holes into depth_filled/<camera> streams
// (preprocess/include/pmp/preprocess/fill_depth.hpp).
#include <algorithm>
#include <cstdio>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "cli.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/preprocess/fill_depth.hpp"

namespace pmp::cli {

namespace {

struct FillArgs {
  std::string dataset;
  std::vector<std::string> cameras;
  float min_depth = 0.0f;
  float max_depth = std::numeric_limits<float>::infinity();
  float sigma = 10.0f;
  bool no_guide = false;
};

}  // namespace

void register_preprocess_fill_depth(CLI::App* preprocess) {
  auto* sub = preprocess->add_subcommand(
      "fill-depth", "Fill depth holes guided by RGB, into depth_filled/<camera>");
  sub->footer(
      "For each camera with depth/<camera> (float32 metres, or uint16 with attrs.depth_scale), "
      "writes depth_filled/<camera> float32 [H,W] metres as a new dataset version. Invalid "
      "pixels (0, NaN, inf, outside [--min-depth, --max-depth]) get the depth that minimises "
      "sum w_pq (d_p - d_q)^2 over 4-neighbours with the valid pixels fixed, "
      "w_pq = exp(-|I_p - I_q|^2 / (2 sigma^2)) from rgb/<camera> (w = 1 with --no-guide): "
      "colorization-style inpainting solved with CHOLMOD. Valid pixels are copied unchanged; "
      "frames without any valid pixel stay 0. Episodes are committed one by one, so an "
      "interrupted run resumes; the input is checked first and nothing is written if it is "
      "bad. Progress goes to stderr.");
  auto args = std::make_shared<FillArgs>();
  sub->add_option("DATASET", args->dataset, "Dataset directory");
  sub->add_option("--cameras", args->cameras,
                  "Cameras to fill, comma-separated (default: every camera with depth)")
      ->delimiter(',');
  sub->add_option("--min-depth", args->min_depth, "Smallest valid depth, metres (default 0)")
      ->check(CLI::Range(0.0f, std::numeric_limits<float>::max()));
  sub->add_option("--max-depth", args->max_depth, "Largest valid depth, metres (default none)")
      ->check(CLI::PositiveNumber);
  sub->add_option("--sigma", args->sigma,
                  "Colour weight scale in 8-bit RGB levels (default 10; larger smooths across "
                  "colour edges)")
      ->check(CLI::PositiveNumber);
  sub->add_flag("--no-guide", args->no_guide, "Ignore rgb/<camera>: unweighted Laplacian fill");

  set_body(sub, [preprocess, args] {
    const std::string path = preprocess_dataset(preprocess, args->dataset, "fill-depth");
    if (!(args->max_depth > args->min_depth))
      throw UserError("--max-depth must be larger than --min-depth");
    preprocess::FillDepthStreamOptions options;
    options.cameras = args->cameras;
    options.fill.min_depth = args->min_depth;
    options.fill.max_depth = args->max_depth;
    options.fill.sigma = args->sigma;
    options.fill.use_guide = !args->no_guide;

    std::optional<ProgressBar> bar;
    auto progress = [&bar](size_t done, size_t total) {
      if (!bar) bar.emplace("fill-depth", total);
      bar->update(done);
    };
    const auto tally = check(preprocess::fill_depth_dataset(path, options, progress));
    bar.reset();
    if (tally.episodes == 0) {
      std::printf("fill-depth: nothing to do, every episode of %s holds depth_filled already\n",
                  path.c_str());
      return kExitOk;
    }
    std::string cameras;
    for (const auto& c : tally.cameras) cameras += (cameras.empty() ? "" : ", ") + c;
    const double pixels = double(std::max<int64_t>(1, tally.pixels));
    std::printf(
        "fill-depth: %lld episodes, %lld frames (cameras %s): %.2f %% of pixels were holes, "
        "%.2f %% filled, %.2f %% left 0 (no valid depth to fill from); version %lld\n",
        static_cast<long long>(tally.episodes), static_cast<long long>(tally.frames),
        cameras.c_str(), 100.0 * double(tally.holes) / pixels,
        100.0 * double(tally.filled) / pixels, 100.0 * double(tally.holes - tally.filled) / pixels,
        static_cast<long long>(check(formats::Dataset::open(path))->version()));
    return kExitOk;
  });
}

}  // namespace pmp::cli
