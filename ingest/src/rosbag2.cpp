// The rosbag2 source (pmp/ingest/rosbag2.hpp, ingest/ROSBAG2.md): finds the bags and cuts them
// into episodes, collects each episode's mapped topics in one scan (small messages decoded,
// images kept as references into the bag), resolves camera poses through the TF tree, and
// hands the streams to the shared alignment step (aligned_episode.hpp).
#include "pmp/ingest/rosbag2.hpp"

#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <functional>
#include <future>
#include <mutex>
#include <opencv2/imgproc.hpp>
#include <set>
#include <string_view>
#include <tuple>

#include "aligned_episode.hpp"
#include "bag.hpp"
#include "pmp/core/time.hpp"
#include "ros_messages.hpp"
#include "rosbag2_map.hpp"

namespace pmp::ingest {

namespace fs = std::filesystem;
using formats::DType;
using formats::StreamSpec;
using rosbag2::Map;

Rosbag2Source::~Rosbag2Source() = default;

nlohmann::json BagListing::to_json() const {
  nlohmann::json t = nlohmann::json::array();
  for (const auto& x : topics)
    t.push_back({{"topic", x.name},
                 {"type", x.type},
                 {"messages", x.messages},
                 {"first_ns", x.first_ns},
                 {"last_ns", x.last_ns},
                 {"rate_hz", x.rate_hz},
                 {"bytes", x.bytes},
                 {"decodable", x.decodable},
                 {"note", x.note}});
  return {{"bag", path},
          {"storage", storage},
          {"files", files},
          {"bytes", bytes},
          {"messages", messages},
          {"seconds", seconds},
          {"read_mb_per_s", seconds > 0 ? double(bytes) / 1e6 / seconds : 0.0},
          {"topics", t},
          {"error", error}};
}

namespace {

std::string strip_slash(std::string frame) {
  while (!frame.empty() && frame.front() == '/') frame.erase(0, 1);
  return frame;
}

/// The bags of an input: itself if it is one, else the bags directly inside it, sorted.
Result<std::vector<fs::path>> find_bags(const fs::path& input) {
  std::error_code ec;
  if (!fs::exists(input, ec))
    return make_error(StatusCode::kNotFound, input.string() + ": no such bag or folder");
  if (bag::Bag::is_bag(input)) return std::vector<fs::path>{input};
  std::vector<fs::path> out;
  for (const auto& e : fs::directory_iterator(input, ec))
    if (e.path().filename().string()[0] != '.' && bag::Bag::is_bag(e.path()))
      out.push_back(e.path());
  if (ec) return make_error(StatusCode::kIoError, input.string() + ": " + ec.message());
  std::sort(out.begin(), out.end());
  if (out.empty())
    return make_error(StatusCode::kNotFound,
                      input.string() +
                          ": neither a bag (metadata.yaml, .mcap, .db3) nor a "
                          "folder of bags");
  return out;
}

std::string bag_name(const fs::path& bag) {
  fs::path p = bag.filename().empty() ? bag.parent_path() : bag;
  return fs::is_regular_file(p) ? p.stem().string() : p.filename().string();
}

uint64_t fingerprint(std::span<const uint8_t> bytes) {
  return std::hash<std::string_view>{}(
             std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size())) ^
         (bytes.size() * 0x9E3779B97F4A7C15ull);
}

/// One image message kept for later: its time and where its bytes are.
struct FrameRef {
  int64_t t_ns = 0;
  int64_t log_ns = 0;  ///< when the recorder got it (episode cuts are in log time)
  bag::Ref ref;
  uint64_t hash = 0;
  uint64_t index = 0;  ///< the message's index on its topic
};

/// A sampled signal being collected: times and rows, sorted later.
struct Samples {
  std::vector<int64_t> t_ns;
  std::vector<std::vector<double>> rows;
  std::vector<int64_t> log_ns;
};

/// A TF edge parent -> child: static (one pose) or a track.
struct Edge {
  std::string parent;
  bool is_static = false;
  Pose fixed = identity_pose();
  std::vector<std::pair<int64_t, Pose>> samples;
  std::vector<int64_t> sample_log_ns;
  align::PoseTrack track;  ///< samples sorted, equal times dropped
};

struct CameraData {
  std::vector<FrameRef> color, depth;
  std::optional<CameraParams> info;
  std::string frame_id;  ///< of the first colour message
  uint64_t first_color_index = 0;
};

/// Everything a bag's (or an episode's) mapped topics hold: small messages decoded, images as
/// references.
struct Collected {
  Samples leader, follower, leader_gripper, follower_gripper;
  std::vector<Samples> streams;                           ///< one per Map::streams
  std::vector<std::string> leader_names, follower_names;  ///< of the first message
  std::vector<std::pair<int64_t, Pose>> ee;
  std::vector<int64_t> ee_log_ns;
  std::map<std::string, Edge> tf;                         ///< child frame -> edge
  std::vector<std::pair<int64_t, std::string>> language;  ///< INT64_MIN: before the episode
  std::vector<int64_t> language_log_ns;
  std::vector<CameraData> cameras;
  std::set<std::string> header_fallback;  ///< topics whose stamps were 0: log time used
  std::vector<std::string> warnings;
  std::vector<bag::Topic> topics;  ///< the bag's, with their definitions
  double scan_s = 0;               ///< wall seconds opening and scanning the bag for it
};

/// An episode: a bag, and the log-time window cut from it ([start, end), whole bag by default).
struct Cut {
  fs::path bag;
  int64_t start = INT64_MIN, end = INT64_MAX;
  bool whole() const { return start == INT64_MIN && end == INT64_MAX; }
  bool holds(int64_t log_ns) const { return log_ns >= start && log_ns < end; }
};

/// Sorts samples by time and drops repeated times (keeping the first); returns how many.
template <class T>
size_t sort_unique(std::vector<int64_t>& t, std::vector<T>& v) {
  std::vector<size_t> order(t.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) { return t[a] < t[b]; });
  std::vector<int64_t> t2;
  std::vector<T> v2;
  size_t dropped = 0;
  for (size_t i : order) {
    if (!t2.empty() && t2.back() == t[i]) {
      ++dropped;
      continue;
    }
    t2.push_back(t[i]);
    v2.push_back(std::move(v[i]));
  }
  t = std::move(t2);
  v = std::move(v2);
  return dropped;
}

void build_tracks(std::map<std::string, Edge>& tf) {
  for (auto& [child, e] : tf) {
    std::vector<int64_t> t;
    std::vector<Pose> p;
    for (const auto& [time, pose] : e.samples) t.push_back(time), p.push_back(pose);
    sort_unique(t, p);
    e.track = {std::move(t), std::move(p)};
  }
}

/// The part of a whole bag's collection an episode's cut holds: samples and frames received
/// within it; static transforms and calibration whatever their time; the instruction in
/// effect at its start.
Collected slice(const Collected& all, const Cut& cut) {
  Collected out;
  out.leader_names = all.leader_names;
  out.follower_names = all.follower_names;
  out.header_fallback = all.header_fallback;
  out.warnings = all.warnings;
  out.topics = all.topics;
  auto keep = [&](const Samples& from, Samples& to) {
    for (size_t i = 0; i < from.t_ns.size(); ++i)
      if (cut.holds(from.log_ns[i])) {
        to.t_ns.push_back(from.t_ns[i]);
        to.rows.push_back(from.rows[i]);
        to.log_ns.push_back(from.log_ns[i]);
      }
  };
  keep(all.leader, out.leader);
  keep(all.follower, out.follower);
  keep(all.leader_gripper, out.leader_gripper);
  keep(all.follower_gripper, out.follower_gripper);
  out.streams.resize(all.streams.size());
  for (size_t k = 0; k < all.streams.size(); ++k) keep(all.streams[k], out.streams[k]);
  for (size_t i = 0; i < all.ee.size(); ++i)
    if (cut.holds(all.ee_log_ns[i])) {
      out.ee.push_back(all.ee[i]);
      out.ee_log_ns.push_back(all.ee_log_ns[i]);
    }
  for (const auto& [child, e] : all.tf) {
    Edge& o = out.tf[child];
    o.parent = e.parent;
    o.is_static = e.is_static;
    o.fixed = e.fixed;
    for (size_t i = 0; i < e.samples.size(); ++i)
      if (cut.holds(e.sample_log_ns[i])) {
        o.samples.push_back(e.samples[i]);
        o.sample_log_ns.push_back(e.sample_log_ns[i]);
      }
  }
  build_tracks(out.tf);
  for (size_t i = 0; i < all.language.size(); ++i) {
    const int64_t log = all.language_log_ns[i];
    if (log >= cut.end) continue;
    out.language.push_back(
        {log < cut.start ? INT64_MIN : all.language[i].first, all.language[i].second});
    out.language_log_ns.push_back(log);
  }
  out.cameras.resize(all.cameras.size());
  for (size_t c = 0; c < all.cameras.size(); ++c) {
    const CameraData& a = all.cameras[c];
    CameraData& o = out.cameras[c];
    o.info = a.info;
    o.frame_id = a.frame_id;
    for (const auto& f : a.color)
      if (cut.holds(f.log_ns)) o.color.push_back(f);
    for (const auto& f : a.depth)
      if (cut.holds(f.log_ns)) o.depth.push_back(f);
    if (!o.color.empty()) o.first_color_index = o.color.front().index;
  }
  return out;
}

