// `pmp ingest calvin SPLIT_DIR OUT`: CALVIN split folders (ingest/calvin.hpp).
#include <cmath>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "cli.hpp"
#include "ingest_cli.hpp"
#include "pmp/ingest/calvin.hpp"

namespace pmp::cli {

namespace {

struct CalvinArgs {
  std::string split, out, frames, annotations, cameras;
  std::string look_from, look_at, up;
  bool annotated_only = false, tactile = false;
  double rate = 30, static_fov = 10, gripper_fov = 75;
  IngestCommonArgs common;
};

/// "x,y,z" as three finite numbers; `flag` names the option in errors.
ingest::Vec3 parse_vec3(const std::string& text, const char* flag) {
  std::vector<double> v;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) {
    size_t used = 0;
    double x = 0;
    try {
      x = std::stod(item, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used == 0 || used != item.size() || !std::isfinite(x))
      throw UsageError(std::string(flag) + ": '" + item + "' is not a number");
    v.push_back(x);
  }
  if (v.size() != 3) throw UsageError(std::string(flag) + ": expected x,y,z");
  return {v[0], v[1], v[2]};
}

/// "A:B" (either side may be empty) as a half-open frame id range; -1 for an open side.
std::pair<int64_t, int64_t> parse_frames(const std::string& text) {
  const auto colon = text.find(':');
  if (colon == std::string::npos) throw UsageError("--frames: expected A:B, e.g. 0:2000");
  auto side = [&](const std::string& s) -> int64_t {
    if (s.empty()) return -1;
    size_t used = 0;
    long long v = -1;
    try {
      v = std::stoll(s, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used != s.size() || v < 0)
      throw UsageError("--frames: '" + s + "' is not a non-negative frame id");
    return v;
  };
  const int64_t a = side(text.substr(0, colon)), b = side(text.substr(colon + 1));
  if (a >= 0 && b >= 0 && b <= a) throw UsageError("--frames: A:B needs A < B (B is exclusive)");
  return {a, b};
}

}  // namespace

void register_ingest_calvin(CLI::App* ingest) {
  auto* sub = ingest->add_subcommand(
      "calvin", "CALVIN split folder (training/ or validation/: episode_<id>.npz per frame)");
  auto a = std::make_shared<CalvinArgs>();
  sub->add_option("split", a->split,
                  "Split folder with episode_<id>.npz, ep_start_end_ids.npy and "
                  "lang_annotations/")
      ->required();
  sub->add_option("out", a->out, "Dataset directory (created; resumed if it exists)")->required();
  sub->add_option("--frames", a->frames,
                  "Global frame ids A:B to take, B exclusive (either side may be empty); "
                  "episodes are cut to it");
  sub->add_flag("--annotated-only", a->annotated_only,
                "One episode per language annotation window (its frames only) instead of one "
                "per ep_start_end_ids row");
  sub->add_option("--annotations", a->annotations,
                  "Annotation file (default SPLIT/lang_annotations/auto_lang_ann.npy, used when "
                  "present)");
  sub->add_option("--rate", a->rate, "Frame rate for the timestamps, Hz (timestamp = id / rate)")
      ->check(CLI::PositiveNumber);
  sub->add_flag("--tactile", a->tactile,
                "Also store rgb_tactile and depth_tactile as tactile_rgb and tactile_depth");
  sub->add_option("--static-fov", a->static_fov,
                  "Static camera vertical field of view, degrees (CALVIN: 10)")
      ->check(CLI::Range(0.1, 179.0));
  sub->add_option("--static-look-from", a->look_from,
                  "Static camera position x,y,z in metres (CALVIN: 2.871459,-2.166602,2.555160)");
  sub->add_option("--static-look-at", a->look_at,
                  "Point the static camera looks at, x,y,z (CALVIN: -0.026242,-0.030233,0.392)");
  sub->add_option("--static-up", a->up,
                  "Static camera up vector x,y,z (CALVIN: 0.404140,0.226298,0.886262)");
  sub->add_option("--gripper-fov", a->gripper_fov,
                  "Wrist camera vertical field of view, degrees (CALVIN: 75)")
      ->check(CLI::Range(0.1, 179.0));
  sub->add_option("--cameras", a->cameras,
                  "Camera file (ingest/CAMERAS.md) for 'static' (fovy_deg or K, camera_to_world) "
                  "and 'gripper' (fovy_deg or K, hand_eye = camera pose in the TCP frame); "
                  "overrides the flags above");
  add_ingest_common_options(sub, a->common);
  set_body(sub, [a] {
    ingest::CalvinOptions options;
    options.split_dir = a->split;
    if (!a->frames.empty())
      std::tie(options.frames_begin, options.frames_end) = parse_frames(a->frames);
    options.annotated_only = a->annotated_only;
    options.annotations = a->annotations;
    options.rate_hz = a->rate;
    options.tactile = a->tactile;
    options.static_camera.fov_deg = a->static_fov;
    if (!a->look_from.empty())
      options.static_camera.look_from = parse_vec3(a->look_from, "--static-look-from");
    if (!a->look_at.empty())
      options.static_camera.look_at = parse_vec3(a->look_at, "--static-look-at");
    if (!a->up.empty()) options.static_camera.up = parse_vec3(a->up, "--static-up");
    options.gripper_camera.fov_deg = a->gripper_fov;
    if (!a->cameras.empty()) options.camera_file = check(ingest::load_camera_file(a->cameras));
    auto source = check(ingest::make_calvin_source(options));
    return run_ingest_command(*source, a->out, a->common);
  });
}

}  // namespace pmp::cli
