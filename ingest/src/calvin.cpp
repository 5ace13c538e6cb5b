// The CALVIN source (pmp/ingest/calvin.hpp).
#include "pmp/ingest/calvin.hpp"

#include <algorithm>
#include <cmath>
#include <map>
#include <set>
#include <unordered_map>

#include "pickle_reader.hpp"
#include "pmp/core/text.hpp"
#include "pmp/formats/npy.hpp"
#include "zip_reader.hpp"

namespace pmp::ingest {

namespace fs = std::filesystem;
using formats::DType;
using formats::StreamSpec;

namespace {

// --- Frame files -------------------------------------------------------------------------------

/// How frame ids map to file names: "episode_" + id zero-padded to `width` + ".npz".
struct FramePattern {
  int width = 7;

  std::string digits(int64_t id) const {
    std::string s = std::to_string(id);
    if (static_cast<int>(s.size()) < width) s.insert(0, static_cast<size_t>(width) - s.size(), '0');
    return s;
  }
  std::string name(int64_t id) const { return "episode_" + digits(id) + ".npz"; }
};

/// Finds the zero padding of the frame names from (up to 1000 of) the files present.
Result<FramePattern> detect_pattern(const fs::path& dir) {
  std::set<size_t> widths;
  bool padded = false;
  size_t seen = 0;
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end && seen < 1000; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    constexpr std::string_view prefix = "episode_", suffix = ".npz";
    if (name.size() <= prefix.size() + suffix.size() || !name.starts_with(prefix) ||
        !name.ends_with(suffix))
      continue;
    const std::string_view digits =
        std::string_view(name).substr(prefix.size(), name.size() - prefix.size() - suffix.size());
    if (!std::all_of(digits.begin(), digits.end(), [](char c) { return c >= '0' && c <= '9'; }))
      continue;
    widths.insert(digits.size());
    padded = padded || (digits.size() > 1 && digits[0] == '0');
    ++seen;
  }
  if (ec) return make_error(StatusCode::kIoError, dir.string() + ": cannot list: " + ec.message());
  if (widths.empty())
    return make_error(StatusCode::kNotFound,
                      dir.string() +
                          ": no episode_<frame id>.npz files (is this a CALVIN split "
                          "folder such as training/ or validation/?)");
  if (padded && widths.size() > 1)
    return make_error(StatusCode::kInvalidArgument,
                      dir.string() + ": frame files are zero-padded to different widths");
  // Unpadded names have varying lengths; a single length is treated as padding to it.
  return FramePattern{padded || widths.size() == 1 ? static_cast<int>(*widths.begin()) : 0};
}

Result<formats::NpyView> read_small_npy(const fs::path& path, std::vector<uint8_t>& bytes) {
  PMP_RETURN_IF_ERROR(read_file_bytes(path, bytes, uint64_t{1} << 31));
  return formats::parse_npy(bytes, path.string());
}

/// ep_start_end_ids.npy: (N, 2) integer rows of first and last (inclusive) frame ids.
Result<std::vector<std::pair<int64_t, int64_t>>> read_episode_ranges(const fs::path& path) {
  std::vector<uint8_t> bytes;
  auto view = read_small_npy(path, bytes);
  if (!view.ok()) return view.status();
  if ((view->kind != 'i' && view->kind != 'u') || view->shape.size() != 2 || view->shape[1] != 2)
    return make_error(
        StatusCode::kInvalidArgument,
        path.string() + ": expected an (N, 2) integer array, found " + view->describe());
  std::vector<int64_t> ids(static_cast<size_t>(view->elements));
  PMP_RETURN_IF_ERROR(
      formats::npy_convert(*view, DType::kInt64, ids.data(), ids.size() * 8, path.string()));
  std::vector<std::pair<int64_t, int64_t>> ranges;
  for (size_t r = 0; r < ids.size() / 2; ++r) {
    const int64_t first = ids[2 * r], last = ids[2 * r + 1];
    if (first < 0 || last < first)
      return make_error(StatusCode::kInvalidArgument,
                        path.string() + ": row " + std::to_string(r) + " is (" +
                            std::to_string(first) + ", " + std::to_string(last) +
                            "): expected 0 <= start <= end (the end is inclusive)");
    ranges.emplace_back(first, last);
  }
  return ranges;
}

// --- Language annotations ----------------------------------------------------------------------

struct Annotation {
  int64_t first = 0, last = 0;  ///< global frame ids, both inclusive (as CALVIN stores them)
  std::string text, task;
  std::vector<float> embedding;
};

Result<std::vector<Annotation>> read_annotations(const fs::path& path) {
  const std::string where = path.string();
  auto bad = [&](const std::string& what) {
    return make_error(StatusCode::kInvalidArgument, where + ": " + what);
  };
  std::vector<uint8_t> bytes;
  PMP_RETURN_IF_ERROR(read_file_bytes(path, bytes, uint64_t{1} << 31));
  // np.save of a dict: an .npy header '|O' shape () and a pickled 0-d object array. A plain
  // pickle of the dict is accepted too.
  std::span<const uint8_t> pickled = bytes;
  if (!bytes.empty() && bytes[0] != 0x80) {
    auto view = formats::parse_npy(bytes, where);
    if (!view.ok()) return view.status();
    if (view->kind != 'O') return bad("expected a pickled object array, found " + view->describe());
    pickled = view->data;
  }
  auto doc = pickle::parse(pickled, where);
  if (!doc.ok()) return doc.status();
  const pickle::Object* root = doc->root;
  if (root->kind == pickle::Kind::kArray && root->descr == "|O" && root->items.size() == 1)
    root = root->items[0];
  if (root->kind != pickle::Kind::kDict) return bad("expected a dict, found " + root->describe());

  auto field = [&](const char* a, const char* b) -> Result<const pickle::Object*> {
    const pickle::Object* outer = root->get(a);
    const pickle::Object* inner = outer ? outer->get(b) : nullptr;
    if (!inner) return bad(std::string("no '") + a + "." + b + "'");
    return inner;
  };
  auto strings = [&](const char* a, const char* b) -> Result<std::vector<std::string>> {
    auto f = field(a, b);
    if (!f.ok()) return f.status();
    const pickle::Object* list = *f;
    if (list->kind != pickle::Kind::kList && list->kind != pickle::Kind::kTuple &&
        !(list->kind == pickle::Kind::kArray && list->descr == "|O"))
      return bad(std::string("'") + a + "." + b + "' is a " + list->describe() + ", not a list");
    std::vector<std::string> out;
    for (const auto* s : list->items) {
      if (s->kind != pickle::Kind::kStr)
        return bad(std::string("'") + a + "." + b + "' holds a " + s->describe());
      out.push_back(s->text);
    }
    return out;
  };
  auto ann = strings("language", "ann");
  if (!ann.ok()) return ann.status();
  auto task = strings("language", "task");
  if (!task.ok()) return task.status();
  auto indx = field("info", "indx");
  if (!indx.ok()) return indx.status();
  const size_t n = ann->size();
  if (task->size() != n || (*indx)->items.size() != n ||
      ((*indx)->kind != pickle::Kind::kList && (*indx)->kind != pickle::Kind::kTuple))
    return bad("'language.ann' (" + std::to_string(n) + "), 'language.task' (" +
               std::to_string(task->size()) + ") and 'info.indx' (" +
               std::to_string((*indx)->items.size()) + ") must be lists of the same length");

  std::vector<Annotation> out(n);
  for (size_t i = 0; i < n; ++i) {
    const pickle::Object* pair = (*indx)->items[i];
    const bool ok = (pair->kind == pickle::Kind::kTuple || pair->kind == pickle::Kind::kList) &&
                    pair->items.size() == 2 && pair->items[0]->kind == pickle::Kind::kInt &&
                    pair->items[1]->kind == pickle::Kind::kInt;
    if (!ok) return bad("'info.indx' entry " + std::to_string(i) + " is not a (start, end) pair");
    out[i].first = pair->items[0]->integer;
    out[i].last = pair->items[1]->integer;
    if (out[i].first < 0 || out[i].last < out[i].first)
      return bad("'info.indx' entry " + std::to_string(i) + " is (" + std::to_string(out[i].first) +
                 ", " + std::to_string(out[i].last) + "): expected 0 <= start <= end (inclusive)");
    out[i].text = (*ann)[i];
    out[i].task = (*task)[i];
  }

  // Embeddings: optional; an (N, ..., D) float array or a list of N float arrays.
  const pickle::Object* lang = root->get("language");
  const pickle::Object* emb = lang->get("emb");
  if (!emb) return out;
  auto to_floats = [&](const pickle::Object* a, size_t expect_rows,
                       std::vector<float>& dst) -> Status {
    if (a->kind != pickle::Kind::kArray || a->descr == "|O")
      return bad("'language.emb' is a " + a->describe() + ", not a float array");
    auto view =
        formats::make_npy_view(a->descr, a->shape, a->fortran_order,
                               {reinterpret_cast<const uint8_t*>(a->data.data()), a->data.size()},
                               where + ": 'language.emb'");
    if (!view.ok()) return view.status();
    if (view->kind != 'f' ||
        (expect_rows && (view->shape.empty() || uint64_t(view->shape[0]) != expect_rows)))
      return bad("'language.emb' is a " + view->describe() + ", expected float (" +
                 std::to_string(n) + ", 1, D)");
    dst.resize(static_cast<size_t>(view->elements));
    return formats::npy_convert(*view, DType::kFloat32, dst.data(), dst.size() * 4,
                                where + ": 'language.emb'");
  };
  if (emb->kind == pickle::Kind::kArray && emb->descr != "|O") {
    std::vector<float> all;
    PMP_RETURN_IF_ERROR(to_floats(emb, n, all));
    const size_t d = n ? all.size() / n : 0;
    for (size_t i = 0; i < n; ++i)
      out[i].embedding.assign(all.begin() + static_cast<std::ptrdiff_t>(i * d),
                              all.begin() + static_cast<std::ptrdiff_t>((i + 1) * d));
  } else if (emb->kind == pickle::Kind::kList || emb->kind == pickle::Kind::kArray) {
    if (emb->items.size() != n)
      return bad("'language.emb' holds " + std::to_string(emb->items.size()) + " embeddings for " +
                 std::to_string(n) + " annotations");
    for (size_t i = 0; i < n; ++i)
      PMP_RETURN_IF_ERROR(to_floats(emb->items[i], 0, out[i].embedding));
  } else {
    return bad("'language.emb' is a " + emb->describe());
  }
  return out;
}

// --- Streams -----------------------------------------------------------------------------------

enum class Role { kImage, kDepth, kVector };

/// An npz key and the stream it becomes.
struct KeySpec {
  const char* key;
  const char* stream;
  Role role;
};

constexpr KeySpec kKeys[] = {
    {"rgb_static", "rgb/static", Role::kImage},
    {"rgb_gripper", "rgb/gripper", Role::kImage},
    {"depth_static", "depth/static", Role::kDepth},
    {"depth_gripper", "depth/gripper", Role::kDepth},
    {"actions", "actions", Role::kVector},
    {"rel_actions", "rel_actions", Role::kVector},
    {"robot_obs", "state", Role::kVector},
    {"scene_obs", "scene_obs", Role::kVector},
};
constexpr KeySpec kTactileKeys[] = {
    {"rgb_tactile", "tactile_rgb", Role::kImage},
    {"depth_tactile", "tactile_depth", Role::kDepth},
};
constexpr size_t kRobotObsPoseDims = 6;  ///< TCP xyz + Euler xyz lead robot_obs

/// One key of a frame, as it must look in every frame.
struct KeyLayout {
  KeySpec spec;
  std::vector<int64_t> shape;
  DType dtype = DType::kFloat32;  ///< stored
};

/// Reads frames, reusing its buffers across frames (one per key) so that an episode's memory
/// stays at one frame plus the writer's chunk.
class FrameReader {
 public:
  explicit FrameReader(size_t keys) : members_(keys) {}

