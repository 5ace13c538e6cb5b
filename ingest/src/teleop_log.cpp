#include "teleop_log.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <fstream>
#include <set>
#include <sstream>
#include <string_view>

namespace pmp::ingest::teleop {

namespace fs = std::filesystem;

namespace {

pmp::Status bad(const fs::path& file, const std::string& what) {
  return make_error(StatusCode::kCorrupt, file.string() + ": " + what);
}

pmp::Status bad_line(const fs::path& file, size_t line, const std::string& what) {
  return bad(file, "line " + std::to_string(line) + ": " + what);
}

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r'))
    s.remove_suffix(1);
  return s;
}

std::vector<std::string_view> split_commas(std::string_view line) {
  std::vector<std::string_view> out;
  size_t pos = 0;
  for (;;) {
    const size_t comma = line.find(',', pos);
    out.push_back(
        trim(line.substr(pos, comma == std::string_view::npos ? line.npos : comma - pos)));
    if (comma == std::string_view::npos) return out;
    pos = comma + 1;
  }
}

bool parse_int64(std::string_view s, int64_t& out) {
  const auto r = std::from_chars(s.data(), s.data() + s.size(), out);
  return r.ec == std::errc{} && r.ptr == s.data() + s.size() && !s.empty();
}

bool parse_double(std::string_view s, double& out) {
  const auto r = std::from_chars(s.data(), s.data() + s.size(), out);
  return r.ec == std::errc{} && r.ptr == s.data() + s.size() && !s.empty() && std::isfinite(out);
}

/// Lines of a text file with their 1-based numbers; blank lines and '#' comments dropped.
struct Line {
  size_t number;
  std::string_view text;
};
std::vector<Line> data_lines(const std::string& text) {
  std::vector<Line> out;
  size_t pos = 0, number = 0;
  while (pos < text.size()) {
    size_t end = text.find('\n', pos);
    if (end == std::string::npos) end = text.size();
    ++number;
    const std::string_view line = trim(std::string_view(text).substr(pos, end - pos));
    if (!line.empty() && line.front() != '#') out.push_back({number, line});
    pos = end + 1;
  }
  return out;
}

/// The header and rows of a CSV log whose first column is t_ns; times strictly increase.
struct Table {
  std::vector<std::string> columns;  // after t_ns
  std::vector<int64_t> t_ns;
  std::vector<double> values;
};
Result<Table> read_table(const fs::path& file) {
  auto bytes = read_file_bytes(file);
  if (!bytes.ok()) return bytes.status();
  const auto lines = data_lines(*bytes);
  if (lines.empty()) return bad(file, "empty (expected a header line \"t_ns,...\")");
  const auto header = split_commas(lines[0].text);
  if (header[0] != "t_ns")
    return bad_line(file, lines[0].number,
                    "the first column must be t_ns, got '" + std::string(header[0]) + "'");
  Table table;
  for (size_t c = 1; c < header.size(); ++c) table.columns.emplace_back(header[c]);
  const size_t width = header.size();
  for (size_t i = 1; i < lines.size(); ++i) {
    const auto cells = split_commas(lines[i].text);
    if (cells.size() != width)
      return bad_line(
          file, lines[i].number,
          "expected " + std::to_string(width) + " values, got " + std::to_string(cells.size()));
    int64_t t = 0;
    if (!parse_int64(cells[0], t))
      return bad_line(file, lines[i].number,
                      "t_ns '" + std::string(cells[0]) + "' is not an integer (nanoseconds)");
    if (!table.t_ns.empty() && t <= table.t_ns.back())
      return bad_line(file, lines[i].number,
                      "timestamps not increasing (" + std::to_string(t) + " after " +
                          std::to_string(table.t_ns.back()) + ")");
    table.t_ns.push_back(t);
    for (size_t c = 1; c < width; ++c) {
      double v = 0;
      if (!parse_double(cells[c], v))
        return bad_line(file, lines[i].number,
                        "column '" + table.columns[c - 1] + "': '" + std::string(cells[c]) +
                            "' is not a finite number");
      table.values.push_back(v);
    }
  }
  if (table.t_ns.empty()) return bad(file, "no samples after the header");
  return table;
}

template <class T>
Result<T> meta_field(const nlohmann::json& j, const char* key, const fs::path& file) {
  if (!j.contains(key)) return bad(file, "field '" + std::string(key) + "': missing");
  const auto& v = j[key];
  if constexpr (std::is_same_v<T, std::string>) {
    if (!v.is_string()) return bad(file, "field '" + std::string(key) + "': expected a string");
  } else if constexpr (std::is_same_v<T, bool>) {
    if (!v.is_boolean()) return bad(file, "field '" + std::string(key) + "': expected true/false");
  }
  return v.get<T>();
}

}  // namespace

