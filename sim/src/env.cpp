// The task suite's scenes (MJCF built as text, compiled by MuJoCo from a virtual file),
// episode randomisation, success checks and the Env API (env.hpp).
#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <memory>
#include <sstream>
#include <stdexcept>

#include "env_impl.hpp"
#include "pmp/core/random.hpp"
#include "pmp/sim/mesh.hpp"
#include "pmp/sim/mujoco_access.hpp"
#include "scene_constants.hpp"
#include "tasks/common.hpp"
#include "tasks/task.hpp"

namespace pmp::sim {

const std::array<Palette, 6> kPalette = {{{"red", {0.85f, 0.12f, 0.1f}},
                                          {"green", {0.1f, 0.65f, 0.15f}},
                                          {"blue", {0.12f, 0.25f, 0.85f}},
                                          {"yellow", {0.95f, 0.82f, 0.1f}},
                                          {"purple", {0.55f, 0.18f, 0.7f}},
                                          {"orange", {1.0f, 0.5f, 0.05f}}}};

const char* category_name(TaskCategory c) {
  switch (c) {
    case TaskCategory::kColour:
      return "colour";
    case TaskCategory::kGeometry:
      return "geometry";
    default:
      return "articulated";
  }
}

Box3 task_workspace() {
  // Objects are placed at x 0.36..0.62, |y| <= 0.22 (sample_places) and the cabinet at
  // x 0.6..0.66, |y| <= 0.18 plus its size; lifts go to z 0.2 (kPickLiftZ), hovers to 0.22
  // (kHandleApproachZ). The margins keep the objects off the faces, where the box clamps.
  return {{0.15, -0.45, -0.05}, {0.95, 0.45, 0.35}};
}

std::array<double, 4> down_quat(double yaw) {
  // R = Rz(yaw) * Rx(pi): quaternion (cos(y/2), 0, 0, sin(y/2)) * (0, 1, 0, 0).
  const double c = std::cos(0.5 * yaw), s = std::sin(0.5 * yaw);
  return {0.0, c, s, 0.0};
}

namespace {

// --- Arm and cameras (task constants: scene_constants.hpp) ---------------------------------
constexpr std::array<double, 7> kJointLo = {-2.8973, -1.7628, -2.8973, -3.0718,
                                            -2.8973, -0.0175, -2.8973};
constexpr std::array<double, 7> kJointHi = {2.8973, 1.7628, 2.8973, -0.0698,
                                            2.8973, 3.7525, 2.8973};
constexpr std::array<double, 2> kStaticFovy = {40.0, 40.0};
constexpr double kWristFovy = 70.0;

std::string fmt(double x) {
  char b[32];
  std::snprintf(b, sizeof b, "%.6g", x);
  return b;
}
std::string vec(std::initializer_list<double> v) {
  std::string s;
  for (double x : v) s += (s.empty() ? "" : " ") + fmt(x);
  return s;
}

/// MuJoCo xyaxes of a camera at `pos` looking at `target` with world z up in the image.
std::string look_at(const std::array<double, 3>& pos, const std::array<double, 3>& target,
                    const std::array<double, 3>& up = {0, 0, 1}) {
  Eigen::Vector3d f(target[0] - pos[0], target[1] - pos[1], target[2] - pos[2]);
  f.normalize();
  Eigen::Vector3d x = f.cross(Eigen::Vector3d(up[0], up[1], up[2])).normalized();
  Eigen::Vector3d y = x.cross(f);
  return vec({x[0], x[1], x[2], y[0], y[1], y[2]});
}

std::string object_geom(const SceneObject& o) {
  const std::string common = " class=\"object\" name=\"" + o.name + "\"";
  switch (o.shape) {
    case Shape::kBox:
      return "<geom type=\"box\" size=\"" + vec({o.half_height, o.half_height, o.half_height}) +
             "\"" + common + "/>";
    case Shape::kCylinder:
      return "<geom type=\"cylinder\" size=\"" + vec({kCylR, kCylHalf}) + "\"" + common + "/>";
    case Shape::kSphere:
      return "<geom type=\"sphere\" size=\"" + fmt(kBallR) + "\"" + common + "/>";
    case Shape::kHexPrism:
      return "<geom type=\"mesh\" mesh=\"hex_prism\"" + common + "/>";
    case Shape::kTriPrism:
      return "<geom type=\"mesh\" mesh=\"tri_prism\"" + common + "/>";
  }
  return "";
}

std::string build_xml(const std::string& task, const SceneSpec& spec) {
  std::ostringstream x;
  x << "<mujoco model=\"pmp_sim_" << task << "\">\n"
    << "  <compiler angle=\"radian\"/>\n"
    << "  <option timestep=\"" << kPhysicsDt << "\" integrator=\"Euler\" cone=\"elliptic\" "
    << "impratio=\"5\"/>\n"
    << "  <statistic extent=\"2\" center=\"0.4 0 0.2\"/>\n"
    << "  <visual><map znear=\"0.01\" zfar=\"50\"/></visual>\n"
    << "  <default>\n"
    << "    <joint limited=\"true\" damping=\"60\" armature=\"0.2\"/>\n"
    << "    <geom friction=\"1 0.005 0.0001\" density=\"600\" contype=\"1\" conaffinity=\"3\"/>\n"
    << "    <position ctrllimited=\"true\"/>\n"
    << "    <default class=\"arm\"><geom contype=\"2\" conaffinity=\"1\" rgba=\"0.92 0.92 0.93 1\" "
       "density=\"300\"/></default>\n"
    << "    <default class=\"finger\"><geom contype=\"2\" conaffinity=\"1\" condim=\"4\" "
       "friction=\"1.5 0.02 0.001\" rgba=\"0.25 0.25 0.28 1\" density=\"1000\"/>"
       "<joint type=\"slide\" damping=\"8\" armature=\"0.02\" range=\"0 0.04\"/></default>\n"
    << "    <default class=\"object\"><geom condim=\"4\" friction=\"1 0.02 0.001\" "
       "density=\"500\"/></default>\n"
    << "    <default class=\"visual\"><geom contype=\"0\" conaffinity=\"0\"/></default>\n"
    << "  </default>\n  <asset>\n";
  bool hex = false, tri = false;
  for (const auto& o : spec.objects) {
    hex |= o.shape == Shape::kHexPrism;
    tri |= o.shape == Shape::kTriPrism;
  }
  // Mesh assets go through assimp from generated files of common formats.
  if (hex)
    x << "    <mesh name=\"hex_prism\" "
      << mjcf_mesh_attributes(load_mesh_memory(hex_prism_obj(kHexR, kHexHalf), "obj")) << "/>\n";
  if (tri)
    x << "    <mesh name=\"tri_prism\" "
      << mjcf_mesh_attributes(load_mesh_memory(triangular_prism_ply(kTriR, kTriHalf), "ply"))
      << "/>\n";
  x << "  </asset>\n  <worldbody>\n"
    << "    <geom name=\"floor\" type=\"plane\" pos=\"0 0 -0.75\" size=\"0 0 1\" "
       "rgba=\"0.42 0.44 0.47 1\"/>\n"
    << "    <geom name=\"table\" type=\"box\" pos=\"0.45 0 -0.025\" size=\"0.55 0.6 0.025\" "
       "rgba=\"0.72 0.6 0.45 1\"/>\n"
    << "    <camera name=\"front\" pos=\"1.1 0 0.65\" fovy=\"" << kStaticFovy[0] << "\" xyaxes=\""
    << look_at({1.1, 0, 0.65}, {0.5, 0, 0.02}) << "\"/>\n"
    << "    <camera name=\"side\" pos=\"0.5 -0.8 0.7\" fovy=\"" << kStaticFovy[1] << "\" xyaxes=\""
    << look_at({0.5, -0.8, 0.7}, {0.5, 0.02, 0.02}) << "\"/>\n";
  // The arm: Panda link frames (joint origins and axes), primitive geometry.
  x << R"(    <body name="link0">
      <geom class="arm" type="cylinder" size="0.07 0.07" pos="0 0 0.07"/>
      <body name="link1" pos="0 0 0.333">
        <joint name="joint1" axis="0 0 1" range="-2.8973 2.8973"/>
        <geom class="arm" type="capsule" fromto="0 0 -0.19 0 0 -0.03" size="0.06"/>
        <body name="link2" quat="1 -1 0 0">
          <joint name="joint2" axis="0 0 1" range="-1.7628 1.7628"/>
          <geom class="arm" type="capsule" fromto="0 0 -0.06 0 0 0.06" size="0.06"/>
          <geom class="arm" type="capsule" fromto="0 0 0 0 -0.2 0" size="0.06"/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0">
            <joint name="joint3" axis="0 0 1" range="-2.8973 2.8973"/>
            <geom class="arm" type="capsule" fromto="0 0 -0.1 0 0 0" size="0.055"/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0">
              <joint name="joint4" axis="0 0 1" range="-3.0718 -0.0698"/>
              <geom class="arm" type="capsule" fromto="0 0 -0.05 0 0 0.05" size="0.055"/>
              <geom class="arm" type="capsule" fromto="0 0 0 -0.0825 0.1 0" size="0.05"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0">
                <joint name="joint5" axis="0 0 1" range="-2.8973 2.8973" damping="25" armature="0.1"/>
                <geom class="arm" type="capsule" fromto="0 0 -0.29 0 0 -0.05" size="0.05"/>
                <body name="link6" quat="1 1 0 0">
                  <joint name="joint6" axis="0 0 1" range="-0.0175 3.7525" damping="25" armature="0.1"/>
                  <geom class="arm" type="capsule" fromto="0 0 -0.04 0 0 0.04" size="0.05"/>
                  <geom class="arm" type="capsule" fromto="0 0 0 0.088 0 0" size="0.045"/>
                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0">
                    <joint name="joint7" axis="0 0 1" range="-2.8973 2.8973" damping="25" armature="0.1"/>
                    <geom class="arm" type="cylinder" fromto="0 0 -0.04 0 0 0.09" size="0.04"/>
                    <body name="hand" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834">
                      <geom class="arm" type="box" size="0.03 0.095 0.03" pos="0 0 0.03"/>
                      <site name="tcp" pos="0 0 0.1034" size="0.005"/>
)";
  x << "                      <camera name=\"wrist\" pos=\"0.065 0 0.03\" fovy=\"" << kWristFovy
    << "\" xyaxes=\"" << look_at({0.065, 0, 0.03}, {0, 0, 0.2}, {1, 0, 0}) << "\"/>\n";
  x << R"(                      <body name="finger_left" pos="0 0 0.0584">
                        <joint name="finger_left" class="finger" axis="0 1 0"/>
                        <geom class="finger" type="box" size="0.01 0.006 0.025" pos="0 0.006 0.025"/>
                      </body>
                      <body name="finger_right" pos="0 0 0.0584">
                        <joint name="finger_right" class="finger" axis="0 -1 0"/>
                        <geom class="finger" type="box" size="0.01 0.006 0.025" pos="0 -0.006 0.025"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
)";
  for (const auto& o : spec.objects)
    x << "    <body name=\"" << o.name << "\" pos=\"0 0 " << fmt(o.half_height) << "\">"
      << "<freejoint name=\"" << o.name << "\"/>" << object_geom(o) << "</body>\n";
  for (int i = 0; i < spec.pads; ++i)
    x << "    <body name=\"pad_" << i << "\"><geom class=\"visual\" name=\"pad_" << i
      << "\" type=\"cylinder\" size=\"" << vec({kPadR, 0.001}) << "\" pos=\"0 0 0.001\"/></body>\n";
  for (int i = 0; i < spec.buttons; ++i)
    x << "    <body name=\"button_" << i << "\">"
      << "<geom type=\"box\" size=\"0.035 0.035 0.012\" pos=\"0 0 0.012\" rgba=\"0.3 0.3 0.32 1\"/>"
      << "<body name=\"button_" << i << "_cap\" pos=\"0 0 0.024\">"
      << "<joint name=\"button_" << i << "\" type=\"slide\" axis=\"0 0 1\" range=\"-0.015 0\" "
      << "stiffness=\"150\" springref=\"0.005\" damping=\"1\" armature=\"0.3\"/>"
      << "<geom name=\"button_" << i << "\" type=\"cylinder\" size=\"0.022 0.01\" "
      << "pos=\"0 0 0.01\"/></body></body>\n";
  if (spec.cabinet) {
    // Opens towards -x (the robot); origin at the bottom centre. The handle is a post on top
    // of the drawer's front panel, so that a top-down grasp holds it from both sides.
    const char* wood = "rgba=\"0.55 0.38 0.25 1\"";
    x << "    <body name=\"cabinet\">\n"
      << "      <geom type=\"box\" size=\"0.09 0.11 0.005\" pos=\"0 0 0.005\" " << wood << "/>\n"
      << "      <geom type=\"box\" size=\"0.09 0.11 0.005\" pos=\"0 0 0.095\" " << wood << "/>\n"
      << "      <geom type=\"box\" size=\"0.09 0.005 0.045\" pos=\"0 0.105 0.05\" " << wood
      << "/>\n"
      << "      <geom type=\"box\" size=\"0.09 0.005 0.045\" pos=\"0 -0.105 0.05\" " << wood
      << "/>\n"
      << "      <geom type=\"box\" size=\"0.005 0.11 0.05\" pos=\"0.085 0 0.05\" " << wood << "/>\n"
      << "      <body name=\"drawer\">\n"
      << "        <joint name=\"drawer\" type=\"slide\" axis=\"-1 0 0\" range=\"0 " << kDrawerTravel
      << "\" damping=\"3\" armature=\"0\"/>\n"
      << "        <geom type=\"box\" size=\"0.08 0.095 0.004\" pos=\"0 0 0.015\" "
         "rgba=\"0.8 0.75 0.65 1\"/>\n"
      << "        <geom type=\"box\" size=\"0.08 0.004 0.03\" pos=\"0 0.09 0.045\" "
         "rgba=\"0.8 0.75 0.65 1\"/>\n"
      << "        <geom type=\"box\" size=\"0.08 0.004 0.03\" pos=\"0 -0.09 0.045\" "
         "rgba=\"0.8 0.75 0.65 1\"/>\n"
      << "        <geom type=\"box\" size=\"0.004 0.095 0.03\" pos=\"0.076 0 0.045\" "
         "rgba=\"0.8 0.75 0.65 1\"/>\n"
      << "        <geom name=\"drawer_front\" type=\"box\" size=\"0.006 0.11 0.048\" "
         "pos=\"-0.096 0 0.05\" rgba=\"0.85 0.85 0.8 1\"/>\n"
      << "        <geom name=\"handle\" type=\"cylinder\" size=\"0.011 0.03\" "
         "pos=\"-0.096 0 0.128\" rgba=\"0.2 0.2 0.22 1\"/>\n"
      << "      </body>\n    </body>\n";
  }
  x << "  </worldbody>\n";
  // A static body's geoms count as the world's, so MuJoCo's parent filter lets a drawer touch
  // its cabinet and a button's cap its base; their joints alone guide them.
  x << "  <contact>\n";
  if (spec.cabinet) x << "    <exclude body1=\"cabinet\" body2=\"drawer\"/>\n";
  for (int i = 0; i < spec.buttons; ++i)
    x << "    <exclude body1=\"button_" << i << "\" body2=\"button_" << i << "_cap\"/>\n";
  x << "  </contact>\n";
  x << "  <actuator>\n";
  const std::array<double, 7> kp = {1500, 1500, 1500, 1500, 600, 600, 600};
  for (int j = 0; j < kArmJoints; ++j)
    x << "    <position name=\"joint" << j + 1 << "\" joint=\"joint" << j + 1 << "\" kp=\"" << kp[j]
      << "\" ctrlrange=\"" << vec({kJointLo[j], kJointHi[j]}) << "\"/>\n";
  x << "    <position name=\"finger_left\" joint=\"finger_left\" kp=\"300\" ctrlrange=\"0 0.04\" "
       "forcelimited=\"true\" forcerange=\"-20 20\"/>\n"
    << "    <position name=\"finger_right\" joint=\"finger_right\" kp=\"300\" ctrlrange=\"0 0.04\" "
       "forcelimited=\"true\" forcerange=\"-20 20\"/>\n"
    << "  </actuator>\n</mujoco>\n";
  return x.str();
}