  /// Reads `path` and parses its zip directory.
  Status open(const fs::path& path) {
    path_ = path.string();
    archive_.reset();
    PMP_RETURN_IF_ERROR(read_file_bytes(path, file_, uint64_t{1} << 31));
    auto archive = ZipArchive::parse(file_, path_);
    if (!archive.ok()) return archive.status();
    archive_.emplace(std::move(*archive));
    return OkStatus();
  }

  /// Extracts and parses member "<key>.npy" into slot `slot`.
  Result<formats::NpyView> array(size_t slot, const std::string& key) {
    const ZipMember* m = archive_->find(key + ".npy");
    if (!m)
      return make_error(
          StatusCode::kInvalidArgument,
          path_ + ": key '" + key + "' missing (members: " + archive_->member_list() + ")");
    PMP_RETURN_IF_ERROR(archive_->extract(*m, members_[slot], uint64_t{1} << 30));
    return formats::parse_npy(members_[slot], path_ + ": key '" + key + "'");
  }

  const std::string& path() const { return path_; }

 private:
  std::string path_;
  std::vector<uint8_t> file_;
  std::optional<ZipArchive> archive_;
  std::vector<std::vector<uint8_t>> members_;
};

/// Checks a key's dtype and shape against what its role allows; `shape` empty: learn it.
Status check_key(const formats::NpyView& v, const KeySpec& k, const std::string& path,
                 const std::vector<int64_t>* expected) {
  auto bad = [&](const std::string& what) {
    return make_error(StatusCode::kInvalidArgument,
                      path + ": key '" + k.key + "': " + v.describe() + ": " + what);
  };
  if (k.role == Role::kImage && !(v.kind == 'u' && v.itemsize == 1)) return bad("expected uint8");
  if (k.role != Role::kImage && !(v.kind == 'f' && (v.itemsize == 4 || v.itemsize == 8)))
    return bad("expected float32 or float64");
  if (expected) {
    if (v.shape != *expected)
      return bad("expected shape " + shape_text(*expected, ShapeStyle::kPython));
    return OkStatus();
  }
  const size_t rank = v.shape.size();
  const bool rank_ok = k.role == Role::kVector ? rank == 1
                       : k.role == Role::kDepth
                           ? rank == 2 || (rank == 3 && std::string_view(k.key) == "depth_tactile")
                           : rank == 3;
  if (!rank_ok) return bad(k.role == Role::kVector ? "expected a vector" : "expected an image");
  if (std::string_view(k.stream).starts_with("rgb/") && v.shape[2] != 3)
    return bad("expected 3 colour channels");
  for (int64_t d : v.shape)
    if (d <= 0) return bad("empty dimension");
  if (std::string_view(k.key) == "robot_obs" && v.shape[0] < int64_t(kRobotObsPoseDims))
    return bad("robot_obs needs at least the TCP position and Euler angles (6 values)");
  return OkStatus();
}

// --- The source --------------------------------------------------------------------------------

/// One pmp episode: a range of frames, its language and where it comes from.
struct Plan {
  int64_t first = 0, count = 0;  ///< global frame id of step 0, steps
  int64_t row = -1;              ///< ep_start_end_ids row, or -1
  int64_t annotation = -1;       ///< annotation index for annotated-only episodes, or -1
  std::vector<formats::LanguageSegment> language;
  std::vector<std::string> warnings;
};

class CalvinSource final : public Source {
 public:
  explicit CalvinSource(CalvinOptions options) : o_(std::move(options)) {}

