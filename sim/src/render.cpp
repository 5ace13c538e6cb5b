// Ray-cast RGB-D renderer (render.hpp). Each geom's bounding sphere is projected to the image
// to list, per 8x8 tile of pixels, the geoms a ray of that tile can hit, so that a pixel tests
// a few geoms instead of all of them (what makes 3 cameras at 96x96 cost a few ms).
#include "pmp/sim/render.hpp"

#include <algorithm>
#include <cmath>

namespace pmp::sim {

namespace {

constexpr int kTile = 8;
constexpr double kNear = 1e-3;  // m; hits closer than this are ignored

struct Vec3 {
  double x, y, z;
};
inline Vec3 operator-(Vec3 a, Vec3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
inline Vec3 operator+(Vec3 a, Vec3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
inline Vec3 operator*(double s, Vec3 a) { return {s * a.x, s * a.y, s * a.z}; }
inline double dot(Vec3 a, Vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline Vec3 cross(Vec3 a, Vec3 b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
inline Vec3 normalized(Vec3 a) {
  const double n = std::sqrt(dot(a, a));
  return n > 0 ? (1.0 / n) * a : Vec3{0, 0, 1};
}
/// R^T v for a row-major 3x3 MuJoCo matrix (world -> local).
inline Vec3 to_local(const mjtNum* R, Vec3 v) {
  return {R[0] * v.x + R[3] * v.y + R[6] * v.z, R[1] * v.x + R[4] * v.y + R[7] * v.z,
          R[2] * v.x + R[5] * v.y + R[8] * v.z};
}
inline Vec3 to_world(const mjtNum* R, Vec3 v) {
  return {R[0] * v.x + R[1] * v.y + R[2] * v.z, R[3] * v.x + R[4] * v.y + R[5] * v.z,
          R[6] * v.x + R[7] * v.y + R[8] * v.z};
}

/// Nearest hit of a ray (geom-local origin o, direction v) with a mesh's triangles
/// (Moller-Trumbore); the local normal of the face hit goes to `normal`. -1 if none.
double ray_mesh(const mjModel* m, int mesh, Vec3 o, Vec3 v, Vec3& normal) {
  const float* vert = m->mesh_vert + 3 * m->mesh_vertadr[mesh];
  const int* face = m->mesh_face + 3 * m->mesh_faceadr[mesh];
  double best = -1;
  for (int f = 0; f < m->mesh_facenum[mesh]; ++f) {
    const float* a = vert + 3 * face[3 * f];
    const float* b = vert + 3 * face[3 * f + 1];
    const float* c = vert + 3 * face[3 * f + 2];
    const Vec3 A{a[0], a[1], a[2]}, e1 = Vec3{b[0], b[1], b[2]} - A,
                                    e2 = Vec3{c[0], c[1], c[2]} - A;
    const Vec3 p = cross(v, e2);
    const double det = dot(e1, p);
    if (std::fabs(det) < 1e-14) continue;
    const double inv = 1.0 / det;
    const Vec3 s = o - A;
    const double bu = dot(s, p) * inv;
    if (bu < 0 || bu > 1) continue;
    const Vec3 q = cross(s, e1);
    const double bv = dot(v, q) * inv;
    if (bv < 0 || bu + bv > 1) continue;
    const double t = dot(e2, q) * inv;
    if (t > kNear && (best < 0 || t < best)) {
      best = t;
      normal = normalized(cross(e1, e2));
    }
  }
  return best;
}

/// Outward normal (local frame) of a primitive at local point p.
Vec3 local_normal(int type, const mjtNum* size, Vec3 p) {
  switch (type) {
    case mjGEOM_PLANE:
      return {0, 0, 1};
    case mjGEOM_SPHERE:
      return normalized(p);
    case mjGEOM_CAPSULE:
      return normalized(p - Vec3{0, 0, std::clamp(p.z, -size[1], size[1])});
    case mjGEOM_ELLIPSOID:
      return normalized(
          {p.x / (size[0] * size[0]), p.y / (size[1] * size[1]), p.z / (size[2] * size[2])});
    case mjGEOM_CYLINDER: {
      const double radial = std::sqrt(p.x * p.x + p.y * p.y);
      if (size[1] - std::fabs(p.z) < size[0] - radial) return {0, 0, p.z > 0 ? 1.0 : -1.0};
      return normalized({p.x, p.y, 0});
    }
    case mjGEOM_BOX: {
      const double ax = std::fabs(p.x) / size[0], ay = std::fabs(p.y) / size[1],
                   az = std::fabs(p.z) / size[2];
      if (ax >= ay && ax >= az) return {p.x > 0 ? 1.0 : -1.0, 0, 0};
      if (ay >= az) return {0, p.y > 0 ? 1.0 : -1.0, 0};
      return {0, 0, p.z > 0 ? 1.0 : -1.0};
    }
    default:
      return {0, 0, 1};
  }
}

}  // namespace

std::array<double, 4> pinhole_intrinsics(double fovy_deg, int width, int height) {
  const double f = 0.5 * height / std::tan(0.5 * fovy_deg * M_PI / 180.0);
  return {f, f, 0.5 * width, 0.5 * height};
}

std::array<double, 16> camera_to_world_opencv(const mjData* d, int cam) {
  const mjtNum* R = d->cam_xmat + 9 * cam;  // columns: x right, y up, z backwards
  const mjtNum* p = d->cam_xpos + 3 * cam;
  std::array<double, 16> T{};
  for (int r = 0; r < 3; ++r) {
    T[4 * r + 0] = R[3 * r + 0];
    T[4 * r + 1] = -R[3 * r + 1];  // OpenCV y = -OpenGL y
    T[4 * r + 2] = -R[3 * r + 2];  // OpenCV z = -OpenGL z
    T[4 * r + 3] = p[r];
  }
  T[15] = 1;
  return T;
}

void render_depth_mj_ray(const mjModel* m, const mjData* d, int cam, int width, int height,
                         float* depth) {
  const auto K = pinhole_intrinsics(m->cam_fovy[cam], width, height);
  const auto T = camera_to_world_opencv(d, cam);
  const mjtNum eye[3] = {T[3], T[7], T[11]};
  for (int v = 0; v < height; ++v)
    for (int u = 0; u < width; ++u) {
      const double x = (u - K[2]) / K[0], y = (v - K[3]) / K[1];
      mjtNum dir[3];
      for (int r = 0; r < 3; ++r) dir[r] = T[4 * r] * x + T[4 * r + 1] * y + T[4 * r + 2];
      const double len = mju_normalize3(dir);
      int geom = -1;
      const double t = mj_ray(m, d, eye, dir, nullptr, 1, -1, &geom);
      depth[v * width + u] = t < 0 ? 0.0f : static_cast<float>(t / len);
    }
}

void RayRenderer::render(const mjData* d, int cam, int width, int height, uint8_t* rgb,
                         float* depth) {
  const mjModel* m = m_;
  const auto K = pinhole_intrinsics(m->cam_fovy[cam], width, height);
  const auto T = camera_to_world_opencv(d, cam);
  const Vec3 eye{T[3], T[7], T[11]};
  const Vec3 cx_axis{T[0], T[4], T[8]}, cy_axis{T[1], T[5], T[9]}, cz_axis{T[2], T[6], T[10]};
  const int tiles_x = (width + kTile - 1) / kTile, tiles_y = (height + kTile - 1) / kTile;
  tiles_.resize(static_cast<size_t>(tiles_x * tiles_y));
  for (auto& t : tiles_) t.clear();

  // Bin geoms by the image rectangle their bounding sphere projects into.
  for (int g = 0; g < m->ngeom; ++g) {
    if (m->geom_rgba[4 * g + 3] <= 0) continue;
    int u0 = 0, u1 = tiles_x - 1, v0 = 0, v1 = tiles_y - 1;
    if (m->geom_type[g] != mjGEOM_PLANE) {
      const Vec3 c =
          Vec3{d->geom_xpos[3 * g], d->geom_xpos[3 * g + 1], d->geom_xpos[3 * g + 2]} - eye;
      const double x = dot(c, cx_axis), y = dot(c, cy_axis), z = dot(c, cz_axis);
      const double r = m->geom_rbound[g] * 1.01 + 1e-4;
      if (z + r <= kNear) continue;  // behind the camera
      if (z - r > kNear) {
        const double zn = z - r, zf = z + r;
        const double umin = K[2] + K[0] * std::min((x - r) / zn, (x - r) / zf);
        const double umax = K[2] + K[0] * std::max((x + r) / zn, (x + r) / zf);
        const double vmin = K[3] + K[1] * std::min((y - r) / zn, (y - r) / zf);
        const double vmax = K[3] + K[1] * std::max((y + r) / zn, (y + r) / zf);
        if (umax < 0 || vmax < 0 || umin > width - 1 || vmin > height - 1) continue;
        u0 = std::max(0, static_cast<int>(std::floor(umin)) / kTile);
        u1 = std::min(tiles_x - 1, static_cast<int>(std::ceil(umax)) / kTile);
        v0 = std::max(0, static_cast<int>(std::floor(vmin)) / kTile);
        v1 = std::min(tiles_y - 1, static_cast<int>(std::ceil(vmax)) / kTile);
      }
    }
    for (int ty = v0; ty <= v1; ++ty)
      for (int tx = u0; tx <= u1; ++tx) tiles_[static_cast<size_t>(ty * tiles_x + tx)].push_back(g);
  }

  const Vec3 light = normalized({0.35, -0.45, 1.0});
  for (int v = 0; v < height; ++v) {
    for (int u = 0; u < width; ++u) {
      const auto& cand = tiles_[static_cast<size_t>((v / kTile) * tiles_x + u / kTile)];
      const double dx = (u - K[2]) / K[0], dy = (v - K[3]) / K[1];
      const Vec3 ray = dx * cx_axis + dy * cy_axis + cz_axis;  // z-component 1 in camera frame
      const double len = std::sqrt(dot(ray, ray));
      const Vec3 dir = (1.0 / len) * ray;
      const mjtNum pnt[3] = {eye.x, eye.y, eye.z}, vec[3] = {dir.x, dir.y, dir.z};
      double best = -1;
      int hit = -1;
      Vec3 mesh_normal{0, 0, 1}, best_mesh_normal{0, 0, 1};
      for (int g : cand) {
        const mjtNum* R = d->geom_xmat + 9 * g;
        const mjtNum* gp = d->geom_xpos + 3 * g;
        if (m->geom_type[g] != mjGEOM_PLANE) {  // the bounding sphere first: cheap
          const Vec3 oc = Vec3{gp[0], gp[1], gp[2]} - eye;
          const double b = dot(oc, dir), r = m->geom_rbound[g] * 1.01 + 1e-4;
          if (dot(oc, oc) - b * b > r * r || b + r < kNear || (best > 0 && b - r > best)) continue;
        }
        double t;
        if (m->geom_type[g] == mjGEOM_MESH) {
          const Vec3 o = to_local(R, eye - Vec3{gp[0], gp[1], gp[2]});
          t = ray_mesh(m, m->geom_dataid[g], o, to_local(R, dir), mesh_normal);
        } else {
          t = mju_rayGeom(gp, R, m->geom_size + 3 * g, pnt, vec, m->geom_type[g]);
        }
        if (t > kNear && (best < 0 || t < best)) {
          best = t;
          hit = g;
          best_mesh_normal = mesh_normal;
        }
      }
      const size_t i = static_cast<size_t>(v * width + u);
      if (depth) depth[i] = hit < 0 ? 0.0f : static_cast<float>(best / len);
      if (!rgb) continue;
      double col[3];
      if (hit < 0) {
        const double up = std::clamp(0.5 + 0.5 * dir.z, 0.0, 1.0);
        col[0] = 0.62 + 0.2 * up;
        col[1] = 0.70 + 0.15 * up;
        col[2] = 0.82 + 0.12 * up;
      } else {
        const mjtNum* R = d->geom_xmat + 9 * hit;
        const mjtNum* gp = d->geom_xpos + 3 * hit;
        const Vec3 p = eye + best * dir;
        Vec3 n;
        if (m->geom_type[hit] == mjGEOM_MESH) {
          n = to_world(R, best_mesh_normal);
        } else {
          n = to_world(R, local_normal(m->geom_type[hit], m->geom_size + 3 * hit,
                                       to_local(R, p - Vec3{gp[0], gp[1], gp[2]})));
        }
        if (dot(n, dir) > 0) n = -1.0 * n;
        double shade =
            0.32 + 0.5 * std::max(0.0, dot(n, light)) + 0.22 * std::max(0.0, -dot(n, dir));
        if (m->geom_type[hit] == mjGEOM_PLANE &&
            (static_cast<int>(std::floor(p.x / 0.25)) + static_cast<int>(std::floor(p.y / 0.25))) %
                2)
          shade *= 0.85;  // a checker floor, so that the floor's slope is visible
        const float* c = m->geom_rgba + 4 * hit;
        for (int k = 0; k < 3; ++k) col[k] = std::min(1.0, c[k] * shade);
      }
      for (int k = 0; k < 3; ++k)
        rgb[3 * i + static_cast<size_t>(k)] = static_cast<uint8_t>(std::lround(255.0 * col[k]));
    }
  }
}

}  // namespace pmp::sim
