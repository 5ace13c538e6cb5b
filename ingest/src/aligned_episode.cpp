#include "aligned_episode.hpp"

#include <algorithm>
#include <cstdio>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "pmp/core/time.hpp"

namespace pmp::ingest::aligned {

bool Undistortion::init(const CameraParams& params, int width, int height) {
  map_x.release();
  map_y.release();
  if (params.distortion_model == "none" || !params.fx_fy_cx_cy ||
      std::none_of(params.distortion.begin(), params.distortion.end(),
                   [](double d) { return d != 0; }))
    return false;
  const auto& [fx, fy, cx, cy] = *params.fx_fy_cx_cy;
  const cv::Matx33d K(fx, 0, cx, 0, fy, cy, 0, 0, 1);
  cv::initUndistortRectifyMap(K, params.distortion, cv::noArray(), K, cv::Size(width, height),
                              CV_32FC1, map_x, map_y);
  return true;
}

void Undistortion::colour(cv::Mat& image) const {
  if (empty()) return;
  cv::Mat out;
  cv::remap(image, out, map_x, map_y, cv::INTER_LINEAR, cv::BORDER_CONSTANT);
  image = out;
}

void Undistortion::depth(cv::Mat& image) const {
  if (empty()) return;
  cv::Mat out;
  cv::remap(image, out, map_x, map_y, cv::INTER_NEAREST, cv::BORDER_CONSTANT);
  image = out;
}

nlohmann::json options_json(const Options& options) {
  nlohmann::json j = {{"frame_match", options.latest_frame ? "latest" : "nearest"},
                      {"tolerance_ms", static_cast<double>(options.tolerance_ns) * 1e-6},
                      {"keep_violations", options.keep_violations}};
  if (options.reference_camera.empty())
    j["rate_hz"] = options.rate_hz;
  else
    j["reference_camera"] = options.reference_camera;
  return j;
}

Result<Aligned> align_episode(const Episode& episode, const Options& options,
                              formats::EpisodeWriter& out) {
  const std::string& origin = episode.origin;
  Aligned result;
  // The window: from the latest first sample to the earliest last sample of every stream.
  int64_t start = INT64_MIN, end = INT64_MAX;
  std::string start_by, end_by;
  auto window = [&](const std::vector<int64_t>& t, const std::string& what) -> Status {
    if (t.empty())
      return make_error(StatusCode::kInvalidArgument, origin + ": " + what + " has no samples");
    if (t.front() > start) start = t.front(), start_by = what;
    if (t.back() < end) end = t.back(), end_by = what;
    return OkStatus();
  };
  for (const auto& s : episode.signals) PMP_RETURN_IF_ERROR(window(s.signal.t_ns, s.origin));
  for (const auto& [what, t] : episode.bounds) PMP_RETURN_IF_ERROR(window(t, what));

  // Cameras: duplicates and gaps, then the kept frames' times.
  struct Track {
    std::vector<size_t> frame;  ///< kept frame -> index into Camera::t_ns
    std::vector<int64_t> t_ns;  ///< kept frames' times
    std::vector<align::FrameChoice> choices;
  };
  std::vector<Track> tracks(episode.cameras.size());
  result.cameras.resize(episode.cameras.size());
  for (size_t c = 0; c < episode.cameras.size(); ++c) {
    const Camera& cam = episode.cameras[c];
    CameraFacts& facts = result.cameras[c];
    facts.timeline = align::analyse_frames(cam.t_ns, cam.content);
    for (size_t k : facts.timeline.kept) {
      tracks[c].frame.push_back(k);
      tracks[c].t_ns.push_back(cam.t_ns[k]);
    }
    PMP_RETURN_IF_ERROR(window(tracks[c].t_ns, cam.origin));
  }
  if (end < start)
    return make_error(StatusCode::kInvalidArgument,
                      origin + ": the streams do not overlap in time (" + start_by + " starts at " +
                          std::to_string(start) + " ns, after " + end_by + " ends at " +
                          std::to_string(end) + " ns, robot clock)");

  // Control steps.
  std::vector<int64_t>& steps = result.steps;
  if (options.reference_camera.empty()) {
    steps = align::control_grid(start, end, options.rate_hz);
  } else {
    for (size_t c = 0; c < episode.cameras.size(); ++c)
      if (episode.cameras[c].name == options.reference_camera)
        for (int64_t t : tracks[c].t_ns)
          if (t >= start && t <= end) steps.push_back(t);
  }
  if (steps.empty())
    return make_error(StatusCode::kInvalidArgument,
                      origin + ": no control step in the common time range");

  const auto mode = options.latest_frame ? align::FrameMatch::kLatest : align::FrameMatch::kNearest;
  for (size_t c = 0; c < episode.cameras.size(); ++c) {
    const Camera& cam = episode.cameras[c];
    CameraFacts& facts = result.cameras[c];
    tracks[c].choices = align::match_frames(tracks[c].t_ns, steps, mode);
    facts.stats = align::error_stats(tracks[c].choices, options.tolerance_ns);
    const std::string& name = cam.name;
    if (facts.stats.violations > 0) {
      const size_t s = facts.stats.first_violation;
      const auto& choice = tracks[c].choices[s];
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
                      options.latest_frame ? "latest" : "nearest",
                      static_cast<double>(choice.error_ns) * 1e-6,
                      static_cast<double>(options.tolerance_ns) * 1e-6);
      const std::string message = std::string(what) + "; " +
                                  std::to_string(facts.stats.violations) + " of " +
                                  std::to_string(steps.size()) + " steps violate it";
      if (!options.keep_violations)
        return make_error(StatusCode::kInvalidArgument,
                          origin + ": " + message + " (--keep-violations keeps the episode)");
      result.warnings.push_back(message);
    }
    if (facts.timeline.dropped > 0 || facts.timeline.duplicated > 0)
      result.warnings.push_back("camera '" + name + "': " + std::to_string(facts.timeline.dropped) +
                                " dropped, " + std::to_string(facts.timeline.duplicated) +
                                " duplicated frames");
    result.alignment[name] = {{"mean_ms", facts.stats.mean_ms},
                              {"max_ms", facts.stats.max_ms},
                              {"dropped", facts.timeline.dropped},
                              {"duplicated", facts.timeline.duplicated},
                              {"violations", facts.stats.violations},
                              {"frames", cam.t_ns.size()},
                              {"period_ms", facts.timeline.period_ns * 1e-6},
                              {"undistorted", cam.undistorted}};
    out.set_camera(name, cam.intrinsics);
  }

