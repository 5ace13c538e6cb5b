// CALVIN ingest: the zip, .npy and pickle readers, the camera models and the conversion of a
// split folder written by NumPy itself (tests/ingest/fixtures/make_calvin.py).
#include "pmp/ingest/calvin.hpp"

#include <gtest/gtest.h>
#include <zlib.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <numbers>
#include <string>
#include <vector>

#include "pickle_reader.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/formats/npy.hpp"
#include "pmp/ingest/driver.hpp"
#include "test_support.hpp"
#include "tools/pmp_runner.hpp"
#include "zip_reader.hpp"

namespace pmp::ingest {
namespace {

namespace fs = std::filesystem;
using formats::Dataset;

constexpr const char* kPython = "/usr/bin/python3";

std::vector<uint8_t> read_bytes(const fs::path& p) {
  std::vector<uint8_t> out;
  EXPECT_TRUE(read_file_bytes(p, out).ok()) << p;
  return out;
}

/// The split written once for the whole suite, with expected values and bad variants.
class CalvinFixture : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new testing::TempDir();
    const std::string cmd = std::string(kPython) + " " + testing::quote(PMP_CALVIN_FIXTURE) + " " +
                            testing::quote((dir_->path() / "split").string()) +
                            " --expected --variants --lengths 6,5,7 >/dev/null";
    ok_ = std::system(cmd.c_str()) == 0;
    if (ok_) {
      std::ifstream in(dir_->path() / "split" / "expected" / "info.json");
      info_ = nlohmann::json::parse(in);
    }
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  void SetUp() override {
    if (!ok_) GTEST_SKIP() << kPython << " with numpy is needed to write the CALVIN fixture";
  }

  static fs::path split(const std::string& variant = "") {
    return variant.empty() ? dir_->path() / "split" : dir_->path() / "split" / variant;
  }
  static fs::path frame_file(int64_t id) {
    char name[64];
    std::snprintf(name, sizeof name, "episode_%07lld.npz", static_cast<long long>(id));
    return split() / name;
  }
  /// Expected stored bytes of `key` in frame `id` (uint8 or float32, C order).
  static std::vector<uint8_t> expected(int64_t id, const std::string& key) {
    const auto all = read_bytes(split() / "expected" / (std::to_string(id) + ".bin"));
    size_t offset = 0;
    for (const auto& k : info_["keys"]) {
      const size_t n = key_bytes(k.get<std::string>());
      if (k == key) return {all.begin() + offset, all.begin() + offset + n};
      offset += n;
    }
    ADD_FAILURE() << "no key " << key;
    return {};
  }
  static size_t key_bytes(const std::string& k) {
    const int sh = info_["static"][0], sw = info_["static"][1];
    const int gh = info_["gripper"][0], gw = info_["gripper"][1];
    if (k == "rgb_static") return size_t(sh) * sw * 3;
    if (k == "rgb_gripper") return size_t(gh) * gw * 3;
    if (k == "depth_static") return size_t(sh) * sw * 4;
    if (k == "depth_gripper") return size_t(gh) * gw * 4;
    if (k == "robot_obs") return 15 * 4;
    if (k == "scene_obs") return 24 * 4;
    return 7 * 4;  // actions, rel_actions
  }
  /// A frame id whose info entry satisfies `pred`.
  template <class Pred>
  static int64_t find_frame(Pred pred) {
    for (const auto& f : info_["frames"])
      if (pred(f)) return f["id"];
    ADD_FAILURE() << "fixture lacks such a frame";
    return -1;
  }

  static pmp::Result<IngestSummary> ingest(const CalvinOptions& options, const fs::path& out,
                                           bool skip_bad = false, int threads = 2) {
    auto source = make_calvin_source(options);
    if (!source.ok()) return source.status();
    IngestOptions io;
    io.threads = threads;
    io.skip_bad = skip_bad;
    return run_ingest(**source, out, io);
  }