mjModel* compile(const std::string& xml, const std::string& task) {
  mjVFS vfs;
  mj_defaultVFS(&vfs);
  const std::string file = "pmp_sim_" + task + ".xml";
  if (mj_makeEmptyFileVFS(&vfs, file.c_str(), static_cast<int>(xml.size())) != 0)
    throw std::runtime_error("sim: cannot make MuJoCo's virtual file for " + task);
  const int i = mj_findFileVFS(&vfs, file.c_str());
  std::memcpy(vfs.filedata[i], xml.data(), xml.size());
  char error[1024] = "";
  mjModel* m = mj_loadXML(file.c_str(), &vfs, error, sizeof error);
  mj_deleteVFS(&vfs);
  if (!m) throw std::runtime_error("sim: the " + task + " scene does not compile: " + error);
  return m;
}

int id_of(const mjModel* m, mjtObj type, const std::string& name) {
  const int id = mj_name2id(m, type, name.c_str());
  if (id < 0) throw std::runtime_error("sim: the scene has no '" + name + "'");
  return id;
}

}  // namespace

// --- Impl ------------------------------------------------------------------------------------

Env::Impl::Impl(const std::string& task, EnvOptions options)
    : info(task_info(task)), def(&task_def(task)), opt(options) {
  if (opt.width < 8 || opt.height < 8 || opt.width > 4096 || opt.height > 4096)
    throw std::invalid_argument("sim: image size must be 8..4096 pixels a side, not " +
                                std::to_string(opt.width) + "x" + std::to_string(opt.height));
  SceneSpec spec = def->scene();
  xml = build_xml(task, spec);
  m = compile(xml, task);
  d = mj_makeData(m);
  scratch = mj_makeData(m);
  renderer = new RayRenderer(m);
  objects = spec.objects;
  for (auto& o : objects) {
    o.body = id_of(m, mjOBJ_BODY, o.name);
    o.geom = id_of(m, mjOBJ_GEOM, o.name);
    const int j = m->body_jntadr[o.body];
    o.qpos = m->jnt_qposadr[j];
    o.dof = m->jnt_dofadr[j];
  }
  for (int i = 0; i < spec.pads; ++i) {
    Fixture f;
    f.name = "pad_" + std::to_string(i);
    f.body = id_of(m, mjOBJ_BODY, f.name);
    f.geoms = {id_of(m, mjOBJ_GEOM, f.name)};
    pads.push_back(f);
  }
  for (int i = 0; i < spec.buttons; ++i) {
    Fixture f;
    f.name = "button_" + std::to_string(i);
    f.body = id_of(m, mjOBJ_BODY, f.name);
    f.geoms = {id_of(m, mjOBJ_GEOM, f.name)};
    f.joint_qpos = m->jnt_qposadr[id_of(m, mjOBJ_JOINT, f.name)];
    buttons.push_back(f);
  }
  if (spec.cabinet) {
    cabinet.name = "cabinet";
    cabinet.body = id_of(m, mjOBJ_BODY, "cabinet");
    cabinet.joint_qpos = m->jnt_qposadr[id_of(m, mjOBJ_JOINT, "drawer")];
    cabinet.active = true;
  }
  tcp_site = id_of(m, mjOBJ_SITE, "tcp");
  for (int i = 0; i < 3; ++i) cams[size_t(i)] = id_of(m, mjOBJ_CAMERA, kCameraNames[size_t(i)]);
  for (int i = 0; i < 2; ++i) {
    const int c = cams[size_t(i)];
    for (int k = 0; k < 3; ++k) cam_default[size_t(i)][size_t(k)] = m->cam_pos[3 * c + k];
    for (int k = 0; k < 4; ++k) cam_default[size_t(i)][size_t(3 + k)] = m->cam_quat[4 * c + k];
  }
  for (int j = 0; j < kArmJoints; ++j) {
    const int id = id_of(m, mjOBJ_JOINT, "joint" + std::to_string(j + 1));
    arm_qpos[size_t(j)] = m->jnt_qposadr[id];
    arm_dof[size_t(j)] = m->jnt_dofadr[id];
  }
  for (int f = 0; f < 2; ++f) {
    const int id = id_of(m, mjOBJ_JOINT, f == 0 ? "finger_left" : "finger_right");
    finger_qpos[size_t(f)] = m->jnt_qposadr[id];
    finger_dof[size_t(f)] = m->jnt_dofadr[id];
    finger_body[size_t(f)] = m->jnt_bodyid[id];
  }
  // Home: the TCP 0.3 m above the table in front of the robot, pointing down.
  home = {0, -0.3, 0, -2.2, 0, 1.9, M_PI / 4};
  const double pos[3] = {0.42, 0, 0.28};
  const auto q = down_quat(0);
  solve_ik(pos, q.data(), home, 200);
}