class Rosbag2SourceImpl final : public Rosbag2Source {
 public:
  Rosbag2SourceImpl(Rosbag2Options options, Map map)
      : options_(std::move(options)), map_(std::move(map)) {
    align_.rate_hz = options_.rate_hz.value_or(map_.rate_hz.value_or(30));
    align_.reference_camera = options_.reference_camera.value_or(map_.reference.value_or(""));
    align_.latest_frame =
        options_.latest_frame.value_or(map_.frame_match.value_or("nearest") == "latest");
    align_.tolerance_ns = options_.tolerance_ns.value_or(
        static_cast<int64_t>(std::llround(map_.tolerance_ms.value_or(50) * 1e6)));
    align_.keep_violations = options_.keep_violations;
    time_ = options_.time_source.value_or(map_.time);
  }

  Status init() {
    if (!(align_.rate_hz > 0) || !std::isfinite(align_.rate_hz))
      return make_error(StatusCode::kInvalidArgument, "rate: must be a positive number of Hz");
    if (align_.tolerance_ns < 0)
      return make_error(StatusCode::kInvalidArgument, "tolerance: must be >= 0");
    if (time_ != "header" && time_ != "log")
      return make_error(StatusCode::kInvalidArgument, "--time: must be header or log");
    if (!align_.reference_camera.empty() &&
        std::none_of(map_.cameras.begin(), map_.cameras.end(),
                     [&](const auto& c) { return c.name == align_.reference_camera; }))
      return make_error(StatusCode::kInvalidArgument,
                        "reference camera '" + align_.reference_camera + "' is not a camera of " +
                            map_.file.string());
    std::set<std::string> streams = {"leader", "follower", "leader_gripper", "follower_gripper",
                                     "ee_pose"};
    for (const auto& c : map_.cameras) streams.insert(c.name);
    for (const auto& x : map_.streams) streams.insert(x.name);
    for (const auto& [name, s] : options_.latency_s) {
      if (!streams.count(name))
        return make_error(StatusCode::kInvalidArgument,
                          "--latency: '" + name + "' is not a stream of " + map_.file.string());
      latency_[name] = s;
    }
    if (!options_.cameras_file.empty()) {
      auto file = load_camera_file(options_.cameras_file);
      if (!file.ok()) return file.status();
      camera_file_ = std::move(*file);
      for (const auto& [name, p] : camera_file_)
        if (std::none_of(map_.cameras.begin(), map_.cameras.end(),
                         [&](const auto& c) { return c.name == name; }))
          return make_error(StatusCode::kInvalidArgument,
                            options_.cameras_file.string() + ": camera '" + name +
                                "' is not a camera of " + map_.file.string());
    }
    return OkStatus();
  }

  std::string name() const override { return "rosbag2"; }

  Result<std::vector<SourceEpisode>> list_episodes() override {
    auto bags = find_bags(options_.input);
    if (!bags.ok()) return bags.status();
    std::vector<SourceEpisode> out;
    for (const auto& path : *bags) {
      const std::string name = bag_name(path);
      if (map_.marker_topic.empty() && !(map_.gap_s > 0)) {
        out.push_back({name, path.string(), 0});
        cuts_[name] = {path};
        continue;
      }
      auto windows = cut_bag(path);
      if (!windows.ok()) {
        // One episode that fails with the error when converted (or --skip-bad skips it),
        // instead of the listing failing for every bag.
        out.push_back({name, path.string(), 0});
        cuts_[name] = {path};
        list_errors_[name] = windows.status();
        continue;
      }
      for (size_t k = 0; k < windows->size(); ++k) {
        char key[32];
        std::snprintf(key, sizeof key, "_%03zu", k);
        const std::string episode = windows->size() == 1 ? name : name + key;
        out.push_back({episode, path.string(), 0});
        cuts_[episode] = {path, (*windows)[k].first, (*windows)[k].second};
        ++remaining_[path.string()];
      }
    }
    std::set<std::string> keys;
    for (const auto& e : out)
      if (!keys.insert(e.key).second)
        return make_error(
            StatusCode::kInvalidArgument,
            options_.input.string() + ": two bags give the episode name '" + e.key + "'");
    if (out.empty())
      return make_error(StatusCode::kNotFound,
                        options_.input.string() + ": no episode (the marker or gap cut left none)");
    episodes_ = out;
    return out;
  }

  Result<std::vector<StreamSpec>> streams() override {
    // The first episode that reads fixes the layout (joint counts, image sizes); one that does
    // not is left to convert(), which fails it (or --skip-bad skips it). A map that fits no bag
    // fails here with the first episode's error, after a few tries.
    std::unique_ptr<bag::Bag> bag;
    std::optional<Collected> data;
    Status first_error = OkStatus();
    for (size_t e = 0; e < episodes_.size() && e < 8 && !data; ++e) {
      Status st = probe(episodes_[e], bag, data);
      if (!st.ok() && first_error.ok()) first_error = st;
      if (st.ok()) first_ = episodes_[e];
    }
    if (!data) return first_error;
    std::vector<StreamSpec> specs;
    for (size_t c = 0; c < map_.cameras.size(); ++c) {
      const auto& cm = map_.cameras[c];
      aligned::add_camera_streams(specs, cm.name, layout_.sizes[c].width, layout_.sizes[c].height,
                                  !cm.depth.empty(), options_.rgb_codec, {{"topic", cm.color}},
                                  {{"topic", cm.depth}});
    }
    auto width = [](const std::vector<std::string>& j,
                    const std::optional<rosbag2::JointTopic>& g) {
      return static_cast<int64_t>(j.size() + (g ? g->joints.size() : 0));
    };
    specs.push_back({.name = "actions",
                     .dtype = DType::kFloat32,
                     .shape = {width(layout_.leader, map_.leader_gripper)},
                     .attrs = {{"topic", map_.leader.topic}}});
    specs.push_back({.name = "state",
                     .dtype = DType::kFloat32,
                     .shape = {width(layout_.follower, map_.follower_gripper)},
                     .attrs = {{"topic", map_.follower.topic}}});
    for (size_t k = 0; k < map_.streams.size(); ++k)
      specs.push_back(
          {.name = map_.streams[k].name,
           .dtype = DType::kFloat32,
           .shape = {static_cast<int64_t>(layout_.stream_widths[k])},
           .attrs = {{"topic", map_.streams[k].topic}, {"fields", map_.streams[k].fields}}});
    specs.push_back(aligned::timestamp_stream());
    // The first episode's scan is kept for its convert().
    std::lock_guard lock(probe_mutex_);
    probe_key_ = first_.key;
    probe_bag_ = std::move(bag);
    probe_ = std::move(data);
    return specs;
  }

  nlohmann::json attrs() const override {
    nlohmann::json j = aligned::options_json(align_);
    j["time"] = time_;
    std::error_code ec;  // the same map however its path is spelt, so a rerun resumes
    j["map_file"] = fs::weakly_canonical(map_.file, ec).string();
    j["latency_s"] = latency_;
    j["rgb_codec"] = std::string(formats::codec_name(options_.rgb_codec));
    j["leader_joints"] = layout_.leader;
    j["follower_joints"] = layout_.follower;
    if (!options_.cameras_file.empty()) j["cameras_file"] = options_.cameras_file.string();
    return j;
  }