  Status init() {
    if (!fs::is_directory(o_.split_dir))
      return make_error(StatusCode::kNotFound,
                        o_.split_dir.string() + ": not a folder (expected a CALVIN split folder)");
    if (o_.rate_hz <= 0 || !std::isfinite(o_.rate_hz))
      return make_error(StatusCode::kInvalidArgument, "calvin: the rate must be positive");
    for (const auto& [name, params] : o_.camera_file)
      if (name != "static" && name != "gripper")
        return make_error(StatusCode::kInvalidArgument,
                          "calvin: the camera file names camera '" + name +
                              "'; CALVIN's cameras are 'static' and 'gripper'");
    static_pose_ = calvin_static_pose(o_.static_camera);
    hand_eye_ =
        o_.gripper_camera.hand_eye ? *o_.gripper_camera.hand_eye : calvin_gripper_hand_eye();
    if (auto it = o_.camera_file.find("static"); it != o_.camera_file.end()) {
      if (it->second.camera_to_world) static_pose_ = *it->second.camera_to_world;
      if (it->second.hand_eye)
        return make_error(StatusCode::kInvalidArgument,
                          "calvin: camera file: 'static' is a static camera: give "
                          "camera_to_world, not hand_eye");
    }
    if (auto it = o_.camera_file.find("gripper"); it != o_.camera_file.end()) {
      if (it->second.hand_eye) hand_eye_ = *it->second.hand_eye;
      if (it->second.camera_to_world)
        return make_error(StatusCode::kInvalidArgument,
                          "calvin: camera file: 'gripper' moves with the robot: give hand_eye "
                          "(its pose in the TCP frame), not camera_to_world");
    }
    keys_.assign(std::begin(kKeys), std::end(kKeys));
    if (o_.tactile) keys_.insert(keys_.end(), std::begin(kTactileKeys), std::end(kTactileKeys));
    return OkStatus();
  }

