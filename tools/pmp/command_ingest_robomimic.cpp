// `pmp ingest robomimic FILE.hdf5 OUT`: robomimic / RoboCasa HDF5 dumps (ingest/robomimic.hpp).
#include <cmath>
#include <memory>
#include <sstream>
#include <string>

#include "cli.hpp"
#include "ingest_cli.hpp"
#include "pmp/ingest/robomimic.hpp"

namespace pmp::cli {

namespace {

struct RobomimicArgs {
  std::string file, out, filter_key, state_keys = "auto", depth_units = "zbuffer", flip = "auto";
  std::string cameras, extrinsics_convention = "opengl";
  double znear = 0, zfar = 0, extent = 0, rate = 0;
  IngestCommonArgs common;
};

std::vector<std::string> split_list(const std::string& text) {
  std::vector<std::string> out;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ','))
    if (!item.empty()) out.push_back(item);
  return out;
}

}  // namespace

void register_ingest_robomimic(CLI::App* ingest) {
  auto* sub = ingest->add_subcommand(
      "robomimic", "robomimic / RoboCasa HDF5 (data/demo_N with actions, states, obs/<cam>_image)");
  auto a = std::make_shared<RobomimicArgs>();
  sub->add_option("file", a->file, "The .hdf5 file")->required();
  sub->add_option("out", a->out, "Dataset directory (created; resumed if it exists)")->required();
  sub->add_option("--filter-key", a->filter_key,
                  "Convert only the demos listed in mask/<KEY> (e.g. 50_demos, train)");
  sub->add_option("--state-keys", a->state_keys,
                  "obs keys concatenated into the state stream, comma-separated; 'states' for the "
                  "simulator state; 'auto': robot0_eef_pos,robot0_eef_quat,robot0_gripper_qpos "
                  "when present, else states");
  sub->add_option("--depth-units", a->depth_units,
                  "How obs/<cam>_depth is stored: zbuffer (MuJoCo's normalised z-buffer, "
                  "converted to metres) or meters")
      ->check(CLI::IsMember({"zbuffer", "meters"}));
  sub->add_option("--znear", a->znear,
                  "Near clip plane as a fraction of the model extent (default: model_file "
                  "<visual><map znear>, else 0.01)")
      ->check(CLI::PositiveNumber);
  sub->add_option("--zfar", a->zfar,
                  "Far clip plane as a fraction of the model extent (default: model_file <map "
                  "zfar>, else 50)")
      ->check(CLI::PositiveNumber);
  sub->add_option("--extent", a->extent,
                  "Model extent in metres, MuJoCo model.stat.extent (default: model_file "
                  "<statistic extent>)")
      ->check(CLI::PositiveNumber);
  sub->add_option("--flip", a->flip,
                  "Flip RGB and depth upside down: yes, no, or auto (= no: robomimic's and "
                  "RoboCasa's extractors store upright images; raw robosuite renders need yes)")
      ->check(CLI::IsMember({"auto", "yes", "no"}));
  sub->add_option("--rate", a->rate,
                  "Control rate for the timestamps, Hz (default: env_args control_freq, else 20)")
      ->check(CLI::PositiveNumber);
  sub->add_option("--cameras", a->cameras,
                  "Camera file (ingest/CAMERAS.md): fovy_deg or K, camera_to_world, "
                  "extrinsics_key, hand_eye (with robot0_eef_pos/quat)");
  sub->add_option("--extrinsics-convention", a->extrinsics_convention,
                  "Camera axes of the per-step poses named by extrinsics_key: opengl (MuJoCo "
                  "cam_xmat) or opencv")
      ->check(CLI::IsMember({"opengl", "opencv"}));
  add_ingest_common_options(sub, a->common);
  set_body(sub, [a] {
    ingest::RobomimicOptions options;
    options.file = a->file;
    options.filter_key = a->filter_key;
    if (a->state_keys != "auto") {
      options.state_keys = split_list(a->state_keys);
      if (options.state_keys.empty()) throw UsageError("--state-keys: no keys given");
    }
    options.depth_units = a->depth_units == "meters"
                              ? ingest::RobomimicOptions::DepthUnits::kMeters
                              : ingest::RobomimicOptions::DepthUnits::kZBuffer;
    if (a->znear > 0) options.znear = a->znear;
    if (a->zfar > 0) options.zfar = a->zfar;
    if (a->extent > 0) options.extent = a->extent;
    options.flip = a->flip == "yes"  ? ingest::RobomimicOptions::Flip::kYes
                   : a->flip == "no" ? ingest::RobomimicOptions::Flip::kNo
                                     : ingest::RobomimicOptions::Flip::kAuto;
    if (a->rate > 0) options.rate_hz = a->rate;
    if (!a->cameras.empty()) options.cameras = check(ingest::load_camera_file(a->cameras));
    options.extrinsics_convention = a->extrinsics_convention;
    auto source = check(ingest::make_robomimic_source(options));
    return run_ingest_command(*source, a->out, a->common);
  });
}

}  // namespace pmp::cli