  Result<EpisodeReport> convert(const SourceEpisode& episode, formats::EpisodeWriter& out) override;

  std::map<std::string, TeleopCameraTotals> totals() const override { return totals_.get(); }

 private:
  double latency(const std::string& stream, double from_map) const {
    auto it = latency_.find(stream);
    return it != latency_.end() ? it->second : from_map;
  }

  std::string message_origin(const bag::Bag& bag, const std::string& topic, uint64_t index) const {
    return bag.path().string() + ": topic " + topic + " message #" + std::to_string(index);
  }

  /// Decodes a message of `topic` with the topic's schema.
  Result<ros2::Value> decode(const bag::Bag& bag, const std::string& topic,
                             std::span<const uint8_t> data, const std::string& origin) const {
    return decode(bag.topics(), bag.path(), topic, data, origin);
  }
  /// The same with the topics a scan found (a bag opened only to read messages by reference
  /// has not met them itself).
  Result<ros2::Value> decode(const std::vector<bag::Topic>& topics, const fs::path& bag_path,
                             const std::string& topic, std::span<const uint8_t> data,
                             const std::string& origin) const {
    for (const auto& t : topics)
      if (t.name == topic) {
        if (!t.schema)
          return make_error(StatusCode::kUnsupported, origin + " (" +
                                                          (t.type.empty() ? "no schema" : t.type) +
                                                          "): cannot decode: " + t.schema_error);
        if (t.encoding != "cdr" && !t.encoding.empty())
          return make_error(StatusCode::kUnsupported, bag_path.string() + ": topic " + topic +
                                                          ": message encoding '" + t.encoding +
                                                          "' (pmp decodes cdr)");
        return ros2::decode_cdr(*t.schema, data, origin);
      }
    return make_error(StatusCode::kNotFound, bag_path.string() + ": no topic " + topic);
  }

  /// Reads episode `e` to fix the layout: joint names and each camera's image size.
  Status probe(const SourceEpisode& e, std::unique_ptr<bag::Bag>& bag,
               std::optional<Collected>& data) {
    if (auto err = list_errors_.find(e.key); err != list_errors_.end()) return err->second;
    std::unique_ptr<bag::Bag> opened_bag;
    auto collected = std::make_optional<Collected>();
    PMP_RETURN_IF_ERROR(episode_data(e, opened_bag, *collected));
    auto* opened = &opened_bag;
    Layout layout;
    layout.leader = map_.leader.joints.empty() ? collected->leader_names : map_.leader.joints;
    layout.follower =
        map_.follower.joints.empty() ? collected->follower_names : map_.follower.joints;
    if (layout.leader.empty() || layout.follower.empty())
      return make_error(StatusCode::kInvalidArgument,
                        e.origin + ": the leader or follower JointState has no joint names");
    for (size_t c = 0; c < map_.cameras.size(); ++c) {
      const auto& cm = map_.cameras[c];
      const auto& cd = collected->cameras[c];
      if (cd.color.empty())
        return make_error(StatusCode::kInvalidArgument, e.origin + ": topic " + cm.color +
                                                            " (camera '" + cm.name +
                                                            "') has no messages in the episode");
      auto bytes = (*opened)->read(cd.color.front().ref);
      if (!bytes.ok()) return bytes.status();
      const std::string origin = message_origin(**opened, cm.color, cd.color.front().index);
      auto value = decode(collected->topics, (*opened)->path(), cm.color, *bytes, origin);
      if (!value.ok()) return value.status();
      auto size = rosmsg::image_size(*value, origin);
      if (!size.ok()) return size.status();
      layout.sizes.push_back(*size);
    }
    for (size_t k = 0; k < map_.streams.size(); ++k) {
      if (collected->streams[k].rows.empty())
        return make_error(StatusCode::kInvalidArgument,
                          e.origin + ": topic " + map_.streams[k].topic + " (stream '" +
                              map_.streams[k].name + "') has no messages in the episode");
      layout.stream_widths.push_back(collected->streams[k].rows.front().size());
    }
    layout_ = std::move(layout);
    bag = std::move(*opened);
    data = std::move(*collected);
    return OkStatus();
  }

  /// Log-time windows [start, end) of the episodes in a bag, cut at marker messages and gaps.
  Result<std::vector<std::pair<int64_t, int64_t>>> cut_bag(const fs::path& path);

  /// One scan of the bag: every mapped topic's messages.
  Result<Collected> collect(bag::Bag& bag) const;

  /// The whole-bag collection of a bag cut into episodes, scanned once for all of them.
  Result<std::shared_ptr<const Collected>> collected_for(const fs::path& bag);

  /// The episode's collection, and its bag opened for reading images.
  Status episode_data(const SourceEpisode& e, std::unique_ptr<bag::Bag>& bag, Collected& data);

  /// An episode of a cut bag is done: the bag's collection is dropped after its last one.
  void release(const fs::path& bag);

  Rosbag2Options options_;
  Map map_;
  aligned::Options align_;
  std::string time_;
  std::map<std::string, double> latency_;  ///< --latency overrides
  CameraFile camera_file_;
  std::map<std::string, Cut> cuts_;
  std::map<std::string, Status> list_errors_;  ///< episodes whose bag could not be cut
  std::vector<SourceEpisode> episodes_;
  SourceEpisode first_;  ///< the episode that fixed the layout
  struct Layout {
    std::vector<std::string> leader, follower;
    std::vector<cv::Size> sizes;
    std::vector<size_t> stream_widths;  ///< numbers per step of each Map::streams
  } layout_;
  std::mutex probe_mutex_;
  std::string probe_key_;
  std::unique_ptr<bag::Bag> probe_bag_;
  std::optional<Collected> probe_;
  std::mutex cache_mutex_;
  std::map<std::string, std::shared_future<Result<std::shared_ptr<const Collected>>>> cache_;
  std::map<std::string, int> remaining_;  ///< bag -> its episodes not converted yet
  aligned::Totals totals_;
};

Result<std::vector<std::pair<int64_t, int64_t>>> Rosbag2SourceImpl::cut_bag(const fs::path& path) {
  auto bag = bag::Bag::open(path);
  if (!bag.ok()) return bag.status();
  std::set<std::string> mapped = {map_.leader.topic, map_.follower.topic};
  for (const auto& c : map_.cameras) mapped.insert(c.color);
  std::vector<int64_t> times;
  std::vector<std::pair<int64_t, bool>> markers;  // time, starts (else ends)
  Status st = (*bag)->scan([&](const bag::Message& m) -> Status {
    const std::string& topic = (*bag)->topics()[m.topic].name;
    if (topic == map_.marker_topic) {
      bool starts = true;
      auto v = decode(**bag, topic, m.data, message_origin(**bag, topic, m.index));
      if (v.ok())
        if (const ros2::Value* d = v->get("data"); d && d->kind == ros2::Value::Kind::kString)
          starts = d->s != "stop" && d->s != "end";
      markers.push_back({m.log_time_ns, starts});
    }
    if (mapped.count(topic)) times.push_back(m.log_time_ns);
    return OkStatus();
  });
  PMP_RETURN_IF_ERROR(st);
  std::sort(times.begin(), times.end());
  std::sort(markers.begin(), markers.end());
  std::vector<std::pair<int64_t, int64_t>> windows;
  if (times.empty()) return windows;
  // Marker windows: from a start marker to the next marker; without markers, the whole bag.
  std::vector<std::pair<int64_t, int64_t>> base;
  if (!map_.marker_topic.empty()) {
    for (size_t i = 0; i < markers.size(); ++i)
      if (markers[i].second)
        base.push_back(
            {markers[i].first, i + 1 < markers.size() ? markers[i + 1].first : INT64_MAX});
    if (markers.empty())
      return make_error(StatusCode::kInvalidArgument,
                        path.string() + ": no message on the marker topic " + map_.marker_topic +
                            " (" + map_.where("episodes.marker") + ")");
  } else {
    base.push_back({INT64_MIN, INT64_MAX});
  }
  const int64_t gap = static_cast<int64_t>(std::llround(map_.gap_s * 1e9));
  for (const auto& [a, b] : base) {
    int64_t start = a, last = INT64_MIN;
    for (int64_t t : times) {
      if (t < a || t >= b) continue;
      if (gap > 0 && last != INT64_MIN && t - last > gap) {
        windows.push_back({start, last + 1});
        start = t;
      }
      last = t;
    }
    if (last != INT64_MIN) windows.push_back({start, std::min(b, last + 1)});
  }
  return windows;
}