Env::Impl::~Impl() {
  delete renderer;
  mj_deleteData(scratch);
  mj_deleteData(d);
  mj_deleteModel(m);
}

int Env::Impl::joint_qpos(const std::string& joint) const {
  const int id = mj_name2id(m, mjOBJ_JOINT, joint.c_str());
  if (id < 0 || (m->jnt_type[id] != mjJNT_HINGE && m->jnt_type[id] != mjJNT_SLIDE))
    throw std::invalid_argument("sim: " + info.name + " has no hinge or slide joint '" + joint +
                                "'");
  return m->jnt_qposadr[id];
}

double Env::Impl::solve_ik(const double pos[3], const double quat[4],
                           std::array<double, kArmJoints>& q, int iterations) const {
  mjData* s = scratch;
  std::memcpy(s->qpos, d->qpos, sizeof(mjtNum) * size_t(m->nq));
  std::vector<mjtNum> jacp(3 * size_t(m->nv)), jacr(3 * size_t(m->nv));
  Eigen::Matrix<double, 6, 7> J;
  Eigen::Matrix<double, 6, 1> e;
  double err = 1e9;
  for (int it = 0; it < iterations; ++it) {
    for (int j = 0; j < kArmJoints; ++j) s->qpos[arm_qpos[size_t(j)]] = q[size_t(j)];
    mj_kinematics(m, s);
    mj_comPos(m, s);
    const mjtNum* p = s->site_xpos + 3 * tcp_site;
    mjtNum cur[4], inv[4], dq[4], w[3];
    mju_mat2Quat(cur, s->site_xmat + 9 * tcp_site);
    mju_negQuat(inv, cur);
    mju_mulQuat(dq, quat, inv);
    if (dq[0] < 0)
      for (auto& v : dq) v = -v;
    mju_quat2Vel(w, dq, 1.0);
    for (int k = 0; k < 3; ++k) {
      e[k] = pos[k] - p[k];
      e[3 + k] = w[k];
    }
    err = e.head<3>().norm();
    if (err < 2e-5 && e.tail<3>().norm() < 2e-4) break;
    mj_jacSite(m, s, jacp.data(), jacr.data(), tcp_site);
    for (int j = 0; j < kArmJoints; ++j)
      for (int k = 0; k < 3; ++k) {
        J(k, j) = jacp[size_t(k * m->nv + arm_dof[size_t(j)])];
        J(3 + k, j) = jacr[size_t(k * m->nv + arm_dof[size_t(j)])];
      }
    const Eigen::Matrix<double, 6, 6> A =
        J * J.transpose() + 1e-4 * Eigen::Matrix<double, 6, 6>::Identity();
    const Eigen::Matrix<double, 7, 6> Jp =
        J.transpose() * A.ldlt().solve(Eigen::Matrix<double, 6, 6>::Identity());
    Eigen::Matrix<double, 7, 1> toward_home;
    for (int j = 0; j < kArmJoints; ++j) toward_home[j] = 0.05 * (home[size_t(j)] - q[size_t(j)]);
    Eigen::Matrix<double, 7, 1> step =
        Jp * e + (Eigen::Matrix<double, 7, 7>::Identity() - Jp * J) * toward_home;
    const double n = step.cwiseAbs().maxCoeff();
    if (n > 0.3) step *= 0.3 / n;
    for (int j = 0; j < kArmJoints; ++j)
      q[size_t(j)] = std::clamp(q[size_t(j)] + step[j], kJointLo[size_t(j)] + 1e-3,
                                kJointHi[size_t(j)] - 1e-3);
  }
  return err;
}