Result<std::string> read_file_bytes(const fs::path& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) return make_error(StatusCode::kNotFound, file.string() + ": cannot open");
  std::string bytes;
  in.seekg(0, std::ios::end);
  const auto size = in.tellg();
  if (size < 0) return make_error(StatusCode::kIoError, file.string() + ": cannot read");
  bytes.resize(static_cast<size_t>(size));
  in.seekg(0);
  in.read(bytes.data(), size);
  if (!in) return make_error(StatusCode::kIoError, file.string() + ": short read");
  return bytes;
}

Result<EpisodeMeta> read_meta(const fs::path& file) {
  auto bytes = read_file_bytes(file);
  if (!bytes.ok()) return bytes.status();
  EpisodeMeta meta;
  try {
    meta.raw = nlohmann::json::parse(*bytes);
  } catch (const std::exception& e) {
    return bad(file, std::string("not valid JSON: ") + e.what());
  }
  if (!meta.raw.is_object()) return bad(file, "expected a JSON object");
  const auto& j = meta.raw;
  auto robot = meta_field<std::string>(j, "robot", file);
  if (!robot.ok()) return robot.status();
  meta.robot = *robot;
  if (!j.contains("joint_names")) return bad(file, "field 'joint_names': missing");
  if (!j["joint_names"].is_array() || j["joint_names"].empty())
    return bad(file, "field 'joint_names': expected a non-empty array of strings");
  std::set<std::string> seen;
  for (const auto& n : j["joint_names"]) {
    if (!n.is_string() || n.get<std::string>().empty())
      return bad(file, "field 'joint_names': expected a non-empty array of strings");
    if (!seen.insert(n.get<std::string>()).second)
      return bad(file, "field 'joint_names': '" + n.get<std::string>() + "' appears twice");
    meta.joint_names.push_back(n.get<std::string>());
  }
  auto language = meta_field<std::string>(j, "language", file);
  if (!language.ok()) return language.status();
  meta.language = *language;
  if (j.contains("task")) {
    auto task = meta_field<std::string>(j, "task", file);
    if (!task.ok()) return task.status();
    meta.task = *task;
  }
  if (j.contains("success") && !j["success"].is_null()) {
    auto success = meta_field<bool>(j, "success", file);
    if (!success.ok()) return success.status();
    meta.success = *success;
  }
  if (j.contains("machines")) {
    const auto& m = j["machines"];
    if (!m.is_object()) return bad(file, "field 'machines': expected an object");
    for (const auto& [machine, v] : m.items()) {
      const std::string where = "field 'machines." + machine + "'";
      if (!v.is_object() || !v.contains("clock_offset_ns") ||
          !v["clock_offset_ns"].is_number_integer() || !v.contains("streams") ||
          !v["streams"].is_array())
        return bad(file, where + ": expected {\"clock_offset_ns\": <integer>, \"streams\": [...]}");
      auto& entry = meta.machines[machine];
      entry.first = v["clock_offset_ns"].get<int64_t>();
      for (const auto& s : v["streams"]) {
        if (!s.is_string()) return bad(file, where + ".streams: expected stream names");
        const std::string stream = s.get<std::string>();
        if (meta.stream_clock_offset_ns.count(stream))
          return bad(file, where + ": stream '" + stream + "' is on two machines");
        meta.stream_clock_offset_ns[stream] = entry.first;
        entry.second.push_back(stream);
      }
    }
  }
  return meta;
}

Result<CsvLog> read_csv_log(const fs::path& file, const std::vector<std::string>& expected) {
  auto table = read_table(file);
  if (!table.ok()) return table.status();
  if (table->columns.empty()) return bad(file, "no value columns after t_ns");
  if (!expected.empty() && table->columns != expected) {
    std::string want, got;
    for (const auto& c : expected) want += (want.empty() ? "" : ",") + c;
    for (const auto& c : table->columns) got += (got.empty() ? "" : ",") + c;
    return bad(file, "header columns after t_ns are '" + got + "', meta.json names '" + want + "'");
  }
  CsvLog log;
  log.columns = std::move(table->columns);
  log.signal.channels = log.columns.size();
  log.signal.t_ns = std::move(table->t_ns);
  log.signal.values = std::move(table->values);
  return log;
}