Result<Collected> Rosbag2SourceImpl::collect(bag::Bag& bag) const {
  Collected data;
  data.cameras.resize(map_.cameras.size());
  // Topic name -> what it feeds.
  enum class Role {
    kLeader,
    kFollower,
    kStream,
    kLeaderGripper,
    kFollowerGripper,
    kEe,
    kTf,
    kTfStatic,
    kLanguage,
    kColor,
    kDepth,
    kInfo
  };
  std::map<std::string, std::vector<std::pair<Role, size_t>>> roles;
  std::map<std::string, std::string> role_key;  // topic -> the map key naming it, for errors
  auto add = [&](const std::string& topic, Role r, size_t i, const std::string& key) {
    if (topic.empty()) return;
    roles[topic].push_back({r, i});
    role_key.emplace(topic, key);
  };
  add(map_.leader.topic, Role::kLeader, 0, "leader.topic");
  add(map_.follower.topic, Role::kFollower, 0, "follower.topic");
  if (map_.leader_gripper)
    add(map_.leader_gripper->topic, Role::kLeaderGripper, 0, "leader_gripper.topic");
  if (map_.follower_gripper)
    add(map_.follower_gripper->topic, Role::kFollowerGripper, 0, "follower_gripper.topic");
  add(map_.ee_pose_topic, Role::kEe, 0, "ee_pose.topic");
  data.streams.resize(map_.streams.size());
  for (size_t k = 0; k < map_.streams.size(); ++k)
    add(map_.streams[k].topic, Role::kStream, k, "streams." + map_.streams[k].name + ".topic");
  add(map_.language_topic, Role::kLanguage, 0, "language.topic");
  for (size_t c = 0; c < map_.cameras.size(); ++c) {
    const auto& cm = map_.cameras[c];
    add(cm.color, Role::kColor, c, "cameras." + cm.name + ".color");
    add(cm.depth, Role::kDepth, c, "cameras." + cm.name + ".depth");
    add(cm.info, Role::kInfo, c, "cameras." + cm.name + ".info");
  }
  const bool needs_tf = !map_.world_frame.empty();
  if (needs_tf) {
    add(map_.tf_topic, Role::kTf, 0, "tf_topic");
    add(map_.tf_static_topic, Role::kTfStatic, 0, "tf_static_topic");
  }
  std::map<size_t, uint64_t> per_topic;  // topic index -> messages seen
  auto time_of = [&](const ros2::Value& v, const bag::Message& m, const std::string& topic) {
    if (time_ == "header") {
      const int64_t s = rosmsg::stamp_ns(v);
      if (s > 0) return s;
      if (s == 0) data.header_fallback.insert(topic);  // a header left unstamped
    }
    return m.log_time_ns;
  };
  auto joints = [&](const ros2::Value& v, const rosbag2::JointTopic& jt,
                    std::vector<std::string>* first_names, Samples& into, int64_t t, int64_t log,
                    const std::string& origin) -> Status {
    if (first_names && first_names->empty()) *first_names = rosmsg::joint_names(v);
    const auto& names = jt.joints.empty() && first_names ? *first_names : jt.joints;
    auto values = rosmsg::joint_values(v, names, jt.field, origin);
    if (!values.ok()) return values.status();
    into.t_ns.push_back(t);
    into.rows.push_back(std::move(*values));
    into.log_ns.push_back(log);
    return OkStatus();
  };
  Status st = bag.scan([&](const bag::Message& m) -> Status {
    const std::string& topic = bag.topics()[m.topic].name;
    const uint64_t index = per_topic[m.topic]++;
    auto r = roles.find(topic);
    if (r == roles.end()) return OkStatus();
    const int64_t log = m.log_time_ns;
    const std::string origin = message_origin(bag, topic, index);
    auto v = decode(bag, topic, m.data, origin);
    if (!v.ok()) return v.status();
    const int64_t t = time_of(*v, m, topic);
    for (const auto& [role, i] : r->second) {
      switch (role) {
        case Role::kLeader:
          PMP_RETURN_IF_ERROR(
              joints(*v, map_.leader, &data.leader_names, data.leader, t, log, origin));
          break;
        case Role::kFollower:
          PMP_RETURN_IF_ERROR(
              joints(*v, map_.follower, &data.follower_names, data.follower, t, log, origin));
          break;
        case Role::kLeaderGripper:
          PMP_RETURN_IF_ERROR(
              joints(*v, *map_.leader_gripper, nullptr, data.leader_gripper, t, log, origin));
          break;
        case Role::kFollowerGripper:
          PMP_RETURN_IF_ERROR(
              joints(*v, *map_.follower_gripper, nullptr, data.follower_gripper, t, log, origin));
          break;
        case Role::kStream: {
          std::vector<double> row;
          for (const auto& field : map_.streams[i].fields) {
            auto n = rosmsg::numbers_at(*v, field, origin);
            if (!n.ok()) return n.status();
            row.insert(row.end(), n->begin(), n->end());
          }
          Samples& into = data.streams[i];
          if (!into.rows.empty() && into.rows.front().size() != row.size())
            return make_error(StatusCode::kInvalidArgument,
                              origin + ": the fields of stream '" + map_.streams[i].name +
                                  "' give " + std::to_string(row.size()) +
                                  " numbers, the topic's first message gave " +
                                  std::to_string(into.rows.front().size()));
          into.t_ns.push_back(t);
          into.rows.push_back(std::move(row));
          into.log_ns.push_back(log);
          break;
        }
        case Role::kEe: {
          const ros2::Value* pose = v->get("pose");
          if (!pose) pose = v->get("transform");
          if (!pose)
            return make_error(StatusCode::kInvalidArgument,
                              origin + ": no field 'pose' (not a geometry_msgs/PoseStamped?)");
          auto p = rosmsg::pose_of(*pose, origin);
          if (!p.ok()) return p.status();
          data.ee.push_back({t, *p});
          data.ee_log_ns.push_back(log);
          break;
        }
        case Role::kTf:
        case Role::kTfStatic: {
          const ros2::Value* list = v->get("transforms");
          if (!list)
            return make_error(StatusCode::kInvalidArgument,
                              origin + ": no field 'transforms' (not a tf2_msgs/TFMessage?)");
          for (size_t k = 0; k < list->items.size(); ++k) {
            const ros2::Value& ts = list->items[k];
            const std::string where = origin + " transforms[" + std::to_string(k) + "]";
            const ros2::Value* tr = ts.get("transform");
            const ros2::Value* child = ts.get("child_frame_id");
            if (!tr || !child)
              return make_error(StatusCode::kInvalidArgument,
                                where + ": not a geometry_msgs/TransformStamped");
            auto p = rosmsg::pose_of(*tr, where);
            if (!p.ok()) return p.status();
            const std::string parent = strip_slash(rosmsg::frame_id(ts));
            const std::string c = strip_slash(child->s);
            Edge& e = data.tf[c];
            if (e.parent.empty()) e.parent = parent;
            if (e.parent != parent) {
              data.warnings.push_back("TF frame '" + c + "' has two parents ('" + e.parent +
                                      "' and '" + parent + "'); the first is used");
              continue;
            }
            if (role == Role::kTfStatic) {
              e.is_static = true;
              e.fixed = *p;
            } else {
              int64_t ts_t = time_ == "header" ? rosmsg::stamp_ns(ts) : m.log_time_ns;
              if (ts_t <= 0) ts_t = m.log_time_ns;
              e.samples.push_back({ts_t, *p});
              e.sample_log_ns.push_back(log);
            }
          }
          break;
        }
        case Role::kLanguage: {
          const ros2::Value* d = v->get("data");
          if (!d || d->kind != ros2::Value::Kind::kString)
            return make_error(StatusCode::kInvalidArgument,
                              origin + ": no string field 'data' (not a std_msgs/String?)");
          data.language.push_back({t, d->s});
          data.language_log_ns.push_back(log);
          break;
        }
        case Role::kColor:
        case Role::kDepth: {
          CameraData& cd = data.cameras[i];
          auto& frames = role == Role::kColor ? cd.color : cd.depth;
          if (role == Role::kColor && cd.color.empty()) {
            cd.frame_id = strip_slash(rosmsg::frame_id(*v));
            cd.first_color_index = index;
          }
          // Colour content finds repeated frames; depth is matched to colour, not hashed.
          const ros2::Value* bytes = role == Role::kColor ? v->get("data") : nullptr;
          frames.push_back({t, log, m.ref, bytes ? fingerprint(bytes->bytes) : 0, index});
          break;
        }
        case Role::kInfo: {
          CameraData& cd = data.cameras[i];
          if (cd.info) break;  // the first is the calibration
          auto p = rosmsg::camera_info(*v, origin);
          if (!p.ok()) return p.status();
          cd.info = *p;
          break;
        }
      }
    }
    return OkStatus();
  });
  PMP_RETURN_IF_ERROR(st);
  // Every topic the map names must be in the bag.
  for (const auto& [topic, key] : role_key) {
    const bool present = std::any_of(bag.topics().begin(), bag.topics().end(),
                                     [&](const bag::Topic& t) { return t.name == topic; });
    if (present) continue;
    if (topic == map_.tf_topic && !data.tf.empty()) continue;  // static TF alone is enough
    if (topic == map_.tf_static_topic) continue;
    std::string list;
    for (const auto& t : bag.topics()) list += (list.empty() ? "" : ", ") + t.name;
    return make_error(StatusCode::kNotFound, bag.path().string() + ": topic " + topic + " (" +
                                                 map_.where(key) +
                                                 ") is not in the bag (it has: " + list + ")");
  }
  build_tracks(data.tf);
  data.topics = bag.topics();
  for (const auto& topic : data.header_fallback)
    data.warnings.push_back("topic " + topic + ": header stamps are 0; log time used");
  return data;
}