namespace {

/// The static cameras at their defaults, or moved by up to 4 cm and turned by up to 0.05 rad
/// with randomize_cameras; from their own stream so that the rest of an episode does not
/// depend on randomize_cameras.
void place_cameras(Env::Impl& e, uint64_t seed) {
  mjModel* m = e.m;
  pmp::Rng cam_rng(seed * 0xD1B54A32D192ED03ull + 0xCA3E7A);
  for (int i = 0; i < 2; ++i) {
    const int c = e.cams[size_t(i)];
    for (int k = 0; k < 3; ++k) m->cam_pos[3 * c + k] = e.cam_default[size_t(i)][size_t(k)];
    for (int k = 0; k < 4; ++k) m->cam_quat[4 * c + k] = e.cam_default[size_t(i)][size_t(3 + k)];
    if (!e.opt.randomize_cameras) continue;
    for (int k = 0; k < 3; ++k) m->cam_pos[3 * c + k] += uniform(cam_rng, -0.04, 0.04);
    mjtNum axis[3] = {uniform(cam_rng, -1, 1), uniform(cam_rng, -1, 1), uniform(cam_rng, -1, 1)};
    mju_normalize3(axis);
    mjtNum dq[4], out[4];
    mju_axisAngle2Quat(dq, axis, uniform(cam_rng, 0, 0.05));
    mju_mulQuat(out, dq, m->cam_quat + 4 * c);
    mju_normalize4(out);
    std::memcpy(m->cam_quat + 4 * c, out, sizeof out);
  }
}

/// Positions (sample_places) and yaws for what the task put in `layout`, in its order.
void place_layout(Env::Impl& e, pmp::Rng& rng, const Layout& layout) {
  std::vector<double> radius;
  for (const auto& item : layout.items) radius.push_back(item.radius);
  const auto places = sample_places(rng, radius, layout.keep_out);
  for (size_t k = 0; k < layout.items.size() && k < places.size(); ++k) {
    const Layout::Item& item = layout.items[k];
    const double yaw = uniform(rng, -M_PI, M_PI);
    if (item.kind == Layout::Kind::kObject) {
      SceneObject& o = e.objects[size_t(item.index)];
      mjtNum* q = e.d->qpos + o.qpos;
      q[0] = places[k][0];
      q[1] = places[k][1];
      q[2] = o.half_height + 0.001;
      q[3] = std::cos(yaw / 2);
      q[4] = q[5] = 0;
      q[6] = std::sin(yaw / 2);
    } else {
      const Fixture& f = item.kind == Layout::Kind::kPad ? e.pads[size_t(item.index)]
                                                         : e.buttons[size_t(item.index)];
      e.m->body_pos[3 * f.body] = places[k][0];
      e.m->body_pos[3 * f.body + 1] = places[k][1];
      e.m->body_pos[3 * f.body + 2] = 0;
    }
  }
}

/// Active things in their colours; the others invisible, without collisions, off the table on
/// the floor (step_joints holds parked objects still).
void park_inactive(Env::Impl& e) {
  mjModel* m = e.m;
  int parked = 0;
  for (auto& o : e.objects) {
    m->geom_contype[o.geom] = o.active ? 1 : 0;
    m->geom_conaffinity[o.geom] = o.active ? 3 : 0;
    if (o.active) {
      set_rgb(m, o.geom, o.colour);
      continue;
    }
    set_rgb(m, o.geom, 0, 0.0f);
    mjtNum* q = e.d->qpos + o.qpos;
    q[0] = -2.0 - 0.3 * parked++;
    q[1] = 2.0;
    q[2] = -0.5;
    q[3] = 1;
    q[4] = q[5] = q[6] = 0;
    std::copy_n(q, 7, o.parked.begin());
  }
  for (auto* list : {&e.pads, &e.buttons})
    for (auto& f : *list) {
      for (int g : f.geoms) set_rgb(m, g, f.active ? f.colour : 0, f.active ? 1.0f : 0.0f);
      if (!f.active) {
        m->body_pos[3 * f.body] = -2.0 - 0.3 * parked++;
        m->body_pos[3 * f.body + 1] = -2.0;
        m->body_pos[3 * f.body + 2] = -0.75;
      }
      if (list == &e.buttons)  // a parked button's base vanishes too
        m->geom_rgba[4 * m->body_geomadr[f.body] + 3] = f.active ? 1.f : 0.f;
    }
}

}  // namespace