  // Signals grouped by stream, in the order first given.
  std::vector<std::pair<std::string, std::vector<const Signal*>>> streams;
  for (const auto& s : episode.signals) {
    auto it = std::find_if(streams.begin(), streams.end(),
                           [&](const auto& e) { return e.first == s.stream; });
    if (it == streams.end()) {
      streams.push_back({s.stream, {}});
      it = streams.end() - 1;
    }
    it->second.push_back(&s);
  }

  // Streams, step by step (bounded memory: the writer flushes chunk by chunk); a frame is
  // decoded once however many steps use it.
  struct Decoded {
    size_t frame = align::kNoFrame;
    cv::Mat rgb, depth;
  };
  std::vector<Decoded> decoded(episode.cameras.size());
  std::vector<double> buffer;
  std::vector<float> values;
  for (size_t s = 0; s < steps.size(); ++s) {
    const int64_t t = steps[s];
    for (size_t c = 0; c < episode.cameras.size(); ++c) {
      const Camera& cam = episode.cameras[c];
      const Track& track = tracks[c];
      // A violation kept by --keep-violations still needs an image: the nearest frame.
      size_t k = track.choices[s].frame;
      if (k == align::kNoFrame)
        k = align::match_frames(track.t_ns, std::span(&steps[s], 1), align::FrameMatch::kNearest)[0]
                .frame;
      const size_t frame = track.frame[k];
      Decoded& d = decoded[c];
      if (d.frame != frame) {
        const Stopwatch decoding;
        PMP_RETURN_IF_ERROR(cam.load(frame, d.rgb, d.depth));
        result.decode_s += decoding.seconds();
        if (d.rgb.type() != CV_8UC3 || d.rgb.cols != cam.width || d.rgb.rows != cam.height ||
            (cam.depth && (d.depth.type() != CV_32FC1 || d.depth.cols != cam.width ||
                           d.depth.rows != cam.height)))
          return make_error(StatusCode::kInternal, origin + ": camera '" + cam.name + "' frame " +
                                                       std::to_string(frame) +
                                                       " decoded to the wrong size or type");
        if (!d.rgb.isContinuous()) d.rgb = d.rgb.clone();
        if (cam.depth && !d.depth.isContinuous()) d.depth = d.depth.clone();
        d.frame = frame;
      }
      const Stopwatch writing;
      PMP_RETURN_IF_ERROR(out.append("rgb/" + cam.name, d.rgb.data, d.rgb.total() * 3));
      if (cam.depth)
        PMP_RETURN_IF_ERROR(
            out.append("depth/" + cam.name, d.depth.data, d.depth.total() * sizeof(float)));
      result.write_s += writing.seconds();
      // The pose at the chosen frame's capture time, so image and pose belong together.
      auto pose = cam.pose(frame, track.t_ns[k]);
      if (!pose.ok()) return pose.status();
      std::array<float, 16> extrinsic{};
      pose_to_float(*pose, extrinsic);
      PMP_RETURN_IF_ERROR(out.append("extrinsics/" + cam.name, extrinsic.data(), sizeof extrinsic));
    }
    for (const auto& [stream, signals] : streams) {
      values.clear();
      for (const Signal* sig : signals) {
        buffer.resize(sig->signal.channels);
        align::interpolate(sig->signal, t, buffer);
        for (double v : buffer) values.push_back(static_cast<float>(v));
      }
      PMP_RETURN_IF_ERROR(out.append(stream, values.data(), values.size() * sizeof(float)));
    }
    PMP_RETURN_IF_ERROR(out.append("timestamp", &t, sizeof t));
  }
  return result;
}