/// The pose of `frame` in `world` through the TF tree at time t (dynamic edges interpolated,
/// clamped at their ends). Errors name both frames.
Result<Pose> lookup(const std::map<std::string, Edge>& tf, const std::string& world,
                    const std::string& frame, int64_t t) {
  // Each frame's pose in the root of its tree, with the path to it.
  auto to_root = [&](const std::string& start, std::vector<std::string>& path) {
    Pose pose = identity_pose();
    std::string f = start;
    path = {f};
    for (int depth = 0; depth < 64; ++depth) {
      auto e = tf.find(f);
      if (e == tf.end()) break;
      const Pose step = e->second.is_static || e->second.track.t_ns.empty()
                            ? e->second.fixed
                            : align::interpolate_pose_at(e->second.track, t);
      pose = multiply(step, pose);
      f = e->second.parent;
      path.push_back(f);
    }
    return pose;
  };
  std::vector<std::string> pw, pf;
  const Pose root_world = to_root(world, pw);
  const Pose root_frame = to_root(frame, pf);
  if (pw.back() != pf.back()) {
    std::string known;
    for (const auto& [c, e] : tf) known += (known.empty() ? "" : ", ") + e.parent + "->" + c;
    return make_error(StatusCode::kInvalidArgument,
                      "TF has no chain from '" + world + "' to '" + frame + "' (" + world +
                          " leads to '" + pw.back() + "', " + frame + " to '" + pf.back() +
                          "'; edges: " + (known.empty() ? "none" : known) + ")");
  }
  return multiply(inverse_rigid(root_world), root_frame);
}

Result<std::shared_ptr<const Collected>> Rosbag2SourceImpl::collected_for(const fs::path& path) {
  using Entry = std::shared_future<Result<std::shared_ptr<const Collected>>>;
  std::promise<Result<std::shared_ptr<const Collected>>> promise;
  Entry entry;
  bool mine = false;
  {
    std::lock_guard lock(cache_mutex_);
    auto it = cache_.find(path.string());
    if (it == cache_.end()) {
      entry = promise.get_future().share();
      cache_.emplace(path.string(), entry);
      mine = true;
    } else {
      entry = it->second;
    }
  }
  if (mine) {  // this thread scans; others wanting the same bag wait for it
    auto bag = bag::Bag::open(path);
    if (!bag.ok()) {
      promise.set_value(bag.status());
    } else {
      auto all = collect(**bag);
      if (!all.ok())
        promise.set_value(all.status());
      else
        promise.set_value(
            std::shared_ptr<const Collected>(std::make_shared<Collected>(std::move(*all))));
    }
  }
  return entry.get();
}

void Rosbag2SourceImpl::release(const fs::path& path) {
  std::lock_guard lock(cache_mutex_);
  if (--remaining_[path.string()] <= 0) cache_.erase(path.string());
}

Status Rosbag2SourceImpl::episode_data(const SourceEpisode& e, std::unique_ptr<bag::Bag>& bag,
                                       Collected& data) {
  const Cut& cut = cuts_.at(e.key);
  const Stopwatch scanning;
  auto opened = bag::Bag::open(cut.bag);
  if (!opened.ok()) return opened.status();
  if (cut.whole()) {
    auto collected = collect(**opened);
    if (!collected.ok()) return collected.status();
    data = std::move(*collected);
  } else {
    // A bag cut into episodes is scanned once; each episode takes its slice.
    auto all = collected_for(cut.bag);
    if (!all.ok()) return all.status();
    data = slice(**all, cut);
  }
  data.scan_s = scanning.seconds();
  bag = std::move(*opened);
  return OkStatus();
}