Result<align::PoseTrack> read_pose_log(const fs::path& file) {
  static const std::vector<std::string> kColumns = {"x", "y", "z", "qw", "qx", "qy", "qz"};
  auto log = read_csv_log(file, kColumns);
  if (!log.ok()) return log.status();
  align::PoseTrack track;
  track.t_ns = log->signal.t_ns;
  for (size_t i = 0; i < track.t_ns.size(); ++i) {
    const double* v = log->signal.values.data() + 7 * i;
    const double norm = std::sqrt(v[3] * v[3] + v[4] * v[4] + v[5] * v[5] + v[6] * v[6]);
    if (std::abs(norm - 1) > 0.01)
      return bad(file, "sample " + std::to_string(i) + " (t_ns " + std::to_string(track.t_ns[i]) +
                           "): quaternion norm " + std::to_string(norm) + " is not 1");
    track.poses.push_back(
        make_pose(rotation_from_quaternion(v[3], v[4], v[5], v[6]), {v[0], v[1], v[2]}));
  }
  return track;
}

Result<std::vector<std::string>> list_cameras(const fs::path& episode) {
  const fs::path dir = episode / "cameras";
  std::error_code ec;
  if (!fs::is_directory(dir, ec))
    return make_error(StatusCode::kNotFound, dir.string() + ": missing (one folder per camera)");
  std::vector<std::string> names;
  for (const auto& entry : fs::directory_iterator(dir, ec))
    if (entry.is_directory() && entry.path().filename().string()[0] != '.')
      names.push_back(entry.path().filename().string());
  if (ec) return make_error(StatusCode::kIoError, dir.string() + ": " + ec.message());
  std::sort(names.begin(), names.end());
  return names;
}

namespace {

bool is_image_name(const fs::path& p) {
  std::string ext = p.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return std::tolower(c); });
  return ext == ".png" || ext == ".jpg" || ext == ".jpeg";
}

/// Frames from frames.csv: "t_ns,color[,depth]" with file names relative to the camera folder.
Result<std::vector<Frame>> frames_from_index(const fs::path& dir, const fs::path& index,
                                             bool& has_depth) {
  auto bytes = read_file_bytes(index);
  if (!bytes.ok()) return bytes.status();
  const auto lines = data_lines(*bytes);
  if (lines.empty()) return bad(index, "empty (expected a header \"t_ns,color[,depth]\")");
  const auto header = split_commas(lines[0].text);
  if (!(header.size() == 2 || header.size() == 3) || header[0] != "t_ns" || header[1] != "color" ||
      (header.size() == 3 && header[2] != "depth"))
    return bad_line(index, lines[0].number,
                    "expected the header \"t_ns,color\" or \"t_ns,color,depth\"");
  has_depth = header.size() == 3;
  std::vector<Frame> frames;
  for (size_t i = 1; i < lines.size(); ++i) {
    const auto cells = split_commas(lines[i].text);
    if (cells.size() != header.size())
      return bad_line(index, lines[i].number,
                      "expected " + std::to_string(header.size()) + " values, got " +
                          std::to_string(cells.size()));
    Frame f;
    f.line = lines[i].number;
    if (!parse_int64(cells[0], f.t_ns))
      return bad_line(index, f.line, "t_ns '" + std::string(cells[0]) + "' is not an integer");
    if (!frames.empty() && f.t_ns < frames.back().t_ns)
      return bad_line(index, f.line,
                      "timestamps not monotonic (" + std::to_string(f.t_ns) + " after " +
                          std::to_string(frames.back().t_ns) + ")");
    if (cells[1].empty() || (has_depth && cells[2].empty()))
      return bad_line(index, f.line, "empty file name");
    f.color = dir / std::string(cells[1]);
    if (has_depth) f.depth = dir / std::string(cells[2]);
    frames.push_back(std::move(f));
  }
  return frames;
}

