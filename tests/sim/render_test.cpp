// The ray-cast renderer against analytic depth (a plane, a box, a tilted camera) and MuJoCo's
// own mj_ray; meshes loaded through assimp that collide, are hit by rays and render.
#include "pmp/sim/render.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

#include "pmp/sim/env.hpp"
#include "pmp/sim/mesh.hpp"
#include "pmp/sim/mujoco_access.hpp"

namespace pmp::sim {
namespace {

namespace fs = std::filesystem;

struct Model {
  mjModel* m = nullptr;
  mjData* d = nullptr;
  explicit Model(const std::string& xml) {
    mjVFS vfs;
    mj_defaultVFS(&vfs);
    mj_makeEmptyFileVFS(&vfs, "t.xml", int(xml.size()));
    std::memcpy(vfs.filedata[mj_findFileVFS(&vfs, "t.xml")], xml.data(), xml.size());
    char err[1000] = "";
    m = mj_loadXML("t.xml", &vfs, err, sizeof err);
    mj_deleteVFS(&vfs);
    EXPECT_NE(m, nullptr) << err;
    if (m) {
      d = mj_makeData(m);
      mj_forward(m, d);
    }
  }
  ~Model() {
    if (d) mj_deleteData(d);
    if (m) mj_deleteModel(m);
  }
};

struct Image {
  int w, h;
  std::vector<uint8_t> rgb;
  std::vector<float> depth;
  Image(const Model& model, int cam, int w_, int h_)
      : w(w_), h(h_), rgb(size_t(w * h * 3)), depth(size_t(w * h)) {
    RayRenderer r(model.m);
    r.render(model.d, cam, w, h, rgb.data(), depth.data());
  }
  float z(int u, int v) const { return depth[size_t(v * w + u)]; }
};

TEST(SimRender, IntrinsicsFollowTheFovyConvention) {
  const auto K = pinhole_intrinsics(90.0, 64, 48);
  EXPECT_NEAR(K[0], 24.0, 1e-12);  // 0.5 * 48 / tan(45 deg)
  EXPECT_NEAR(K[1], 24.0, 1e-12);
  EXPECT_EQ(K[2], 32.0);
  EXPECT_EQ(K[3], 24.0);
}

TEST(SimRender, PlaneSeenStraightDownHasConstantZDepth) {
  Model s(R"(<mujoco><worldbody><geom type="plane" size="0 0 1" rgba="0 1 0 1"/>
    <camera name="c" pos="0.3 -0.2 2" fovy="60"/></worldbody></mujoco>)");
  Image img(s, 0, 40, 30);
  for (int v = 0; v < 30; ++v)
    for (int u = 0; u < 40; ++u) ASSERT_NEAR(img.z(u, v), 2.0, 1e-5) << u << "," << v;
  // Lit green: only the green channel carries colour.
  EXPECT_GT(img.rgb[1], 60);
  EXPECT_EQ(img.rgb[0], 0);
}

TEST(SimRender, TiltedCameraMatchesThePinholeAndExtrinsics) {
  // Camera at height 1.5 pitched 30 degrees from straight down; the plane z = 0.
  const double a = M_PI / 6;
  char xml[512];
  std::snprintf(xml, sizeof xml,
                R"(<mujoco><worldbody><geom type="plane" size="0 0 1"/>
    <camera name="c" pos="0 0 1.5" xyaxes="1 0 0 0 %f %f" fovy="50"/></worldbody></mujoco>)",
                std::cos(a), std::sin(a));
  Model s(xml);
  const int w = 32, h = 24;
  Image img(s, 0, w, h);
  const auto K = pinhole_intrinsics(50, w, h);
  const auto T = camera_to_world_opencv(s.d, 0);
  // OpenCV axes: z forward must point down and tilted towards +y; y (down in the image) too.
  EXPECT_LT(T[10], -0.8);
  int hits = 0;
  for (int v = 0; v < h; ++v)
    for (int u = 0; u < w; ++u) {
      const double x = (u - K[2]) / K[0], y = (v - K[3]) / K[1];
      const double dz = T[8] * x + T[9] * y + T[10];  // world z of the ray with camera z = 1
      if (dz >= -1e-6) {
        EXPECT_EQ(img.z(u, v), 0.0f);
        continue;
      }
      const double zdepth = -1.5 / dz;
      // Unprojecting the rendered depth lands on the plane.
      const double pz = 1.5 + img.z(u, v) * dz;
      ASSERT_NEAR(img.z(u, v), zdepth, 1e-4 * zdepth) << u << "," << v;
      ASSERT_NEAR(pz, 0.0, 1e-4);
      ++hits;
    }
  EXPECT_GT(hits, w * h / 2);
}

TEST(SimRender, BoxTopAndFloorDepths) {
  Model s(R"(<mujoco><worldbody><geom type="plane" size="0 0 1"/>
    <geom type="box" pos="0.3 0 0.3" size="0.1 0.2 0.3" rgba="1 0 0 1"/>
    <camera name="c" pos="0 0 2" fovy="45"/></worldbody></mujoco>)");
  const int w = 64, h = 64;
  Image img(s, 0, w, h);
  const auto K = pinhole_intrinsics(45, w, h);
  int top = 0, floor = 0;
  for (int v = 0; v < h; ++v)
    for (int u = 0; u < w; ++u) {
      // Camera looks along -z with image x = world x, image y (down) = world -y.
      const double rx = (u - K[2]) / K[0], ry = -(v - K[3]) / K[1];
      const double tx = 1.4 * rx, ty = 1.4 * ry;  // where the ray meets z = 0.6
      const bool on_top = std::fabs(tx - 0.3) < 0.1 - 0.01 && std::fabs(ty) < 0.2 - 0.01;
      bool near_box = false;
      for (int k = 0; k <= 60; ++k) {
        const double zz = 0.01 * k, sx = (2 - zz) * rx, sy = (2 - zz) * ry;
        near_box |= std::fabs(sx - 0.3) < 0.1 + 0.01 && std::fabs(sy) < 0.2 + 0.01;
      }
      if (on_top) {
        ASSERT_NEAR(img.z(u, v), 1.4, 1e-5);
        EXPECT_GT(img.rgb[size_t(3 * (v * w + u))], 100);
        ++top;
      } else if (!near_box) {
        ASSERT_NEAR(img.z(u, v), 2.0, 1e-5);
        ++floor;
      }
    }
  EXPECT_GT(top, 50);
  EXPECT_GT(floor, 1000);
}

TEST(SimRender, MatchesMujocoRayOnEverySuiteScene) {
  for (const auto& t : tasks()) {
    EnvOptions o;
    o.width = 40;
    o.height = 32;
    Env env(t.name, o);
    env.reset(3);
    const auto obs = env.observe();
    std::vector<float> ref(size_t(o.width * o.height));
    for (int c = 0; c < 3; ++c) {
      render_depth_mj_ray(model_of(env), data_of(env), camera_id(env, c), o.width, o.height,
                          ref.data());
      int hits = 0;
      for (size_t i = 0; i < ref.size(); ++i) {
        ASSERT_NEAR(obs.cameras[size_t(c)].depth[i], ref[i], 1e-4)
            << t.name << " camera " << c << " pixel " << i;
        hits += ref[i] > 0;
      }
      EXPECT_GT(hits, int(ref.size()) / 2) << t.name << " camera " << c;
    }
  }
}

std::string stl_of(const TriangleMesh& mesh) {
  std::string s = "solid t\n";
  for (size_t f = 0; f < mesh.face_count(); ++f) {
    s += " facet normal 0 0 0\n  outer loop\n";
    for (int k = 0; k < 3; ++k) {
      const float* v = mesh.vertices.data() + 3 * mesh.faces[3 * f + size_t(k)];
      s += "   vertex " + std::to_string(v[0]) + " " + std::to_string(v[1]) + " " +
           std::to_string(v[2]) + "\n";
    }
    s += "  endloop\n endfacet\n";
  }
  return s + "endsolid t\n";
}

TEST(SimMesh, GeneratedMeshesLoadThroughAssimpFromFiles) {
  const fs::path dir = fs::temp_directory_path() / ("pmp_sim_mesh_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  std::ofstream(dir / "hex.obj") << hex_prism_obj(0.024, 0.022);
  std::ofstream(dir / "tri.ply") << triangular_prism_ply(0.03, 0.02);
  const auto hex = load_mesh_file(dir / "hex.obj");
  EXPECT_EQ(hex.vertex_count(), 12u);
  EXPECT_EQ(hex.face_count(), 20u);  // 2 x 4 cap triangles + 12 side triangles
  const auto tri = load_mesh_file(dir / "tri.ply");
  EXPECT_EQ(tri.vertex_count(), 6u);
  EXPECT_EQ(tri.face_count(), 8u);
  std::ofstream(dir / "hex.stl") << stl_of(hex);
  const auto stl = load_mesh_file(dir / "hex.stl");
  EXPECT_EQ(stl.face_count(), 20u);
  float zmax = -1;
  for (size_t i = 2; i < stl.vertices.size(); i += 3) zmax = std::max(zmax, stl.vertices[i]);
  EXPECT_NEAR(zmax, 0.022, 1e-5);
  EXPECT_THROW(load_mesh_file(dir / "missing.obj"), std::runtime_error);
  std::ofstream(dir / "bad.obj") << "this is not a mesh\n";
  EXPECT_THROW(load_mesh_file(dir / "bad.obj"), std::runtime_error);
  fs::remove_all(dir);
}

TEST(SimMesh, AssimpMeshCollidesIsHitByRaysAndRenders) {
  const auto hex = load_mesh_memory(hex_prism_obj(0.05, 0.04), "obj");
  const std::string xml = "<mujoco><asset><mesh name=\"hex\" " + mjcf_mesh_attributes(hex) +
                          "/></asset><worldbody><geom type=\"plane\" size=\"0 0 1\"/>"
                          "<body pos=\"0 0 0.04\"><freejoint/><geom type=\"mesh\" mesh=\"hex\" "
                          "rgba=\"0 0 1 1\"/></body>"
                          "<body pos=\"0.005 0 0.2\"><freejoint/><geom type=\"sphere\" "
                          "size=\"0.02\"/></body>"
                          "<camera name=\"c\" pos=\"0.1 0 1\" fovy=\"30\"/></worldbody></mujoco>";
  Model s(xml);
  ASSERT_NE(s.m, nullptr);
  for (int i = 0; i < 1000; ++i) mj_step(s.m, s.d);  // 2 s
  // The prism rests on the floor and the ball on the prism's top (z = 0.08).
  EXPECT_NEAR(s.d->qpos[2], 0.04, 2e-3);
  EXPECT_NEAR(s.d->qpos[7 + 2], 0.08 + 0.02, 2e-3);
  // MuJoCo's ray hits the mesh's top face.
  const mjtNum from[3] = {-0.02, 0.01, 0.5}, down[3] = {0, 0, -1};
  int geom = -1;
  mj_forward(s.m, s.d);
  EXPECT_NEAR(mj_ray(s.m, s.d, from, down, nullptr, 1, -1, &geom), 0.5 - 0.08, 2e-3);
  EXPECT_EQ(geom, 1);
  // It renders: blue where the ray meets the top face, with the top's depth.
  Model still(xml);
  const int w = 48, h = 48;
  Image img(still, 0, w, h);
  const auto K = pinhole_intrinsics(30, w, h);
  // The top face point (0, -0.035, 0.08): camera x = world x, camera y = -world y.
  const int u = int(std::lround(K[2] + K[0] * (0.0 - 0.1) / (1 - 0.08)));
  const int v = int(std::lround(K[3] + K[1] * 0.035 / (1 - 0.08)));
  EXPECT_NEAR(img.z(u, v), 1 - 0.08, 1e-4);
  const uint8_t* px = &img.rgb[size_t(3 * (v * w + u))];
  EXPECT_GT(px[2], 100);
  EXPECT_EQ(px[0], 0);
}

}  // namespace
}  // namespace pmp::sim