Result<EpisodeReport> Rosbag2SourceImpl::convert(const SourceEpisode& episode,
                                                 formats::EpisodeWriter& out) {
  const Cut cut = cuts_.at(episode.key);
  if (auto e = list_errors_.find(episode.key); e != list_errors_.end()) return e->second;
  std::shared_ptr<bag::Bag> bag;
  Collected data;
  {
    std::unique_lock lock(probe_mutex_);
    if (probe_ && probe_key_ == episode.key) {
      bag = std::move(probe_bag_);
      data = std::move(*probe_);
      probe_.reset();
    }
  }
  if (!bag) {
    std::unique_ptr<bag::Bag> opened;
    Status st = episode_data(episode, opened, data);
    if (!cut.whole()) release(cut.bag);
    PMP_RETURN_IF_ERROR(st);
    bag = std::move(opened);
  } else if (!cut.whole()) {
    release(cut.bag);
  }
  const std::string origin = episode.key == bag_name(cut.bag)
                                 ? cut.bag.string()
                                 : cut.bag.string() + " (episode " + episode.key + ")";
  EpisodeReport report;
  report.warnings = data.warnings;

  aligned::Episode ep;
  ep.origin = origin;
  auto signal = [&](Samples& s, const std::string& stream, const std::string& topic,
                    const std::string& latency_name, double map_latency, size_t columns) -> Status {
    if (s.t_ns.empty())
      return make_error(StatusCode::kInvalidArgument,
                        origin + ": topic " + topic + " has no messages in the episode");
    const size_t repeated = sort_unique(s.t_ns, s.rows);
    if (repeated > 0)
      report.warnings.push_back("topic " + topic + ": " + std::to_string(repeated) +
                                " messages with a repeated time left out");
    const int64_t shift =
        static_cast<int64_t>(std::llround(latency(latency_name, map_latency) * 1e9));
    aligned::Signal sig{stream, cut.bag.string() + ": topic " + topic, {}};
    sig.signal.channels = columns;
    for (size_t k = 0; k < s.t_ns.size(); ++k) {
      sig.signal.t_ns.push_back(s.t_ns[k] - shift);
      if (s.rows[k].size() != columns)
        return make_error(StatusCode::kInvalidArgument, origin + ": topic " + topic + " gives " +
                                                            std::to_string(s.rows[k].size()) +
                                                            " numbers per message, the "
                                                            "first episode's " +
                                                            std::to_string(columns));
      sig.signal.values.insert(sig.signal.values.end(), s.rows[k].begin(), s.rows[k].end());
    }
    ep.signals.push_back(std::move(sig));
    return OkStatus();
  };
  for (const auto& [names, jt, first, key] :
       {std::tuple{&data.leader_names, &map_.leader, &layout_.leader, "leader.joints"},
        std::tuple{&data.follower_names, &map_.follower, &layout_.follower, "follower.joints"}})
    if (!names->empty() && jt->joints.empty() && *names != *first)
      return make_error(StatusCode::kInvalidArgument,
                        origin + ": topic " + jt->topic +
                            ": joint names differ from the first episode's (list them in " +
                            map_.where(key) + ")");
  PMP_RETURN_IF_ERROR(signal(data.leader, "actions", map_.leader.topic, "leader",
                             map_.leader.latency_s, layout_.leader.size()));
  if (map_.leader_gripper)
    PMP_RETURN_IF_ERROR(signal(data.leader_gripper, "actions", map_.leader_gripper->topic,
                               "leader_gripper", map_.leader_gripper->latency_s,
                               map_.leader_gripper->joints.size()));
  PMP_RETURN_IF_ERROR(signal(data.follower, "state", map_.follower.topic, "follower",
                             map_.follower.latency_s, layout_.follower.size()));
  if (map_.follower_gripper)
    PMP_RETURN_IF_ERROR(signal(data.follower_gripper, "state", map_.follower_gripper->topic,
                               "follower_gripper", map_.follower_gripper->latency_s,
                               map_.follower_gripper->joints.size()));
  for (size_t k = 0; k < map_.streams.size(); ++k) {
    const auto& x = map_.streams[k];
    PMP_RETURN_IF_ERROR(
        signal(data.streams[k], x.name, x.topic, x.name, x.latency_s, layout_.stream_widths[k]));
  }

  auto ee = std::make_shared<align::PoseTrack>();
  if (!data.ee.empty()) {
    std::vector<int64_t> t;
    std::vector<Pose> p;
    const int64_t shift =
        static_cast<int64_t>(std::llround(latency("ee_pose", map_.ee_pose_latency_s) * 1e9));
    for (auto& [time, pose] : data.ee) t.push_back(time - shift), p.push_back(pose);
    sort_unique(t, p);
    ee->t_ns = std::move(t);
    ee->poses = std::move(p);
  }
  auto tf = std::make_shared<const std::map<std::string, Edge>>(std::move(data.tf));
  auto topics = std::make_shared<const std::vector<bag::Topic>>(std::move(data.topics));

  nlohmann::json depth_facts = nlohmann::json::object();
  for (size_t c = 0; c < map_.cameras.size(); ++c) {
    const auto& cm = map_.cameras[c];
    CameraData& cd = data.cameras[c];
    if (cd.color.empty())
      return make_error(StatusCode::kInvalidArgument, origin + ": topic " + cm.color +
                                                          " (camera '" + cm.name +
                                                          "') has no messages in the episode");
    std::stable_sort(cd.color.begin(), cd.color.end(),
                     [](const FrameRef& a, const FrameRef& b) { return a.t_ns < b.t_ns; });
    std::stable_sort(cd.depth.begin(), cd.depth.end(),
                     [](const FrameRef& a, const FrameRef& b) { return a.t_ns < b.t_ns; });
    const int w = layout_.sizes[c].width, h = layout_.sizes[c].height;
    const std::string cam_origin = cut.bag.string() + ": topic " + cm.color;

    // Intrinsics: CameraInfo, then the camera file's fields over it.
    CameraParams params;
    if (cd.info) params = *cd.info;
    if (auto f = camera_file_.find(cm.name); f != camera_file_.end()) {
      const CameraParams& o = f->second;
      if (o.fx_fy_cx_cy || o.fovy_deg) {
        params.fx_fy_cx_cy = o.fx_fy_cx_cy;
        params.fovy_deg = o.fovy_deg;
        params.width = o.width;
        params.height = o.height;
        params.distortion_model = o.distortion_model;
        params.distortion = o.distortion;
      }
      if (o.camera_to_world) params.camera_to_world = o.camera_to_world, params.hand_eye.reset();
      if (o.hand_eye) params.hand_eye = o.hand_eye, params.camera_to_world.reset();
    }
    if (!params.fx_fy_cx_cy && !params.fovy_deg)
      return make_error(StatusCode::kInvalidArgument,
                        origin + ": camera '" + cm.name + "' has no intrinsics: map " +
                            map_.where("cameras." + cm.name + ".info") +
                            " to a CameraInfo topic, or give K in --cameras");
    aligned::Camera cam;
    cam.name = cm.name;
    cam.width = w;
    cam.height = h;
    cam.depth = !cm.depth.empty();
    cam.origin = cam_origin;
    auto k = intrinsics_for(params, cm.name, w, h);
    if (!k.ok()) return k.status();
    cam.intrinsics = **k;
    auto undistort = std::make_shared<aligned::Undistortion>();
    CameraParams scaled = params;
    scaled.fx_fy_cx_cy = std::array<double, 4>{cam.intrinsics.fx, cam.intrinsics.fy,
                                               cam.intrinsics.cx, cam.intrinsics.cy};
    if (undistort->init(scaled, w, h)) {
      cam.intrinsics.distortion_model = "none";
      cam.intrinsics.distortion.clear();
      cam.undistorted = true;
    }
    const int64_t shift = static_cast<int64_t>(std::llround(latency(cm.name, cm.latency_s) * 1e9));
    for (const auto& f : cd.color) {
      cam.t_ns.push_back(f.t_ns - shift);
      cam.content.push_back(f.hash);
    }
    // Depth: the depth frame nearest each colour frame (registered depth shares its stamp).
    std::vector<size_t> depth_of;
    if (cam.depth) {
      if (cd.depth.empty())
        return make_error(StatusCode::kInvalidArgument,
                          origin + ": topic " + cm.depth + " (camera '" + cm.name +
                              "' depth) has no messages in the episode");
      std::vector<int64_t> dt, ct;
      for (const auto& f : cd.depth) dt.push_back(f.t_ns);
      for (const auto& f : cd.color) ct.push_back(f.t_ns);
      // match_frames needs strictly increasing frame times: keep the first of equal ones.
      std::vector<size_t> keep;
      std::vector<int64_t> dt_unique;
      for (size_t i = 0; i < dt.size(); ++i)
        if (dt_unique.empty() || dt[i] != dt_unique.back())
          keep.push_back(i), dt_unique.push_back(dt[i]);
      auto choices = align::match_frames(dt_unique, ct, align::FrameMatch::kNearest);
      double max_ms = 0, sum_ms = 0;
      for (size_t i = 0; i < choices.size(); ++i) {
        const double ms = static_cast<double>(choices[i].error_ns) * 1e-6;
        max_ms = std::max(max_ms, ms);
        sum_ms += ms;
        if (choices[i].error_ns > align_.tolerance_ns && !align_.keep_violations)
          return make_error(StatusCode::kInvalidArgument,
                            origin + ": camera '" + cm.name + "': topic " + cm.color +
                                " message #" + std::to_string(cd.color[i].index) +
                                ": the nearest depth frame on " + cm.depth + " is " +
                                std::to_string(ms) + " ms away (tolerance " +
                                std::to_string(static_cast<double>(align_.tolerance_ns) * 1e-6) +
                                " ms; --keep-violations keeps the episode)");
        depth_of.push_back(keep[choices[i].frame]);
      }
      depth_facts[cm.name] = {{"depth_mean_ms", sum_ms / static_cast<double>(choices.size())},
                              {"depth_max_ms", max_ms},
                              {"depth_frames", cd.depth.size()}};
    }
    // Extrinsics: --cameras camera_to_world or hand_eye (with ee_pose), else TF.
    const std::string frame = cm.frame.empty() ? cd.frame_id : strip_slash(cm.frame);
    if (params.camera_to_world) {
      const Pose fixed = *params.camera_to_world;
      cam.pose = [fixed](size_t, int64_t) -> Result<Pose> { return fixed; };
    } else if (params.hand_eye) {
      if (ee->t_ns.empty())
        return make_error(StatusCode::kInvalidArgument,
                          origin + ": camera '" + cm.name + "' has a hand_eye in --cameras but " +
                              "no end-effector poses: map " + map_.where("ee_pose.topic"));
      ep.bounds.push_back({cut.bag.string() + ": topic " + map_.ee_pose_topic, ee->t_ns});
      const Pose hand_eye = *params.hand_eye;
      cam.pose = [ee, hand_eye](size_t, int64_t t) -> Result<Pose> {
        return multiply(align::interpolate_pose_at(*ee, t), hand_eye);
      };
    } else {
      if (map_.world_frame.empty())
        return make_error(StatusCode::kInvalidArgument,
                          origin + ": camera '" + cm.name + "' has no pose: set " +
                              map_.where("world_frame") +
                              " to look it up in TF, or give camera_to_world / hand_eye in "
                              "--cameras");
      if (frame.empty())
        return make_error(StatusCode::kInvalidArgument,
                          origin + ": camera '" + cm.name + "': the images have no frame_id; set " +
                              map_.where("cameras." + cm.name + ".frame"));
      auto probe = lookup(*tf, map_.world_frame, frame, cam.t_ns.front());
      if (!probe.ok())
        return make_error(StatusCode::kInvalidArgument,
                          origin + ": camera '" + cm.name + "': " + probe.status().message);
      // Moving edges on the chain bound the window: no pose is extrapolated past its samples.
      for (std::string f = frame; tf->count(f);) {
        const Edge& e = tf->at(f);
        if (!e.is_static && !e.track.t_ns.empty())
          ep.bounds.push_back({cut.bag.string() + ": TF " + e.parent + "->" + f, e.track.t_ns});
        f = e.parent;
        if (f == map_.world_frame) break;
      }
      const std::string world = map_.world_frame;
      cam.pose = [tf, world, frame](size_t, int64_t t) { return lookup(*tf, world, frame, t); };
    }
    // Decoding at write time, from the bag (one episode per thread, so the bag is not shared).
    std::vector<FrameRef> color = cd.color, depth = cd.depth;
    const std::string color_topic = cm.color, depth_topic = cm.depth;
    const double scale = cm.depth_scale;
    cam.load = [this, bag, topics, color, depth, depth_of, color_topic, depth_topic, scale,
                undistort, w, h](size_t i, cv::Mat& rgb, cv::Mat& d) -> Status {
      const std::string where = message_origin(*bag, color_topic, color[i].index);
      auto bytes = bag->read(color[i].ref);
      if (!bytes.ok()) return bytes.status();
      auto v = decode(*topics, bag->path(), color_topic, *bytes, where);
      if (!v.ok()) return v.status();
      auto image = rosmsg::colour_image(*v, where);
      if (!image.ok()) return image.status();
      if (image->cols != w || image->rows != h)
        return make_error(StatusCode::kInvalidArgument,
                          where + ": image is " + std::to_string(image->cols) + "x" +
                              std::to_string(image->rows) + ", the camera's first was " +
                              std::to_string(w) + "x" + std::to_string(h));
      rgb = *image;
      undistort->colour(rgb);
      if (depth_of.empty()) return OkStatus();
      const FrameRef& df = depth[depth_of[i]];
      const std::string dwhere = message_origin(*bag, depth_topic, df.index);
      auto dbytes = bag->read(df.ref);
      if (!dbytes.ok()) return dbytes.status();
      auto dv = decode(*topics, bag->path(), depth_topic, *dbytes, dwhere);
      if (!dv.ok()) return dv.status();
      auto dimage = rosmsg::depth_image(*dv, scale, dwhere);
      if (!dimage.ok()) return dimage.status();
      if (dimage->cols != w || dimage->rows != h)
        return make_error(StatusCode::kInvalidArgument,
                          dwhere + ": depth is " + std::to_string(dimage->cols) + "x" +
                              std::to_string(dimage->rows) + ", colour " + std::to_string(w) + "x" +
                              std::to_string(h) +
                              " (record depth registered to colour, e.g. aligned_depth_to_color)");
      d = *dimage;
      undistort->depth(d);
      return OkStatus();
    };
    ep.cameras.push_back(std::move(cam));
  }

  auto result = aligned::align_episode(ep, align_, out);
  if (!result.ok()) return result.status();
  const auto& steps = result->steps;
  report.frames = static_cast<int64_t>(steps.size());
  for (const auto& w : result->warnings) report.warnings.push_back(w);
  nlohmann::json alignment = result->alignment;
  for (auto& [cam, facts] : depth_facts.items()) alignment[cam].update(facts);

  // Language: a fixed instruction, or each String message from its step to the next one's.
  std::vector<formats::LanguageSegment> segments;
  if (!map_.language_text.empty()) {
    segments.push_back({0, static_cast<int64_t>(steps.size()), map_.language_text, map_.task, {}});
  } else if (!data.language.empty()) {
    std::stable_sort(data.language.begin(), data.language.end(),
                     [](const auto& a, const auto& b) { return a.first < b.first; });
    for (size_t i = 0; i < data.language.size(); ++i) {
      int64_t start = static_cast<int64_t>(
          std::lower_bound(steps.begin(), steps.end(), data.language[i].first) - steps.begin());
      // The instruction in effect when the episode starts holds from step 0.
      if (segments.empty()) start = 0;
      if (!segments.empty() && segments.back().start >= start) segments.pop_back();  // superseded
      if (start >= static_cast<int64_t>(steps.size())) break;
      if (!segments.empty()) segments.back().end = start;
      segments.push_back(
          {start, static_cast<int64_t>(steps.size()), data.language[i].second, map_.task, {}});
    }
    std::erase_if(segments, [](const auto& s) { return s.text.empty() || s.end <= s.start; });
  }
  if (!segments.empty()) out.set_language(segments);

  std::vector<std::string> files;
  for (const auto& f : bag->files()) files.push_back(f.string());
  nlohmann::json metadata = {{"source", "rosbag2"},
                             {"origin", cut.bag.string()},
                             {"storage", bag->storage()},
                             {"files", files},
                             {"robot", map_.robot},
                             {"time", time_},
                             {"leader_joints", layout_.leader},
                             {"follower_joints", layout_.follower},
                             {"start_ns", steps.front()},
                             {"end_ns", steps.back()},
                             {"alignment", alignment}};
  if (cut.start != INT64_MIN) metadata["cut_log_time_ns"] = {cut.start, cut.end};
  out.set_metadata(metadata);
  report.details = {
      {"alignment", alignment},
      {"steps", steps.size()},
      {"time", time_},
      {"storage", bag->storage()},
      {"seconds",
       {{"scan", data.scan_s}, {"decode", result->decode_s}, {"write", result->write_s}}}};
  totals_.add(ep, *result);
  return report;
}

}  // namespace