  static testing::TempDir* dir_;
  static bool ok_;
  static nlohmann::json info_;
};
testing::TempDir* CalvinFixture::dir_ = nullptr;
bool CalvinFixture::ok_ = false;
nlohmann::json CalvinFixture::info_;

// --- Zip ---------------------------------------------------------------------------------------

using ZipTest = CalvinFixture;

TEST_F(ZipTest, ReadsStoredAndDeflatedMembers) {
  for (bool compressed : {false, true}) {
    const int64_t id = find_frame([&](const nlohmann::json& f) {
      return f["compressed"] == compressed && f["fortran"].empty() && f["float64"].empty();
    });
    const auto bytes = read_bytes(frame_file(id));
    auto zip = ZipArchive::parse(bytes, "frame");
    ASSERT_TRUE(zip.ok()) << zip.status().message;
    ASSERT_EQ(zip->members().size(), 8u);
    const ZipMember* m = zip->find("rgb_static.npy");
    ASSERT_NE(m, nullptr);
    EXPECT_EQ(m->method, compressed ? 8 : 0);
    std::vector<uint8_t> member;
    ASSERT_TRUE(zip->extract(*m, member).ok());
    auto npy = formats::parse_npy(member, "rgb_static");
    ASSERT_TRUE(npy.ok()) << npy.status().message;
    const auto want = expected(id, "rgb_static");
    ASSERT_EQ(npy->data.size(), want.size());
    EXPECT_EQ(0, std::memcmp(npy->data.data(), want.data(), want.size()));
  }
}

/// Every prefix of an archive, and every single-byte corruption, is an error or (for bytes the
/// reader does not depend on) a success — never a crash, a hang or an out-of-bounds read.
TEST_F(ZipTest, TruncatedAndCorruptArchivesAreErrors) {
  const int64_t id = find_frame([](const nlohmann::json& f) { return f["compressed"] == true; });
  const auto bytes = read_bytes(frame_file(id));
  auto extract_all = [](std::span<const uint8_t> b) {
    auto zip = ZipArchive::parse(b, "f");
    if (!zip.ok()) return zip.status();
    std::vector<uint8_t> out;
    for (const auto& m : zip->members()) PMP_RETURN_IF_ERROR(zip->extract(m, out));
    return pmp::OkStatus();
  };
  ASSERT_TRUE(extract_all(bytes).ok());
  for (size_t n = 0; n < bytes.size(); ++n) {
    std::vector<uint8_t> prefix(bytes.begin(),
                                bytes.begin() + n);  // exact size: ASan sees reads past
    EXPECT_FALSE(extract_all(prefix).ok()) << "prefix of " << n << " bytes";
  }
  size_t errors = 0;
  for (size_t i = 0; i < bytes.size(); ++i) {
    auto copy = bytes;
    copy[i] ^= 0xA5;
    errors += !extract_all(copy).ok();
  }
  // Member data is CRC-checked, so nearly every flip is caught (not timestamps and the like).
  EXPECT_GT(errors, bytes.size() * 8 / 10);
}

/// Builds a one-member stored archive whose central directory uses ZIP64 fields and a ZIP64
/// end record, as archives past 4 GiB or 65535 entries do.
std::vector<uint8_t> zip64_archive(const std::string& name, const std::string& data) {
  std::vector<uint8_t> z;
  auto u16 = [&](uint32_t v) { z.push_back(v & 0xff), z.push_back((v >> 8) & 0xff); };
  auto u32 = [&](uint32_t v) { u16(v & 0xffff), u16(v >> 16); };
  auto u64 = [&](uint64_t v) { u32(uint32_t(v)), u32(uint32_t(v >> 32)); };
  const uint32_t crc = crc32(0, reinterpret_cast<const Bytef*>(data.data()), uInt(data.size()));
  // Local header with ZIP64 sizes.
  u32(0x04034b50), u16(45), u16(0), u16(0), u16(0), u16(0), u32(crc), u32(0xFFFFFFFF),
      u32(0xFFFFFFFF), u16(uint32_t(name.size())), u16(20);
  z.insert(z.end(), name.begin(), name.end());
  u16(1), u16(16), u64(data.size()), u64(data.size());
  z.insert(z.end(), data.begin(), data.end());
  const uint64_t dir = z.size();
  u32(0x02014b50), u16(45), u16(45), u16(0), u16(0), u16(0), u16(0), u32(crc), u32(0xFFFFFFFF),
      u32(0xFFFFFFFF), u16(uint32_t(name.size())), u16(28), u16(0), u16(0), u16(0), u32(0),
      u32(0xFFFFFFFF);
  z.insert(z.end(), name.begin(), name.end());
  u16(1), u16(24), u64(data.size()), u64(data.size()), u64(0);
  const uint64_t dir_size = z.size() - dir, z64 = z.size();
  u32(0x06064b50), u64(44), u16(45), u16(45), u32(0), u32(0), u64(1), u64(1), u64(dir_size),
      u64(dir);
  u32(0x07064b50), u32(0), u64(z64), u32(1);
  u32(0x06054b50), u16(0), u16(0), u16(0xFFFF), u16(0xFFFF), u32(0xFFFFFFFF), u32(0xFFFFFFFF),
      u16(0);
  return z;
}

TEST(ZipReader, ReadsZip64Records) {
  const auto z = zip64_archive("a.npy", "hello zip64");
  auto zip = ZipArchive::parse(z, "z64");
  ASSERT_TRUE(zip.ok()) << zip.status().message;
  ASSERT_EQ(zip->members().size(), 1u);
  EXPECT_EQ(zip->members()[0].size, 11u);
  std::vector<uint8_t> out;
  ASSERT_TRUE(zip->extract(zip->members()[0], out).ok());
  EXPECT_EQ(std::string(out.begin(), out.end()), "hello zip64");
  for (size_t n = 0; n < z.size(); ++n) {
    std::vector<uint8_t> prefix(z.begin(), z.begin() + n);
    auto p = ZipArchive::parse(prefix, "z64");
    if (p.ok() && !p->members().empty()) {
      EXPECT_FALSE(p->extract(p->members()[0], out).ok()) << n;
    }
  }
}

// --- Pickle ------------------------------------------------------------------------------------

using PickleTest = CalvinFixture;

std::span<const uint8_t> pickle_part(const std::vector<uint8_t>& file) {
  auto v = formats::parse_npy(file, "ann");
  EXPECT_TRUE(v.ok());
  return v.ok() ? v->data : std::span<const uint8_t>();
}

TEST_F(PickleTest, ReadsNumpysAnnotationDict) {
  const auto file = read_bytes(split() / "lang_annotations" / "auto_lang_ann.npy");
  auto doc = pickle::parse(pickle_part(file), "ann");
  ASSERT_TRUE(doc.ok()) << doc.status().message;
  ASSERT_EQ(doc->root->kind, pickle::Kind::kArray);
  ASSERT_EQ(doc->root->items.size(), 1u);
  const pickle::Object* d = doc->root->items[0];
  const pickle::Object* ann = d->get("language") ? d->get("language")->get("ann") : nullptr;
  ASSERT_NE(ann, nullptr);
  ASSERT_EQ(ann->items.size(), info_["annotations"].size());
  for (size_t i = 0; i < ann->items.size(); ++i)
    EXPECT_EQ(ann->items[i]->text, info_["annotations"][i]["text"].get<std::string>());
  const pickle::Object* emb = d->get("language")->get("emb");
  ASSERT_NE(emb, nullptr);
  EXPECT_EQ(emb->describe(), "numpy array <f4 (4, 1, 384)");
  const pickle::Object* indx = d->get("info")->get("indx");
  EXPECT_EQ(indx->items[0]->items[0]->kind, pickle::Kind::kInt);  // a numpy int64 scalar
  EXPECT_EQ(indx->items[0]->items[0]->integer, info_["annotations"][0]["first"].get<int64_t>());
}

TEST_F(PickleTest, ReadsProtocols2To5) {
  for (int protocol : {2, 4, 5}) {
    const fs::path out = dir_->path() / ("p" + std::to_string(protocol) + ".pkl");
    const std::string cmd =
        std::string(kPython) +
        " -c \"import numpy as np, pickle, sys; a = np.arange(6, "
        "dtype=np.float64).reshape(2, 3); d = {'a': a, 'f': np.asfortranarray(a), 'i': "
        "np.int64(-7), 'l': [1, 2.5, 'x', b'y', None, True, (3,)], 'big': 2**40}; "
        "open(sys.argv[1], 'wb').write(pickle.dumps(d, protocol=" +
        std::to_string(protocol) + "))\" " + testing::quote(out.string());
    ASSERT_EQ(std::system(cmd.c_str()), 0);
    const auto bytes = read_bytes(out);
    auto doc = pickle::parse(bytes, "p");
    ASSERT_TRUE(doc.ok()) << protocol << ": " << doc.status().message;
    const pickle::Object* r = doc->root;
    for (const char* key : {"a", "f"}) {
      const pickle::Object* a = r->get(key);
      ASSERT_NE(a, nullptr);
      auto v = formats::make_npy_view(
          a->descr, a->shape, a->fortran_order,
          {reinterpret_cast<const uint8_t*>(a->data.data()), a->data.size()}, key);
      ASSERT_TRUE(v.ok()) << v.status().message;
      std::vector<double> c(6);
      ASSERT_TRUE(formats::npy_convert(*v, formats::DType::kFloat64, c.data(), 48, key).ok());
      EXPECT_EQ(c, (std::vector<double>{0, 1, 2, 3, 4, 5})) << protocol << " " << key;
    }
    EXPECT_EQ(r->get("i")->integer, -7);
    EXPECT_EQ(r->get("big")->integer, int64_t{1} << 40);
    const auto& l = r->get("l")->items;
    ASSERT_EQ(l.size(), 7u);
    EXPECT_EQ(l[1]->real, 2.5);
    EXPECT_EQ(l[2]->text, "x");
    EXPECT_EQ(l[3]->kind, pickle::Kind::kBytes);
    EXPECT_EQ(l[5]->boolean, true);
  }
}

TEST_F(PickleTest, RefusesCodeAndSurvivesDamage) {
  const auto evil = read_bytes(split("bad_pickle") / "lang_annotations" / "auto_lang_ann.npy");
  auto doc = pickle::parse(pickle_part(evil), "ann");
  ASSERT_FALSE(doc.ok());
  EXPECT_NE(doc.status().message.find("refusing global 'posix.system'"), std::string::npos)
      << doc.status().message;

  const auto file = read_bytes(split() / "lang_annotations" / "auto_lang_ann.npy");
  const auto good = pickle_part(file);
  for (size_t n = 0; n < good.size(); n += 2) {  // every other length keeps ASan runs short
    std::vector<uint8_t> prefix(good.begin(), good.begin() + n);
    EXPECT_FALSE(pickle::parse(prefix, "ann").ok()) << n;
  }
  for (size_t i = 0; i < good.size(); i += 5) {
    std::vector<uint8_t> copy(good.begin(), good.end());
    copy[i] ^= 0x5A;
    (void)pickle::parse(copy, "ann");  // must not crash, leak or hang
  }
  // Self-reference and deep nesting are plain data for the arena.
  const std::vector<uint8_t> cycle = {0x80, 2, ']', 'q', 0, 'h', 0, 'a', '.'};
  auto c = pickle::parse(cycle, "cycle");
  ASSERT_TRUE(c.ok()) << c.status().message;
  EXPECT_EQ(c->root->items[0], c->root);
  std::vector<uint8_t> deep = {0x80, 2};
  for (int i = 0; i < 50000; ++i) deep.push_back(']');
  for (int i = 0; i < 49999; ++i) deep.push_back('a');
  deep.push_back('.');
  EXPECT_TRUE(pickle::parse(deep, "deep").ok());
  pickle::Limits small;
  small.max_objects = 1000;
  EXPECT_FALSE(pickle::parse(deep, "deep", small).ok());
}

// --- Cameras -----------------------------------------------------------------------------------

/// Pixel of world point `p` for camera-to-world `pose` (OpenCV axes) and intrinsics `k`.
std::array<double, 3> project(const Pose& pose, const formats::Intrinsics& k, const Vec3& p) {
  const Pose w2c = inverse_rigid(pose);
  double c[3];
  for (int r = 0; r < 3; ++r)
    c[r] = w2c[4 * r] * p[0] + w2c[4 * r + 1] * p[1] + w2c[4 * r + 2] * p[2] + w2c[4 * r + 3];
  return {k.fx * c[0] / c[2] + k.cx, k.fy * c[1] / c[2] + k.cy, c[2]};
}

TEST(CalvinCameras, StaticCameraLooksAtItsTargetWithUpUp) {
  const CalvinStaticCamera cam;
  const auto k = calvin_intrinsics(cam.fov_deg, 200, 200);
  EXPECT_DOUBLE_EQ(k.fx, 200 / (2 * std::tan(5 * std::numbers::pi / 180)));
  EXPECT_DOUBLE_EQ(k.fy, k.fx);
  EXPECT_EQ(k.cx, 100);
  EXPECT_EQ(k.cy, 100);
  EXPECT_EQ(calvin_intrinsics(10, 201, 199).cx, 100);  // integer centre W // 2
  EXPECT_EQ(calvin_intrinsics(10, 201, 199).cy, 99);
  const Pose pose = calvin_static_pose(cam);
  EXPECT_DOUBLE_EQ(pose[3], cam.look_from[0]);
  EXPECT_DOUBLE_EQ(pose[7], cam.look_from[1]);
  EXPECT_DOUBLE_EQ(pose[11], cam.look_from[2]);
  const auto centre = project(pose, k, cam.look_at);
  EXPECT_NEAR(centre[0], 100, 1e-9);
  EXPECT_NEAR(centre[1], 100, 1e-9);
  EXPECT_GT(centre[2], 0);  // in front of the camera
  // A point above the target (along up) appears above the centre: smaller row, same column
  // (up is orthogonal to the viewing direction up to CALVIN's rounding).
  const Vec3 above{cam.look_at[0] + 0.05 * cam.up[0], cam.look_at[1] + 0.05 * cam.up[1],
                   cam.look_at[2] + 0.05 * cam.up[2]};
  const auto a = project(pose, k, above);
  EXPECT_LT(a[1], 100 - 10);
  EXPECT_NEAR(a[0], 100, 0.5);
  // Rotation part is orthonormal and right-handed.
  const double det = pose[0] * (pose[5] * pose[10] - pose[6] * pose[9]) -
                     pose[1] * (pose[4] * pose[10] - pose[6] * pose[8]) +
                     pose[2] * (pose[4] * pose[9] - pose[5] * pose[8]);
  EXPECT_NEAR(det, 1, 1e-12);
}

TEST(CalvinCameras, GripperPoseFollowsTheRobotState) {
  // TCP at p with zero Euler angles: the hand frame is the world's axes, 0.14 m above... below
  // the TCP along z; gripper_cam sits at hand + (-0.1, 0, 0), rotated by rpy (1.3, 0, -1.57).
  const Vec3 p{0.3, -0.1, 0.5};
  const Pose pose = calvin_gripper_pose(p, {0, 0, 0}, calvin_gripper_hand_eye());
  EXPECT_NEAR(pose[3], 0.3 - 0.1, 1e-12);
  EXPECT_NEAR(pose[7], -0.1, 1e-12);
  EXPECT_NEAR(pose[11], 0.5 - 0.14, 1e-12);
  // R_link = Rz(-1.57) Rx(1.3), by hand.
  const double cz = std::cos(-1.57), sz = std::sin(-1.57), cx = std::cos(1.3), sx = std::sin(1.3);
  const double link[3][3] = {{cz, -sz * cx, sz * sx}, {sz, cz * cx, -cz * sx}, {0, sx, cx}};
  for (int r = 0; r < 3; ++r) {
    EXPECT_NEAR(pose[4 * r + 0], -link[r][0], 1e-12);  // right = -x_link
    EXPECT_NEAR(pose[4 * r + 1], link[r][2], 1e-12);   // down = z_link (up = -z_link)
    EXPECT_NEAR(pose[4 * r + 2], link[r][1], 1e-12);   // forward = y_link
  }
  // A rotated TCP carries the camera with it: the offset from the TCP turns with it.
  const Vec3 e{0.4, -0.7, 2.1};
  const Pose moved = calvin_gripper_pose(p, e, calvin_gripper_hand_eye());
  const Rotation r = rotation_from_euler_xyz(e[0], e[1], e[2]);
  const double off[3] = {-0.1, 0, -0.14};
  for (int i = 0; i < 3; ++i)
    EXPECT_NEAR(moved[4 * i + 3],
                p[i] + r[3 * i] * off[0] + r[3 * i + 1] * off[1] + r[3 * i + 2] * off[2], 1e-12);
}

// --- Conversion --------------------------------------------------------------------------------

using CalvinIngest = CalvinFixture;

template <class T>
std::vector<T> as_vector(const formats::Array& a) {
  auto s = a.as<T>();
  return {s.begin(), s.end()};
}

TEST_F(CalvinIngest, ConvertsEveryStreamBitExactly) {
  testing::TempDir out;
  CalvinOptions o;
  o.split_dir = split();
  auto summary = ingest(o, out / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  EXPECT_EQ(summary->episodes_written, 3);
  EXPECT_EQ(summary->frames_written, 18);
  auto ds = Dataset::open(out / "ds");
  ASSERT_TRUE(ds.ok()) << ds.status().message;
  const auto& eps = (*ds)->episodes();
  ASSERT_EQ(eps.size(), 3u);
  const int sh = info_["static"][0], sw = info_["static"][1];
  const int gh = info_["gripper"][0], gw = info_["gripper"][1];
  EXPECT_EQ((*ds)->stream("rgb/static")->shape, (std::vector<int64_t>{sh, sw, 3}));
  EXPECT_EQ((*ds)->stream("depth/gripper")->shape, (std::vector<int64_t>{gh, gw}));
  EXPECT_EQ((*ds)->stream("state")->shape, (std::vector<int64_t>{15}));
  EXPECT_EQ((*ds)->manifest().attrs["source"], "calvin");

  float static_pose[16];
  pose_to_float(calvin_static_pose({}), static_pose);
  const std::map<std::string, std::string> stream_of = {
      {"rgb_static", "rgb/static"},     {"rgb_gripper", "rgb/gripper"},
      {"depth_static", "depth/static"}, {"depth_gripper", "depth/gripper"},
      {"actions", "actions"},           {"rel_actions", "rel_actions"},
      {"robot_obs", "state"},           {"scene_obs", "scene_obs"}};
  for (size_t e = 0; e < 3; ++e) {
    const int64_t first = info_["episodes"][e][0], last = info_["episodes"][e][1];
    // ep_start_end_ids' end is inclusive: the episode holds last - first + 1 frames.
    ASSERT_EQ(eps[e].num_steps, last - first + 1) << e;
    EXPECT_EQ(eps[e].key, "frames_" + std::string(frame_file(first).stem().string()).substr(8) +
                              "-" + frame_file(last).stem().string().substr(8));
    EXPECT_EQ(eps[e].metadata["frame_first"], first);
    EXPECT_EQ(eps[e].metadata["frame_last"], last);
    EXPECT_EQ(eps[e].metadata["ep_start_end_ids_row"], e);
    ASSERT_EQ(eps[e].cameras.count("static"), 1u);
    EXPECT_EQ(eps[e].cameras.at("static"), calvin_intrinsics(10, sw, sh));
    EXPECT_EQ(eps[e].cameras.at("gripper"), calvin_intrinsics(75, gw, gh));
    for (const auto& [key, stream] : stream_of) {
      auto a = (*ds)->read_array(static_cast<int64_t>(e), stream);
      ASSERT_TRUE(a.ok()) << a.status().message;
      const size_t step = a->bytes.size() / size_t(eps[e].num_steps);
      for (int64_t s = 0; s < eps[e].num_steps; ++s) {
        const auto want = expected(first + s, key);
        ASSERT_EQ(want.size(), step) << key;
        EXPECT_EQ(0, std::memcmp(a->bytes.data() + size_t(s) * step, want.data(), step))
            << key << " frame " << first + s;
      }
    }
    auto ts = (*ds)->read_array(static_cast<int64_t>(e), "timestamp");
    auto xs = (*ds)->read_array(static_cast<int64_t>(e), "extrinsics/static");
    auto xg = (*ds)->read_array(static_cast<int64_t>(e), "extrinsics/gripper");
    ASSERT_TRUE(ts.ok() && xs.ok() && xg.ok());
    for (int64_t s = 0; s < eps[e].num_steps; ++s) {
      EXPECT_EQ(ts->as<int64_t>()[size_t(s)], std::llround((first + s) * 1e9 / 30));
      EXPECT_EQ(0, std::memcmp(xs->as<float>().data() + 16 * s, static_pose, 64));
      const auto obs = expected(first + s, "robot_obs");
      float o6[6];
      std::memcpy(o6, obs.data(), sizeof o6);
      const Pose g = calvin_gripper_pose({o6[0], o6[1], o6[2]}, {o6[3], o6[4], o6[5]},
                                         calvin_gripper_hand_eye());
      for (int i = 0; i < 16; ++i)
        EXPECT_NEAR(xg->as<float>()[size_t(16 * s + i)], g[size_t(i)], 2e-6);
    }
  }
  // float64 frames are recorded as rounded.
  const int64_t f64 = find_frame([](const nlohmann::json& f) { return !f["float64"].empty(); });
  bool noted = false;
  for (const auto& ep : eps)
    if (ep.metadata["frame_first"] <= f64 && f64 <= ep.metadata["frame_last"])
      noted = ep.metadata["float64_rounded_to_float32"].size() == 3;
  EXPECT_TRUE(noted);

  // Language: windows in episode-local steps with exclusive ends, and their embeddings.
  const auto emb = read_bytes(split() / "expected" / "emb.bin");
  const auto& anns = info_["annotations"];
  size_t found = 0;
  for (size_t i = 0; i < anns.size(); ++i) {
    const int64_t a = anns[i]["first"], b = anns[i]["last"];
    for (size_t e = 0; e < 3; ++e) {
      const int64_t first = info_["episodes"][e][0], last = info_["episodes"][e][1];
      if (a < first || b > last) continue;
      bool hit = false;
      for (const auto& seg : eps[e].language)
        if (seg.text == anns[i]["text"]) {
          hit = true;
          EXPECT_EQ(seg.start, a - first);
          EXPECT_EQ(seg.end, b - first + 1);
          EXPECT_EQ(seg.task, anns[i]["task"]);
          ASSERT_EQ(seg.embedding.size(), 384u);
          EXPECT_EQ(0, std::memcmp(seg.embedding.data(), emb.data() + i * 384 * 4, 384 * 4));
        }
      EXPECT_TRUE(hit) << anns[i]["text"];
      ++found;
    }
  }
  EXPECT_EQ(found, anns.size());
  EXPECT_EQ(eps[0].language.size(), 2u);
}

TEST_F(CalvinIngest, FrameRangeCutsEpisodesAndLanguage) {
  testing::TempDir out;
  const int64_t first0 = info_["episodes"][0][0], first1 = info_["episodes"][1][0];
  CalvinOptions o;
  o.split_dir = split();
  o.frames_begin = first0 + 2;
  o.frames_end = first1 + 3;  // exclusive
  auto summary = ingest(o, out / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(out / "ds");
  ASSERT_TRUE(ds.ok());
  const auto& eps = (*ds)->episodes();
  ASSERT_EQ(eps.size(), 2u);
  EXPECT_EQ(eps[0].num_steps, 6 - 2);
  EXPECT_EQ(eps[0].metadata["frame_first"], first0 + 2);
  EXPECT_EQ(eps[1].num_steps, 3);
  auto rgb = (*ds)->read_array(1, "rgb/gripper");
  ASSERT_TRUE(rgb.ok());
  const auto want = expected(first1 + 2, "rgb_gripper");
  EXPECT_EQ(0, std::memcmp(rgb->bytes.data() + 2 * want.size(), want.data(), want.size()));
  // Inclusive windows [first0+1, first0+3] and [first0, first0+5] cut to frames from
  // first0+2: local [0, 2) and [0, 4); [first1+1, first1+3] cut to first1+3: local [1, 3).
  const auto& anns = info_["annotations"];
  auto segment = [&](size_t e, size_t a) {
    for (const auto& seg : eps[e].language)
      if (seg.text == anns[a]["text"]) return std::pair{seg.start, seg.end};
    return std::pair<int64_t, int64_t>{-1, -1};
  };
  ASSERT_EQ(eps[0].language.size(), 2u);
  EXPECT_EQ(segment(0, 0), (std::pair<int64_t, int64_t>{0, 2}));
  EXPECT_EQ(segment(0, 3), (std::pair<int64_t, int64_t>{0, 4}));
  ASSERT_EQ(eps[1].language.size(), 1u);
  EXPECT_EQ(segment(1, 1), (std::pair<int64_t, int64_t>{1, 3}));
  EXPECT_EQ(summary->warnings.size(), 3u);
}

TEST_F(CalvinIngest, AnnotatedOnlyMakesOneEpisodePerWindow) {
  testing::TempDir out;
  CalvinOptions o;
  o.split_dir = split();
  o.annotated_only = true;
  auto summary = ingest(o, out / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(out / "ds");
  ASSERT_TRUE(ds.ok());
  const auto& anns = info_["annotations"];
  const auto& eps = (*ds)->episodes();
  ASSERT_EQ(eps.size(), anns.size());
  for (size_t i = 0; i < anns.size(); ++i) {
    const int64_t a = anns[i]["first"], b = anns[i]["last"];
    EXPECT_EQ(eps[i].num_steps, b - a + 1);
    ASSERT_EQ(eps[i].language.size(), 1u);
    EXPECT_EQ(eps[i].language[0].start, 0);
    EXPECT_EQ(eps[i].language[0].end, b - a + 1);
    EXPECT_EQ(eps[i].language[0].text, anns[i]["text"]);
    EXPECT_EQ(eps[i].metadata["annotation_index"], i);
    auto st = (*ds)->read_array(static_cast<int64_t>(i), "state");
    ASSERT_TRUE(st.ok());
    const auto want = expected(b, "robot_obs");
    EXPECT_EQ(0, std::memcmp(st->bytes.data() + st->bytes.size() - want.size(), want.data(),
                             want.size()));
  }
}

TEST_F(CalvinIngest, CameraFileAndFlagsOverrideTheDefaults) {
  testing::TempDir out;
  CalvinOptions o;
  o.split_dir = split();
  o.gripper_camera.fov_deg = 60;
  CameraParams s;
  s.camera_to_world = identity_pose();
  s.fovy_deg = 20;
  o.camera_file["static"] = s;
  auto summary = ingest(o, out / "ds");
  ASSERT_TRUE(summary.ok()) << summary.status().message;
  auto ds = Dataset::open(out / "ds");
  ASSERT_TRUE(ds.ok());
  const auto& ep = (*ds)->episodes()[0];
  const int sh = info_["static"][0], sw = info_["static"][1];
  const int gh = info_["gripper"][0], gw = info_["gripper"][1];
  EXPECT_NEAR(ep.cameras.at("static").fy, 0.5 * sh / std::tan(10 * std::numbers::pi / 180), 1e-9);
  EXPECT_EQ(ep.cameras.at("gripper"), calvin_intrinsics(60, gw, gh));
  auto xs = (*ds)->read_array(0, "extrinsics/static");
  ASSERT_TRUE(xs.ok());
  for (int i = 0; i < 16; ++i) EXPECT_EQ(xs->as<float>()[size_t(i)], i % 5 == 0 ? 1.f : 0.f);
  (void)sw;

  o.camera_file.clear();
  o.camera_file["wrist"] = CameraParams{};
  EXPECT_FALSE(make_calvin_source(o).ok());  // CALVIN has no camera 'wrist'
}

struct BadCase {
  const char* variant;
  const char* message;  ///< part of the error
  bool per_episode;     ///< skip-bad skips one episode (else the whole split fails)
};

TEST_F(CalvinIngest, BadInputsNameFileAndKey) {
  const int64_t victim = int64_t(info_["episodes"][1][0]) + 1;
  const std::string victim_name = frame_file(victim).filename().string();
  const BadCase cases[] = {
      {"bad_truncated", "zip", true},
      {"bad_missing_key", "key 'scene_obs' missing", true},
      {"bad_wrong_dtype", "key 'rgb_static': float32", true},
      {"bad_wrong_shape", "key 'robot_obs': float32 (14,): expected shape (15,)", true},
      {"bad_corrupt_deflate", "deflate", true},
      {"bad_pickle", "refusing global 'posix.system'", false},
      {"bad_truncated_pickle", "auto_lang_ann.npy", false},
      {"bad_float_ids", "ep_start_end_ids.npy: expected an (N, 2) integer array", false},
  };
  for (const auto& c : cases) {
    SCOPED_TRACE(c.variant);
    testing::TempDir out;
    CalvinOptions o;
    o.split_dir = split(c.variant);
    auto r = ingest(o, out / "ds");
    ASSERT_FALSE(r.ok());
    const std::string& m = r.status().message;
    EXPECT_NE(m.find(c.message), std::string::npos) << m;
    if (!c.per_episode) continue;
    EXPECT_NE(m.find(victim_name), std::string::npos) << m;
    EXPECT_NE(m.find("episode 'frames_"), std::string::npos) << m;
    auto skipped = ingest(o, out / "ds", /*skip_bad=*/true);
    ASSERT_TRUE(skipped.ok()) << skipped.status().message;
    ASSERT_EQ(skipped->skipped.size(), 1u);
    EXPECT_NE(skipped->skipped[0].reason.find(victim_name), std::string::npos);
    auto ds = Dataset::open(out / "ds");
    ASSERT_TRUE(ds.ok());
    EXPECT_EQ((*ds)->episodes().size(), 2u);  // the first (committed before the error) and last
  }
}

// --- CLI ---------------------------------------------------------------------------------------

using CalvinCli = CalvinFixture;

TEST_F(CalvinCli, ResumesShardsMergesAndFailsWithExitCode1) {
  const std::string binary = testing::pmp_binary();
  ASSERT_FALSE(binary.empty()) << testing::kNoPmpBinary;
  testing::TempDir t;
  const std::string in = testing::quote(split().string());
  auto run = [&](const std::string& args) { return testing::run_pmp(binary, t.path(), args); };
  auto full = run("ingest calvin " + in + " " + testing::quote((t / "full").string()) + " --json");
  ASSERT_EQ(full.rc, 0) << full.err;
  EXPECT_EQ(nlohmann::json::parse(full.out)["frames_written"], 18);

  // Resume: one episode, then the rest.
  const std::string part = testing::quote((t / "part").string());
  auto first = run("ingest calvin " + in + " " + part + " --max-episodes 1 --json");
  ASSERT_EQ(first.rc, 0) << first.err;
  EXPECT_EQ(nlohmann::json::parse(first.out)["episodes_written"], 1);
  auto rest = run("ingest calvin " + in + " " + part + " --json");
  ASSERT_EQ(rest.rc, 0) << rest.err;
  auto rest_json = nlohmann::json::parse(rest.out);
  EXPECT_EQ(rest_json["episodes_written"], 2);
  EXPECT_EQ(rest_json["episodes_present"], 1);

  // Shards, merged, equal the full run in content.
  for (int i = 0; i < 2; ++i) {
    auto s =
        run("ingest calvin " + in + " " + testing::quote((t / ("s" + std::to_string(i))).string()) +
            " --shard " + std::to_string(i) + "/2");
    ASSERT_EQ(s.rc, 0) << s.err;
  }
  auto merged =
      run("merge " + testing::quote((t / "merged").string()) + " " +
          testing::quote((t / "s0").string()) + " " + testing::quote((t / "s1").string()));
  ASSERT_EQ(merged.rc, 0) << merged.err;
  auto a = Dataset::open(t / "full"), b = Dataset::open(t / "merged"),
       c = Dataset::open(t / "part");
  ASSERT_TRUE(a.ok() && b.ok() && c.ok());
  // Shard 0 holds episodes 0 and 2, shard 1 episode 1: compare by key.
  for (const auto* other : {&*b, &*c}) {
    ASSERT_EQ((**other).episodes().size(), 3u);
    for (const auto& ep : (*a)->episodes()) {
      int64_t j = -1;
      for (const auto& x : (**other).episodes())
        if (x.key == ep.key) j = x.index;
      ASSERT_GE(j, 0) << ep.key;
      EXPECT_EQ((**other).episodes()[size_t(j)].language, ep.language);
      EXPECT_EQ((**other).episodes()[size_t(j)].cameras, ep.cameras);
      for (const auto& [name, spec] : (*a)->manifest().streams) {
        auto x = (*a)->read_array(ep.index, name), y = (**other).read_array(j, name);
        ASSERT_TRUE(x.ok() && y.ok()) << name;
        EXPECT_EQ(x->bytes, y->bytes) << ep.key << " " << name;
      }
    }
  }

  // Bad input: exit code 1 naming the file; --skip-bad lists the episode and lands the rest.
  const std::string bad = testing::quote(split("bad_missing_key").string());
  auto fail = run("ingest calvin " + bad + " " + testing::quote((t / "bad").string()));
  EXPECT_EQ(fail.rc, 1);
  EXPECT_NE(fail.err.find("key 'scene_obs' missing"), std::string::npos) << fail.err;
  auto skip = run("ingest calvin " + bad + " " + testing::quote((t / "bad2").string()) +
                  " --skip-bad --json");
  EXPECT_EQ(skip.rc, 0) << skip.err;
  auto skip_json = nlohmann::json::parse(skip.out);
  EXPECT_EQ(skip_json["episodes_skipped"], 1);
  EXPECT_EQ(skip_json["episodes_written"], 2);
  auto usage =
      run("ingest calvin " + in + " " + testing::quote((t / "u").string()) + " --frames 9:3");
  EXPECT_EQ(usage.rc, 2) << usage.err;
}

}  // namespace
}  // namespace pmp::ingest
