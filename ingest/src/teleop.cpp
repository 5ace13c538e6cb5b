// The teleop log source (pmp/ingest/teleop.hpp, ingest/TELEOP_LOG.md): reads one episode's
// logs, aligns every stream to the control steps and writes rgb/depth/extrinsics per camera,
// actions, state and timestamp.
#include "pmp/ingest/teleop.hpp"

#include <algorithm>
#include <cmath>
#include <functional>
#include <mutex>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <set>
#include <string_view>

#include "align.hpp"
#include "aligned_episode.hpp"
#include "teleop_log.hpp"

namespace pmp::ingest {

namespace fs = std::filesystem;
using formats::DType;
using formats::StreamSpec;

TeleopSource::~TeleopSource() = default;

Result<std::map<std::string, double>> parse_named_seconds(const std::string& text,
                                                          const std::string& flag) {
  std::map<std::string, double> out;
  size_t pos = 0;
  while (pos <= text.size() && !text.empty()) {
    size_t comma = text.find(',', pos);
    if (comma == std::string::npos) comma = text.size();
    const std::string item = text.substr(pos, comma - pos);
    pos = comma + 1;
    if (item.empty()) continue;
    const size_t eq = item.find('=');
    auto fail = [&] {
      return make_error(StatusCode::kInvalidArgument,
                        flag + ": '" + item + "' is not NAME=SECONDS or NAME=<n>ms");
    };
    if (eq == std::string::npos || eq == 0) return fail();
    std::string value = item.substr(eq + 1);
    double scale = 1;
    if (value.size() > 2 && value.compare(value.size() - 2, 2, "ms") == 0) {
      scale = 1e-3;
      value.resize(value.size() - 2);
    } else if (value.size() > 1 && value.back() == 's') {
      value.pop_back();
    }
    size_t used = 0;
    double v = 0;
    try {
      v = std::stod(value, &used);
    } catch (const std::exception&) {
      return fail();
    }
    if (used != value.size() || !std::isfinite(v)) return fail();
    if (!out.emplace(item.substr(0, eq), v * scale).second)
      return make_error(StatusCode::kInvalidArgument,
                        flag + ": '" + item.substr(0, eq) + "' is given twice");
  }
  return out;
}

namespace {

constexpr const char* kLeader = "leader";
constexpr const char* kFollower = "follower";
constexpr const char* kLeaderGripper = "leader_gripper";
constexpr const char* kFollowerGripper = "follower_gripper";
constexpr const char* kEePose = "ee_pose";

int64_t seconds_to_ns(double s) { return static_cast<int64_t>(std::llround(s * 1e9)); }

/// What every episode must share: fixed by the first episode (stream declarations).
struct Layout {
  std::vector<std::string> joint_names;
  /// Value columns of leader_gripper.csv / follower_gripper.csv; empty: no such log.
  std::vector<std::string> gripper_columns_leader, gripper_columns_follower;
  struct Camera {
    std::string name;
    int width = 0, height = 0;
    bool depth = false;
    bool wrist = false;
  };
  std::vector<Camera> cameras;
  bool needs_ee_pose = false;
  /// Other per-step signals, streams/<name>.csv -> float32 stream <name>.
  struct Extra {
    std::string name;
    std::vector<std::string> columns;
  };
  std::vector<Extra> extras;
};

/// The extra signal logs of an episode folder: the names of streams/<name>.csv, sorted.
Result<std::vector<std::string>> list_extra_logs(const fs::path& dir) {
  std::vector<std::string> names;
  const fs::path folder = dir / "streams";
  std::error_code ec;
  if (!fs::is_directory(folder, ec)) return names;
  for (const auto& entry : fs::directory_iterator(folder, ec))
    if (entry.is_regular_file() && entry.path().extension() == ".csv" &&
        entry.path().filename().string()[0] != '.')
      names.push_back(entry.path().stem().string());
  if (ec) return make_error(StatusCode::kIoError, folder.string() + ": " + ec.message());
  std::sort(names.begin(), names.end());
  for (const auto& n : names) {
    const bool plain = !n.empty() && std::all_of(n.begin(), n.end(), [](char c) {
      return (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_';
    });
    if (!plain || n == "actions" || n == "state" || n == "timestamp")
      return make_error(StatusCode::kInvalidArgument,
                        (folder / (n + ".csv")).string() +
                            ": the stream name must be lower-case letters, digits and '_', and "
                            "not actions, state or timestamp");
  }
  return names;
}

Status image_error(const fs::path& file, const std::string& what) {
  return make_error(StatusCode::kCorrupt, file.string() + ": " + what);
}

std::string mat_type_name(const cv::Mat& m) {
  return std::to_string(m.channels()) + " channel(s) of " +
         (m.depth() == CV_8U    ? "uint8"
          : m.depth() == CV_16U ? "uint16"
          : m.depth() == CV_32F ? "float32"
                                : "cv depth " + std::to_string(m.depth()));
}

Result<cv::Mat> decode(const fs::path& file) {
  auto bytes = teleop::read_file_bytes(file);
  if (!bytes.ok()) return bytes.status();
  if (bytes->empty()) return image_error(file, "empty file");
  if (bytes->size() > static_cast<size_t>(INT32_MAX))
    return image_error(file, "larger than 2 GiB, not an image pmp reads");
  cv::Mat image;
  try {
    image = cv::imdecode(cv::Mat(1, static_cast<int>(bytes->size()), CV_8UC1, bytes->data()),
                         cv::IMREAD_UNCHANGED);
  } catch (const cv::Exception& e) {
    return image_error(file, std::string("cannot decode the image: ") + e.what());
  }
  if (image.empty())
    return image_error(file, "cannot decode the image (not a PNG/JPEG, or truncated)");
  return image;
}

Status check_size(const fs::path& file, const cv::Mat& m, int width, int height) {
  if (m.cols == width && m.rows == height) return OkStatus();
  return image_error(file, "image is " + std::to_string(m.cols) + "x" + std::to_string(m.rows) +
                               ", camera.json says " + std::to_string(width) + "x" +
                               std::to_string(height));
}

/// Decodes a colour image into RGB uint8, undistorted (bilinear) if the camera has maps.
Status load_rgb(const fs::path& file, const Layout::Camera& cam,
                const aligned::Undistortion& undistort, cv::Mat& rgb) {
  auto decoded = decode(file);
  if (!decoded.ok()) return decoded.status();
  cv::Mat& m = *decoded;
  PMP_RETURN_IF_ERROR(check_size(file, m, cam.width, cam.height));
  if (m.type() == CV_8UC3)
    cv::cvtColor(m, rgb, cv::COLOR_BGR2RGB);
  else if (m.type() == CV_8UC4)
    cv::cvtColor(m, rgb, cv::COLOR_BGRA2RGB);
  else
    return image_error(file, "colour image has " + mat_type_name(m) + ", expected 8-bit RGB");
  undistort.colour(rgb);
  return OkStatus();
}

/// Decodes a 16-bit depth PNG into float32 metres (0 stays 0), undistorted with
/// nearest-neighbour so that no depth value appears that the sensor did not measure.
Status load_depth(const fs::path& file, const Layout::Camera& cam, double depth_scale,
                  const aligned::Undistortion& undistort, cv::Mat& depth) {
  auto decoded = decode(file);
  if (!decoded.ok()) return decoded.status();
  cv::Mat m = *decoded;
  PMP_RETURN_IF_ERROR(check_size(file, m, cam.width, cam.height));
  if (m.type() != CV_16UC1)
    return image_error(file,
                       "depth image has " + mat_type_name(m) + ", expected 1 channel of uint16");
  undistort.depth(m);
  // depth = float(value * scale), in double, so the result does not depend on OpenCV's path.
  depth.create(m.rows, m.cols, CV_32FC1);
  for (int y = 0; y < m.rows; ++y) {
    const uint16_t* in = m.ptr<uint16_t>(y);
    float* out = depth.ptr<float>(y);
    for (int x = 0; x < m.cols; ++x) out[x] = static_cast<float>(in[x] * depth_scale);
  }
  return OkStatus();
}

class TeleopSourceImpl final : public TeleopSource {
 public:
  explicit TeleopSourceImpl(TeleopOptions options) : options_(std::move(options)) {
    align_options_ = {options_.rate_hz, options_.reference_camera, options_.latest_frame,
                      options_.tolerance_ns, options_.keep_violations};
  }

  /// Validates the --cameras file once (load_camera_file) and keeps its raw fields, which are
  /// overlaid on each camera.json before that is parsed.
  Status init() {
    if (options_.cameras_file.empty()) return OkStatus();
    auto file = load_camera_file(options_.cameras_file);
    if (!file.ok()) return file.status();
    auto bytes = teleop::read_file_bytes(options_.cameras_file);
    if (!bytes.ok()) return bytes.status();
    overrides_ = nlohmann::json::parse(*bytes)["cameras"];
    return OkStatus();
  }

  std::string name() const override { return "teleop"; }

  Result<std::vector<SourceEpisode>> list_episodes() override {
    const fs::path& root = options_.log_dir;
    std::error_code ec;
    if (!fs::is_directory(root, ec))
      return make_error(StatusCode::kNotFound, root.string() + ": not a directory");
    std::vector<SourceEpisode> out;
    if (fs::exists(root / "meta.json", ec)) {  // one episode folder given directly
      const fs::path named = root.filename().empty() ? root.parent_path() : root;  // "ep/"
      out.push_back({named.filename().string(), root.string(), 0});
      first_ = out.front();
      return out;
    }
    for (const auto& entry : fs::directory_iterator(root, ec)) {
      const std::string name = entry.path().filename().string();
      if (entry.is_directory() && name[0] != '.') out.push_back({name, entry.path().string(), 0});
    }
    if (ec) return make_error(StatusCode::kIoError, root.string() + ": " + ec.message());
    std::sort(out.begin(), out.end(),
              [](const SourceEpisode& a, const SourceEpisode& b) { return a.key < b.key; });
    if (out.empty())
      return make_error(StatusCode::kNotFound,
                        root.string() + ": no episode folders (each holds a meta.json)");
    first_ = out.front();
    return out;
  }

  Result<std::vector<StreamSpec>> streams() override {
    const fs::path dir = first_.origin;
    auto meta = teleop::read_meta(dir / "meta.json");
    if (!meta.ok()) return meta.status();
    layout_.joint_names = meta->joint_names;
    for (const auto& [stream, columns] :
         {std::pair{kLeaderGripper, &layout_.gripper_columns_leader},
          std::pair{kFollowerGripper, &layout_.gripper_columns_follower}}) {
      const fs::path file = dir / (std::string(stream) + ".csv");
      std::error_code ec;
      if (!fs::exists(file, ec)) continue;
      auto log = teleop::read_csv_log(file, {});
      if (!log.ok()) return log.status();
      *columns = log->columns;
    }
    auto extras = list_extra_logs(dir);
    if (!extras.ok()) return extras.status();
    for (const auto& name : *extras) {
      auto log = teleop::read_csv_log(dir / "streams" / (name + ".csv"), {});
      if (!log.ok()) return log.status();
      layout_.extras.push_back({name, log->columns});
    }
    auto names = teleop::list_cameras(dir);
    if (!names.ok()) return names.status();
    for (const auto& name : *names) {
      auto cam = teleop::read_camera(dir / "cameras" / name, name, override_for(name));
      if (!cam.ok()) return cam.status();
      Layout::Camera c{name, cam->width, cam->height, cam->has_depth,
                       cam->params.hand_eye.has_value()};
      layout_.needs_ee_pose |= c.wrist;
      layout_.cameras.push_back(c);
    }
    if (!options_.reference_camera.empty() &&
        std::none_of(layout_.cameras.begin(), layout_.cameras.end(),
                     [&](const Layout::Camera& c) { return c.name == options_.reference_camera; }))
      return make_error(StatusCode::kInvalidArgument, "--reference " + options_.reference_camera +
                                                          ": no such camera in " +
                                                          (dir / "cameras").string());
    std::set<std::string> known = {kLeader, kFollower, kLeaderGripper, kFollowerGripper, kEePose};
    for (const auto& c : layout_.cameras) known.insert(c.name);
    for (const auto& x : layout_.extras) known.insert(x.name);
    for (const auto& [stream, latency] : options_.latency_s)
      if (!known.count(stream))
        return make_error(StatusCode::kInvalidArgument,
                          "--latency: '" + stream + "' is not a stream of " + dir.string() +
                              " (cameras, leader, follower, leader_gripper, follower_gripper, "
                              "ee_pose, streams/*.csv)");
    known_streams_ = known;

    std::vector<StreamSpec> specs;
    for (const auto& c : layout_.cameras)
      aligned::add_camera_streams(specs, c.name, c.width, c.height, c.depth, options_.rgb_codec);
    const int64_t actions =
        static_cast<int64_t>(layout_.joint_names.size() + layout_.gripper_columns_leader.size());
    const int64_t state =
        static_cast<int64_t>(layout_.joint_names.size() + layout_.gripper_columns_follower.size());
    specs.push_back({.name = "actions", .dtype = DType::kFloat32, .shape = {actions}});
    specs.push_back({.name = "state", .dtype = DType::kFloat32, .shape = {state}});
    for (const auto& x : layout_.extras)
      specs.push_back(
          {.name = x.name,
           .dtype = DType::kFloat32,
           .shape = {static_cast<int64_t>(x.columns.size())},
           .attrs = {{"columns", x.columns}, {"source", "streams/" + x.name + ".csv"}}});
    specs.push_back(aligned::timestamp_stream());
    return specs;
  }

  nlohmann::json attrs() const override {
    nlohmann::json j = aligned::options_json(align_options_);
    j["latency_s"] = options_.latency_s;
    j["clock_offset_s"] = options_.clock_offset_s;
    j["rgb_codec"] = std::string(formats::codec_name(options_.rgb_codec));
    if (!options_.cameras_file.empty()) j["cameras_file"] = options_.cameras_file.string();
    return j;
  }

  Result<EpisodeReport> convert(const SourceEpisode& episode, formats::EpisodeWriter& out) override;

  std::map<std::string, TeleopCameraTotals> totals() const override { return totals_.get(); }

 private:
  nlohmann::json override_for(const std::string& camera) const {
    if (overrides_.is_object() && overrides_.contains(camera)) return overrides_[camera];
    return nullptr;
  }

  TeleopOptions options_;
  aligned::Options align_options_;
  nlohmann::json overrides_;  ///< the --cameras file's "cameras" object
  SourceEpisode first_;
  Layout layout_;
  std::set<std::string> known_streams_;
  aligned::Totals totals_;
};

Result<EpisodeReport> TeleopSourceImpl::convert(const SourceEpisode& episode,
                                                formats::EpisodeWriter& out) {
  const fs::path dir = episode.origin;
  auto meta = teleop::read_meta(dir / "meta.json");
  if (!meta.ok()) return meta.status();
  if (meta->joint_names != layout_.joint_names)
    return make_error(StatusCode::kInvalidArgument,
                      (dir / "meta.json").string() +
                          ": field 'joint_names' differs from the first episode's (" +
                          first_.origin + ")");
  for (const auto& [stream, offset] : meta->stream_clock_offset_ns)
    if (!known_streams_.count(stream))
      return make_error(StatusCode::kInvalidArgument, (dir / "meta.json").string() +
                                                          ": field 'machines': stream '" + stream +
                                                          "' is not a stream of this log");

  // Time corrections per stream: robot-clock capture time = logged + clock offset - latency.
  auto correction_ns = [&](const std::string& stream) {
    int64_t offset = 0;
    auto it = meta->stream_clock_offset_ns.find(stream);
    if (it != meta->stream_clock_offset_ns.end()) offset = it->second;
    for (const auto& [machine, entry] : meta->machines) {
      auto flag = options_.clock_offset_s.find(machine);
      if (flag != options_.clock_offset_s.end() &&
          std::find(entry.second.begin(), entry.second.end(), stream) != entry.second.end())
        offset = seconds_to_ns(flag->second);
    }
    if (auto flag = options_.clock_offset_s.find(stream); flag != options_.clock_offset_s.end())
      offset = seconds_to_ns(flag->second);
    if (auto l = options_.latency_s.find(stream); l != options_.latency_s.end())
      offset -= seconds_to_ns(l->second);
    return offset;
  };
  for (const auto& [name, seconds] : options_.clock_offset_s)
    if (!known_streams_.count(name) && !meta->machines.count(name))
      return make_error(StatusCode::kInvalidArgument,
                        "--clock-offset: '" + name + "' is neither a machine of " +
                            (dir / "meta.json").string() + " nor a stream");
  auto shifted = [&](std::vector<int64_t>& t, const std::string& stream) {
    const int64_t c = correction_ns(stream);
    for (auto& v : t) v += c;
  };

  // Joint, gripper and pose logs.
  struct Log {
    const char* stream;
    const std::vector<std::string>* columns;
    align::Signal signal;
  };
  std::vector<Log> logs = {{kLeader, &layout_.joint_names, {}},
                           {kFollower, &layout_.joint_names, {}}};
  if (!layout_.gripper_columns_leader.empty())
    logs.push_back({kLeaderGripper, &layout_.gripper_columns_leader, {}});
  if (!layout_.gripper_columns_follower.empty())
    logs.push_back({kFollowerGripper, &layout_.gripper_columns_follower, {}});
  const size_t first_extra = logs.size();
  {
    auto extras = list_extra_logs(dir);
    if (!extras.ok()) return extras.status();
    std::vector<std::string> want;
    for (const auto& x : layout_.extras) want.push_back(x.name);
    if (*extras != want)
      return make_error(StatusCode::kInvalidArgument,
                        (dir / "streams").string() +
                            ": the logs differ from the first episode's (" + first_.origin + ")");
    for (const auto& x : layout_.extras) logs.push_back({nullptr, &x.columns, {}});
  }
  aligned::Episode episode_in;
  episode_in.origin = dir.string();
  for (size_t l = 0; l < logs.size(); ++l) {
    Log& log = logs[l];
    const std::string stream =
        l < first_extra ? std::string(log.stream) : layout_.extras[l - first_extra].name;
    const fs::path file =
        l < first_extra ? dir / (stream + ".csv") : dir / "streams" / (stream + ".csv");
    auto read = teleop::read_csv_log(file, *log.columns);
    if (!read.ok()) return read.status();
    log.signal = std::move(read->signal);
    shifted(log.signal.t_ns, stream);
  }
  // actions = leader joints + leader gripper, state = follower joints + follower gripper.
  auto add_signal = [&](const std::string& into, size_t l, const std::string& file) {
    episode_in.signals.push_back({into, file, std::move(logs[l].signal)});
  };
  add_signal("actions", 0, (dir / "leader.csv").string());
  for (size_t l = 2; l < first_extra; ++l)
    if (logs[l].stream == std::string_view(kLeaderGripper))
      add_signal("actions", l, (dir / (std::string(kLeaderGripper) + ".csv")).string());
  add_signal("state", 1, (dir / "follower.csv").string());
  for (size_t l = 2; l < first_extra; ++l)
    if (logs[l].stream == std::string_view(kFollowerGripper))
      add_signal("state", l, (dir / (std::string(kFollowerGripper) + ".csv")).string());
  for (size_t l = first_extra; l < logs.size(); ++l) {
    const std::string& name = layout_.extras[l - first_extra].name;
    add_signal(name, l, (dir / "streams" / (name + ".csv")).string());
  }
  auto ee = std::make_shared<align::PoseTrack>();
  if (layout_.needs_ee_pose) {
    const fs::path file = dir / (std::string(kEePose) + ".csv");
    auto read = teleop::read_pose_log(file);
    if (!read.ok()) return read.status();
    *ee = std::move(*read);
    shifted(ee->t_ns, kEePose);
    episode_in.bounds.push_back({file.string(), ee->t_ns});
  }

  // Cameras: frames, duplicates (same time or same file bytes) and gaps.
  auto names = teleop::list_cameras(dir);
  if (!names.ok()) return names.status();
  std::vector<std::string> want;
  for (const auto& c : layout_.cameras) want.push_back(c.name);
  if (*names != want)
    return make_error(StatusCode::kInvalidArgument,
                      (dir / "cameras").string() + ": cameras differ from the first episode's (" +
                          first_.origin + ")");
  for (const auto& lc : layout_.cameras) {
    auto log = teleop::read_camera(dir / "cameras" / lc.name, lc.name, override_for(lc.name));
    if (!log.ok()) return log.status();
    auto cam_log = std::make_shared<teleop::CameraLog>(std::move(*log));
    const fs::path json = cam_log->dir / "camera.json";
    if (cam_log->width != lc.width || cam_log->height != lc.height ||
        cam_log->has_depth != lc.depth || cam_log->params.hand_eye.has_value() != lc.wrist)
      return make_error(StatusCode::kInvalidArgument,
                        json.string() +
                            ": size, depth or mounting (static/wrist) differ from the "
                            "first episode's camera");
    aligned::Camera cam;
    cam.name = lc.name;
    cam.width = lc.width;
    cam.height = lc.height;
    cam.depth = lc.depth;
    cam.origin = cam_log->index.string();
    const int64_t correction = correction_ns(lc.name);
    for (const auto& frame : cam_log->frames) {
      cam.t_ns.push_back(frame.t_ns + correction);
      auto bytes = teleop::read_file_bytes(frame.color);
      if (!bytes.ok()) return bytes.status();
      cam.content.push_back(std::hash<std::string>{}(*bytes) ^
                            (bytes->size() * 0x9E3779B97F4A7C15ull));
    }
    auto k = intrinsics_for(cam_log->params, lc.name, lc.width, lc.height);
    if (!k.ok()) return k.status();
    cam.intrinsics = **k;
    auto undistort = std::make_shared<aligned::Undistortion>();
    if (undistort->init(cam_log->params, lc.width, lc.height)) {
      // The stored images are undistorted with the same K: a pinhole camera.
      cam.intrinsics.distortion_model = "none";
      cam.intrinsics.distortion.clear();
      cam.undistorted = true;
    }
    const Layout::Camera* layout = &lc;
    cam.load = [cam_log, layout, undistort](size_t i, cv::Mat& rgb, cv::Mat& depth) -> Status {
      const teleop::Frame& frame = cam_log->frames[i];
      PMP_RETURN_IF_ERROR(load_rgb(frame.color, *layout, *undistort, rgb));
      if (layout->depth)
        PMP_RETURN_IF_ERROR(
            load_depth(frame.depth, *layout, *cam_log->params.depth_scale, *undistort, depth));
      return OkStatus();
    };
    // Wrist: the end-effector pose when the image was captured, so image and pose agree.
    cam.pose = [cam_log, ee, wrist = lc.wrist](size_t, int64_t t) -> Result<Pose> {
      if (wrist) return multiply(align::interpolate_pose_at(*ee, t), *cam_log->params.hand_eye);
      return *cam_log->params.camera_to_world;
    };
    episode_in.cameras.push_back(std::move(cam));
  }

  auto result = aligned::align_episode(episode_in, align_options_, out);
  if (!result.ok()) return result.status();
  const std::vector<int64_t>& steps = result->steps;
  const nlohmann::json& alignment = result->alignment;
  EpisodeReport report;
  report.frames = static_cast<int64_t>(steps.size());
  report.warnings = result->warnings;

  if (!meta->language.empty())
    out.set_language({{0, static_cast<int64_t>(steps.size()), meta->language, meta->task, {}}});
  nlohmann::json metadata = {{"source", "teleop"},
                             {"origin", dir.string()},
                             {"robot", meta->robot},
                             {"joint_names", meta->joint_names},
                             {"success", meta->success ? nlohmann::json(*meta->success) : nullptr},
                             {"start_ns", steps.front()},
                             {"end_ns", steps.back()},
                             {"alignment", alignment},
                             {"log_meta", meta->raw}};
  out.set_metadata(metadata);
  report.details = {{"alignment", alignment}, {"steps", steps.size()}};

  totals_.add(episode_in, *result);
  return report;
}

}  // namespace

Result<std::unique_ptr<TeleopSource>> make_teleop_source(const TeleopOptions& options) {
  if (options.log_dir.empty())
    return make_error(StatusCode::kInvalidArgument, "ingest teleop: no log directory");
  if (options.reference_camera.empty() && !(options.rate_hz > 0 && std::isfinite(options.rate_hz)))
    return make_error(StatusCode::kInvalidArgument, "--rate: must be a positive number of Hz");
  if (options.tolerance_ns < 0)
    return make_error(StatusCode::kInvalidArgument, "--tolerance-ms: must be >= 0");
  if (options.rgb_codec != formats::Codec::kPng && options.rgb_codec != formats::Codec::kZstd &&
      options.rgb_codec != formats::Codec::kLz4 && options.rgb_codec != formats::Codec::kJpeg)
    return make_error(StatusCode::kInvalidArgument, "--rgb-codec: must be png, zstd, lz4 or jpeg");
  auto source = std::make_unique<TeleopSourceImpl>(options);
  PMP_RETURN_IF_ERROR(source->init());
  return std::unique_ptr<TeleopSource>(std::move(source));
}

}  // namespace pmp::ingest