Result<std::unique_ptr<Rosbag2Source>> make_rosbag2_source(const Rosbag2Options& options) {
  if (options.input.empty())
    return make_error(StatusCode::kInvalidArgument, "ingest rosbag2: no bag");
  if (options.map_file.empty())
    return make_error(StatusCode::kInvalidArgument,
                      "ingest rosbag2: --map MAP.yaml is required (see ingest/ROSBAG2.md; "
                      "`pmp ingest rosbag2 BAG --list` shows the topics)");
  if (options.rgb_codec != formats::Codec::kPng && options.rgb_codec != formats::Codec::kZstd &&
      options.rgb_codec != formats::Codec::kLz4 && options.rgb_codec != formats::Codec::kJpeg)
    return make_error(StatusCode::kInvalidArgument, "--rgb-codec: must be png, zstd, lz4 or jpeg");
  auto map = rosbag2::read_map(options.map_file);
  if (!map.ok()) return map.status();
  auto source = std::make_unique<Rosbag2SourceImpl>(options, std::move(*map));
  PMP_RETURN_IF_ERROR(source->init());
  return std::unique_ptr<Rosbag2Source>(std::move(source));
}

namespace {

/// What a topic's first message tells a user writing a map (BagTopicInfo::note, kind, ...).
void describe_first_message(const ros2::Value& v, BagTopicInfo& info) {
  info.frame_id = strip_slash(rosmsg::frame_id(v));
  auto size = [&] {
    return std::to_string(static_cast<int>(v.get("width")->number())) + "x" +
           std::to_string(static_cast<int>(v.get("height")->number()));
  };
  if (v.get("encoding") && v.get("width") && v.get("height")) {
    const std::string enc = v.get("encoding")->s;
    info.kind = enc == "16UC1" || enc == "32FC1" || enc == "mono16" ? "depth" : "color";
    info.note = size() + " " + enc + ", frame_id '" + info.frame_id + "'";
  } else if (rosmsg::is_compressed(v)) {
    const std::string format = v.get("format")->s;
    info.kind = format.find("compressedDepth") != std::string::npos ||
                        format.rfind("16UC1", 0) == 0 || format.rfind("32FC1", 0) == 0
                    ? "depth"
                    : "color";
    info.note = "format '" + format + "', frame_id '" + info.frame_id + "'";
  } else if (v.get("k") && v.get("distortion_model") && v.get("width") && v.get("height")) {
    info.kind = "camera_info";
    info.note = "camera info " + size() + " " + v.get("distortion_model")->s;
  } else if (v.get("name") && v.get("position")) {
    info.kind = "joints";
    info.joints = rosmsg::joint_names(v);
    std::string names;
    for (const auto& n : info.joints) names += (names.empty() ? "" : ", ") + n;
    info.note = "joints: " + names;
  } else if (const ros2::Value* list = v.get("transforms")) {
    info.kind = "tf";
    std::string edges;
    for (const auto& ts : list->items)
      if (const auto* c = ts.get("child_frame_id")) {
        info.edges.push_back({strip_slash(rosmsg::frame_id(ts)), strip_slash(c->s)});
        edges += (edges.empty() ? "" : ", ") + rosmsg::frame_id(ts) + "->" + c->s;
      }
    info.note = "transforms: " + edges;
  } else if (v.get("pose") || (v.get("transform") && v.get("child_frame_id"))) {
    info.kind = "pose";
  } else if (v.get("data") && v.get("data")->kind == ros2::Value::Kind::kString &&
             v.items.size() == 1) {
    info.kind = "text";
  }
}

/// The first component of a topic's name: /wrist/color/image_raw -> wrist.
std::string topic_namespace(const std::string& topic) {
  const size_t a = topic.find_first_not_of('/');
  if (a == std::string::npos) return "";
  const size_t b = topic.find('/', a);
  return b == std::string::npos ? "" : topic.substr(a, b - a);
}

bool contains(const std::string& s, const char* part) { return s.find(part) != std::string::npos; }

}  // namespace

