#include "dataset_pages.hpp"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <set>

#include "frames.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/formats/summary.hpp"

namespace pmp::view {

namespace {

using formats::Dataset;
using formats::EpisodeInfo;
using nlohmann::json;

/// Streams the plots show: numbers per step, at most this many channels.
constexpr int64_t kMaxPlotChannels = 64;
constexpr int64_t kMaxPage = 500;

std::string lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

std::vector<std::string> split_list(const std::string& text) {
  std::vector<std::string> out;
  size_t start = 0;
  while (start <= text.size()) {
    const size_t comma = text.find(',', start);
    const std::string item =
        text.substr(start, comma == std::string::npos ? std::string::npos : comma - start);
    if (!item.empty()) out.push_back(item);
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return out;
}

/// The task an episode is labelled with: its metadata's, else its first segment's.
std::string episode_task(const EpisodeInfo& e) {
  if (auto it = e.metadata.find("task"); it != e.metadata.end() && it->is_string())
    return it->get<std::string>();
  for (const auto& s : e.language)
    if (!s.task.empty()) return s.task;
  return "";
}

std::string episode_instruction(const EpisodeInfo& e) {
  return e.language.empty() ? std::string() : e.language.front().text;
}

/// 1 / 0 from metadata "success", -1 when the episode does not say.
int episode_success(const EpisodeInfo& e) {
  auto it = e.metadata.find("success");
  if (it == e.metadata.end() || !it->is_boolean()) return -1;
  return it->get<bool>() ? 1 : 0;
}

bool is_plot_stream(const formats::StreamSpec& spec) {
  if (spec.name == "timestamp" || spec.shape.size() > 1) return false;
  return spec.step_elements() <= kMaxPlotChannels;
}

/// Names of a stream's channels: attrs.columns, or for state/actions the episode's joint
/// names (plus "gripper" for one extra channel), else their indices.
std::vector<std::string> channel_names(const formats::StreamSpec& spec, const EpisodeInfo& e) {
  const size_t n = static_cast<size_t>(spec.step_elements());
  std::vector<std::string> names;
  if (auto it = spec.attrs.find("columns");
      it != spec.attrs.end() && it->is_array() && it->size() == n) {
    for (const auto& c : *it) names.push_back(c.is_string() ? c.get<std::string>() : c.dump());
    return names;
  }
  if (spec.name == "state" || spec.name == "actions") {
    auto joints = e.metadata.find("joint_names");
    if (joints != e.metadata.end() && joints->is_array() &&
        (joints->size() == n || joints->size() + 1 == n)) {
      for (const auto& j : *joints)
        names.push_back(j.is_string() ? j.get<std::string>() : j.dump());
      if (names.size() + 1 == n) names.push_back("gripper");
      return names;
    }
  }
  for (size_t i = 0; i < n; ++i) names.push_back(std::to_string(i));
  return names;
}

/// Cameras of an episode: those with intrinsics and those named by "<kind>/<camera>" streams.
std::vector<std::string> episode_cameras(const EpisodeInfo& e) {
  std::set<std::string> names;
  for (const auto& [name, k] : e.cameras) names.insert(name);
  for (const auto& [stream, blocks] : e.blocks)
    for (const char* kind : {"rgb/", "depth/", "pointmap/", "extrinsics/"})
      if (stream.rfind(kind, 0) == 0) names.insert(stream.substr(std::string(kind).size()));
  return {names.begin(), names.end()};
}

/// The dataset's control rate in Hz when its attrs record one (ingest settings), else 0.
double rate_hz(const json& attrs) {
  for (const char* path : {"/ingest/rate_hz", "/rate_hz", "/fps", "/control_hz"}) {
    const json::json_pointer p(path);
    if (attrs.contains(p) && attrs.at(p).is_number()) return attrs.at(p).get<double>();
  }
  return 0;
}

/// The stream holding the end-effector position in its first three channels: one whose
/// attrs.columns start with x, y, z, else CALVIN's state (robot_obs: TCP position first).
std::string ee_stream(const Dataset& ds, const EpisodeInfo& e) {
  for (const auto& [name, spec] : ds.manifest().streams) {
    if (!e.has_stream(name) || spec.shape.size() != 1 || spec.shape[0] < 3) continue;
    auto c = spec.attrs.find("columns");
    if (c != spec.attrs.end() && c->is_array() && c->size() >= 3 && (*c)[0] == "x" &&
        (*c)[1] == "y" && (*c)[2] == "z")
      return name;
  }
  if (e.metadata.value("source", "") == "calvin" && e.has_stream("state")) return "state";
  return "";
}

}  // namespace

struct DatasetPages::SearchRow {
  std::string task;
  std::string haystack;  // lower-case key and instructions
  int success = -1;
  int64_t length = 0;
};

struct DatasetPages::VerifyJob {
  std::atomic<size_t> done{0}, total{0};
  std::atomic<bool> finished{false};
  std::atomic<bool> cancel{false};  // the server is stopping: end between chunks
  std::mutex mutex;
  std::vector<std::string> problems;  // the first 100
  int64_t problem_count = 0;
};

DatasetPages::DatasetPages(const std::string& path) {
  auto ds = Dataset::open(path);
  if (!ds.ok()) throw std::runtime_error(ds.status().message);
  dataset_ = std::move(ds).value();
}

namespace {
struct VerifyCancelled {};
}  // namespace

int64_t DatasetPages::version() const { return dataset_->version(); }

DatasetPages::~DatasetPages() {
  if (verify_) verify_->cancel = true;
  if (verify_thread_.joinable()) verify_thread_.join();
}

const EpisodeInfo& DatasetPages::episode_at(int64_t index) const {
  const int64_t count = static_cast<int64_t>(dataset_->episodes().size());
  if (index < 0 || index >= count)
    throw HttpError(404, "episode " + std::to_string(index) + " does not exist (the dataset has " +
                             std::to_string(count) + " episodes)");
  return dataset_->episodes()[static_cast<size_t>(index)];
}

int64_t DatasetPages::step_of(const EpisodeInfo& e, const Query& q) const {
  if (e.num_steps <= 0) throw HttpError(404, formats::episode_label(e) + " has no steps");
  return q.required_integer("step", 0, e.num_steps - 1);
}

Reply DatasetPages::info() const {
  std::call_once(info_once_, [&] {
    formats::SummaryOptions options;
    options.offset = static_cast<int64_t>(dataset_->episodes().size());  // no episode page
    options.summary_episodes = 500;  // cameras and language over a sample: opens at once
    auto summary = formats::summarize(*dataset_, options);
    if (!summary.ok()) throw std::runtime_error(summary.status().message);
    json j = formats::to_json(*summary);
    j["rate_hz"] = rate_hz(dataset_->manifest().attrs);
    json plot_streams = json::array();
    for (const auto& [name, spec] : dataset_->manifest().streams)
      if (is_plot_stream(spec)) plot_streams.push_back(name);
    j["plot_streams"] = plot_streams;
    info_ = j.dump(-1, ' ', false, json::error_handler_t::replace);
  });
  Reply r;
  r.body = info_;
  r.cacheable = true;
  return r;
}

const std::vector<DatasetPages::SearchRow>& DatasetPages::search_rows() const {
  std::call_once(search_once_, [&] {
    const auto& episodes = dataset_->episodes();
    search_.reserve(episodes.size());
    for (size_t i = 0; i < episodes.size(); ++i) {
      const EpisodeInfo& e = episodes[i];
      SearchRow row;
      row.task = episode_task(e);
      row.haystack = lower(e.key);
      for (const auto& s : e.language) row.haystack += "\n" + lower(s.text);
      row.success = episode_success(e);
      row.length = e.num_steps;
      search_.push_back(std::move(row));
    }
  });
  return search_;
}

Reply DatasetPages::episodes(const Query& q) const {
  const int64_t count = static_cast<int64_t>(dataset_->episodes().size());
  const int64_t offset = q.integer("offset", 0, std::max<int64_t>(count, 0), 0);
  const int64_t limit = q.integer("limit", 1, kMaxPage, 100);
  const std::string task = q.text("task");
  const std::string needle = lower(q.text("q"));
  const int64_t min_len = q.integer("min_len", 0, INT64_MAX, 0);
  const int64_t max_len = q.integer("max_len", 0, INT64_MAX, INT64_MAX);
  const int64_t success = q.integer("success", 0, 1, -1);
  const bool filtered =
      !task.empty() || !needle.empty() || q.has("min_len") || q.has("max_len") || q.has("success");
  std::vector<int64_t> listed;
  int64_t total = count;
  if (!filtered) {
    // Key and length come from the index without decoding; only the page is decoded.
    for (int64_t i = offset; i < std::min(count, offset + limit); ++i) listed.push_back(i);
  } else {
    const auto& rows = search_rows();
    total = 0;
    for (int64_t i = 0; i < count; ++i) {
      const SearchRow& row = rows[size_t(i)];
      if (!task.empty() && row.task != task) continue;
      if (!needle.empty() && row.haystack.find(needle) == std::string::npos) continue;
      if (row.length < min_len || row.length > max_len) continue;
      if (success >= 0 && row.success != success) continue;
      if (total >= offset && total < offset + limit) listed.push_back(i);
      ++total;
    }
  }
  json items = json::array();
  for (int64_t i : listed) {
    const EpisodeInfo& e = dataset_->episodes()[size_t(i)];
    json item = {{"index", i},
                 {"key", e.key},
                 {"num_steps", e.num_steps},
                 {"task", episode_task(e)},
                 {"instruction", episode_instruction(e)}};
    const int s = episode_success(e);
    item["success"] = s < 0 ? json(nullptr) : json(s == 1);
    items.push_back(std::move(item));
  }
  return json_reply({{"total", total},
                     {"episodes_in_dataset", count},
                     {"offset", offset},
                     {"limit", limit},
                     {"episodes", items}},
                    true);
}

Reply DatasetPages::episode(int64_t index) const {
  const EpisodeInfo& e = episode_at(index);
  json cameras = json::array();
  for (const auto& name : episode_cameras(e)) {
    json c = {{"name", name}};
    auto k = e.cameras.find(name);
    c["intrinsics"] = k == e.cameras.end() ? json(nullptr) : formats::intrinsics_to_json(k->second);
    const bool depth = e.has_stream("depth/" + name);
    c["rgb"] = e.has_stream("rgb/" + name);
    c["depth"] = depth;
    c["pointmap"] = e.has_stream("pointmap/" + name);
    // Without a stored point map, one is computed from depth and intrinsics.
    c["pointmap_computed"] = !e.has_stream("pointmap/" + name) && depth && k != e.cameras.end();
    c["extrinsics"] = e.has_stream("extrinsics/" + name);
    cameras.push_back(std::move(c));
  }
  json language = json::array();
  for (const auto& s : e.language)
    language.push_back({{"start", s.start}, {"end", s.end}, {"text", s.text}, {"task", s.task}});
  json streams = json::array(), plots = json::array();
  for (const auto& [name, blocks] : e.blocks) {
    streams.push_back(name);
    const formats::StreamSpec* spec = dataset_->stream(name);
    if (spec && is_plot_stream(*spec)) plots.push_back(name);
  }
  const int s = episode_success(e);
  return json_reply({{"index", e.index},
                     {"key", e.key},
                     {"num_steps", e.num_steps},
                     {"task", episode_task(e)},
                     {"success", s < 0 ? json(nullptr) : json(s == 1)},
                     {"metadata", e.metadata},
                     {"cameras", cameras},
                     {"language", language},
                     {"streams", streams},
                     {"plot_streams", plots},
                     {"ee_stream", ee_stream(*dataset_, e)},
                     {"clouds",
                      {{"pointcloud", e.has_stream("pointcloud")},
                       {"patches", e.has_stream("patches") && e.has_stream("patch_centers")}}},
                     {"rate_hz", rate_hz(dataset_->manifest().attrs)}},
                    true);
}

Reply DatasetPages::image(int64_t index, const Query& q) const {
  const EpisodeInfo& e = episode_at(index);
  const std::string kind_name = q.text("kind", "rgb");
  const auto kind = image_kind_from_name(kind_name);
  if (!kind)
    throw HttpError(400, "query parameter 'kind': expected rgb, depth, pointmap or valid, got '" +
                             kind_name + "'");
  const std::string camera = q.text("camera");
  if (camera.empty()) throw HttpError(400, "query parameter 'camera' is required");
  const auto cams = episode_cameras(e);
  if (std::find(cams.begin(), cams.end(), camera) == cams.end())
    throw HttpError(404, formats::episode_label(e) + " has no camera '" + camera + "'");
  const std::string format = q.text("format", "png");
  if (format != "png" && format != "jpeg")
    throw HttpError(400, "query parameter 'format': expected png or jpeg, got '" + format + "'");
  return camera_image(*dataset_, e, camera, *kind, step_of(e, q), format == "jpeg");
}

Reply DatasetPages::series(int64_t index, const Query& q) const {
  const EpisodeInfo& e = episode_at(index);
  std::vector<std::string> names = split_list(q.text("streams"));
  if (names.empty())
    for (const auto& [name, blocks] : e.blocks)
      if (const auto* spec = dataset_->stream(name); spec && is_plot_stream(*spec))
        names.push_back(name);
  json out = json::object();
  for (const auto& name : names) {
    const formats::StreamSpec* spec = dataset_->stream(name);
    if (!spec || !e.has_stream(name))
      throw HttpError(404, formats::episode_label(e) + " has no stream '" + name + "'");
    if (!is_plot_stream(*spec))
      throw HttpError(400, "stream '" + name + "' is not a plottable stream (scalars or vectors " +
                               "of at most " + std::to_string(kMaxPlotChannels) + " values)");
    auto a = dataset_->read_array(e.index, name);
    if (!a.ok()) throw std::runtime_error(a.status().message);
    const std::vector<float> v = a->to_float32();
    const size_t channels = static_cast<size_t>(spec->step_elements());
    json columns = json::array();
    for (size_t c = 0; c < channels; ++c) {
      json col = json::array();
      for (size_t t = 0; t * channels + c < v.size(); ++t) {
        const float x = v[t * channels + c];
        col.push_back(std::isfinite(x) ? json(x) : json(nullptr));
      }
      columns.push_back(std::move(col));
    }
    out[name] = {{"names", channel_names(*spec, e)}, {"values", columns}};
  }
  return json_reply({{"episode", e.index}, {"num_steps", e.num_steps}, {"streams", out}}, true);
}

Reply DatasetPages::step(int64_t index, const Query& q) const {
  const EpisodeInfo& e = episode_at(index);
  const int64_t s = step_of(e, q);
  json cams = json::object();
  for (const auto& name : episode_cameras(e)) {
    json c;
    const auto pose = read_extrinsics(*dataset_, e, name, s);
    c["extrinsics"] = pose ? json(std::vector<double>(pose->begin(), pose->end())) : json(nullptr);
    auto k = e.cameras.find(name);
    c["intrinsics"] = k == e.cameras.end() ? json(nullptr) : formats::intrinsics_to_json(k->second);
    cams[name] = std::move(c);
  }
  json segments = json::array();
  for (const auto& seg : e.language)
    if (seg.start <= s && s < seg.end)
      segments.push_back(
          {{"start", seg.start}, {"end", seg.end}, {"text", seg.text}, {"task", seg.task}});
  json ee = nullptr;
  if (const std::string stream = ee_stream(*dataset_, e); !stream.empty()) {
    auto a = dataset_->read_array(e.index, stream, s, s + 1);
    if (!a.ok()) throw std::runtime_error(a.status().message);
    const std::vector<float> v = a->to_float32();
    ee = {{"stream", stream}, {"position", {v[0], v[1], v[2]}}, {"rotation", nullptr}};
    // The orientation, where the stream carries the rotation's first two columns (the "6-D"
    // layout of pmp sim's pose commands: r11 r21 r31 r12 r22 r32).
    const json& columns = dataset_->stream(stream)->attrs.value("columns", json::array());
    auto column = [&](const char* name) -> int {
      for (size_t i = 0; i < columns.size() && i < v.size(); ++i)
        if (columns[i] == name) return static_cast<int>(i);
      return -1;
    };
    const int r11 = column("r11"), r12 = column("r12");
    if (r11 >= 0 && r12 >= 0 && size_t(r11 + 2) < v.size() && size_t(r12 + 2) < v.size()) {
      const double a0[3] = {v[size_t(r11)], v[size_t(r11 + 1)], v[size_t(r11 + 2)]};
      const double b0[3] = {v[size_t(r12)], v[size_t(r12 + 1)], v[size_t(r12 + 2)]};
      const double c0[3] = {a0[1] * b0[2] - a0[2] * b0[1], a0[2] * b0[0] - a0[0] * b0[2],
                            a0[0] * b0[1] - a0[1] * b0[0]};
      ee["rotation"] = {a0[0], b0[0], c0[0], a0[1], b0[1],
                        c0[1], a0[2], b0[2], c0[2]};  // row-major
    }
  }
  // A recorded rollout (pmp eval): where the plan in force commands the TCP.
  json plan = nullptr;
  if (e.has_stream("plan_tcp")) {
    auto a = dataset_->read_array(e.index, "plan_tcp", s, s + 1);
    if (!a.ok()) throw std::runtime_error(a.status().message);
    const std::vector<float> v = a->to_float32();
    json points = json::array();
    for (size_t i = 0; i + 2 < v.size(); i += 3)
      if (std::isfinite(v[i]) && std::isfinite(v[i + 1]) && std::isfinite(v[i + 2]))
        points.push_back({v[i], v[i + 1], v[i + 2]});
    bool planned = false;
    if (e.has_stream("planned")) {
      auto p = dataset_->read_array(e.index, "planned", s, s + 1);
      if (!p.ok()) throw std::runtime_error(p.status().message);
      planned = !p->bytes.empty() && p->bytes[0] != 0;
    }
    plan = {{"points", points}, {"planned_here", planned}};
  }
  return json_reply(
      {{"step", s}, {"cameras", cams}, {"language", segments}, {"ee", ee}, {"plan", plan}}, true);
}

Reply DatasetPages::cloud(int64_t index, const Query& q, int64_t max_points) const {
  const EpisodeInfo& e = episode_at(index);
  const int64_t s = step_of(e, q);
  const std::string kind = q.text("kind", "pointmap");
  if (kind != "pointmap") return sampled_cloud(*dataset_, e, kind, s);
  std::vector<std::string> cameras = split_list(q.text("cameras"));
  const auto all = episode_cameras(e);
  if (cameras.empty()) cameras = all;
  for (const auto& c : cameras)
    if (std::find(all.begin(), all.end(), c) == all.end())
      throw HttpError(404, formats::episode_label(e) + " has no camera '" + c + "'");
  const int64_t limit = q.integer("max_points", 1, max_points, max_points);
  return fused_cloud(*dataset_, e, cameras, s, limit);
}

Reply DatasetPages::verify() {
  std::lock_guard lock(verify_mutex_);
  if (!verify_) {
    verify_ = std::make_shared<VerifyJob>();
    auto job = verify_;
    auto ds = dataset_;
    verify_thread_ = std::thread([job, ds] {
      int64_t problems = 0;
      try {
        problems = ds->verify(
            [&](const std::string& message) {
              std::lock_guard l(job->mutex);
              if (job->problems.size() < 100) job->problems.push_back(message);
            },
            [&](size_t done, size_t total) {
              job->done = done;
              job->total = total;
              // A dataset of terabytes verifies for hours: stopping the server must not wait.
              if (job->cancel) throw VerifyCancelled{};
            });
      } catch (const VerifyCancelled&) {
        return;
      } catch (const std::exception& e) {
        std::lock_guard l(job->mutex);
        job->problems.push_back(std::string("verification stopped: ") + e.what());
        problems = -1;
      }
      std::lock_guard l(job->mutex);
      job->problem_count = problems < 0 ? int64_t(job->problems.size()) : problems;
      job->finished = true;
    });
  }
  std::lock_guard l(verify_->mutex);
  return json_reply({{"state", verify_->finished ? "done" : "running"},
                     {"chunks_done", verify_->done.load()},
                     {"chunks_total", verify_->total.load()},
                     {"problem_count", verify_->finished ? verify_->problem_count
                                                         : int64_t(verify_->problems.size())},
                     {"problems", verify_->problems},
                     {"version", dataset_->version()}});
}

}  // namespace pmp::view
