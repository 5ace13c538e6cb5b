// The GELLO source (pmp/ingest/gello.hpp): per-step pickles read with the safe pickle reader,
// aligned and written by the shared alignment step (aligned_episode.hpp).
#include "pmp/ingest/gello.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <ctime>
#include <mutex>
#include <set>

#include "aligned_episode.hpp"
#include "pickle_reader.hpp"
#include "pmp/core/file.hpp"
#include "pmp/formats/npy.hpp"

namespace pmp::ingest {

namespace fs = std::filesystem;
using formats::DType;
using formats::StreamSpec;

GelloSource::~GelloSource() = default;

std::optional<int64_t> gello_time_from_name(const std::string& stem) {
  if (!stem.empty() &&
      std::all_of(stem.begin(), stem.end(), [](char c) { return c >= '0' && c <= '9'; })) {
    try {
      return static_cast<int64_t>(std::stoll(stem));
    } catch (const std::exception&) {
      return std::nullopt;
    }
  }
  std::tm tm{};
  int year = 0, month = 0, day = 0, hour = 0, minute = 0, second = 0, used = 0;
  if (std::sscanf(stem.c_str(), "%4d-%2d-%2dT%2d:%2d:%2d%n", &year, &month, &day, &hour, &minute,
                  &second, &used) != 6 ||
      used != 19)
    return std::nullopt;
  tm.tm_year = year - 1900;
  tm.tm_mon = month - 1;
  tm.tm_mday = day;
  tm.tm_hour = hour;
  tm.tm_min = minute;
  tm.tm_sec = second;
  int64_t ns = static_cast<int64_t>(timegm(&tm)) * 1'000'000'000;
  std::string rest = stem.substr(19);
  if (!rest.empty()) {
    if (rest[0] != '.' || rest.size() < 2 || rest.size() > 10) return std::nullopt;
    std::string digits = rest.substr(1);
    if (!std::all_of(digits.begin(), digits.end(), [](char c) { return c >= '0' && c <= '9'; }))
      return std::nullopt;
    digits.resize(9, '0');
    ns += std::stoll(digits);
  }
  return ns;
}

namespace {

struct StepFile {
  int64_t t_ns = 0;
  fs::path path;
};

/// The step pickles of an episode folder, in time order. Errors name a file whose name is
/// not a time, and two files with the same time.
Result<std::vector<StepFile>> list_steps(const fs::path& dir) {
  std::vector<StepFile> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    if (!e.is_regular_file() || e.path().extension() != ".pkl") continue;
    auto t = gello_time_from_name(e.path().stem().string());
    if (!t)
      return make_error(StatusCode::kInvalidArgument,
                        e.path().string() +
                            ": the file name is not a capture time "
                            "(YYYY-MM-DDTHH:MM:SS.ffffff or nanoseconds)");
    out.push_back({*t, e.path()});
  }
  if (ec) return make_error(StatusCode::kIoError, dir.string() + ": " + ec.message());
  std::sort(out.begin(), out.end(),
            [](const StepFile& a, const StepFile& b) { return a.t_ns < b.t_ns; });
  for (size_t i = 1; i < out.size(); ++i)
    if (out[i].t_ns == out[i - 1].t_ns)
      return make_error(StatusCode::kInvalidArgument, out[i].path.string() + " and " +
                                                          out[i - 1].path.string() +
                                                          " have the same capture time");
  return out;
}

struct Pickle {
  std::string bytes;  ///< the Document's arrays point into its own arena, not into these
  pickle::Document doc;
};

Result<std::shared_ptr<Pickle>> read_pickle(const fs::path& path) {
  auto p = std::make_shared<Pickle>();
  auto bytes = read_file(path);
  if (!bytes.ok()) return bytes.status();
  p->bytes = std::move(*bytes);
  auto doc = pickle::parse({reinterpret_cast<const uint8_t*>(p->bytes.data()), p->bytes.size()},
                           path.string());
  if (!doc.ok()) return doc.status();
  p->doc = std::move(*doc);
  if (p->doc.root->kind != pickle::Kind::kDict)
    return make_error(
        StatusCode::kInvalidArgument,
        path.string() + ": expected a dict of observations, found " + p->doc.root->describe());
  return p;
}

Result<formats::NpyView> array_view(const pickle::Object& o, const std::string& where) {
  return formats::make_npy_view(o.descr, o.shape, o.fortran_order,
                                {reinterpret_cast<const uint8_t*>(o.data.data()), o.data.size()},
                                where);
}

/// A number, a list of numbers or a numeric array (any shape) as doubles; nullopt if the value
/// is not numeric.
Result<std::optional<std::vector<double>>> numbers(const pickle::Object& o,
                                                   const std::string& where) {
  using K = pickle::Kind;
  using One = std::vector<double>;
  switch (o.kind) {
    case K::kBool:
      return std::optional<One>(One{o.boolean ? 1.0 : 0.0});
    case K::kInt:
      return std::optional<One>(One{static_cast<double>(o.integer)});
    case K::kFloat:
      return std::optional<One>(One{o.real});
    case K::kList:
    case K::kTuple: {
      std::vector<double> v;
      for (const auto* item : o.items) {
        if (item->kind == K::kFloat)
          v.push_back(item->real);
        else if (item->kind == K::kInt)
          v.push_back(static_cast<double>(item->integer));
        else if (item->kind == K::kBool)
          v.push_back(item->boolean ? 1 : 0);
        else
          return std::optional<std::vector<double>>();
      }
      return std::optional<std::vector<double>>(std::move(v));
    }
    case K::kArray: {
      if (o.descr == "|O") return std::optional<std::vector<double>>();
      auto view = array_view(o, where);
      if (!view.ok()) return view.status();
      std::vector<double> v(static_cast<size_t>(view->elements));
      if (view->kind == 'f') {
        PMP_RETURN_IF_ERROR(
            formats::npy_convert(*view, DType::kFloat64, v.data(), v.size() * 8, where));
      } else {
        std::vector<int64_t> i(v.size());
        PMP_RETURN_IF_ERROR(
            formats::npy_convert(*view, DType::kInt64, i.data(), i.size() * 8, where));
        for (size_t k = 0; k < i.size(); ++k) v[k] = static_cast<double>(i[k]);
      }
      return std::optional<std::vector<double>>(std::move(v));
    }
    default:
      return std::optional<std::vector<double>>();
  }
}

bool is_image_key(const std::string& k, std::string& camera, bool& depth) {
  auto ends = [&](const char* s) {
    const size_t n = std::strlen(s);
    return k.size() > n && k.compare(k.size() - n, n, s) == 0;
  };
  if (ends("_rgb")) return camera = k.substr(0, k.size() - 4), depth = false, true;
  if (ends("_depth")) return camera = k.substr(0, k.size() - 6), depth = true, true;
  return false;
}

std::string stream_name(const std::string& key) {
  if (key == "control") return "actions";
  if (key == "joint_positions") return "state";
  return key;
}

class GelloSourceImpl final : public GelloSource {
 public:
  explicit GelloSourceImpl(GelloOptions o) : options_(std::move(o)) {
    align_.rate_hz = options_.rate_hz.value_or(30);
    align_.reference_camera = options_.reference_camera;
    align_.latest_frame = options_.latest_frame;
    align_.tolerance_ns = options_.tolerance_ns;
    align_.keep_violations = options_.keep_violations;
  }