  std::string name() const override { return "calvin"; }

  Result<std::vector<SourceEpisode>> list_episodes() override {
    auto pattern = detect_pattern(o_.split_dir);
    if (!pattern.ok()) return pattern.status();
    pattern_ = *pattern;
    auto ranges = read_episode_ranges(o_.split_dir / "ep_start_end_ids.npy");
    if (!ranges.ok()) return ranges.status();

    fs::path ann_path = o_.annotations;
    if (ann_path.empty()) ann_path = o_.split_dir / "lang_annotations" / "auto_lang_ann.npy";
    std::vector<Annotation> annotations;
    if (!o_.annotations.empty() || fs::exists(ann_path)) {
      auto read = read_annotations(ann_path);
      if (!read.ok()) return read.status();
      annotations = std::move(*read);
      annotations_file_ = ann_path.filename().string();
    } else if (o_.annotated_only) {
      return make_error(StatusCode::kNotFound,
                        ann_path.string() + ": not found, and --annotated-only needs it");
    }

    // Frame ranges are half-open from here on: CALVIN's inclusive ends get +1.
    const int64_t lo = o_.frames_begin < 0 ? 0 : o_.frames_begin;
    const int64_t hi = o_.frames_end < 0 ? std::numeric_limits<int64_t>::max() : o_.frames_end;
    auto clip = [&](int64_t first, int64_t last_inclusive) {
      return std::pair{std::max(first, lo), std::min(last_inclusive + 1, hi)};
    };
    plans_.clear();
    if (o_.annotated_only) {
      for (size_t i = 0; i < annotations.size(); ++i) {
        const auto& a = annotations[i];
        const auto [b, e] = clip(a.first, a.last);
        if (b >= e) continue;
        Plan p{b, e - b, -1, static_cast<int64_t>(i), {}, {}};
        p.language.push_back({0, e - b, a.text, a.task, a.embedding});
        if (b != a.first || e != a.last + 1)
          p.warnings.push_back("annotation window cut to the --frames range");
        plans_.push_back(std::move(p));
      }
    } else {
      for (size_t r = 0; r < ranges->size(); ++r) {
        const auto [b, e] = clip((*ranges)[r].first, (*ranges)[r].second);
        if (b < e) plans_.push_back(Plan{b, e - b, static_cast<int64_t>(r), -1, {}, {}});
      }
      for (const auto& a : annotations) {
        const int64_t ab = a.first, ae = a.last + 1;
        for (auto& p : plans_) {
          const int64_t b = std::max(ab, p.first), e = std::min(ae, p.first + p.count);
          if (b >= e) continue;
          p.language.push_back({b - p.first, e - p.first, a.text, a.task, a.embedding});
          if (b != ab || e != ae)
            p.warnings.push_back("language window [" + std::to_string(ab) + ", " +
                                 std::to_string(ae) + ") '" + a.text +
                                 "' is cut to the episode's frames");
        }
      }
      for (auto& p : plans_)
        std::stable_sort(p.language.begin(), p.language.end(),
                         [](const auto& x, const auto& y) { return x.start < y.start; });
    }
    if (plans_.empty())
      return make_error(
          StatusCode::kNotFound,
          o_.split_dir.string() + ": no frames to convert" +
              (o_.frames_begin >= 0 || o_.frames_end >= 0 ? " in the --frames range" : "") +
              (o_.annotated_only ? " inside annotation windows" : ""));

    std::vector<SourceEpisode> episodes;
    by_key_.clear();
    for (size_t i = 0; i < plans_.size(); ++i) {
      const Plan& p = plans_[i];
      const int64_t last = p.first + p.count - 1;
      std::string key = "frames_" + pattern_.digits(p.first) + "-" + pattern_.digits(last);
      if (p.annotation >= 0) {
        std::string index = std::to_string(p.annotation);
        index.insert(0, index.size() < 5 ? 5 - index.size() : 0, '0');
        key = "lang_" + index + "_" + key.substr(7);
      }
      by_key_[key] = i;
      episodes.push_back(
          {key, (o_.split_dir / pattern_.name(p.first)).string() + " .. " + pattern_.name(last),
           p.count});
    }
    return episodes;
  }