void Env::Impl::reset(uint64_t new_seed) {
  seed = new_seed;
  step = 0;
  pressed = {};
  // The episode's stream: the arm's pose, then the task's draws, then the placements.
  // A fixed hash of the task name (not std::hash): the same episode on every standard library.
  pmp::Rng rng(new_seed * 0x9E3779B97F4A7C15ull + hash_text(info.name));
  mj_resetData(m, d);
  place_cameras(*this, new_seed);
  // Arm near home, gripper open.
  for (int j = 0; j < kArmJoints; ++j) {
    const double q = home[size_t(j)] + uniform(rng, -0.04, 0.04);
    d->qpos[arm_qpos[size_t(j)]] = q;
    command[size_t(j)] = q;
  }
  for (int f = 0; f < 2; ++f) d->qpos[finger_qpos[size_t(f)]] = kMaxGripperWidth / 2;
  command[kArmJoints] = kMaxGripperWidth;
  // Which objects, fixtures and colours this episode has, and where they go.
  for (auto& o : objects) o.active = false;
  for (auto& p : pads) p.active = false;
  for (auto& b : buttons) b.active = false;
  goal = -1;
  target = -1;
  Layout layout;
  def->randomize(*this, rng, layout);
  instruction = def->instruction(*this);
  place_layout(*this, rng, layout);
  park_inactive(*this);
  mj_forward(m, d);
  for (int k = 0; k < 7; ++k) ee_target[size_t(k)] = site_pose(tcp_site)[size_t(k)];
  update_latches();
}