  Status init() {
    if (options_.quaternion_order != "xyzw" && options_.quaternion_order != "wxyz")
      return make_error(StatusCode::kInvalidArgument, "--quaternion: must be xyzw or wxyz");
    if (options_.cameras_file.empty()) return OkStatus();
    auto file = load_camera_file(options_.cameras_file);
    if (!file.ok()) return file.status();
    cameras_ = std::move(*file);
    return OkStatus();
  }

  std::string name() const override { return "gello"; }

  Result<std::vector<SourceEpisode>> list_episodes() override {
    const fs::path& root = options_.dir;
    std::error_code ec;
    if (!fs::is_directory(root, ec))
      return make_error(StatusCode::kNotFound, root.string() + ": not a directory");
    auto direct = list_steps(root);
    if (!direct.ok()) return direct.status();
    std::vector<SourceEpisode> out;
    if (!direct->empty()) {
      const fs::path named = root.filename().empty() ? root.parent_path() : root;
      out.push_back(
          {named.filename().string(), root.string(), static_cast<int64_t>(direct->size())});
    } else {
      for (const auto& e : fs::directory_iterator(root, ec))
        if (e.is_directory() && e.path().filename().string()[0] != '.')
          out.push_back({e.path().filename().string(), e.path().string(), 0});
      std::sort(out.begin(), out.end(),
                [](const SourceEpisode& a, const SourceEpisode& b) { return a.key < b.key; });
    }
    if (out.empty())
      return make_error(StatusCode::kNotFound,
                        root.string() + ": no GELLO episode (folders of per-step .pkl files)");
    first_ = out.front();
    return out;
  }