  Result<std::vector<StreamSpec>> streams() override {
    if (plans_.empty())
      return make_error(StatusCode::kInvalidArgument, "calvin: streams() before list_episodes()");
    // Sizes and dtypes come from the first frame; every other frame must match them.
    FrameReader reader(keys_.size());
    PMP_RETURN_IF_ERROR(reader.open(o_.split_dir / pattern_.name(plans_[0].first)));
    layouts_.clear();
    for (size_t k = 0; k < keys_.size(); ++k) {
      auto v = reader.array(k, keys_[k].key);
      if (!v.ok()) return v.status();
      PMP_RETURN_IF_ERROR(check_key(*v, keys_[k], reader.path(), nullptr));
      layouts_.push_back(
          {keys_[k], v->shape, keys_[k].role == Role::kImage ? DType::kUInt8 : DType::kFloat32});
    }
    std::vector<StreamSpec> specs;
    const nlohmann::json none = nlohmann::json::object();
    for (const auto& l : layouts_) {
      StreamSpec s;
      s.name = l.spec.stream;
      s.dtype = l.dtype;
      s.shape = l.shape;
      if (l.spec.role == Role::kImage && l.shape.size() == 3 && l.shape[2] == 3) {
        s.codec = formats::Codec::kPng;
      } else if (l.spec.role == Role::kDepth) {
        s.filter = formats::Filter::kShuffle;
        s.attrs = {{"unit", "m"}};
      } else if (l.spec.role == Role::kVector) {
        s.filter = formats::Filter::kShuffle;
      }
      specs.push_back(std::move(s));
    }
    for (const char* cam : {"static", "gripper"}) {
      StreamSpec s;
      s.name = std::string("extrinsics/") + cam;
      s.dtype = DType::kFloat32;
      s.shape = {4, 4};
      s.attrs = {{"frame", "world"}, {"convention", "opencv"}};
      specs.push_back(std::move(s));
    }
    StreamSpec t;
    t.name = "timestamp";
    t.dtype = DType::kInt64;
    t.shape = {};
    t.filter = formats::Filter::kDelta;
    t.attrs = {{"unit", "ns"}, {"rate_hz", o_.rate_hz}};
    specs.push_back(std::move(t));

    PMP_RETURN_IF_ERROR(set_intrinsics());
    return specs;
  }