std::string draft_map(const BagListing& listing) {
  std::string out = "# Draft map of " + listing.path +
                    " (pmp ingest rosbag2 --draft-map): check every topic, then\n"
                    "#   pmp ingest rosbag2 BAG OUT --map THIS.yaml\n"
                    "time: header\nrate_hz: 30\n";
  // TF: the root of the tree (a parent that is never a child) is the robot base.
  std::set<std::string> parents, children;
  for (const auto& t : listing.topics)
    for (const auto& [p, c] : t.edges) parents.insert(p), children.insert(c);
  for (const auto& p : parents)
    if (!children.count(p)) {
      out += "world_frame: " + p + "    # the root of the TF tree\n";
      break;
    }
  // Joints: leader/follower by name; with one JointState topic only, it is the follower.
  std::vector<const BagTopicInfo*> joints;
  for (const auto& t : listing.topics)
    if (t.kind == "joints") joints.push_back(&t);
  // The arm's topic: named after the role, and a joint_states topic over a gripper's.
  auto pick = [&](const char* a, const char* b) -> const BagTopicInfo* {
    const BagTopicInfo* best = nullptr;
    int best_score = 0;
    for (const auto* t : joints) {
      const int score = (contains(t->name, a) || contains(t->name, b) ? 4 : 0) +
                        (contains(t->name, "joint") ? 2 : 0) - (contains(t->name, "grip") ? 1 : 0);
      if (score >= 4 && score > best_score) best = t, best_score = score;
    }
    return best;
  };
  const BagTopicInfo* leader = pick("leader", "master");
  const BagTopicInfo* follower = pick("follower", "puppet");
  if (!follower && joints.size() == 1) follower = joints[0];
  if (!follower)
    for (const auto* t : joints)
      if (t != leader) follower = t;
  auto joint_block = [&](const char* key, const BagTopicInfo* t) {
    if (!t) {
      out += std::string(key) + ": {topic: TODO}    # a sensor_msgs/JointState topic\n";
      return;
    }
    out += std::string(key) + ":\n  topic: " + t->name + "\n  joints: [";
    for (size_t i = 0; i < t->joints.size(); ++i) out += (i ? ", " : "") + t->joints[i];
    out += "]\n";
  };
  joint_block("leader", leader);
  joint_block("follower", follower);
  for (const auto& t : listing.topics)
    if (t.kind == "text") {
      out += "language: {topic: " + t.name + "}\n";
      break;
    }
  // Cameras: colour, depth and camera-info topics grouped by their first namespace.
  std::map<std::string, std::map<std::string, std::string>> cams;
  for (const auto& t : listing.topics) {
    if (t.kind != "color" && t.kind != "depth" && t.kind != "camera_info") continue;
    std::string key = t.kind == "camera_info" ? "info" : t.kind;
    auto& cam = cams[topic_namespace(t.name).empty() ? "camera" : topic_namespace(t.name)];
    // Prefer the colour camera's info, and raw over compressed when both are there.
    if (cam.count(key) && (key != "info" || !contains(t.name, "color"))) continue;
    cam[key] = t.name;
  }
  if (!cams.empty()) out += "cameras:\n";
  for (const auto& [name, topics] : cams) {
    std::string clean;
    for (char c : name) clean += std::isalnum(static_cast<unsigned char>(c)) || c == '-' ? c : '_';
    out += "  " + clean + ":\n";
    for (const char* k : {"color", "depth", "info"})
      if (topics.count(k)) out += std::string("    ") + k + ": " + topics.at(k) + "\n";
    if (!topics.count("color")) out += "    color: TODO\n";
  }
  return out;
}

Result<std::vector<BagListing>> list_bags(const fs::path& input) {
  auto bags = find_bags(input);
  if (!bags.ok()) return bags.status();
  std::vector<BagListing> out;
  for (const auto& path : *bags) {
    const Stopwatch scanning;
    BagListing listing;
    listing.path = path.string();
    auto bag = bag::Bag::open(path);
    if (!bag.ok()) {
      listing.error = bag.status().message;
      out.push_back(std::move(listing));
      continue;
    }
    std::vector<BagTopicInfo> topics;
    std::vector<bool> noted;
    Status st = (*bag)->scan([&](const bag::Message& m) -> Status {
      const auto& t = (*bag)->topics()[m.topic];
      if (topics.size() <= m.topic) topics.resize(m.topic + 1), noted.resize(m.topic + 1);
      BagTopicInfo& info = topics[m.topic];
      if (info.messages == 0) {
        info.name = t.name;
        info.type = t.type;
        info.first_ns = m.log_time_ns;
        info.decodable = t.schema != nullptr;
        if (!t.schema) info.note = t.schema_error;
      }
      info.first_ns = std::min(info.first_ns, m.log_time_ns);
      info.last_ns = std::max(info.last_ns, m.log_time_ns);
      ++info.messages;
      info.bytes += static_cast<int64_t>(m.data.size());
      ++listing.messages;
      // The first message of a mapped-kind topic says what a map needs to know.
      if (!noted[m.topic] && t.schema) {
        noted[m.topic] = true;
        auto v = ros2::decode_cdr(*t.schema, m.data, t.name);
        if (!v.ok()) {
          info.note = v.status().message;
        }
        if (v.ok()) describe_first_message(*v, info);
      }
      return OkStatus();
    });
    if (!st.ok()) listing.error = st.message;
    // Topics without messages still exist in the bag.
    for (size_t i = 0; i < (*bag)->topics().size(); ++i) {
      if (i >= topics.size()) topics.resize(i + 1);
      if (topics[i].name.empty()) {
        topics[i].name = (*bag)->topics()[i].name;
        topics[i].type = (*bag)->topics()[i].type;
        topics[i].decodable = (*bag)->topics()[i].schema != nullptr;
      }
    }
    for (auto& t : topics)
      if (t.messages > 1 && t.last_ns > t.first_ns)
        t.rate_hz =
            static_cast<double>(t.messages - 1) * 1e9 / static_cast<double>(t.last_ns - t.first_ns);
    std::sort(topics.begin(), topics.end(),
              [](const BagTopicInfo& a, const BagTopicInfo& b) { return a.name < b.name; });
    listing.topics = std::move(topics);
    listing.storage = (*bag)->storage();
    for (const auto& f : (*bag)->files()) listing.files.push_back(f.string());
    listing.bytes = static_cast<int64_t>((*bag)->size_bytes());
    listing.seconds = scanning.seconds();
    out.push_back(std::move(listing));
  }
  return out;
}

}  // namespace pmp::ingest