std::array<double, kArmJoints + 1> Env::Impl::clamped(
    const std::array<double, kArmJoints + 1>& cmd) {
  std::array<double, kArmJoints + 1> out{};
  for (int j = 0; j < kArmJoints; ++j)
    out[size_t(j)] = std::clamp(cmd[size_t(j)], kJointLo[size_t(j)], kJointHi[size_t(j)]);
  out[kArmJoints] = std::clamp(cmd[kArmJoints], 0.0, kMaxGripperWidth);
  return out;
}

void Env::Impl::step_joints(const std::array<double, kArmJoints + 1>& cmd,
                            const std::function<void(int)>& substep) {
  command = clamped(cmd);
  for (int j = 0; j < kArmJoints; ++j) d->ctrl[j] = command[size_t(j)];
  d->ctrl[kArmJoints] = d->ctrl[kArmJoints + 1] = command[kArmJoints] / 2;
  for (int s = 0; s < kSubsteps; ++s) {
    mj_step1(m, d);
    // The arm's controller compensates gravity and Coriolis forces, as a Panda's does.
    for (int j = 0; j < kArmJoints; ++j)
      d->qfrc_applied[arm_dof[size_t(j)]] = d->qfrc_bias[arm_dof[size_t(j)]];
    for (int f = 0; f < 2; ++f)
      d->qfrc_applied[finger_dof[size_t(f)]] = d->qfrc_bias[finger_dof[size_t(f)]];
    mj_step2(m, d);
    for (const auto& o : objects)
      if (!o.active) {
        std::copy(o.parked.begin(), o.parked.end(), d->qpos + o.qpos);
        std::fill_n(d->qvel + o.dof, 6, 0.0);
      }
    update_latches();
    if (substep) substep(s);
  }
  ++step;
}

void Env::Impl::update_latches() {
  for (size_t i = 0; i < buttons.size() && i < pressed.size(); ++i)
    if (buttons[i].active && d->qpos[buttons[i].joint_qpos] < kButtonPress) pressed[i] = true;
}

bool Env::Impl::finger_touches(int geom) const {
  for (int c = 0; c < d->ncon; ++c) {
    const mjContact& k = d->contact[c];
    const int other = k.geom1 == geom ? k.geom2 : (k.geom2 == geom ? k.geom1 : -1);
    if (other < 0) continue;
    const int b = m->geom_bodyid[other];
    if (b == finger_body[0] || b == finger_body[1]) return true;
  }
  return false;
}

bool Env::Impl::success() const { return def->success(*this); }

double Env::Impl::gripper_width() const {
  return d->qpos[finger_qpos[0]] + d->qpos[finger_qpos[1]];
}