  nlohmann::json attrs() const override {
    auto pose_json = [](const Pose& p) { return std::vector<double>(p.begin(), p.end()); };
    nlohmann::json j = {
        {"split", o_.split_dir.filename().empty() ? o_.split_dir.parent_path().filename().string()
                                                  : o_.split_dir.filename().string()},
        {"frames", {o_.frames_begin, o_.frames_end}},
        {"annotated_only", o_.annotated_only},
        {"annotations", annotations_file_},
        {"rate_hz", o_.rate_hz},
        {"tactile", o_.tactile},
        {"static_camera",
         {{"fov_deg", o_.static_camera.fov_deg}, {"camera_to_world", pose_json(static_pose_)}}},
        {"gripper_camera",
         {{"fov_deg", o_.gripper_camera.fov_deg}, {"hand_eye_tcp", pose_json(hand_eye_)}}},
    };
    return j;
  }

  Result<EpisodeReport> convert(const SourceEpisode& episode,
                                formats::EpisodeWriter& out) override {
    auto it = by_key_.find(episode.key);
    if (it == by_key_.end())
      return make_error(StatusCode::kInvalidArgument, "calvin: unknown episode " + episode.key);
    const Plan& plan = plans_[it->second];
    for (const auto& [name, k] : intrinsics_) out.set_camera(name, k);

    FrameReader reader(keys_.size());
    std::vector<std::vector<uint8_t>> step(layouts_.size());
    for (size_t k = 0; k < layouts_.size(); ++k) {
      int64_t n = 1;
      for (int64_t d : layouts_[k].shape) n *= d;
      step[k].resize(static_cast<size_t>(n) * formats::dtype_size(layouts_[k].dtype));
    }
    size_t robot_obs = 0;
    while (std::string_view(layouts_[robot_obs].spec.key) != "robot_obs") ++robot_obs;
    std::set<std::string> rounded;
    std::array<float, 16> pose{};
    std::array<double, kRobotObsPoseDims> tcp{};

    for (int64_t f = plan.first; f < plan.first + plan.count; ++f) {
      PMP_RETURN_IF_ERROR(reader.open(o_.split_dir / pattern_.name(f)));
      for (size_t k = 0; k < layouts_.size(); ++k) {
        const KeyLayout& l = layouts_[k];
        auto v = reader.array(k, l.spec.key);
        if (!v.ok()) return v.status();
        PMP_RETURN_IF_ERROR(check_key(*v, l.spec, reader.path(), &l.shape));
        const std::string where = reader.path() + ": key '" + l.spec.key + "'";
        PMP_RETURN_IF_ERROR(
            formats::npy_convert(*v, l.dtype, step[k].data(), step[k].size(), where));
        if (v->kind == 'f' && v->itemsize == 8) rounded.insert(l.spec.key);
        if (k == robot_obs) {
          // The wrist pose uses robot_obs at the file's own precision.
          std::vector<double> obs(static_cast<size_t>(v->elements));
          PMP_RETURN_IF_ERROR(
              formats::npy_convert(*v, DType::kFloat64, obs.data(), obs.size() * 8, where));
          std::copy_n(obs.begin(), kRobotObsPoseDims, tcp.begin());
        }
        PMP_RETURN_IF_ERROR(out.append(l.spec.stream, step[k].data(), step[k].size()));
      }
      pose_to_float(static_pose_, pose);
      PMP_RETURN_IF_ERROR(out.append("extrinsics/static", pose.data(), sizeof pose));
      pose_to_float(
          calvin_gripper_pose({tcp[0], tcp[1], tcp[2]}, {tcp[3], tcp[4], tcp[5]}, hand_eye_), pose);
      PMP_RETURN_IF_ERROR(out.append("extrinsics/gripper", pose.data(), sizeof pose));
      const int64_t ns = std::llround(double(f) * 1e9 / o_.rate_hz);
      PMP_RETURN_IF_ERROR(out.append("timestamp", &ns, sizeof ns));
    }

    out.set_language(plan.language);
    nlohmann::json meta = {
        {"source", "calvin"},
        {"split_dir", o_.split_dir.string()},
        {"frame_first", plan.first},
        {"frame_last", plan.first + plan.count - 1},
        {"frame_files", {pattern_.name(plan.first), pattern_.name(plan.first + plan.count - 1)}},
        {"float64_rounded_to_float32", std::vector<std::string>(rounded.begin(), rounded.end())},
    };
    if (plan.row >= 0) meta["ep_start_end_ids_row"] = plan.row;
    if (plan.annotation >= 0) meta["annotation_index"] = plan.annotation;
    out.set_metadata(std::move(meta));
    EpisodeReport report;
    report.frames = plan.count;
    report.warnings = plan.warnings;
    return report;
  }

