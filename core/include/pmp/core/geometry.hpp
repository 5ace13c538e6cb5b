// Geometry records shared by every library: one 4x4 pose and one axis-aligned box.
#pragma once

#include <array>

namespace pmp {

/// A 4x4 rigid (or affine) transform, row-major: element (r, c) is m[4 * r + c]; translation
/// in metres. "a_to_b" poses map points in frame a to frame b: p_b = P * p_a.
using Pose = std::array<double, 16>;

/// The identity transform.
constexpr Pose identity_pose() { return {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1}; }

/// a * b (apply b first).
Pose multiply(const Pose& a, const Pose& b);

/// The inverse of a rigid transform [R t; 0 1]: [R^T  -R^T t; 0 1].
Pose inverse_rigid(const Pose& pose);

/// An axis-aligned box, metres, in whatever frame its user states (min <= max per axis).
struct Box3 {
  std::array<double, 3> min{}, max{};

  /// True when (x, y, z) lies inside or on the box.
  constexpr bool contains(double x, double y, double z) const {
    return x >= min[0] && x <= max[0] && y >= min[1] && y <= max[1] && z >= min[2] && z <= max[2];
  }
};

}  // namespace pmp