  Result<std::vector<StreamSpec>> streams() override {
    auto steps = list_steps(first_.origin);
    if (!steps.ok()) return steps.status();
    if (steps->empty())
      return make_error(StatusCode::kInvalidArgument, first_.origin + ": no .pkl step files");
    const fs::path& file = steps->front().path;
    auto p = read_pickle(file);
    if (!p.ok()) return p.status();
    std::map<std::string, Layout::Camera> cams;
    for (const auto& [k, v] : (*p)->doc.root->entries) {
      if (k->kind != pickle::Kind::kStr) continue;
      const std::string key = k->text;
      const std::string where = file.string() + ": key '" + key + "'";
      std::string camera;
      bool depth = false;
      if (is_image_key(key, camera, depth)) {
        if (v->kind != pickle::Kind::kArray || v->shape.size() < 2)
          return make_error(StatusCode::kInvalidArgument,
                            where + ": expected an image array, found " + v->describe());
        auto& c = cams[camera];
        c.name = camera;
        (depth ? c.depth : c.rgb) = true;
        c.height = static_cast<int>(v->shape[0]);
        c.width = static_cast<int>(v->shape[1]);
        continue;
      }
      auto n = numbers(*v, where);
      if (!n.ok()) return n.status();
      if (!*n) {
        skipped_keys_.insert(key);
        continue;
      }
      const std::string s = stream_name(key);
      const bool plain = std::all_of(s.begin(), s.end(), [](char c) {
        return (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_';
      });
      if (!plain || s == "timestamp") {
        skipped_keys_.insert(key);
        continue;
      }
      layout_.signals.push_back({key, s, (*n)->size()});
    }
    for (const char* required : {"control", "joint_positions"})
      if (std::none_of(layout_.signals.begin(), layout_.signals.end(),
                       [&](const auto& s) { return s.key == required; }))
        return make_error(StatusCode::kInvalidArgument,
                          file.string() + ": no numeric key '" + required +
                              "' (GELLO's leader command and follower joints)");
    // actions and state first, then the other signals by key.
    std::stable_sort(layout_.signals.begin(), layout_.signals.end(),
                     [](const auto& a, const auto& b) {
                       auto rank = [](const std::string& s) {
                         return s == "actions" ? 0 : s == "state" ? 1 : 2;
                       };
                       return rank(a.stream) < rank(b.stream);
                     });
    for (auto& [name, c] : cams) {
      if (!c.rgb)
        return make_error(StatusCode::kInvalidArgument,
                          file.string() + ": key '" + name + "_depth' without '" + name + "_rgb'");
      auto f = cameras_.find(name);
      if (f == cameras_.end())
        return make_error(StatusCode::kInvalidArgument,
                          "camera '" + name + "' (key " + name +
                              "_rgb): GELLO stores no calibration; give its K and camera_to_world "
                              "or hand_eye in --cameras (ingest/CAMERAS.md)");
      if (!f->second.camera_to_world && !f->second.hand_eye)
        return make_error(StatusCode::kInvalidArgument,
                          options_.cameras_file.string() + ": camera '" + name +
                              "': field 'camera_to_world' or 'hand_eye' is required");
      if (f->second.hand_eye &&
          std::none_of(layout_.signals.begin(), layout_.signals.end(),
                       [](const auto& s) { return s.key == "ee_pos_quat" && s.channels == 7; }))
        return make_error(StatusCode::kInvalidArgument,
                          "camera '" + name + "' has a hand_eye but " + file.string() +
                              " has no 7-value 'ee_pos_quat'");
      c.wrist = f->second.hand_eye.has_value();
      layout_.cameras.push_back(c);
    }
    if (!align_.reference_camera.empty() &&
        std::none_of(layout_.cameras.begin(), layout_.cameras.end(),
                     [&](const auto& c) { return c.name == align_.reference_camera; }))
      return make_error(StatusCode::kInvalidArgument, "--reference " + align_.reference_camera +
                                                          ": no such camera in " + file.string());
    std::vector<StreamSpec> specs;
    for (const auto& c : layout_.cameras)
      aligned::add_camera_streams(specs, c.name, c.width, c.height, c.depth, options_.rgb_codec);
    for (const auto& s : layout_.signals)
      specs.push_back({.name = s.stream,
                       .dtype = DType::kFloat32,
                       .shape = {static_cast<int64_t>(s.channels)},
                       .attrs = {{"key", s.key}}});
    specs.push_back(aligned::timestamp_stream());
    return specs;
  }

  nlohmann::json attrs() const override {
    aligned::Options a = align_;
    nlohmann::json j = aligned::options_json(a);
    if (!options_.rate_hz && align_.reference_camera.empty()) {
      j.erase("rate_hz");
      j["steps"] = "one per pickle";
    }
    j["quaternion_order"] = options_.quaternion_order;
    j["depth_scale"] = options_.depth_scale;
    j["ignored_keys"] = skipped_keys_;
    if (!options_.cameras_file.empty()) j["cameras_file"] = options_.cameras_file.string();
    return j;
  }

  Result<EpisodeReport> convert(const SourceEpisode& episode, formats::EpisodeWriter& out) override;

  std::map<std::string, TeleopCameraTotals> totals() const override { return totals_.get(); }

 private:
  struct Layout {
    struct Signal {
      std::string key, stream;
      size_t channels = 0;
    };
    std::vector<Signal> signals;
    struct Camera {
      std::string name;
      int width = 0, height = 0;
      bool rgb = false, depth = false, wrist = false;
    };
    std::vector<Camera> cameras;
  } layout_;
  GelloOptions options_;
  aligned::Options align_;
  CameraFile cameras_;
  SourceEpisode first_;
  std::set<std::string> skipped_keys_;
  aligned::Totals totals_;
};

Result<EpisodeReport> GelloSourceImpl::convert(const SourceEpisode& episode,
                                               formats::EpisodeWriter& out) {
  auto steps = list_steps(episode.origin);
  if (!steps.ok()) return steps.status();
  if (steps->empty())
    return make_error(StatusCode::kInvalidArgument, episode.origin + ": no .pkl step files");
  auto files = std::make_shared<std::vector<StepFile>>(std::move(*steps));
  aligned::Episode ep;
  ep.origin = episode.origin;
  for (const auto& s : layout_.signals) {
    aligned::Signal sig{s.stream, episode.origin + ": key '" + s.key + "'", {}};
    sig.signal.channels = s.channels;
    ep.signals.push_back(std::move(sig));
  }
  std::vector<std::vector<uint64_t>> hashes(layout_.cameras.size());
  auto ee = std::make_shared<align::PoseTrack>();
  const bool wxyz = options_.quaternion_order == "wxyz";
  const bool needs_ee = std::any_of(layout_.cameras.begin(), layout_.cameras.end(),
                                    [](const auto& c) { return c.wrist; });
  for (const auto& step : *files) {
    auto p = read_pickle(step.path);
    if (!p.ok()) return p.status();
    const pickle::Object& root = *(*p)->doc.root;
    for (size_t i = 0; i < layout_.signals.size(); ++i) {
      const auto& s = layout_.signals[i];
      const std::string where = step.path.string() + ": key '" + s.key + "'";
      const pickle::Object* v = root.get(s.key);
      if (!v)
        return make_error(StatusCode::kInvalidArgument,
                          where + ": missing (the first step of " + first_.origin + " has it)");
      auto n = numbers(*v, where);
      if (!n.ok()) return n.status();
      if (!*n || (*n)->size() != s.channels)
        return make_error(
            StatusCode::kInvalidArgument,
            where + ": " + v->describe() + ", expected " + std::to_string(s.channels) + " numbers");
      align::Signal& sig = ep.signals[i].signal;
      sig.t_ns.push_back(step.t_ns);
      sig.values.insert(sig.values.end(), (*n)->begin(), (*n)->end());
      if (s.key == "ee_pos_quat" && s.channels == 7 && needs_ee) {
        const auto& q = **n;
        const double norm = std::sqrt(q[3] * q[3] + q[4] * q[4] + q[5] * q[5] + q[6] * q[6]);
        if (!(norm > 1e-6) || !std::isfinite(norm))
          return make_error(StatusCode::kInvalidArgument,
                            where +
                                ": the quaternion is zero or not finite (GELLO's UR driver "
                                "leaves ee_pos_quat zero), so a hand_eye camera has no pose; "
                                "give it camera_to_world in --cameras");
        ee->t_ns.push_back(step.t_ns);
        ee->poses.push_back(make_pose(wxyz ? rotation_from_quaternion(q[3], q[4], q[5], q[6])
                                           : rotation_from_quaternion(q[6], q[3], q[4], q[5]),
                                      {q[0], q[1], q[2]}));
      }
    }
    for (size_t c = 0; c < layout_.cameras.size(); ++c) {
      const std::string key = layout_.cameras[c].name + "_rgb";
      const pickle::Object* v = root.get(key);
      if (!v || v->kind != pickle::Kind::kArray)
        return make_error(StatusCode::kInvalidArgument,
                          step.path.string() + ": key '" + key + "': missing or not an array");
      hashes[c].push_back(std::hash<std::string>{}(v->data));
    }
  }
  // One step per pickle unless a rate or reference camera is asked for: the first camera's
  // frames are the pickles, so use them (or, without cameras, the pickles' times directly).
  aligned::Options align = align_;
  const bool per_pickle = !options_.rate_hz && align.reference_camera.empty();
  if (per_pickle && !layout_.cameras.empty()) align.reference_camera = layout_.cameras.front().name;
  auto cache = std::make_shared<std::pair<size_t, std::shared_ptr<Pickle>>>(SIZE_MAX, nullptr);
  for (size_t c = 0; c < layout_.cameras.size(); ++c) {
    const auto& lc = layout_.cameras[c];
    const CameraParams& params = cameras_.at(lc.name);
    aligned::Camera cam;
    cam.name = lc.name;
    cam.width = lc.width;
    cam.height = lc.height;
    cam.depth = lc.depth;
    cam.origin = episode.origin + ": key '" + lc.name + "_rgb'";
    for (const auto& s : *files) cam.t_ns.push_back(s.t_ns);
    cam.content = hashes[c];
    if (per_pickle) cam.content.clear();  // a repeated image is still its own step
    auto k = intrinsics_for(params, lc.name, lc.width, lc.height);
    if (!k.ok()) return k.status();
    if (!*k)
      return make_error(StatusCode::kInvalidArgument, options_.cameras_file.string() +
                                                          ": camera '" + lc.name +
                                                          "': field 'K' or 'fovy_deg' is required");
    cam.intrinsics = **k;
    auto undistort = std::make_shared<aligned::Undistortion>();
    if (undistort->init(params, lc.width, lc.height)) {
      cam.intrinsics.distortion_model = "none";
      cam.intrinsics.distortion.clear();
      cam.undistorted = true;
    }
    const double scale = params.depth_scale.value_or(options_.depth_scale);
    cam.load = [files, cache, lc, undistort, scale](size_t i, cv::Mat& rgb,
                                                    cv::Mat& depth) -> Status {
      if (cache->first != i) {
        auto p = read_pickle((*files)[i].path);
        if (!p.ok()) return p.status();
        *cache = {i, *p};
      }
      const pickle::Object& root = *cache->second->doc.root;
      const std::string where = (*files)[i].path.string() + ": key '" + lc.name;
      const pickle::Object* v = root.get(lc.name + "_rgb");
      auto view = array_view(*v, where + "_rgb'");
      if (!view.ok()) return view.status();
      if (view->kind != 'u' || view->itemsize != 1 || view->shape.size() != 3 ||
          view->shape[2] != 3 || view->shape[0] != lc.height || view->shape[1] != lc.width ||
          view->fortran_order)
        return make_error(StatusCode::kInvalidArgument,
                          where + "_rgb': " + view->describe() + ", expected uint8 (" +
                              std::to_string(lc.height) + ", " + std::to_string(lc.width) + ", 3)");
      rgb.create(lc.height, lc.width, CV_8UC3);
      std::memcpy(rgb.data, v->data.data(), rgb.total() * 3);
      undistort->colour(rgb);
      if (!lc.depth) return OkStatus();
      const pickle::Object* d = root.get(lc.name + "_depth");
      if (!d || d->kind != pickle::Kind::kArray)
        return make_error(StatusCode::kInvalidArgument, where + "_depth': missing");
      auto dview = array_view(*d, where + "_depth'");
      if (!dview.ok()) return dview.status();
      if (dview->shape.size() < 2 || dview->shape[0] != lc.height || dview->shape[1] != lc.width ||
          dview->elements != int64_t{lc.height} * lc.width)
        return make_error(StatusCode::kInvalidArgument,
                          where + "_depth': " + dview->describe() + ", expected (" +
                              std::to_string(lc.height) + ", " + std::to_string(lc.width) +
                              "[, 1]) registered to the colour image");
      depth.create(lc.height, lc.width, CV_32FC1);
      const size_t n = static_cast<size_t>(dview->elements);
      if (dview->kind == 'f') {
        PMP_RETURN_IF_ERROR(
            formats::npy_convert(*dview, DType::kFloat32, depth.data, n * 4, where + "_depth'"));
        float* f = depth.ptr<float>();
        for (size_t e = 0; e < n; ++e)
          if (!std::isfinite(f[e]) || f[e] < 0) f[e] = 0;
      } else {
        std::vector<int64_t> units(n);
        PMP_RETURN_IF_ERROR(
            formats::npy_convert(*dview, DType::kInt64, units.data(), n * 8, where + "_depth'"));
        float* f = depth.ptr<float>();
        for (size_t e = 0; e < n; ++e)
          f[e] = static_cast<float>(static_cast<double>(units[e]) * scale);
      }
      undistort->depth(depth);
      return OkStatus();
    };
    if (params.hand_eye) {
      const Pose hand_eye = *params.hand_eye;
      cam.pose = [ee, hand_eye](size_t, int64_t t) -> Result<Pose> {
        return multiply(align::interpolate_pose_at(*ee, t), hand_eye);
      };
    } else {
      const Pose fixed = *params.camera_to_world;
      cam.pose = [fixed](size_t, int64_t) -> Result<Pose> { return fixed; };
    }
    ep.cameras.push_back(std::move(cam));
  }
  if (per_pickle && layout_.cameras.empty()) {
    // No camera: steps at the pickles' times through a camera-less reference is not possible,
    // so resample at the pickles' median rate.
    std::vector<int64_t> gaps;
    for (size_t i = 1; i < files->size(); ++i)
      gaps.push_back((*files)[i].t_ns - (*files)[i - 1].t_ns);
    if (!gaps.empty()) {
      std::nth_element(gaps.begin(), gaps.begin() + gaps.size() / 2, gaps.end());
      align.rate_hz = 1e9 / static_cast<double>(gaps[gaps.size() / 2]);
    }
  }
  auto result = aligned::align_episode(ep, align, out);
  if (!result.ok()) return result.status();
  EpisodeReport report;
  report.frames = static_cast<int64_t>(result->steps.size());
  report.warnings = result->warnings;
  out.set_metadata({{"source", "gello"},
                    {"origin", episode.origin},
                    {"pickles", files->size()},
                    {"start_ns", result->steps.front()},
                    {"end_ns", result->steps.back()},
                    {"alignment", result->alignment}});
  report.details = {{"alignment", result->alignment}, {"steps", result->steps.size()}};
  totals_.add(ep, *result);
  return report;
}

}  // namespace

Result<std::unique_ptr<GelloSource>> make_gello_source(const GelloOptions& options) {
  if (options.dir.empty())
    return make_error(StatusCode::kInvalidArgument, "ingest gello: no folder");
  if (options.rate_hz && !(*options.rate_hz > 0 && std::isfinite(*options.rate_hz)))
    return make_error(StatusCode::kInvalidArgument, "--rate: must be a positive number of Hz");
  if (options.tolerance_ns < 0)
    return make_error(StatusCode::kInvalidArgument, "--tolerance-ms: must be >= 0");
  if (!(options.depth_scale > 0))
    return make_error(StatusCode::kInvalidArgument, "--depth-scale: must be > 0");
  auto source = std::make_unique<GelloSourceImpl>(options);
  PMP_RETURN_IF_ERROR(source->init());
  return std::unique_ptr<GelloSource>(std::move(source));
}

}  // namespace pmp::ingest
