// `pmp generate synthetic`: writes (or resumes) a deterministic synthetic RGB-D dataset
// (formats/synthetic.hpp), for demos, tests and benchmarks without downloading anything.
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "cli.hpp"
#include "pmp/formats/synthetic.hpp"

namespace pmp::cli {

namespace {

namespace fs = std::filesystem;

struct GenerateArgs {
  std::string out;
  formats::SyntheticOptions options;
  std::string size = "96x96";
  bool no_pointmaps = false;
};

/// Bytes of every regular file under `path`.
uint64_t bytes_on_disk(const fs::path& path) {
  uint64_t total = 0;
  std::error_code ec;
  for (auto it = fs::recursive_directory_iterator(path, ec); !ec && it != fs::end(it);
       it.increment(ec)) {
    std::error_code size_ec;
    if (it->is_regular_file(size_ec)) {
      const auto n = it->file_size(size_ec);
      if (!size_ec) total += n;
    }
  }
  return total;
}

/// Episodes already committed at `path` (0 if there is no dataset yet).
size_t existing_episodes(const fs::path& path) {
  if (formats::list_versions(path).empty()) return 0;
  auto ds = formats::Dataset::open(path);
  return ds.ok() ? (*ds)->episodes().size() : 0;
}

}  // namespace

void register_generate(CLI::App& app) {
  auto* generate = app.add_subcommand("generate", "Create example datasets");
  generate->require_subcommand(0, 1);

  auto* synthetic = generate->add_subcommand(
      "synthetic", "A deterministic synthetic RGB-D dataset (nothing is downloaded)");
  synthetic->footer(
      "Writes a deterministic synthetic RGB-D dataset: a table with 2-4 coloured spheres and "
      "boxes, one of which is moved, seen by pinhole cameras (depth, point maps, extrinsics, "
      "actions, state, timestamps and language). Rerunning resumes: episodes already in OUT "
      "are kept, only missing ones are written.");
  auto args = std::make_shared<GenerateArgs>();
  synthetic->add_option("OUT", args->out, "Dataset directory to create or extend")->required();
  synthetic
      ->add_option("--episodes", args->options.episodes,
                   "Number of episodes the dataset should hold")
      ->capture_default_str()
      ->check(CLI::Range(0, 1000000));
  synthetic
      ->add_option("--steps", args->options.steps,
                   "Steps per episode (10 Hz); episode i gets steps + i % 3")
      ->capture_default_str()
      ->check(CLI::Range(1, 1000000));
  synthetic->add_option("--size", args->size, "Image size of every camera, WIDTHxHEIGHT in pixels")
      ->capture_default_str()
      ->check(CLI::Validator(
          [](std::string& s) {
            int w = 0, h = 0;
            return parse_size(s, w, h, 1, 8192)
                       ? std::string()
                       : "expected WIDTHxHEIGHT, e.g. 96x96 (1..8192 each)";
          },
          "WxH"));
  synthetic
      ->add_option("--cameras", args->options.cameras,
                   "Comma-separated camera names: 'static' looks down at the table, 'gripper' "
                   "rides on the arm, any other name is a fixed camera on a circle")
      ->delimiter(',')
      ->capture_default_str();
  synthetic
      ->add_option("--seed", args->options.seed,
                   "Random seed; the same seed and flags give byte-identical data")
      ->capture_default_str();
  synthetic->add_flag("--no-pointmaps", args->no_pointmaps,
                      "Leave out the pointmap/<camera> and pointmap_valid/<camera> streams");

  set_body(synthetic, [args] {
    formats::SyntheticOptions options = args->options;
    if (!parse_size(args->size, options.width, options.height, 1, 8192))
      throw UserError("--size " + args->size + ": expected WIDTHxHEIGHT");
    options.pointmaps = !args->no_pointmaps;
    const fs::path out = args->out;
    const size_t before = existing_episodes(out);

    formats::WriterOptions writer_options;
    writer_options.writer = "pmp generate synthetic";
    {
      ProgressBar progress("episodes", size_t(options.episodes));
      check(formats::write_synthetic_dataset(
          out, options, writer_options, [&](int done, int) { progress.update(size_t(done)); }));
    }
    auto ds = check(formats::Dataset::open(out));
    const size_t now = ds->episodes().size();
    std::printf("%s: %zu episodes (%zu new), %lld steps, %.1f MiB on disk\n", out.c_str(), now,
                now - std::min(now, before), static_cast<long long>(ds->total_steps()),
                double(bytes_on_disk(out)) / (1 << 20));
    return kExitOk;
  });
}

}  // namespace pmp::cli
