// `pmp ingest aloha DIR OUT`: ALOHA / ACT episode_*.hdf5 files (ingest/aloha.hpp).
#include <memory>
#include <sstream>
#include <string>

#include "cli.hpp"
#include "ingest_cli.hpp"
#include "pmp/ingest/aloha.hpp"

namespace pmp::cli {

namespace {

struct AlohaArgs {
  std::string dir, out, cameras, jpeg_channels = "rgb", camera_order;
  double rate = 50;
  IngestCommonArgs common;
};

}  // namespace

void register_ingest_aloha(CLI::App* ingest) {
  auto* sub = ingest->add_subcommand(
      "aloha", "ALOHA / ACT episode_*.hdf5 (qpos, qvel, effort, images raw or JPEG, action)");
  auto a = std::make_shared<AlohaArgs>();
  sub->add_option("dir", a->dir, "Folder of episode_*.hdf5 files")->required();
  sub->add_option("out", a->out, "Dataset directory (created; resumed if it exists)")->required();
  sub->add_option("--rate", a->rate, "Control rate for the timestamps, Hz")
      ->check(CLI::PositiveNumber);
  sub->add_option("--cameras", a->cameras,
                  "Camera file (ingest/CAMERAS.md): K or fovy_deg, static camera_to_world");
  sub->add_option("--jpeg-channels", a->jpeg_channels,
                  "Channel order of the arrays the recorder JPEG-encoded: rgb (ALOHA/ACT encode "
                  "their RGB arrays as they are) or bgr (swapped after decoding)")
      ->check(CLI::IsMember({"rgb", "bgr"}));
  sub->add_option("--camera-order", a->camera_order,
                  "Cameras in the row order of /compress_len, comma-separated (default: by name)");
  add_ingest_common_options(sub, a->common);
  set_body(sub, [a] {
    ingest::AlohaOptions options;
    options.dir = a->dir;
    options.rate_hz = a->rate;
    options.jpeg_channels = a->jpeg_channels;
    std::stringstream ss(a->camera_order);
    for (std::string item; std::getline(ss, item, ',');)
      if (!item.empty()) options.camera_order.push_back(item);
    if (!a->cameras.empty()) options.cameras = check(ingest::load_camera_file(a->cameras));
    auto source = check(ingest::make_aloha_source(options));
    return run_ingest_command(*source, a->out, a->common);
  });
}

}  // namespace pmp::cli
