// Orientation helpers: quaternions (eq. 3.10, 3.12, 3.13) and the thesis's
// axis-angle vector (eqs. 2.5–2.11), header-only.
#pragma once

#include <cmath>

#include "wamctl/types.hpp"

namespace wamctl {

// Axis-angle vector K·θ (eq. 2.7's orientation part) of a rotation; robust at
// θ = 0 and θ = π, where eq. 2.6's division by sin θ is singular.
inline Vec3 axis_angle(const Mat3& R) {
  Eigen::AngleAxisd aa(R);  // Eigen goes through the quaternion: no sin θ division
  return aa.axis() * aa.angle();
}

inline Mat3 from_axis_angle(const Vec3& w) {
  const double th = w.norm();
  if (th < 1e-12) return Mat3::Identity();
  return Eigen::AngleAxisd(th, w / th).toRotationMatrix();
}

// Orientation error e = 2 sgn(η) ε of q_err = q_des ⊗ q⁻¹ (base frame): no
// singularity at 0 or 180° (thesis §4.1 "Quaternion Orientation Control").
inline Vec3 orientation_error(const Quat& q_des, const Quat& q) {
  Quat e = q_des * q.conjugate();
  if (e.w() < 0) e.coeffs() = -e.coeffs();
  return 2.0 * e.vec();
}

}  // namespace wamctl