 private:
  Status set_intrinsics() {
    intrinsics_.clear();
    const std::pair<const char*, double> cams[] = {{"static", o_.static_camera.fov_deg},
                                                   {"gripper", o_.gripper_camera.fov_deg}};
    for (const auto& [cam, fov] : cams) {
      const std::string stream = std::string("rgb/") + cam;
      const KeyLayout* l = nullptr;
      for (const auto& x : layouts_)
        if (x.spec.stream == stream) l = &x;
      const int h = static_cast<int>(l->shape[0]), w = static_cast<int>(l->shape[1]);
      formats::Intrinsics k = calvin_intrinsics(fov, w, h);
      if (auto it = o_.camera_file.find(cam); it != o_.camera_file.end()) {
        auto from_file = intrinsics_for(it->second, cam, w, h);
        if (!from_file.ok()) return from_file.status();
        if (*from_file) k = **from_file;
      }
      intrinsics_[cam] = k;
    }
    return OkStatus();
  }

  CalvinOptions o_;
  std::vector<KeySpec> keys_;
  FramePattern pattern_;
  std::vector<Plan> plans_;
  std::unordered_map<std::string, size_t> by_key_;
  std::vector<KeyLayout> layouts_;
  std::map<std::string, formats::Intrinsics> intrinsics_;
  Pose static_pose_{}, hand_eye_{};
  std::string annotations_file_;
};

}  // namespace

