// Rigid-body poses for camera extrinsics: 4x4 row-major matrices (element (r, c) at 4r + c),
// the same layout as the `extrinsics/<camera>` stream (camera-to-world, OpenCV axes).
#pragma once

#include <array>
#include <span>

#include "pmp/core/geometry.hpp"  // Pose, identity_pose, multiply, inverse_rigid

namespace pmp::ingest {

using Rotation = std::array<double, 9>;  ///< 3x3 row-major
using Vec3 = std::array<double, 3>;

/// [R t; 0 1].
Pose make_pose(const Rotation& rotation, const Vec3& translation);

/// Fixed-axis XYZ Euler angles (roll, pitch, yaw) in radians, as in URDF and PyBullet:
/// R = Rz(yaw) Ry(pitch) Rx(roll).
Rotation rotation_from_euler_xyz(double roll, double pitch, double yaw);
/// Unit quaternion (w, x, y, z) to a rotation; the quaternion is normalised first.
Rotation rotation_from_quaternion(double w, double x, double y, double z);
/// Quaternion (w, x, y, z) of a rotation, with w >= 0.
std::array<double, 4> quaternion_from_rotation(const Rotation& rotation);
/// Spherical linear interpolation between unit quaternions (w, x, y, z), t in [0, 1], along
/// the shorter arc.
std::array<double, 4> slerp(const std::array<double, 4>& a, const std::array<double, 4>& b,
                            double t);
/// Interpolates a rigid pose: translation linearly, rotation by slerp.
Pose interpolate_pose(const Pose& a, const Pose& b, double t);

/// An OpenGL-convention camera pose (x right, y up, looking along -z) as the OpenCV-convention
/// pose of the same camera (x right, y down, z forward): pose * diag(1, -1, -1, 1).
Pose opengl_to_opencv(const Pose& pose);

/// Camera-to-world pose of a camera at `eye` looking at `target` with `up` roughly up, in
/// OpenCV axes (what gluLookAt describes, converted).
Pose look_at_opencv(const Vec3& eye, const Vec3& target, const Vec3& up);

/// Copies a pose into 16 floats (the extrinsics stream's dtype).
void pose_to_float(const Pose& pose, std::span<float, 16> out);

}  // namespace pmp::ingest
