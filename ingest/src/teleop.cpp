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

/// A camera's images as written: RGB uint8 [H,W,3] and depth float32 metres [H,W].
struct CameraImages {
  cv::Mat map_x, map_y;  ///< undistortion maps (CV_32FC1); empty: no undistortion
  size_t rgb_frame = align::kNoFrame, depth_frame = align::kNoFrame;  ///< decoded cache
  cv::Mat rgb;                                                        ///< CV_8UC3 RGB of rgb_frame
  cv::Mat depth;  ///< CV_32FC1 metres of depth_frame
};

bool has_distortion(const CameraParams& p) {
  if (p.distortion_model == "none") return false;
  return std::any_of(p.distortion.begin(), p.distortion.end(), [](double d) { return d != 0; });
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
Status load_rgb(const fs::path& file, const Layout::Camera& cam, CameraImages& images) {
  auto decoded = decode(file);
  if (!decoded.ok()) return decoded.status();
  cv::Mat& m = *decoded;
  PMP_RETURN_IF_ERROR(check_size(file, m, cam.width, cam.height));
  cv::Mat rgb;
  if (m.type() == CV_8UC3)
    cv::cvtColor(m, rgb, cv::COLOR_BGR2RGB);
  else if (m.type() == CV_8UC4)
    cv::cvtColor(m, rgb, cv::COLOR_BGRA2RGB);
  else
    return image_error(file, "colour image has " + mat_type_name(m) + ", expected 8-bit RGB");
  if (!images.map_x.empty()) {
    cv::Mat out;
    cv::remap(rgb, out, images.map_x, images.map_y, cv::INTER_LINEAR, cv::BORDER_CONSTANT);
    rgb = out;
  }
  images.rgb = rgb.isContinuous() ? rgb : rgb.clone();
  return OkStatus();
}

/// Decodes a 16-bit depth PNG into float32 metres (0 stays 0), undistorted with
/// nearest-neighbour so that no depth value appears that the sensor did not measure.
Status load_depth(const fs::path& file, const Layout::Camera& cam, double depth_scale,
                  CameraImages& images) {
  auto decoded = decode(file);
  if (!decoded.ok()) return decoded.status();
  cv::Mat m = *decoded;
  PMP_RETURN_IF_ERROR(check_size(file, m, cam.width, cam.height));
  if (m.type() != CV_16UC1)
    return image_error(file,
                       "depth image has " + mat_type_name(m) + ", expected 1 channel of uint16");
  if (!images.map_x.empty()) {
    cv::Mat out;
    cv::remap(m, out, images.map_x, images.map_y, cv::INTER_NEAREST, cv::BORDER_CONSTANT);
    m = out;
  }
  // depth = float(value * scale), in double, so the result does not depend on OpenCV's path.
  images.depth.create(m.rows, m.cols, CV_32FC1);
  for (int y = 0; y < m.rows; ++y) {
    const uint16_t* in = m.ptr<uint16_t>(y);
    float* out = images.depth.ptr<float>(y);
    for (int x = 0; x < m.cols; ++x) out[x] = static_cast<float>(in[x] * depth_scale);
  }
  return OkStatus();
}

class TeleopSourceImpl final : public TeleopSource {
 public:
  explicit TeleopSourceImpl(TeleopOptions options) : options_(std::move(options)) {}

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

    const nlohmann::json none = nlohmann::json::object();
    std::vector<StreamSpec> specs;
    for (const auto& c : layout_.cameras) {
      StreamSpec rgb{
          .name = "rgb/" + c.name, .dtype = DType::kUInt8, .shape = {c.height, c.width, 3}};
      rgb.codec = options_.rgb_codec;
      specs.push_back(rgb);
      if (c.depth)
        specs.push_back({.name = "depth/" + c.name,
                         .dtype = DType::kFloat32,
                         .shape = {c.height, c.width},
                         .filter = formats::Filter::kShuffle,
                         .attrs = {{"unit", "m"}}});
      specs.push_back({.name = "extrinsics/" + c.name, .dtype = DType::kFloat32, .shape = {4, 4}});
    }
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
    specs.push_back({.name = "timestamp",
                     .dtype = DType::kInt64,
                     .shape = {},
                     .filter = formats::Filter::kDelta,
                     .attrs = {{"unit", "ns"}}});
    return specs;
  }

  nlohmann::json attrs() const override {
    nlohmann::json latency = options_.latency_s, clock = options_.clock_offset_s;
    nlohmann::json j = {{"frame_match", options_.latest_frame ? "latest" : "nearest"},
                        {"tolerance_ms", static_cast<double>(options_.tolerance_ns) * 1e-6},
                        {"keep_violations", options_.keep_violations},
                        {"latency_s", latency},
                        {"clock_offset_s", clock},
                        {"rgb_codec", std::string(formats::codec_name(options_.rgb_codec))}};
    if (options_.reference_camera.empty())
      j["rate_hz"] = options_.rate_hz;
    else
      j["reference_camera"] = options_.reference_camera;
    if (!options_.cameras_file.empty()) j["cameras_file"] = options_.cameras_file.string();
    return j;
  }

  Result<EpisodeReport> convert(const SourceEpisode& episode, formats::EpisodeWriter& out) override;

  std::map<std::string, TeleopCameraTotals> totals() const override {
    std::lock_guard lock(totals_mutex_);
    return totals_;
  }

 private:
  nlohmann::json override_for(const std::string& camera) const {
    if (overrides_.is_object() && overrides_.contains(camera)) return overrides_[camera];
    return nullptr;
  }

  TeleopOptions options_;
  nlohmann::json overrides_;  ///< the --cameras file's "cameras" object
  SourceEpisode first_;
  Layout layout_;
  std::set<std::string> known_streams_;
  mutable std::mutex totals_mutex_;
  std::map<std::string, TeleopCameraTotals> totals_;
};

