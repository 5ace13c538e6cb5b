#include "pmp/core/geometry.hpp"

namespace pmp {

Pose multiply(const Pose& a, const Pose& b) {
  Pose c{};
  for (int r = 0; r < 4; ++r)
    for (int k = 0; k < 4; ++k)
      for (int col = 0; col < 4; ++col) c[4 * r + col] += a[4 * r + k] * b[4 * k + col];
  return c;
}

Pose inverse_rigid(const Pose& p) {
  Pose inv = identity_pose();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) inv[4 * r + c] = p[4 * c + r];  // R^T
  for (int r = 0; r < 3; ++r)
    inv[4 * r + 3] = -(inv[4 * r] * p[3] + inv[4 * r + 1] * p[7] + inv[4 * r + 2] * p[11]);
  return inv;
}

}  // namespace pmp
