#include "pmp/ingest/pose.hpp"

#include <Eigen/Geometry>
#include <cmath>

namespace pmp::ingest {

namespace {
using Mat4 = Eigen::Matrix<double, 4, 4, Eigen::RowMajor>;
using Mat3 = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;

Eigen::Map<const Mat4> view(const Pose& p) { return Eigen::Map<const Mat4>(p.data()); }
Pose from(const Mat4& m) {
  Pose p;
  Eigen::Map<Mat4>(p.data()) = m;
  return p;
}
Rotation from3(const Mat3& m) {
  Rotation r;
  Eigen::Map<Mat3>(r.data()) = m;
  return r;
}
}  // namespace

Pose make_pose(const Rotation& rotation, const Vec3& translation) {
  Mat4 m = Mat4::Identity();
  m.topLeftCorner<3, 3>() = Eigen::Map<const Mat3>(rotation.data());
  m.topRightCorner<3, 1>() = Eigen::Vector3d(translation[0], translation[1], translation[2]);
  return from(m);
}

Rotation rotation_from_euler_xyz(double roll, double pitch, double yaw) {
  const Mat3 r = (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) *
                  Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()) *
                  Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitX()))
                     .toRotationMatrix();
  return from3(r);
}

Rotation rotation_from_quaternion(double w, double x, double y, double z) {
  return from3(Eigen::Quaterniond(w, x, y, z).normalized().toRotationMatrix());
}

std::array<double, 4> quaternion_from_rotation(const Rotation& rotation) {
  Eigen::Quaterniond q(Mat3(Eigen::Map<const Mat3>(rotation.data())));
  q.normalize();
  if (q.w() < 0) q.coeffs() = -q.coeffs();
  return {q.w(), q.x(), q.y(), q.z()};
}

std::array<double, 4> slerp(const std::array<double, 4>& a, const std::array<double, 4>& b,
                            double t) {
  const Eigen::Quaterniond qa(a[0], a[1], a[2], a[3]), qb(b[0], b[1], b[2], b[3]);
  // Eigen's slerp takes the shorter arc.
  const Eigen::Quaterniond q = qa.normalized().slerp(t, qb.normalized());
  return {q.w(), q.x(), q.y(), q.z()};
}

Pose interpolate_pose(const Pose& a, const Pose& b, double t) {
  auto rotation_of = [](const Pose& p) {
    return Rotation{p[0], p[1], p[2], p[4], p[5], p[6], p[8], p[9], p[10]};
  };
  const auto q =
      slerp(quaternion_from_rotation(rotation_of(a)), quaternion_from_rotation(rotation_of(b)), t);
  const Vec3 translation{a[3] + t * (b[3] - a[3]), a[7] + t * (b[7] - a[7]),
                         a[11] + t * (b[11] - a[11])};
  return make_pose(rotation_from_quaternion(q[0], q[1], q[2], q[3]), translation);
}

Pose opengl_to_opencv(const Pose& pose) {
  Mat4 flip = Mat4::Identity();
  flip(1, 1) = -1;
  flip(2, 2) = -1;
  return from(view(pose) * flip);
}

Pose look_at_opencv(const Vec3& eye, const Vec3& target, const Vec3& up) {
  const Eigen::Vector3d e(eye[0], eye[1], eye[2]), c(target[0], target[1], target[2]),
      u(up[0], up[1], up[2]);
  const Eigen::Vector3d forward = (c - e).normalized();         // camera +z
  const Eigen::Vector3d right = forward.cross(u).normalized();  // camera +x
  const Eigen::Vector3d down = forward.cross(right);            // camera +y
  Mat4 m = Mat4::Identity();
  m.block<3, 1>(0, 0) = right;
  m.block<3, 1>(0, 1) = down;
  m.block<3, 1>(0, 2) = forward;
  m.block<3, 1>(0, 3) = e;
  return from(m);
}

void pose_to_float(const Pose& pose, std::span<float, 16> out) {
  for (size_t i = 0; i < 16; ++i) out[i] = static_cast<float>(pose[i]);
}

}  // namespace pmp::ingest