/// One camera of an episode during conversion.
struct EpisodeCamera {
  const Layout::Camera* layout = nullptr;
  teleop::CameraLog log;
  std::vector<int64_t> t_ns;  ///< robot-clock capture times of the kept frames
  std::vector<size_t> frame;  ///< index into log.frames of each kept frame
  align::FrameTimeline timeline;
  std::vector<align::FrameChoice> choices;
  align::ErrorStats stats;
  CameraImages images;
  formats::Intrinsics intrinsics;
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
  int64_t start = INT64_MIN, end = INT64_MAX;
  std::string start_by, end_by;
  auto window = [&](const std::vector<int64_t>& t, const std::string& what) {
    if (t.front() > start) start = t.front(), start_by = what;
    if (t.back() < end) end = t.back(), end_by = what;
  };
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
    window(log.signal.t_ns, file.string());
  }
  align::PoseTrack ee;
  if (layout_.needs_ee_pose) {
    const fs::path file = dir / (std::string(kEePose) + ".csv");
    auto read = teleop::read_pose_log(file);
    if (!read.ok()) return read.status();
    ee = std::move(*read);
    shifted(ee.t_ns, kEePose);
    window(ee.t_ns, file.string());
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
  std::vector<EpisodeCamera> cams(layout_.cameras.size());
  for (size_t c = 0; c < cams.size(); ++c) {
    EpisodeCamera& cam = cams[c];
    const Layout::Camera& lc = layout_.cameras[c];
    cam.layout = &lc;
    auto log = teleop::read_camera(dir / "cameras" / lc.name, lc.name, override_for(lc.name));
    if (!log.ok()) return log.status();
    cam.log = std::move(*log);
    const fs::path json = cam.log.dir / "camera.json";
    if (cam.log.width != lc.width || cam.log.height != lc.height || cam.log.has_depth != lc.depth ||
        cam.log.params.hand_eye.has_value() != lc.wrist)
      return make_error(StatusCode::kInvalidArgument,
                        json.string() +
                            ": size, depth or mounting (static/wrist) differ from the "
                            "first episode's camera");
    std::vector<int64_t> raw(cam.log.frames.size());
    std::vector<uint64_t> content(cam.log.frames.size());
    for (size_t i = 0; i < raw.size(); ++i) {
      raw[i] = cam.log.frames[i].t_ns;
      auto bytes = teleop::read_file_bytes(cam.log.frames[i].color);
      if (!bytes.ok()) return bytes.status();
      content[i] = std::hash<std::string>{}(*bytes) ^ (bytes->size() * 0x9E3779B97F4A7C15ull);
    }
    cam.timeline = align::analyse_frames(raw, content);
    const int64_t correction = correction_ns(lc.name);
    for (size_t k : cam.timeline.kept) {
      cam.frame.push_back(k);
      cam.t_ns.push_back(raw[k] + correction);
    }
    window(cam.t_ns, cam.log.index.string());

    auto k = intrinsics_for(cam.log.params, lc.name, lc.width, lc.height);
    if (!k.ok()) return k.status();
    cam.intrinsics = **k;
    if (has_distortion(cam.log.params)) {
      const auto& [fx, fy, cx, cy] = *cam.log.params.fx_fy_cx_cy;
      const cv::Matx33d K(fx, 0, cx, 0, fy, cy, 0, 0, 1);
      cv::initUndistortRectifyMap(K, cam.log.params.distortion, cv::noArray(), K,
                                  cv::Size(lc.width, lc.height), CV_32FC1, cam.images.map_x,
                                  cam.images.map_y);
      // The stored images are undistorted with the same K: a pinhole camera.
      cam.intrinsics.distortion_model = "none";
      cam.intrinsics.distortion.clear();
    }
  }
  if (end < start)
    return make_error(StatusCode::kInvalidArgument,
                      dir.string() + ": the streams do not overlap in time (" + start_by +
                          " starts at " + std::to_string(start) + " ns, after " + end_by +
                          " ends at " + std::to_string(end) + " ns, robot clock)");

  // Control steps.
  std::vector<int64_t> steps;
  if (options_.reference_camera.empty()) {
    steps = align::control_grid(start, end, options_.rate_hz);
  } else {
    for (const auto& cam : cams)
      if (cam.layout->name == options_.reference_camera)
        for (int64_t t : cam.t_ns)
          if (t >= start && t <= end) steps.push_back(t);
  }
  if (steps.empty())
    return make_error(StatusCode::kInvalidArgument, dir.string() +
                                                        ": no control step in the "
                                                        "common time range");

  EpisodeReport report;
  report.frames = static_cast<int64_t>(steps.size());
  nlohmann::json alignment = nlohmann::json::object();
  const auto mode =
      options_.latest_frame ? align::FrameMatch::kLatest : align::FrameMatch::kNearest;
  for (auto& cam : cams) {
    cam.choices = align::match_frames(cam.t_ns, steps, mode);
    cam.stats = align::error_stats(cam.choices, options_.tolerance_ns);
    const std::string& name = cam.layout->name;
    if (cam.stats.violations > 0) {
      const size_t s = cam.stats.first_violation;
      const auto& choice = cam.choices[s];
      char what[256];
      if (choice.frame == align::kNoFrame)
        std::snprintf(what, sizeof what,
                      "camera '%s' has no frame at or before step %zu (t = %lld ns)", name.c_str(),
                      s, static_cast<long long>(steps[s]));
      else
        std::snprintf(what, sizeof what,
                      "camera '%s' at step %zu (t = %lld ns): the %s frame is %.1f ms away "
                      "(tolerance %.1f ms)",
                      name.c_str(), s, static_cast<long long>(steps[s]),
                      options_.latest_frame ? "latest" : "nearest",
                      static_cast<double>(choice.error_ns) * 1e-6,
                      static_cast<double>(options_.tolerance_ns) * 1e-6);
      const std::string message = std::string(what) + "; " + std::to_string(cam.stats.violations) +
                                  " of " + std::to_string(steps.size()) + " steps violate it";
      if (!options_.keep_violations)
        return make_error(StatusCode::kInvalidArgument,
                          dir.string() + ": " + message + " (--keep-violations keeps the episode)");
      report.warnings.push_back(message);
    }
    if (cam.timeline.dropped > 0 || cam.timeline.duplicated > 0)
      report.warnings.push_back("camera '" + name + "': " + std::to_string(cam.timeline.dropped) +
                                " dropped, " + std::to_string(cam.timeline.duplicated) +
                                " duplicated frames");
    alignment[name] = {{"mean_ms", cam.stats.mean_ms},
                       {"max_ms", cam.stats.max_ms},
                       {"dropped", cam.timeline.dropped},
                       {"duplicated", cam.timeline.duplicated},
                       {"violations", cam.stats.violations},
                       {"frames", cam.log.frames.size()},
                       {"period_ms", cam.timeline.period_ns * 1e-6},
                       {"undistorted", !cam.images.map_x.empty()}};
    out.set_camera(name, cam.intrinsics);
  }

  // Streams, step by step (bounded memory: the writer flushes chunk by chunk).
  std::vector<double> buffer;
  std::vector<float> actions, state, extra;
  auto sample = [&](const align::Signal& s, int64_t t, std::vector<float>& into) {
    buffer.resize(s.channels);
    align::interpolate(s, t, buffer);
    for (double v : buffer) into.push_back(static_cast<float>(v));
  };
  for (size_t s = 0; s < steps.size(); ++s) {
    const int64_t t = steps[s];
    for (auto& cam : cams) {
      const auto& lc = *cam.layout;
      const auto& choice = cam.choices[s];
      // A violation kept by --keep-violations still needs an image: the nearest frame.
      size_t k = choice.frame;
      if (k == align::kNoFrame)
        k = align::match_frames(cam.t_ns, std::span(&steps[s], 1), align::FrameMatch::kNearest)[0]
                .frame;
      const teleop::Frame& frame = cam.log.frames[cam.frame[k]];
      if (cam.images.rgb_frame != k) {
        PMP_RETURN_IF_ERROR(load_rgb(frame.color, lc, cam.images));
        cam.images.rgb_frame = k;
      }
      PMP_RETURN_IF_ERROR(
          out.append("rgb/" + lc.name, cam.images.rgb.data, cam.images.rgb.total() * 3));
      if (lc.depth) {
        if (cam.images.depth_frame != k) {
          PMP_RETURN_IF_ERROR(load_depth(frame.depth, lc, *cam.log.params.depth_scale, cam.images));
          cam.images.depth_frame = k;
        }
        PMP_RETURN_IF_ERROR(out.append("depth/" + lc.name, cam.images.depth.data,
                                       cam.images.depth.total() * sizeof(float)));
      }
      // Wrist: the end-effector pose when the image was captured, so image and pose agree.
      const Pose pose =
          lc.wrist ? multiply(align::interpolate_pose_at(ee, cam.t_ns[k]), *cam.log.params.hand_eye)
                   : *cam.log.params.camera_to_world;
      std::array<float, 16> extrinsic{};
      pose_to_float(pose, extrinsic);
      PMP_RETURN_IF_ERROR(out.append("extrinsics/" + lc.name, extrinsic.data(), sizeof extrinsic));
    }
    actions.clear();
    state.clear();
    sample(logs[0].signal, t, actions);
    sample(logs[1].signal, t, state);
    for (size_t l = 2; l < first_extra; ++l)
      sample(logs[l].signal, t,
             logs[l].stream == std::string_view(kLeaderGripper) ? actions : state);
    PMP_RETURN_IF_ERROR(out.append("actions", actions.data(), actions.size() * sizeof(float)));
    PMP_RETURN_IF_ERROR(out.append("state", state.data(), state.size() * sizeof(float)));
    for (size_t l = first_extra; l < logs.size(); ++l) {
      extra.clear();
      sample(logs[l].signal, t, extra);
      PMP_RETURN_IF_ERROR(out.append(layout_.extras[l - first_extra].name, extra.data(),
                                     extra.size() * sizeof(float)));
    }
    PMP_RETURN_IF_ERROR(out.append("timestamp", &t, sizeof t));
  }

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

  std::lock_guard lock(totals_mutex_);
  for (const auto& cam : cams) {
    auto& total = totals_[cam.layout->name];
    total.steps += static_cast<int64_t>(steps.size());
    total.dropped += cam.timeline.dropped;
    total.duplicated += cam.timeline.duplicated;
    total.violations += cam.stats.violations;
    total.sum_error_ms += cam.stats.mean_ms * static_cast<double>(steps.size());
    total.max_error_ms = std::max(total.max_error_ms, cam.stats.max_ms);
  }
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