std::vector<float> Env::Impl::state() const {
  std::vector<float> s(kStateDim);
  for (int j = 0; j < kArmJoints; ++j)
    s[size_t(j)] = static_cast<float>(d->qpos[arm_qpos[size_t(j)]]);
  s[kArmJoints] = static_cast<float>(gripper_width());
  return s;
}

std::vector<float> Env::Impl::object_state() const {
  std::vector<float> s(kObjectStateDim, 0.0f);
  def->object_state(*this, s);
  return s;
}

std::array<double, 7> Env::Impl::site_pose(int site) const {
  std::array<double, 7> p{};
  for (int k = 0; k < 3; ++k) p[size_t(k)] = d->site_xpos[3 * site + k];
  mju_mat2Quat(p.data() + 3, d->site_xmat + 9 * site);
  return p;
}

CameraView Env::Impl::view(int i, bool images) const {
  CameraView v;
  const int c = cams[size_t(i)];
  v.name = kCameraNames[size_t(i)];
  v.width = opt.width;
  v.height = opt.height;
  v.fovy_deg = m->cam_fovy[c];
  v.K = pinhole_intrinsics(v.fovy_deg, v.width, v.height);
  v.camera_to_world = camera_to_world_opencv(d, c);
  v.wrist = i == 2;
  if (images) {
    v.rgb.resize(size_t(v.width) * size_t(v.height) * 3);
    v.depth.resize(size_t(v.width) * size_t(v.height));
    renderer->render(d, c, v.width, v.height, v.rgb.data(), v.depth.data());
  }
  return v;
}

std::array<double, 16> Env::Impl::hand_eye() const {
  // inv(T_tcp) * T_cam: both are rigid in the hand body.
  const auto cam = camera_to_world_opencv(d, cams[2]);
  const mjtNum* R = d->site_xmat + 9 * tcp_site;
  const mjtNum* p = d->site_xpos + 3 * tcp_site;
  std::array<double, 16> out{};
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 4; ++c) {
      double s = 0;
      for (int k = 0; k < 3; ++k)
        s += R[3 * k + r] * (cam[size_t(4 * k + c)] - (c == 3 ? p[k] : 0));
      out[size_t(4 * r + c)] = s;
    }
  }
  out[15] = 1;
  return out;
}

// --- Env -------------------------------------------------------------------------------------

const mjModel* model_of(const Env& env) { return env.impl().m; }
mjModel* model_of(Env& env) { return env.impl().m; }
const mjData* data_of(const Env& env) { return env.impl().d; }
mjData* data_of(Env& env) { return env.impl().d; }
int camera_id(const Env& env, int index) { return env.impl().cams.at(size_t(index)); }

Env::Env(const std::string& task, EnvOptions options)
    : impl_(std::make_unique<Impl>(task, options)) {
  impl_->reset(0);
}
Env::~Env() = default;
Env::Env(Env&&) noexcept = default;
Env& Env::operator=(Env&&) noexcept = default;

void Env::reset(uint64_t seed) { impl_->reset(seed); }

Observation Env::observe() const {
  Observation o;
  if (impl_->opt.render)
    for (int i = 0; i < 3; ++i) o.cameras.push_back(impl_->view(i));
  o.state = impl_->state();
  o.object_state = impl_->object_state();
  o.instruction = impl_->instruction;
  o.task = impl_->info.name;
  o.step = impl_->step;
  return o;
}

std::vector<float> Env::state() const { return impl_->state(); }
std::vector<float> Env::object_state() const { return impl_->object_state(); }

void Env::step(std::span<const float> action) {
  const size_t n = static_cast<size_t>(action_dim());
  if (action.size() != n)
    throw std::invalid_argument("sim: " + impl_->info.name + " takes " + std::to_string(n) +
                                "-D actions, got " + std::to_string(action.size()));
  for (size_t i = 0; i < n; ++i)
    if (!std::isfinite(action[i]))
      throw std::invalid_argument("sim: action value " + std::to_string(i) + " is not finite");
  std::array<double, kArmJoints + 1> cmd{};
  if (impl_->opt.action_mode == ActionMode::kJointPositions) {
    for (size_t i = 0; i < n; ++i) cmd[i] = action[i];
  } else if (impl_->opt.action_mode == ActionMode::kEndEffectorPose) {
    // Gram-Schmidt on the two columns, the third their cross product.
    double a[3] = {action[3], action[4], action[5]}, b[3] = {action[6], action[7], action[8]};
    const double na = std::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
    if (na < 1e-9)
      throw std::invalid_argument("sim: pose action: the rotation's first column is 0");
    for (double& v : a) v /= na;
    const double d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    for (int k = 0; k < 3; ++k) b[k] -= d * a[k];
    const double nb = std::sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2]);
    if (nb < 1e-9)
      throw std::invalid_argument("sim: pose action: the rotation's columns are parallel");
    for (double& v : b) v /= nb;
    const double c[3] = {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                         a[0] * b[1] - a[1] * b[0]};
    const mjtNum R[9] = {a[0], b[0], c[0], a[1], b[1], c[1], a[2], b[2], c[2]};
    auto& t = impl_->ee_target;
    for (int k = 0; k < 3; ++k) t[size_t(k)] = action[size_t(k)];
    mju_mat2Quat(t.data() + 3, R);
    std::array<double, kArmJoints> q;
    std::copy_n(impl_->command.begin(), kArmJoints, q.begin());
    impl_->solve_ik(t.data(), t.data() + 3, q);
    std::copy(q.begin(), q.end(), cmd.begin());
    cmd[kArmJoints] = action[9];
  } else {
    auto& t = impl_->ee_target;
    for (int k = 0; k < 3; ++k) t[size_t(k)] += action[size_t(k)];
    const mjtNum w[3] = {action[3], action[4], action[5]};
    mjtNum dq[4], out[4];
    const double angle = mju_norm3(w);
    if (angle > 1e-12) {
      mjtNum axis[3] = {w[0] / angle, w[1] / angle, w[2] / angle};
      mju_axisAngle2Quat(dq, axis, angle);
      mju_mulQuat(out, dq, t.data() + 3);
      mju_normalize4(out);
      std::copy(out, out + 4, t.begin() + 3);
    }
    std::array<double, kArmJoints> q;
    std::copy_n(impl_->command.begin(), kArmJoints, q.begin());
    impl_->solve_ik(t.data(), t.data() + 3, q);
    std::copy(q.begin(), q.end(), cmd.begin());
    cmd[kArmJoints] = action[6];
  }
  impl_->step_joints(cmd);
}

