// CPU RGB-D renderer for any MuJoCo model: one ray per pixel through the pinhole of a model
// camera, intersected with MuJoCo's own ray-geom routines (mju_rayGeom; meshes triangle by
// triangle), Lambert shading with the geom colours, a sky colour where nothing is hit.
//
// Pinhole: fy = fx = 0.5 H / tan(fovy / 2), cx = W / 2, cy = H / 2 (the fovy_deg convention
// of ingest/CAMERAS.md); pixel (u, v) (integer centres, v down) looks along the camera-frame
// direction ((u - cx) / fx, (v - cy) / fy, 1) in OpenCV axes. Depth is the z-depth along the
// optical axis in metres (so that x = (u - cx) z / fx, y = (v - cy) z / fy, z unprojects the
// hit point); 0 where the ray hits nothing. Geoms with alpha 0 are invisible.
#pragma once

#include <mujoco/mujoco.h>

#include <array>
#include <cstdint>
#include <vector>

namespace pmp::sim {

/// Intrinsics fx, fy, cx, cy (pixels) of a camera with vertical field of view `fovy_deg`.
std::array<double, 4> pinhole_intrinsics(double fovy_deg, int width, int height);

/// Camera-to-world 4x4 row-major in OpenCV axes of model camera `cam` (from d->cam_xpos and
/// d->cam_xmat, which look along -z with y up).
std::array<double, 16> camera_to_world_opencv(const mjData* d, int cam);

/// The reference: depth [H,W] of camera `cam` by MuJoCo's mj_ray through every pixel against
/// every geom (same pinhole and z-depth convention; slow). Visible geoms only (alpha > 0 by
/// geom group is not used: every geom counts), so hidden geoms must have no collisions to
/// compare; the suite's parked objects are hidden and far away.
void render_depth_mj_ray(const mjModel* m, const mjData* d, int cam, int width, int height,
                         float* depth);

class RayRenderer {
 public:
  explicit RayRenderer(const mjModel* m) : m_(m) {}
  /// Renders camera `cam` at width x height. `rgb` gets uint8 [H,W,3] (may be null),
  /// `depth` float32 [H,W] metres (may be null). Needs mj_forward (or mj_kinematics) on `d`.
  void render(const mjData* d, int cam, int width, int height, uint8_t* rgb, float* depth);

 private:
  const mjModel* m_;
  std::vector<std::vector<int>> tiles_;  // per tile of pixels, the geoms that may cover it
};

}  // namespace pmp::sim
