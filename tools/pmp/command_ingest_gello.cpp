// `pmp ingest gello DIR OUT`: GELLO per-step pickle recordings (ingest/gello.hpp,
// ingest/ROSBAG2.md "GELLO").
#include <cmath>
#include <cstdio>
#include <memory>
#include <string>

#include "cli.hpp"
#include "ingest_cli.hpp"
#include "pmp/ingest/gello.hpp"

namespace pmp::cli {

namespace {

struct GelloArgs {
  std::string dir, out, quaternion = "xyzw";
  double depth_scale = 0.001;
  AlignArgs align;
  IngestCommonArgs common;
};

}  // namespace

void register_ingest_gello(CLI::App* ingest) {
  auto* sub = ingest->add_subcommand(
      "gello",
      "GELLO recordings: folders of per-step pickles (joints, control, end-effector pose, "
      "wrist/base RGB-D); cameras calibrated by --cameras");
  auto a = std::make_shared<GelloArgs>();
  sub->add_option("dir", a->dir, "Folder of episode folders (or one episode folder of .pkl files)")
      ->required();
  sub->add_option("out", a->out, "Dataset directory (created; resumed if it exists)")->required();
  add_alignment_options(sub, a->align, "one step per pickle", "50 ms");
  sub->add_option("--quaternion", a->quaternion,
                  "Order of the quaternion in ee_pos_quat[3:7] (for hand_eye cameras)")
      ->check(CLI::IsMember({"xyzw", "wxyz"}))
      ->capture_default_str();
  sub->add_option("--depth-scale", a->depth_scale,
                  "Metres per unit of integer depth images, unless --cameras gives depth_scale")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  add_ingest_common_options(sub, a->common);
  set_body(sub, [a] {
    ingest::GelloOptions options;
    options.dir = a->dir;
    options.cameras_file = a->align.cameras;
    options.rate_hz = a->align.rate;
    options.reference_camera = a->align.reference;
    options.latest_frame = a->align.frame_match == "latest";
    options.tolerance_ns =
        static_cast<int64_t>(std::llround(a->align.tolerance_ms.value_or(50) * 1e6));
    options.keep_violations = a->align.keep_violations;
    options.quaternion_order = a->quaternion;
    options.depth_scale = a->depth_scale;
    if (!a->align.latency.empty())
      throw UsageError(
          "ingest gello: --latency does not apply (every key of a step shares its time)");
    if (!a->common.rgb_codec.empty())
      options.rgb_codec = *formats::codec_from_name(a->common.rgb_codec);
    auto source = check(ingest::make_gello_source(options));
    return run_aligned_ingest_command(*source, a->out, a->common);
  });
}

}  // namespace pmp::cli