bool Env::success() const { return impl_->success(); }
int Env::max_steps() const { return impl_->info.max_steps; }
int Env::steps_taken() const { return impl_->step; }
int Env::action_dim() const {
  switch (impl_->opt.action_mode) {
    case ActionMode::kJointPositions:
      return kArmJoints + 1;
    case ActionMode::kEndEffectorDelta:
      return 7;
    case ActionMode::kEndEffectorPose:
      return kPoseActionDim;
  }
  return 0;
}
const std::string& Env::instruction() const { return impl_->instruction; }
const TaskInfo& Env::task() const { return impl_->info; }
const EnvOptions& Env::options() const { return impl_->opt; }
uint64_t Env::seed() const { return impl_->seed; }
std::array<double, 7> Env::tcp_pose() const { return impl_->site_pose(impl_->tcp_site); }

std::vector<std::array<double, 3>> Env::commanded_tcp_positions(
    const std::vector<std::vector<float>>& actions) const {
  const Impl& im = *impl_;
  std::vector<std::array<double, 3>> out;
  std::array<double, 3> delta_target = {im.ee_target[0], im.ee_target[1], im.ee_target[2]};
  for (const auto& a : actions) {
    if (a.size() < 3) break;
    switch (im.opt.action_mode) {
      case ActionMode::kJointPositions: {
        if (a.size() < size_t(kArmJoints)) return out;
        // Forward kinematics on the scratch data (the live state stays untouched).
        mjData* s = im.scratch;
        std::memcpy(s->qpos, im.d->qpos, sizeof(mjtNum) * size_t(im.m->nq));
        for (int j = 0; j < kArmJoints; ++j) s->qpos[im.arm_qpos[size_t(j)]] = a[size_t(j)];
        mj_kinematics(im.m, s);
        const mjtNum* p = s->site_xpos + 3 * im.tcp_site;
        out.push_back({p[0], p[1], p[2]});
        break;
      }
      case ActionMode::kEndEffectorPose:
        out.push_back({a[0], a[1], a[2]});
        break;
      case ActionMode::kEndEffectorDelta:
        for (int k = 0; k < 3; ++k) delta_target[size_t(k)] += a[size_t(k)];
        out.push_back(delta_target);
        break;
    }
  }
  return out;
}

std::vector<std::string> Env::object_names() const {
  std::vector<std::string> n;
  for (const auto& o : impl_->objects) n.push_back(o.name);
  return n;
}

namespace {
const SceneObject& find_object(const Env::Impl& impl, const std::string& name) {
  for (const auto& o : impl.objects)
    if (o.name == name) return o;
  throw std::invalid_argument("sim: " + impl.info.name + " has no object '" + name + "'");
}
}  // namespace

std::array<double, 7> Env::object_pose(const std::string& name) const {
  const SceneObject& o = find_object(*impl_, name);
  std::array<double, 7> p{};
  std::copy_n(impl_->d->qpos + o.qpos, 7, p.begin());
  return p;
}

void Env::set_object_pose(const std::string& name, const std::array<double, 7>& pose) {
  const SceneObject& o = find_object(*impl_, name);
  std::copy(pose.begin(), pose.end(), impl_->d->qpos + o.qpos);
  std::fill_n(impl_->d->qvel + o.dof, 6, 0.0);
  forward();
}

void Env::set_joint(const std::string& joint, double value) {
  impl_->d->qpos[impl_->joint_qpos(joint)] = value;
  forward();
}

double Env::joint(const std::string& joint) const {
  return impl_->d->qpos[impl_->joint_qpos(joint)];
}

namespace {
/// The name of what `index` points at in the list `referent` names ("" for none).
std::string referent_name(const Env::Impl& i, Referent referent, int index) {
  if (index < 0) return "";
  switch (referent) {
    case Referent::kPad:
      return i.pads[size_t(index)].name;
    case Referent::kButton:
      return i.buttons[size_t(index)].name;
    default:
      return i.objects[size_t(index)].name;
  }
}
}  // namespace

std::string Env::target_object() const {
  return referent_name(*impl_, impl_->def->target, impl_->target);
}
std::string Env::goal_object() const {
  return referent_name(*impl_, impl_->def->goal, impl_->goal);
}

void Env::forward() {
  mj_forward(impl_->m, impl_->d);
  impl_->update_latches();
}

void Env::settle(double seconds) {
  const int steps = static_cast<int>(std::ceil(seconds * kControlHz));
  for (int s = 0; s < steps; ++s) {
    impl_->step_joints(impl_->command);
    --impl_->step;
  }
}

}  // namespace pmp::sim