formats::Intrinsics calvin_intrinsics(double fov_deg, int width, int height) {
  // Integer centre, as CALVIN's own deprojection (calvin_env camera.py) uses W // 2, H // 2.
  return intrinsics_from_fovy(fov_deg, width, height, width / 2, height / 2);
}

Pose calvin_static_pose(const CalvinStaticCamera& c) {
  return look_at_opencv(c.look_from, c.look_at, c.up);
}

Pose calvin_gripper_hand_eye() {
  // Poses of one frame in another ("a_in_b": a's axes and origin in b's coordinates).
  const Pose tcp_in_hand = make_pose(rotation_from_euler_xyz(0, 0, 0), {0, 0, 0.14});
  const Pose link_in_hand = make_pose(rotation_from_euler_xyz(1.3, 0, -1.57), {-0.1, 0, 0});
  // The camera's OpenCV axes right, down, forward are the link's -x, +z, +y.
  const Pose camera_in_link = make_pose({-1, 0, 0, 0, 0, 1, 0, 1, 0}, {0, 0, 0});
  return multiply(multiply(inverse_rigid(tcp_in_hand), link_in_hand), camera_in_link);
}

Pose calvin_gripper_pose(const Vec3& tcp_position, const Vec3& tcp_euler_xyz,
                         const Pose& hand_eye) {
  const Pose tcp_in_world = make_pose(
      rotation_from_euler_xyz(tcp_euler_xyz[0], tcp_euler_xyz[1], tcp_euler_xyz[2]), tcp_position);
  return multiply(tcp_in_world, hand_eye);
}

Result<std::unique_ptr<Source>> make_calvin_source(const CalvinOptions& options) {
  auto source = std::make_unique<CalvinSource>(options);
  PMP_RETURN_IF_ERROR(source->init());
  return std::unique_ptr<Source>(std::move(source));
}

}  // namespace pmp::ingest