void Totals::add(const Episode& episode, const Aligned& aligned) {
  const auto steps = static_cast<int64_t>(aligned.steps.size());
  std::lock_guard lock(mutex_);
  for (size_t c = 0; c < episode.cameras.size(); ++c) {
    const CameraFacts& f = aligned.cameras[c];
    auto& total = totals_[episode.cameras[c].name];
    total.steps += steps;
    total.dropped += f.timeline.dropped;
    total.duplicated += f.timeline.duplicated;
    total.violations += f.stats.violations;
    total.sum_error_ms += f.stats.mean_ms * static_cast<double>(steps);
    total.max_error_ms = std::max(total.max_error_ms, f.stats.max_ms);
  }
}

std::map<std::string, TeleopCameraTotals> Totals::get() const {
  std::lock_guard lock(mutex_);
  return totals_;
}

void add_camera_streams(std::vector<formats::StreamSpec>& specs, const std::string& name, int width,
                        int height, bool depth, formats::Codec codec, const nlohmann::json& attrs,
                        const nlohmann::json& depth_attrs) {
  formats::StreamSpec rgb{
      .name = "rgb/" + name, .dtype = formats::DType::kUInt8, .shape = {height, width, 3}};
  rgb.codec = codec;
  rgb.attrs = attrs;
  specs.push_back(rgb);
  if (depth) {
    nlohmann::json d = {{"unit", "m"}};
    d.update(depth_attrs);
    specs.push_back({.name = "depth/" + name,
                     .dtype = formats::DType::kFloat32,
                     .shape = {height, width},
                     .filter = formats::Filter::kShuffle,
                     .attrs = d});
  }
  specs.push_back(
      {.name = "extrinsics/" + name, .dtype = formats::DType::kFloat32, .shape = {4, 4}});
}

formats::StreamSpec timestamp_stream() {
  return {.name = "timestamp",
          .dtype = formats::DType::kInt64,
          .shape = {},
          .filter = formats::Filter::kDelta,
          .attrs = {{"unit", "ns"}}};
}

}  // namespace pmp::ingest::aligned