/// Images named by capture time, <t_ns>.<ext>, in one folder: time -> path.
Result<std::map<int64_t, fs::path>> timed_files(const fs::path& dir) {
  std::map<int64_t, fs::path> out;
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator(dir, ec)) {
    const fs::path& p = entry.path();
    if (!entry.is_regular_file() || !is_image_name(p)) continue;
    int64_t t = 0;
    if (!parse_int64(p.stem().string(), t))
      return bad(p, "image file names must be capture times in nanoseconds (<t_ns>.png)");
    if (!out.emplace(t, p).second) return bad(p, "two images have the time " + std::to_string(t));
  }
  if (ec) return make_error(StatusCode::kIoError, dir.string() + ": " + ec.message());
  return out;
}

}  // namespace

Result<CameraLog> read_camera(const fs::path& dir, const std::string& name,
                              const nlohmann::json& override_json) {
  CameraLog cam;
  cam.name = name;
  cam.dir = dir;
  const fs::path json_path = dir / "camera.json";
  auto bytes = read_file_bytes(json_path);
  if (!bytes.ok()) return bytes.status();
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(*bytes);
  } catch (const std::exception& e) {
    return bad(json_path, std::string("not valid JSON: ") + e.what());
  }
  if (!j.is_object()) return bad(json_path, "expected a JSON object");
  // "camera_to_base" is the natural name on a real robot; it means CAMERAS.md's camera_to_world.
  if (j.contains("camera_to_base")) {
    if (j.contains("camera_to_world"))
      return bad(json_path, "give camera_to_base or camera_to_world, not both");
    j["camera_to_world"] = j["camera_to_base"];
    j.erase("camera_to_base");
  }
  if (override_json.is_object())
    for (const auto& [key, value] : override_json.items())
      j[key == "camera_to_base" ? "camera_to_world" : key] = value;
  auto parsed = parse_camera_file(nlohmann::json{{"cameras", {{name, j}}}}, json_path.string());
  if (!parsed.ok()) return parsed.status();
  cam.params = parsed->at(name);
  if (!cam.params.width || !cam.params.height)
    return bad(json_path, "field 'width'/'height': missing (the images' size)");
  if (!cam.params.fx_fy_cx_cy) return bad(json_path, "field 'K': missing");
  if (!cam.params.camera_to_world && !cam.params.hand_eye)
    return bad(json_path,
               "field 'camera_to_base' (static camera) or 'hand_eye' (wrist camera): missing");
  if (cam.params.camera_to_world && cam.params.hand_eye)
    return bad(json_path, "give camera_to_base (static) or hand_eye (wrist), not both");
  cam.width = *cam.params.width;
  cam.height = *cam.params.height;

  std::error_code ec;
  const fs::path index = dir / "frames.csv";
  if (fs::exists(index, ec)) {
    cam.index = index;
    auto frames = frames_from_index(dir, index, cam.has_depth);
    if (!frames.ok()) return frames.status();
    cam.frames = std::move(*frames);
  } else {
    cam.index = dir / "color";
    if (!fs::is_directory(cam.index, ec))
      return make_error(StatusCode::kNotFound,
                        dir.string() + ": neither frames.csv nor a color/ folder");
    auto color = timed_files(cam.index);
    if (!color.ok()) return color.status();
    std::map<int64_t, fs::path> depth;
    cam.has_depth = fs::is_directory(dir / "depth", ec);
    if (cam.has_depth) {
      auto d = timed_files(dir / "depth");
      if (!d.ok()) return d.status();
      depth = std::move(*d);
      if (depth.size() != color->size())
        return bad(dir / "depth", std::to_string(depth.size()) + " depth images for " +
                                      std::to_string(color->size()) + " colour images");
    }
    for (const auto& [t, path] : *color) {
      Frame f{t, path, {}, 0};
      if (cam.has_depth) {
        auto it = depth.find(t);
        if (it == depth.end())
          return bad(path, "no depth image with the same time in " + (dir / "depth").string());
        f.depth = it->second;
      }
      cam.frames.push_back(std::move(f));
    }
  }
  if (cam.frames.empty()) return bad(cam.index, "no frames");
  if (cam.has_depth && !cam.params.depth_scale)
    return bad(json_path, "field 'depth_scale': missing (metres per depth unit, e.g. 0.001)");
  return cam;
}

}  // namespace pmp::ingest::teleop
