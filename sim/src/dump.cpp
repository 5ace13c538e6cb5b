// Expert demonstrations as simulator dumps (dump.hpp): the teleop leader-follower log layout
// (ingest/TELEOP_LOG.md) and a robomimic-layout HDF5 file; scene pictures.
#include "pmp/sim/dump.hpp"

#include <hdf5.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <thread>

#include "env_impl.hpp"
#include "pmp/core/random.hpp"
#include "pmp/plot/plot.hpp"

namespace pmp::sim {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

constexpr double kDepthScale = 1e-4;  // m per unit of the 16-bit depth PNGs (max 6.5 m)
constexpr int64_t kEpoch = 1'700'000'000'000'000'000;  // ns; any epoch would do
constexpr int64_t kPeriodNs = static_cast<int64_t>(1e9 / kControlHz);
constexpr int kFollowerEvery = 5;  // physics steps per follower / ee_pose sample (50 Hz)
const std::array<const char*, 7> kJointNames = {"joint1", "joint2", "joint3", "joint4",
                                                "joint5", "joint6", "joint7"};

/// One recorded episode in memory.
struct Record {
  DemoEpisode info;
  std::vector<std::vector<CameraView>>
      frames;           ///< per control step, per camera (obs before the action)
  CameraView first[3];  ///< teleop: the frame one period before step 0
  std::vector<std::array<double, 8>> actions;     ///< joint targets + gripper width
  std::vector<std::vector<float>> pose_commands;  ///< the expert's TCP pose commands [10]
  std::vector<std::array<double, 8>> states;
  struct Sample {
    int64_t t;
    std::array<double, 8> q;     ///< joints + gripper width
    std::array<double, 7> pose;  ///< TCP x y z qw qx qy qz
    std::vector<float> object;   ///< privileged object state [kObjectStateDim]
  };
  std::vector<Sample> follower;          ///< 100 Hz, t relative to the first command
  std::vector<std::vector<double>> sim;  ///< robomimic: qpos | qvel per step
  std::vector<std::array<double, 7>> eef;
  std::vector<std::array<double, 2>> fingers;
  std::array<double, 16> hand_eye{};
  std::string model_xml;
};

Record::Sample sample_of(const Env::Impl& e, int64_t t) {
  Record::Sample s;
  s.t = t;
  for (int j = 0; j < kArmJoints; ++j) s.q[size_t(j)] = e.d->qpos[e.arm_qpos[size_t(j)]];
  s.q[7] = e.gripper_width();
  s.pose = e.site_pose(e.tcp_site);
  s.object = e.object_state();
  return s;
}

/// Runs one expert episode, recording everything both dump formats need.
Record record_episode(Env& env, uint64_t seed, const DemoOptions& opt, bool robomimic) {
  Record r;
  env.reset(seed);
  Env::Impl& e = env.impl();
  Expert expert(seed, opt.noise);
  // DART: the executed command is the expert's plus joint noise; the recorded action stays
  // the expert's clean command, which from the perturbed state labels the way back.
  pmp::Rng dart_rng(seed ^ 0xDA27DA27ull);
  r.info.task = e.info.name;
  r.info.instruction = e.instruction;
  r.info.seed = seed;
  r.hand_eye = e.hand_eye();
  if (robomimic) r.model_xml = e.xml;
  if (!robomimic)
    for (int c = 0; c < 3; ++c) r.first[c] = e.view(c);
  r.follower.push_back(sample_of(e, 0));
  while (e.step < e.info.max_steps) {
    std::vector<CameraView> views;
    for (int c = 0; c < 3; ++c) views.push_back(e.view(c));
    r.frames.push_back(std::move(views));
    const auto s = e.state();
    std::array<double, 8> st{};
    std::copy(s.begin(), s.end(), st.begin());
    r.states.push_back(st);
    if (robomimic) {
      std::vector<double> sim(e.d->qpos, e.d->qpos + e.m->nq);
      sim.insert(sim.end(), e.d->qvel, e.d->qvel + e.m->nv);
      r.sim.push_back(std::move(sim));
      r.eef.push_back(e.site_pose(e.tcp_site));
      r.fingers.push_back({e.d->qpos[e.finger_qpos[0]], e.d->qpos[e.finger_qpos[1]]});
    }
    const auto a = expert.act(env);
    r.pose_commands.push_back(expert.pose_command());
    std::array<double, 8> cmd{};
    for (int k = 0; k < 8; ++k) cmd[size_t(k)] = a[size_t(k)];
    const int64_t t_step = int64_t(e.step) * kPeriodNs;
    std::array<double, 8> executed = cmd;
    if (opt.dart_sigma > 0)
      for (int k = 0; k < kArmJoints; ++k)
        executed[size_t(k)] += opt.dart_sigma * dart_rng.normal();
    e.step_joints(executed, [&](int s) {
      if ((s + 1) % kFollowerEvery == 0)
        r.follower.push_back(
            sample_of(e, t_step + int64_t(s + 1) * kPeriodNs / Env::Impl::kSubsteps));
    });
    // What the controller was given (clamped to the limits), as a leader arm would report;
    // with DART the clean command the expert asked for, clamped the same way.
    r.actions.push_back(opt.dart_sigma > 0 ? Env::Impl::clamped(cmd) : e.command);
    if (expert.done()) break;
  }
  r.info.steps = e.step;
  r.info.success = e.success();
  return r;
}

// --- Files --------------------------------------------------------------------------------

void write_text_atomic(const fs::path& path, const std::string& text) {
  const fs::path tmp = path.parent_path() / ("." + path.filename().string() + ".tmp");
  {
    std::ofstream f(tmp, std::ios::binary);
    f << text;
    f.flush();
    if (!f) throw std::runtime_error(tmp.string() + ": cannot write");
  }
  fs::rename(tmp, path);
}

void write_png(const fs::path& path, const cv::Mat& image, const std::string& text = "") {
  std::vector<uint8_t> png;
  if (!cv::imencode(".png", image, png, {cv::IMWRITE_PNG_COMPRESSION, 1}))
    throw std::runtime_error(path.string() + ": cannot encode the PNG");
  if (!text.empty()) {
    // A tEXt chunk after IHDR (8 signature + 25 IHDR bytes): frame metadata, as cameras embed
    // it. It also keeps two frames of a still scene from being byte-identical files, which a
    // reader would rightly take for a recorder repeating a frame.
    std::vector<uint8_t> chunk(8 + text.size() + 4);
    const uint32_t n = static_cast<uint32_t>(text.size());
    for (int i = 0; i < 4; ++i) chunk[size_t(i)] = uint8_t(n >> (24 - 8 * i));
    std::memcpy(chunk.data() + 4, "tEXt", 4);
    std::memcpy(chunk.data() + 8, text.data(), text.size());
    const uint32_t crc = static_cast<uint32_t>(
        crc32(crc32(0L, nullptr, 0), chunk.data() + 4, static_cast<uInt>(4 + text.size())));
    for (int i = 0; i < 4; ++i) chunk[8 + text.size() + size_t(i)] = uint8_t(crc >> (24 - 8 * i));
    png.insert(png.begin() + 33, chunk.begin(), chunk.end());
  }
  std::ofstream f(path, std::ios::binary);
  f.write(reinterpret_cast<const char*>(png.data()), std::streamsize(png.size()));
  if (!f) throw std::runtime_error(path.string() + ": cannot write the PNG");
}

cv::Mat bgr_of(const CameraView& v) {
  cv::Mat rgb(v.height, v.width, CV_8UC3, const_cast<uint8_t*>(v.rgb.data())), bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  return bgr;
}

cv::Mat bgr_of(const plot::Image& image) {
  cv::Mat rgb(image.height, image.width, CV_8UC3, const_cast<uint8_t*>(image.rgb.data())), bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  return bgr;
}

cv::Mat depth16_of(const CameraView& v) {
  cv::Mat d(v.height, v.width, CV_16UC1);
  for (int i = 0; i < v.height * v.width; ++i) {
    // Beyond the 16-bit range (6.5535 m) there is no measurement, as with a depth sensor.
    const double units = std::round(double(v.depth[size_t(i)]) / kDepthScale);
    d.at<uint16_t>(i) = units > 65535 ? 0 : static_cast<uint16_t>(units);
  }
  return d;
}

json matrix_json(const std::array<double, 16>& T) {
  json rows = json::array();
  for (int r = 0; r < 4; ++r)
    rows.push_back(
        {T[size_t(4 * r)], T[size_t(4 * r + 1)], T[size_t(4 * r + 2)], T[size_t(4 * r + 3)]});
  return rows;
}

std::string number_9g(double x) {
  char b[40];
  std::snprintf(b, sizeof b, "%.9g", x);
  return b;
}

void fsync_path(const fs::path& p) {
  FILE* f = std::fopen(p.c_str(), "rb");
  if (!f) return;
  ::fsync(fileno(f));
  std::fclose(f);
}

/// Writes episode `r` as a teleop log folder `dir` (via a hidden temporary folder).
void write_teleop(const Record& r, const fs::path& dir, const DemoOptions& opt, int64_t t0) {
  const fs::path tmp = dir.parent_path() / ("." + dir.filename().string() + ".tmp");
  fs::remove_all(tmp);
  fs::create_directories(tmp);
  pmp::Rng jitter_rng(r.info.seed ^ 0x5EED5EEDull);
  auto csv = [&](const char* name, const std::string& header) {
    auto f = std::make_unique<std::ofstream>(tmp / name, std::ios::binary);
    *f << "t_ns," << header << '\n';
    return f;
  };
  std::string joints;
  for (const char* j : kJointNames) joints += (joints.empty() ? "" : ",") + std::string(j);
  auto leader = csv("leader.csv", joints), follower = csv("follower.csv", joints);
  auto leader_g = csv("leader_gripper.csv", "width"),
       follower_g = csv("follower_gripper.csv", "width");
  auto ee = csv("ee_pose.csv", "x,y,z,qw,qx,qy,qz");
  fs::create_directories(tmp / "streams");
  std::string object_columns;
  for (const char* c : kObjectStateNames)
    object_columns += (object_columns.empty() ? "" : ",") + std::string(c);
  auto object = csv("streams/object_state.csv", object_columns);
  std::string pose_columns;
  for (const char* c : kPoseCommandNames)
    pose_columns += (pose_columns.empty() ? "" : ",") + std::string(c);
  auto pose = csv((std::string("streams/") + kPoseCommandStream + ".csv").c_str(), pose_columns);
  const size_t n = r.actions.size();
  for (size_t k = 0; k <= n; ++k) {  // the last command is held until the last follower sample
    const auto& a = r.actions[std::min(k, n - 1)];
    const int64_t t = t0 + int64_t(k) * kPeriodNs;
    *leader << t;
    for (int j = 0; j < 7; ++j) *leader << ',' << number_9g(a[size_t(j)]);
    *leader << '\n';
    *leader_g << t << ',' << number_9g(a[7]) << '\n';
    // The expert's TCP target as a Cartesian leader (VR, space mouse) would send it.
    *pose << t;
    for (float v : r.pose_commands[std::min(k, n - 1)]) *pose << ',' << number_9g(v);
    *pose << '\n';
  }
  for (const auto& s : r.follower) {
    *follower << t0 + s.t;
    for (int j = 0; j < 7; ++j) *follower << ',' << number_9g(s.q[size_t(j)]);
    *follower << '\n';
    *follower_g << t0 + s.t << ',' << number_9g(s.q[7]) << '\n';
    *ee << t0 + s.t;
    for (double v : s.pose) *ee << ',' << number_9g(v);
    *ee << '\n';
    *object << t0 + s.t;
    for (float v : s.object) *object << ',' << number_9g(v);
    *object << '\n';
  }
  for (auto* f : {leader.get(), follower.get(), leader_g.get(), follower_g.get(), ee.get(),
                  object.get(), pose.get()}) {
    f->flush();
    if (!*f) throw std::runtime_error(tmp.string() + ": cannot write the joint logs");
  }
  json streams = json::array();
  json latency = json::object();
  for (int c = 0; c < 3; ++c) {
    const std::string cam = kCameraNames[size_t(c)];
    streams.push_back(cam);
    const double lat_ms = opt.latency_ms.count(cam) ? opt.latency_ms.at(cam) : 0.0;
    latency[cam] = lat_ms;
    const fs::path cdir = tmp / "cameras" / cam;
    fs::create_directories(cdir / "color");
    fs::create_directories(cdir / "depth");
    const CameraView& v0 = r.frames.front()[size_t(c)];
    json info = {{"width", v0.width},
                 {"height", v0.height},
                 {"K", {{v0.K[0], 0, v0.K[2]}, {0, v0.K[1], v0.K[3]}, {0, 0, 1}}},
                 {"depth_scale", kDepthScale},
                 {"convention", "opencv"}};
    if (v0.wrist)
      info["hand_eye"] = matrix_json(r.hand_eye);
    else
      info["camera_to_base"] = matrix_json(v0.camera_to_world);
    std::ofstream(cdir / "camera.json") << info.dump(2) << '\n';
    std::ofstream index(cdir / "frames.csv", std::ios::binary);
    index << "t_ns,color,depth\n";
    for (size_t k = 0; k <= n; ++k) {
      // Frame 0 is captured one period before the first command (the arm is still at rest).
      const CameraView& v = k == 0 ? r.first[c] : r.frames[k - 1][size_t(c)];
      const int64_t capture = t0 + (int64_t(k) - 1) * kPeriodNs;
      // Up to 0.4 ms late, never early: the last frame then still covers the last step.
      const int64_t jitter = static_cast<int64_t>(jitter_rng.below(400001));
      const int64_t logged = capture + static_cast<int64_t>(lat_ms * 1e6) + jitter -
                             opt.camera_clock_offset_ns;  // on the camera machine's clock
      char stem[16];
      std::snprintf(stem, sizeof stem, "%06zu", k);
      const std::string text = std::string("capture_ns") + '\0' + std::to_string(capture);
      write_png(cdir / "color" / (std::string(stem) + ".png"), bgr_of(v), text);
      write_png(cdir / "depth" / (std::string(stem) + ".png"), depth16_of(v), text);
      index << logged << ",color/" << stem << ".png,depth/" << stem << ".png\n";
    }
    index.flush();
    if (!index) throw std::runtime_error((cdir / "frames.csv").string() + ": cannot write");
  }
  json meta = {
      {"robot", "pmp_sim_panda"},
      {"joint_names", kJointNames},
      {"language", r.info.instruction},
      {"task", r.info.task},
      {"success", r.info.success},
      {"machines",
       {{"camera_pc", {{"clock_offset_ns", opt.camera_clock_offset_ns}, {"streams", streams}}}}},
      {"sim",
       {{"seed", r.info.seed},
        {"control_hz", kControlHz},
        {"steps", r.info.steps},
        {"camera_latency_ms", latency},
        {"depth_scale", kDepthScale},
        {"generator", "pmp sim demos"}}}};
  std::ofstream(tmp / "meta.json") << meta.dump(2) << '\n';
  for (const auto& entry : fs::recursive_directory_iterator(tmp))
    if (entry.is_regular_file() && entry.path().extension() != ".png") fsync_path(entry.path());
  fs::rename(tmp, dir);
}

// --- HDF5 (robomimic layout) ----------------------------------------------------------------

class H5Writer {
 public:
  explicit H5Writer(const fs::path& path) : path_(path) {
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
    file_ = H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
    if (file_ < 0) throw std::runtime_error(path.string() + ": cannot create the HDF5 file");
  }
  ~H5Writer() {
    if (file_ >= 0) H5Fclose(file_);
  }
  void close() {
    if (H5Fflush(file_, H5F_SCOPE_GLOBAL) < 0 || H5Fclose(file_) < 0)
      throw std::runtime_error(path_.string() + ": cannot finish the HDF5 file");
    file_ = -1;
  }
  void group(const std::string& name) {
    const hid_t g = H5Gcreate2(file_, name.c_str(), H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    if (g < 0) fail(name);
    H5Gclose(g);
  }
  void dataset(const std::string& name, hid_t type, const std::vector<hsize_t>& dims,
               const void* data) {
    const hid_t space = H5Screate_simple(int(dims.size()), dims.data(), nullptr);
    const hid_t d =
        H5Dcreate2(file_, name.c_str(), type, space, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    const bool ok = d >= 0 && H5Dwrite(d, type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data) >= 0;
    if (d >= 0) H5Dclose(d);
    H5Sclose(space);
    if (!ok) fail(name);
  }
  void string_attr(const std::string& object, const std::string& name, const std::string& value) {
    const hid_t type = H5Tcopy(H5T_C_S1);
    H5Tset_size(type, H5T_VARIABLE);
    H5Tset_cset(type, H5T_CSET_UTF8);
    const hid_t space = H5Screate(H5S_SCALAR);
    const hid_t a = H5Acreate_by_name(file_, object.c_str(), name.c_str(), type, space, H5P_DEFAULT,
                                      H5P_DEFAULT, H5P_DEFAULT);
    const char* p = value.c_str();
    const bool ok = a >= 0 && H5Awrite(a, type, &p) >= 0;
    if (a >= 0) H5Aclose(a);
    H5Sclose(space);
    H5Tclose(type);
    if (!ok) fail(object + " attribute " + name);
  }
  void int_attr(const std::string& object, const std::string& name, int64_t value) {
    const hid_t space = H5Screate(H5S_SCALAR);
    const hid_t a = H5Acreate_by_name(file_, object.c_str(), name.c_str(), H5T_STD_I64LE, space,
                                      H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    const bool ok = a >= 0 && H5Awrite(a, H5T_NATIVE_INT64, &value) >= 0;
    if (a >= 0) H5Aclose(a);
    H5Sclose(space);
    if (!ok) fail(object + " attribute " + name);
  }

 private:
  [[noreturn]] void fail(const std::string& what) {
    throw std::runtime_error(path_.string() + ": " + what + ": cannot write");
  }
  fs::path path_;
  hid_t file_ = -1;
};

constexpr double kZnear = 0.01, kZfar = 50.0, kExtent = 2.0;  // as in the scene's MJCF

void write_robomimic_demo(H5Writer& h5, const Record& r, const std::string& demo) {
  const std::string g = "/data/" + demo;
  const hsize_t n = r.actions.size();
  h5.group(g);
  h5.group(g + "/obs");
  h5.group(g + "/camera_poses");
  std::vector<double> actions, states, eef_pos, eef_quat, fingers, joints, width, rewards;
  std::vector<int64_t> dones;
  for (size_t k = 0; k < n; ++k) {
    actions.insert(actions.end(), r.actions[k].begin(), r.actions[k].end());
    states.insert(states.end(), r.sim[k].begin(), r.sim[k].end());
    const auto& p = r.eef[k];
    eef_pos.insert(eef_pos.end(), p.begin(), p.begin() + 3);
    eef_quat.insert(eef_quat.end(), {p[4], p[5], p[6], p[3]});  // robosuite: x y z w
    fingers.insert(fingers.end(), r.fingers[k].begin(), r.fingers[k].end());
    joints.insert(joints.end(), r.states[k].begin(), r.states[k].begin() + 7);
    width.push_back(r.states[k][7]);
    const bool last = k + 1 == n;
    rewards.push_back(last && r.info.success ? 1.0 : 0.0);
    dones.push_back(last ? 1 : 0);
  }
  h5.dataset(g + "/actions", H5T_NATIVE_DOUBLE, {n, 8}, actions.data());
  h5.dataset(g + "/states", H5T_NATIVE_DOUBLE, {n, hsize_t(r.sim.front().size())}, states.data());
  h5.dataset(g + "/rewards", H5T_NATIVE_DOUBLE, {n}, rewards.data());
  h5.dataset(g + "/dones", H5T_NATIVE_INT64, {n}, dones.data());
  h5.dataset(g + "/obs/robot0_eef_pos", H5T_NATIVE_DOUBLE, {n, 3}, eef_pos.data());
  h5.dataset(g + "/obs/robot0_eef_quat", H5T_NATIVE_DOUBLE, {n, 4}, eef_quat.data());
  h5.dataset(g + "/obs/robot0_gripper_qpos", H5T_NATIVE_DOUBLE, {n, 2}, fingers.data());
  h5.dataset(g + "/obs/robot0_joint_pos", H5T_NATIVE_DOUBLE, {n, 7}, joints.data());
  h5.dataset(g + "/obs/robot0_gripper_width", H5T_NATIVE_DOUBLE, {n, 1}, width.data());
  const double near = kZnear * kExtent, far = kZfar * kExtent;
  for (int c = 0; c < 3; ++c) {
    const std::string cam = kCameraNames[size_t(c)];
    const CameraView& v0 = r.frames.front()[size_t(c)];
    const hsize_t h = hsize_t(v0.height), w = hsize_t(v0.width);
    std::vector<uint8_t> rgb;
    std::vector<float> zbuf;
    std::vector<double> poses;
    for (size_t k = 0; k < n; ++k) {
      const CameraView& v = r.frames[k][size_t(c)];
      rgb.insert(rgb.end(), v.rgb.begin(), v.rgb.end());
      for (float z : v.depth)  // MuJoCo's depth buffer: 1 at the far plane (and where nothing is)
        zbuf.push_back(z <= 0 ? 1.0f
                              : static_cast<float>(std::clamp(
                                    (1.0 - near / double(z)) / (1.0 - near / far), 0.0, 1.0)));
      // Camera-to-world in MuJoCo's (OpenGL) camera axes, as data.cam_xmat gives them.
      auto T = v.camera_to_world;
      for (int row = 0; row < 3; ++row) {
        T[size_t(4 * row + 1)] = -T[size_t(4 * row + 1)];
        T[size_t(4 * row + 2)] = -T[size_t(4 * row + 2)];
      }
      poses.insert(poses.end(), T.begin(), T.end());
    }
    h5.dataset(g + "/obs/" + cam + "_image", H5T_NATIVE_UINT8, {n, h, w, 3}, rgb.data());
    h5.dataset(g + "/obs/" + cam + "_depth", H5T_NATIVE_FLOAT, {n, h, w, 1}, zbuf.data());
    h5.dataset(g + "/camera_poses/" + cam, H5T_NATIVE_DOUBLE, {n, 4, 4}, poses.data());
  }
  h5.int_attr(g, "num_samples", int64_t(n));
  h5.string_attr(g, "model_file", r.model_xml);
  h5.string_attr(g, "ep_meta",
                 json({{"lang", r.info.instruction},
                       {"task", r.info.task},
                       {"seed", r.info.seed},
                       {"success", r.info.success}})
                     .dump());
}

std::string quoted(const fs::path& p) {
  const std::string s = p.string();
  if (s.find_first_of(" '\"\\$`") == std::string::npos) return s;
  std::string q = "'";
  for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

}  // namespace

DemoReport generate_demos(const fs::path& out, const DemoOptions& opt) {
  if (opt.tasks.empty()) throw std::invalid_argument("sim demos: no tasks");
  for (const auto& t : opt.tasks) task_info(t);
  if (opt.episodes < 1) throw std::invalid_argument("sim demos: --episodes must be at least 1");
  if (opt.threads < 1) throw std::invalid_argument("sim demos: --threads must be at least 1");
  if (opt.attempts < 1) throw std::invalid_argument("sim demos: attempts must be at least 1");
  for (const auto& [cam, ms] : opt.latency_ms)
    if (!(ms >= 0 && ms < 1000 / kControlHz / 2))
      throw std::invalid_argument("sim demos: camera latency of " + cam + " must be 0.." +
                                  std::to_string(int(1000 / kControlHz / 2)) + " ms");
  const bool robomimic = opt.format == DumpFormat::kRobomimic;
  const auto start = std::chrono::steady_clock::now();
  fs::create_directories(out);
  struct Job {
    std::string task, name;
    int index;
  };
  std::vector<Job> jobs;
  for (const auto& t : opt.tasks)
    for (int i = 0; i < opt.episodes; ++i) {
      char name[64];
      std::snprintf(name, sizeof name, "%s_%04d", t.c_str(), i);
      jobs.push_back({t, name, i});
      if (!robomimic && fs::exists(out / name))
        throw std::runtime_error((out / name).string() +
                                 ": exists already (write the dump into a new folder)");
    }
  const fs::path h5_path = out / "demos.hdf5";
  if (robomimic && fs::exists(h5_path))
    throw std::runtime_error(h5_path.string() + ": exists already (write into a new folder)");

  DemoReport report;
  report.episodes.resize(jobs.size());
  std::vector<std::unique_ptr<Record>> pending(jobs.size());  // robomimic: finished, unwritten
  std::mutex mu;
  std::condition_variable cv;
  std::atomic<size_t> next{0};
  size_t finished = 0;
  std::string error;
  std::vector<size_t> finished_order;
  auto worker = [&] {
    std::map<std::string, std::unique_ptr<Env>> envs;
    try {
      for (size_t j; (j = next.fetch_add(1)) < jobs.size();) {
        {
          std::lock_guard<std::mutex> lock(mu);
          if (!error.empty()) return;
        }
        const Job& job = jobs[j];
        auto& env = envs[job.task];
        if (!env) {
          EnvOptions eo;
          eo.width = opt.width;
          eo.height = opt.height;
          eo.randomize_cameras = opt.randomize_cameras;
          env = std::make_unique<Env>(job.task, eo);
        }
        auto rec = std::make_unique<Record>();
        for (int a = 0; a < opt.attempts; ++a) {
          const uint64_t seed = opt.seed + uint64_t(job.index) + 1000003ull * uint64_t(a);
          *rec = record_episode(*env, seed, opt, robomimic);
          rec->info.attempts = a + 1;
          if (rec->info.success || opt.keep_failures) break;
        }
        rec->info.name = job.name;
        if (!robomimic)
          write_teleop(*rec, out / job.name, opt, kEpoch + int64_t(j) * 1'000'000'000'000);
        std::lock_guard<std::mutex> lock(mu);
        report.episodes[j] = rec->info;
        report.control_steps += rec->info.steps;
        if (robomimic) pending[j] = std::move(rec);
        ++finished;
        finished_order.push_back(j);
        cv.notify_all();
      }
    } catch (const std::exception& e) {
      std::lock_guard<std::mutex> lock(mu);
      if (error.empty()) error = e.what();
      cv.notify_all();
    }
  };
  std::vector<std::thread> threads;
  const int n_threads = std::min<int>(opt.threads, int(jobs.size()));
  for (int t = 1; t < n_threads; ++t) threads.emplace_back(worker);
  // The calling thread works too when alone; otherwise it reports progress and writes HDF5.
  std::unique_ptr<H5Writer> h5;
  const fs::path h5_tmp = out / ".demos.hdf5.tmp";
  if (robomimic) {
    h5 = std::make_unique<H5Writer>(h5_tmp);
    h5->group("/data");
  }
  size_t written = 0, reported = 0;
  auto drain = [&](std::unique_lock<std::mutex>& lock) {
    while (reported < finished_order.size()) {
      const size_t j = finished_order[reported++];
      if (opt.progress) {
        lock.unlock();
        opt.progress(reported, jobs.size(), jobs[j].name);
        lock.lock();
      }
    }
    while (robomimic && written < jobs.size() && pending[written]) {
      auto rec = std::move(pending[written]);
      lock.unlock();
      write_robomimic_demo(*h5, *rec, "demo_" + std::to_string(written));
      lock.lock();
      ++written;
    }
  };
  try {
    if (n_threads == 1) {
      worker();
      std::unique_lock<std::mutex> lock(mu);
      drain(lock);
    } else {
      std::unique_lock<std::mutex> lock(mu);
      while (error.empty() && (finished < jobs.size() || reported < finished_order.size() ||
                               (robomimic && written < jobs.size()))) {
        drain(lock);
        if (finished < jobs.size() && error.empty()) cv.wait(lock);
      }
    }
  } catch (const std::exception& e) {
    std::lock_guard<std::mutex> lock(mu);
    if (error.empty()) error = e.what();
  }
  for (auto& t : threads) t.join();
  if (!error.empty()) {
    h5.reset();
    if (robomimic) fs::remove(h5_tmp);
    throw std::runtime_error(error);
  }
  for (size_t j = 0; j < report.episodes.size(); ++j)
    if (robomimic) report.episodes[j].name = "demo_" + std::to_string(j);

  const std::string size = std::to_string(opt.width) + "x" + std::to_string(opt.height);
  if (robomimic) {
    json env_args = {{"env_name", opt.tasks.size() == 1 ? opt.tasks.front() : "pmp_sim"},
                     {"type", 1},
                     {"env_kwargs",
                      {{"control_freq", kControlHz},
                       {"camera_names", kCameraNames},
                       {"camera_heights", opt.height},
                       {"camera_widths", opt.width}}}};
    h5->string_attr("/data", "env_args", env_args.dump());
    h5->int_attr("/data", "total", report.control_steps);
    h5->close();
    fsync_path(h5_tmp);
    fs::rename(h5_tmp, h5_path);
    // The camera file: intrinsics from fovy, per-step poses from camera_poses/<cam>.
    Env probe(opt.tasks.front(), {});
    json cams = json::object();
    for (int c = 0; c < 3; ++c) {
      const std::string cam = kCameraNames[size_t(c)];
      cams[cam] = {{"width", opt.width},
                   {"height", opt.height},
                   {"fovy_deg", probe.impl().m->cam_fovy[probe.impl().cams[size_t(c)]]},
                   {"extrinsics_key", "camera_poses/" + cam}};
    }
    write_text_atomic(out / "cameras.json", json({{"cameras", cams}}).dump(2) + "\n");
    report.output = h5_path;
    report.ingest_command = "pmp ingest robomimic " + quoted(h5_path) + " OUT --cameras " +
                            quoted(out / "cameras.json") +
                            " --state-keys robot0_joint_pos,robot0_gripper_width";
  } else {
    report.output = out;
    std::string latency;
    for (const char* cam : kCameraNames) {
      const double ms = opt.latency_ms.count(cam) ? opt.latency_ms.at(cam) : 0.0;
      latency += (latency.empty() ? "" : ",") + std::string(cam) + "=" + number_9g(ms) + "ms";
    }
    report.ingest_command = "pmp ingest teleop " + quoted(out) + " OUT --rate " +
                            number_9g(kControlHz) + " --latency " + latency;
  }
  report.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

void write_views_png(const Env& env, const fs::path& out, int scale) {
  const Env::Impl& e = env.impl();
  const int h = e.opt.height, w = e.opt.width;
  if (scale <= 0) scale = std::max(1, (256 + h - 1) / h);
  std::vector<cv::Mat> columns;
  for (int c = 0; c < 3; ++c) {
    const CameraView v = e.view(c);
    cv::Mat rgb = bgr_of(v);
    // plot's depth colouring, the one `pmp render` uses: turbo at round(255 * t) over the
    // valid range, misses masked black. It replaced a local truncated 1 + 254 * t (0 kept for
    // "no hit"), so colours shift by at most one turbo step.
    const std::optional<plot::DepthRange> range = plot::valid_depth_range(v.depth);
    const float lo = range ? range->lo : 0.0f, hi = range ? range->hi : 0.0f;
    const cv::Mat depth = bgr_of(plot::depth_image(v.depth, w, h, lo, hi));
    cv::Mat column;
    cv::vconcat(rgb, depth, column);
    cv::resize(column, column, {}, scale, scale, cv::INTER_NEAREST);
    const double font = 0.4 + 0.1 * std::min(scale, 4);
    cv::putText(column, v.name, {4, int(16 * font / 0.5)}, cv::FONT_HERSHEY_SIMPLEX, font,
                cv::Scalar(255, 255, 255), 1, cv::LINE_AA);
    char caption[64];
    std::snprintf(caption, sizeof caption, "%.2f-%.2f m", lo, hi);
    cv::putText(column, caption, {4, column.rows - 6}, cv::FONT_HERSHEY_SIMPLEX, font,
                cv::Scalar(255, 255, 255), 1, cv::LINE_AA);
    columns.push_back(column);
  }
  cv::Mat picture;
  cv::hconcat(columns, picture);
  const fs::path tmp = out.parent_path() / ("." + out.filename().string() + ".tmp.png");
  write_png(tmp, picture);
  fsync_path(tmp);
  fs::rename(tmp, out);
}

}  // namespace pmp::sim
